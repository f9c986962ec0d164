"""The ``granflow.json`` sidecar of a video: its schema (keys, JSON types, units) and its one reader and writer.

``synthetic_data`` writes it beside the frames it renders (:func:`write_sidecar`); ``piv`` reads it
(:func:`read_sidecar`) for the calibration and the frame names.  Every key is optional when reading
(the calibration can come from the command line instead); a writer gives at least :data:`WRITTEN`.
Unknown keys are kept and not checked.  Errors are one line naming the file and the key.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

from compare.netcdf import atomic_path

__all__ = ["SIDECAR", "SidecarKey", "SCHEMA", "WRITTEN", "SidecarError", "validate_sidecar", "read_sidecar",
           "write_sidecar"]

SIDECAR = "granflow.json"


@dataclass(frozen=True)
class SidecarKey:
    """One key of the sidecar: its JSON type (``number``, ``integer``, ``string`` or ``pair`` of numbers),
    its unit (``""`` for none) and what it means."""

    type: str
    unit: str
    doc: str


SCHEMA: dict[str, SidecarKey] = {
    "fps": SidecarKey("number", "Hz", "camera frame rate"),
    "m_per_px": SidecarKey("number", "m", "calibration: metres per pixel"),
    "origin_px": SidecarKey("pair", "px", "(column, row) of x = z = 0, the impact point on the initial free surface"),
    "intruder_radius_m": SidecarKey("number", "m", "the intruder's known radius"),
    "truth": SidecarKey("string", "", "ground-truth file, relative to the folder (piv never reads it)"),
    "bit_depth": SidecarKey("integer", "bit", "bits per pixel of the frames (8, 12 or 16)"),
    "n_frames": SidecarKey("integer", "1", "number of frames"),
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
        if key in meta and not _type_ok(spec.type, meta[key]):
            unit = f" ({spec.unit})" if spec.unit else ""
            raise SidecarError(f"{path}: key {key!r} must be {_TYPE_TEXT[spec.type]}{unit}, got {meta[key]!r}.")
    return meta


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
        meta = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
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
