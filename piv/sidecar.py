"""The ``granflow.json`` sidecar of a video: its schema (keys, JSON types, units) and its one reader and writer.

``synthetic_data`` writes it beside the frames it renders (:func:`write_sidecar`); ``piv`` reads it
(:func:`read_sidecar`) for the calibration and the frame names.  Every key is optional when reading
(the calibration can come from the command line instead); a writer gives at least :data:`WRITTEN`.
Unknown keys are kept and not checked.  Errors are one line naming the file and the key.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

from compare.netcdf import atomic_path

__all__ = ["SIDECAR", "SidecarKey", "SCHEMA", "WRITTEN", "SidecarError", "validate_sidecar", "read_sidecar",
           "write_sidecar"]

SIDECAR = "granflow.json"


@dataclass(frozen=True)
class SidecarKey:
    """One key of the sidecar: its JSON type (``number``, ``integer``, ``string`` or ``pair`` of numbers),
    its unit (``""`` for none), what it means and the range of its values (``lo``/``hi``, inclusive unless
    ``lo_open``; numbers and pairs are always finite)."""

    type: str
    unit: str
    doc: str
    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False


SCHEMA: dict[str, SidecarKey] = {
    "fps": SidecarKey("number", "Hz", "camera frame rate", lo=0.0, hi=1e9, lo_open=True),
    "m_per_px": SidecarKey("number", "m", "calibration: metres per pixel", lo=0.0, hi=1e3, lo_open=True),
    "origin_px": SidecarKey("pair", "px", "(column, row) of x = z = 0, the impact point on the initial free surface",
                            lo=-1e9, hi=1e9),
    "intruder_radius_m": SidecarKey("number", "m", "the intruder's known radius", lo=0.0, hi=1e3, lo_open=True),
    "truth": SidecarKey("string", "", "ground-truth file, relative to the folder (piv never reads it)"),
    "bit_depth": SidecarKey("integer", "bit", "bits per pixel of the frames (8, 12 or 16)", lo=1, hi=32),
    "n_frames": SidecarKey("integer", "1", "number of frames", lo=0, hi=1e12),
    "frame_pattern": SidecarKey("string", "", "str.format pattern of the frame names, e.g. frame_{:05d}.tif"),
    "generator": SidecarKey("string", "", "what wrote the folder"),
}

# the keys a writer must give: a folder with such a sidecar is complete
WRITTEN = ("fps", "m_per_px", "origin_px", "n_frames", "frame_pattern", "bit_depth")

_TYPE_TEXT = {"number": "a number", "integer": "a whole number", "string": "a string",
              "pair": "two numbers [column, row]"}


class SidecarError(ValueError):
    """A ``granflow.json`` that breaks the schema; the message names the file and the key."""


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _finite(x) -> bool:
    return isinstance(x, int) or math.isfinite(x)  # a huge JSON integer is finite (and overflows isfinite)


def _range_ok(spec: SidecarKey, v) -> bool:
    if spec.type == "pair":
        return all(_finite(c) and spec.lo <= c <= spec.hi for c in v)
    if spec.type not in ("number", "integer"):
        return True
    if not _finite(v):
        return False
    if spec.lo is not None and not (v > spec.lo if spec.lo_open else v >= spec.lo):
        return False
    return spec.hi is None or v <= spec.hi


def _range_text(spec: SidecarKey) -> str:
    if spec.type == "pair":
        return f"two numbers [column, row] from {spec.lo:g} to {spec.hi:g}"
    kind = _TYPE_TEXT[spec.type]
    if spec.lo is not None and spec.hi is not None:
        low = f"a positive {kind[2:]}" if spec.lo_open and spec.lo == 0 else f"{kind} from {spec.lo:g}"
        return f"{low} {'up ' if spec.lo_open else ''}to {spec.hi:g}"
    if spec.lo is not None:
        return f"a positive {kind[2:]}" if spec.lo_open and spec.lo == 0 else f"{kind} >= {spec.lo:g}"
    return f"a finite {kind[2:]}"


def _type_ok(kind: str, v) -> bool:
    if kind == "number":
        return _is_number(v)
    if kind == "integer":
        return isinstance(v, int) and not isinstance(v, bool)
    if kind == "string":
        return isinstance(v, str)
    if kind == "pair":
        return isinstance(v, (list, tuple)) and len(v) == 2 and all(_is_number(c) for c in v)
    raise AssertionError(kind)


def validate_sidecar(meta, *, path=SIDECAR, require=()) -> dict:
    """Check ``meta`` against :data:`SCHEMA` (types of the keys present, and the keys in ``require``).

    Returns ``meta``; raises :class:`SidecarError` naming ``path`` and the first bad key.
    """
    if not isinstance(meta, dict):
        raise SidecarError(f"{path}: sidecar must be a JSON object like "
                           '{"fps": 2333.0, "m_per_px": 0.0004, "origin_px": [512.0, 100.0]}.')
    missing = [k for k in require if k not in meta]
    if missing:
        raise SidecarError(f"{path}: missing keys {missing}.")
    for key, spec in SCHEMA.items():
        if key not in meta:
            continue
        unit = f" ({spec.unit})" if spec.unit and spec.unit != "1" else ""
        if not _type_ok(spec.type, meta[key]):
            raise SidecarError(f"{path}: key {key!r} must be {_TYPE_TEXT[spec.type]}{unit}, got {_short(meta[key])}.")
        if not _range_ok(spec, meta[key]):
            raise SidecarError(f"{path}: key {key!r} must be {_range_text(spec)}{unit}, got {_short(meta[key])}; "
                               "fix it in the file (or delete the key and give the value on the command line).")
    return meta


def _short(v) -> str:
    text = repr(v)
    return text if len(text) <= 80 else text[:77] + "..."


def _file(path) -> Path:
    path = Path(path)
    return path / SIDECAR if path.is_dir() else path


def read_sidecar(path, *, require=()) -> dict:
    """Read and validate a sidecar: the file ``path``, or ``granflow.json`` in the folder ``path``.

    Raises FileNotFoundError if there is none, :class:`SidecarError` if it is not JSON or breaks the schema.
    """
    path = _file(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no sidecar; write the folder with synthetic_data.video.write_video_folder.")
    try:
        meta = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, RecursionError, json.JSONDecodeError) as exc:
        raise SidecarError(f"{path}: sidecar is not valid JSON ({exc}); fix or delete it "
                           "and give the calibration with --fps/--m-per-px/--origin-px.") from exc
    return validate_sidecar(meta, path=path, require=require)


def write_sidecar(folder, meta: dict) -> Path:
    """Validate ``meta`` (with the :data:`WRITTEN` keys) and write it atomically to ``folder/granflow.json``."""
    path = Path(folder) / SIDECAR
    validate_sidecar(meta, path=path, require=WRITTEN)
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(meta, indent=1))
    return path
