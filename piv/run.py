"""The PIV batch: frames in, a FlowField (source="piv") on disk, in resumable chunks.

``run_piv`` opens the frames, resolves the calibration (arguments override the
``granflow.json`` sidecar), tracks the intruder when its radius is known, builds the Grid
(final window step x m_per_px, nodes anchored on the origin and covering the image),
correlates pairs (k, k+1) over a process pool (bounded in-flight queue, results consumed in
order), converts px/frame to m/s and appends the slices to the output every
``chunk_pairs`` pairs.  The slices go to ``OUTPUT.parts/pairs.nc`` with a record of the run's
inputs (``inputs.json``: configuration, code, frame names, sizes and sampled digests); ``OUTPUT``
is replaced by it only when every pair is done, so a failing run never touches a previous
output.  An interrupted run resumes (``resume=True``) after the last pair on disk when nothing
it used has changed; ``fresh=True`` discards it.  ``try_pair`` runs one pair with diagnostics.

Pixels and frames stay in here: the file holds metres, seconds and m/s only.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import shutil
import time as _time
from collections import deque
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from multiprocessing import get_context
from pathlib import Path

import numpy as np

from compare.field import ATTRIBUTE_UNITS, ERROR_VARS, Flag, Grid, make_flowfield
from compare.netcdf import append_flowfield, atomic_path, write_flowfield
from compare.outputs import (
    OutputError,
    ResumeError,
    add_samples,
    check_output,
    code_digest,
    config_changes,
    files_changes,
    files_record,
    output_lock,
    read_record,
    write_record,
)
from compare.provenance import config_hash, granflow_version
from piv.frames import CHANNELS, FrameError, FrameSource, open_frames
from piv.masks import (
    check_intruder_radius,
    container_mask,
    disk_mask,
    load_static_mask,
    mask_from_image,
    roi_nodes,
    window_outside,
)

__all__ = ["run_piv", "try_pair", "piv_grid", "resolve_calibration", "PairJob", "PairOutput", "process_pair",
           "prepare", "apply_preprocess", "PREPROCESS_STEPS", "correlate_pairs", "triplet_pairs", "write_pairs",
           "input_files"]

log = logging.getLogger(__name__)

AUTO_MASK = "auto"  # mask=AUTO_MASK: piv.masks.container_mask of frames sampled over the sequence
RUN_ATTRIBUTE_UNITS = {**ATTRIBUTE_UNITS, "impact_time": "s", "rest_time": "s", "triplet_residual_rms": "m s-1",
                       "triplet_samples": "1", "triplet_first_frames": "1",
                       "u_err_correlation": "1 (JSON square kernel over lattice lags -h..h)"}


# ------------------------------------------------------------------ pure per-pair work
@dataclass(frozen=True)
class PairJob:
    """Everything one pair needs (picklable): images cropped to the correlated region.

    ``a, b`` frames (native dtype), ``cols, rows`` (px, in the crop) of the nodes
    ``nodes = (i0, i1, j0, j1)`` of the full grid of shape ``grid_shape``; ``outside`` the
    full-grid nodes to flag outside whatever the correlation says.
    """

    k: int
    a: np.ndarray | None
    b: np.ndarray | None
    cols: np.ndarray | None
    rows: np.ndarray | None
    mask: np.ndarray | None
    nodes: tuple
    grid_shape: tuple
    outside: np.ndarray
    settings: object
    preprocess: tuple = ()
    background: np.ndarray | None = None


@dataclass(frozen=True)
class PairOutput:
    """Displacement of one pair on the full grid (px/frame), flags, and work done; ``dcol_err``,
    ``drow_err`` the displacement's standard uncertainty (px/frame, NaN where unknown)."""

    k: int
    dcol: np.ndarray
    drow: np.ndarray
    flag: np.ndarray
    n_correlated: int
    seconds: float
    dcol_err: np.ndarray | None = None
    drow_err: np.ndarray | None = None


def process_pair(job: PairJob) -> PairOutput:
    """Correlate one pair and place the result on the full grid (pure; runs in a worker)."""
    from piv.pair import correlate_pair

    t0 = _time.perf_counter()
    nz, nx = job.grid_shape
    dcol = np.full((nz, nx), np.nan, np.float32)
    drow = np.full((nz, nx), np.nan, np.float32)
    flag = np.full((nz, nx), Flag.OUTSIDE, np.int8)
    dcol_err = np.full((nz, nx), np.nan, np.float32)
    drow_err = np.full((nz, nx), np.nan, np.float32)
    n_corr = 0
    if job.a is not None:
        a, b = job.a, job.b
        if job.preprocess:
            a = apply_preprocess(a, job.preprocess, background=job.background)
            b = apply_preprocess(b, job.preprocess, background=job.background)
        res = correlate_pair(a, b, cols=job.cols, rows=job.rows, settings=job.settings, mask=job.mask)
        i0, i1, j0, j1 = job.nodes
        dcol[i0:i1, j0:j1] = res.dcol
        drow[i0:i1, j0:j1] = res.drow
        flag[i0:i1, j0:j1] = res.flag
        dcol_err[i0:i1, j0:j1] = res.dcol_err
        drow_err[i0:i1, j0:j1] = res.drow_err
        n_corr = int(res.n_correlated)
    flag[job.outside] = Flag.OUTSIDE
    hidden = flag >= 2
    dcol[hidden] = np.nan
    drow[hidden] = np.nan
    dcol_err[hidden] = np.nan
    drow_err[hidden] = np.nan
    return PairOutput(job.k, dcol, drow, flag, n_corr, _time.perf_counter() - t0, dcol_err, drow_err)


PREPROCESS_STEPS = ("background", "background-median", "highpass", "clahe", "normalize")


def apply_preprocess(img, steps, *, background=None) -> np.ndarray:
    """Apply piv.preprocess steps in order (names of :data:`PREPROCESS_STEPS`) to one frame (float32 out)."""
    from piv import preprocess as pre

    out = np.asarray(img, np.float32)
    for step in steps:
        if step in ("background", "background-median"):
            out = pre.subtract_background(out, background)
        elif step == "highpass":
            out = pre.highpass(out)
        elif step == "clahe":
            out = pre.clahe(out)
        elif step == "normalize":
            out = pre.normalize_intensity(out)
    return out


def _check_preprocess(steps) -> tuple:
    if steps is None:
        return ()
    if isinstance(steps, str):
        steps = [s for s in steps.split(",") if s]
    steps = tuple(str(s).strip() for s in steps)
    bad = [s for s in steps if s not in PREPROCESS_STEPS]
    if bad:
        raise ValueError(f"preprocess step(s) {bad} unknown: choose from {', '.join(PREPROCESS_STEPS)} "
                         "(comma-separated, applied in order, e.g. background,highpass).")
    if sum(s.startswith("background") for s in steps) > 1:
        raise ValueError("give one background step: 'background' (sequence minimum) or 'background-median'.")
    return steps


# ---------------------------------------------------------------------- calibration
def resolve_calibration(meta: dict, *, fps=None, m_per_px=None, origin_px=None, intruder_radius=None,
                        where: str = "input") -> dict:
    """Calibration from arguments, falling back on the sidecar; raise naming what is missing.

    Returns a dict: ``fps`` (Hz), ``m_per_px`` (m), ``origin_px`` (col, row), ``intruder_radius`` (m or None).
    """
    out = {
        "fps": fps if fps is not None else meta.get("fps"),
        "m_per_px": m_per_px if m_per_px is not None else meta.get("m_per_px"),
        "origin_px": origin_px if origin_px is not None else meta.get("origin_px"),
        "intruder_radius": intruder_radius if intruder_radius is not None else meta.get("intruder_radius_m"),
    }
    flags = {"fps": "--fps HZ", "m_per_px": "--m-per-px M", "origin_px": "--origin-px COL ROW"}
    missing = [k for k in flags if out[k] is None]
    if missing:
        sidecar = meta.get("_sidecar")
        src = f"the sidecar {sidecar} lacks them" if sidecar else "there is no granflow.json sidecar"
        raise ValueError(
            f"{where}: calibration missing ({', '.join(missing)}): {src}; pass "
            f"{' '.join(flags[k] for k in missing)} (fps = camera frame rate, m_per_px = metres per pixel, "
            "origin_px = column and row of the impact point on the free surface), or write them into granflow.json.")
    try:
        out["fps"] = float(out["fps"])
        out["m_per_px"] = float(out["m_per_px"])
        oc, orow = (float(v) for v in out["origin_px"])
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{where}: calibration not numeric ({exc}); fps (Hz) and m_per_px (m) are numbers, "
                         "origin_px is two numbers (column, row).") from exc
    out["origin_px"] = (oc, orow)
    if not (np.isfinite(out["fps"]) and out["fps"] > 0):
        raise ValueError(f"{where}: fps={out['fps']!r} must be a positive frame rate (Hz).")
    if not (np.isfinite(out["m_per_px"]) and out["m_per_px"] > 0):
        raise ValueError(f"{where}: m_per_px={out['m_per_px']!r} must be positive (metres per pixel).")
    if not (np.isfinite(oc) and np.isfinite(orow)):
        raise ValueError(f"{where}: origin_px={out['origin_px']!r} must be finite (px).")
    if out["intruder_radius"] is not None:
        out["intruder_radius"] = float(out["intruder_radius"])
        if not out["intruder_radius"] > 0:
            raise ValueError(f"{where}: intruder radius {out['intruder_radius']!r} must be > 0 (m).")
    return out


def piv_grid(shape, *, settings, m_per_px: float, origin_px) -> Grid:
    """The output Grid: spacing = final window step x m_per_px, a node on the origin, covering the image.

    Parameters
    ----------
    shape : (int, int)
        Frame (rows, columns) in px.
    settings : PIVSettings
        Supplies the final window and overlap.
    m_per_px : float
        Calibration (m per px).
    origin_px : (float, float)
        (column, row) of x = z = 0 (px).
    """
    h, w = shape
    step = settings.step(len(settings.windows) - 1)
    oc, orow = origin_px
    # node k at k*step px from the origin: integer k, inside [0, size - 1] px
    k0c, k1c = int(np.ceil((0 - oc) / step - 1e-9)), int(np.floor((w - 1 - oc) / step + 1e-9))
    k0r, k1r = int(np.ceil((0 - orow) / step - 1e-9)), int(np.floor((h - 1 - orow) / step + 1e-9))
    if k1c < k0c or k1r < k0r:
        raise ValueError(f"frames of {w}x{h} px hold no grid node of step {step} px; use smaller windows.")
    dx = step * m_per_px
    return Grid(k0c * dx, k0r * dx, dx, k1c - k0c + 1, k1r - k0r + 1)


# ---------------------------------------------------------------------------- set-up
@dataclass
class _Plan:
    source: FrameSource
    cal: dict
    settings: object
    grid: Grid
    cols: np.ndarray
    rows: np.ndarray
    outside: np.ndarray
    static_mask: np.ndarray | None
    track: object
    radius_px: float | None
    roi: str | None
    pairs: list
    hash: str
    margin_px: float
    preprocess: tuple = ()
    background: np.ndarray | None = None
    config: dict | None = None
    triplets: int = 0


def _settings(settings):
    from piv.settings import PIVSettings

    if settings is None:
        return PIVSettings()
    if isinstance(settings, dict):
        return PIVSettings(**settings)
    if not isinstance(settings, PIVSettings):
        raise ValueError(f"settings must be a piv.settings.PIVSettings or a dict of its options, got "
                         f"{type(settings).__name__}.")
    return settings


def _mask_digest(mask) -> str | None:
    if mask is None or (isinstance(mask, str) and mask == AUTO_MASK):
        return mask
    if isinstance(mask, (str, os.PathLike)):
        p = Path(mask)
        return f"{p.name}:{hashlib.sha256(p.read_bytes()).hexdigest()[:16]}" if p.is_file() else str(p)
    arr = np.asarray(mask)
    return hashlib.sha256(np.ascontiguousarray(arr).tobytes()).hexdigest()[:16]


def _open(input, channel: str = "gray") -> FrameSource:
    """The frame source of ``input`` (a path or an open source), giving ``channel`` of colour frames."""
    if isinstance(input, FrameSource):
        if channel not in CHANNELS:
            raise ValueError(f"channel={channel!r}: choose one of {', '.join(CHANNELS)}.")
        input.channel = channel
        return input
    return open_frames(input, channel=channel)


def prepare(input, *, settings=None, fps=None, m_per_px=None, origin_px=None, intruder_radius=None, mask=None,
            roi=None, all_frames: bool = False, intruder_margin_px: float = 2.0, progress: bool = False,
            track_frames=None, preprocess=None, background_frames: int = 50, triplets: int = 0) -> _Plan:
    """Open, calibrate, track and plan the pairs (shared by :func:`run_piv` and :func:`try_pair`).

    ``track_frames`` restricts tracking to those frames (``try_pair`` tracks only about its pair).
    """
    from piv.track import track_intruder

    settings = _settings(settings)
    source = input if isinstance(input, FrameSource) else open_frames(input)  # run_piv/try_pair set the channel
    where = str(source.path)
    if len(source) < 2:
        raise FrameError(f"{where}: {len(source)} frame(s); PIV needs at least two.")
    cal = resolve_calibration(source.meta, fps=fps, m_per_px=m_per_px, origin_px=origin_px,
                              intruder_radius=intruder_radius, where=where)
    if roi not in (None, "intruder"):
        raise ValueError(f"roi={roi!r}: the only region of interest is 'intruder' (the paper's box about it), or None.")
    if roi == "intruder" and cal["intruder_radius"] is None:
        raise ValueError(f"{where}: roi='intruder' needs the intruder radius: pass --intruder-radius M "
                         "or set intruder_radius_m in granflow.json.")
    shape = source.shape
    for w in settings.windows:
        if w > min(shape):
            raise ValueError(f"{where}: window {w} px is larger than the {shape[1]}x{shape[0]} px frames; "
                             "use smaller --windows.")
    grid = piv_grid(shape, settings=settings, m_per_px=cal["m_per_px"], origin_px=cal["origin_px"])
    cols, rows = grid.node_pixels(m_per_px=cal["m_per_px"], origin_px=cal["origin_px"])
    cols, rows = np.ascontiguousarray(cols), np.ascontiguousarray(rows)
    outside = window_outside(cols, rows, window=settings.windows[-1], shape=shape)
    static = None
    if isinstance(mask, str) and mask == AUTO_MASK:
        pick = np.unique(np.linspace(0, len(source) - 1, min(len(source), 5)).round().astype(int))
        static = container_mask([source[int(j)] for j in pick])
    elif mask is not None:
        if isinstance(mask, np.ndarray):
            static = mask_from_image(mask, shape=shape, name="mask")
        else:
            static = load_static_mask(mask, shape=shape, m_per_px=cal["m_per_px"], origin_px=cal["origin_px"])
    track = None
    radius_px = None
    n = len(source)
    if cal["intruder_radius"] is not None:
        radius_px = check_intruder_radius(cal["intruder_radius"], m_per_px=cal["m_per_px"], shape=shape, where=where)
        track = track_intruder(source, radius_px=radius_px, surface_row=cal["origin_px"][1], progress=progress,
                               frames=track_frames)
        if not np.isfinite(track.row).any():
            raise ValueError(
                f"{where}: no intruder of radius {cal['intruder_radius']} m ({radius_px:.1f} px) found in any frame; "
                "check --intruder-radius and --m-per-px, or leave the radius out to run PIV without tracking.")
        pairs = list(track.pair_range(all_frames=all_frames))
        if not pairs:
            raise ValueError(f"{where}: the intruder never reaches the free surface (row {cal['origin_px'][1]} px) "
                             "in these frames; check --origin-px, or pass --all-frames to process every pair.")
    else:
        pairs = list(range(n - 1))
    steps = _check_preprocess(preprocess)
    if "highpass" in steps and settings.highpass > 0:
        # the correlation high-passes both frames itself (settings.highpass): a second high-pass before it
        # only cost time (two Gaussian blurs a frame) and narrowed the band twice
        log.info("--preprocess highpass: the correlation already high-passes (highpass=%g px); step skipped",
                 settings.highpass)
        steps = tuple(st for st in steps if st != "highpass")
    bg = None
    if any(st.startswith("background") for st in steps):
        from piv.preprocess import background

        # a sample of the processed span is enough for the sequence minimum / median
        span = pairs if pairs else list(range(n - 1))
        lo, hi = span[0], span[-1] + 1
        pick = np.unique(np.linspace(lo, hi, min(background_frames, hi - lo + 1)).round().astype(int))
        sample = []
        for j in pick:
            try:
                sample.append(source[int(j)])
            except FrameError as exc:
                log.warning("background: %s", exc)
        if len(sample) < 2:
            raise ValueError(f"{where}: fewer than two readable frames to estimate the background from.")
        bg = background(sample, method="median" if "background-median" in steps else "min")
    cfg = {
        "settings": settings.to_dict(), "preprocess": list(steps), "fps": cal["fps"], "m_per_px": cal["m_per_px"],
        "origin_px": list(cal["origin_px"]), "intruder_radius": cal["intruder_radius"], "roi": roi,
        "mask": _mask_digest(mask), "all_frames": bool(all_frames), "n_frames": n, "shape": list(shape),
        "intruder_margin_px": float(intruder_margin_px), "channel": source.channel,
    }
    if int(triplets) != triplets or triplets < 0:
        raise ValueError(f"triplets={triplets!r} must be a whole number >= 0 (0: no triplet residual).")
    if triplets:  # only a run that computes them records them: older configurations keep their hash
        cfg["triplets"] = int(triplets)
    return _Plan(source, cal, settings, grid, cols, rows, outside, static, track, radius_px, roi, pairs,
                 config_hash(cfg), float(intruder_margin_px), steps, bg, cfg, int(triplets))


def _centres(plan: _Plan, k: int, k2: int | None = None) -> np.ndarray:
    tr = plan.track
    k2 = k + 1 if k2 is None else k2
    return np.array([[tr.col[k], tr.row[k]], [tr.col[k2], tr.row[k2]]])


def _make_job(plan: _Plan, k: int, a, b, k2: int | None = None) -> PairJob:
    """The job of the pair of frames (k, k2), k2 = k + 1 unless given (the triplets' (k, k + 2))."""
    settings = plan.settings
    shape = a.shape
    nz, nx = plan.grid.shape
    mask = plan.static_mask
    if plan.track is not None:
        intr = disk_mask(shape, _centres(plan, k, k2), plan.radius_px, margin_px=plan.margin_px)
        mask = intr if mask is None else (mask | intr)
    nodes = (0, nz, 0, nx)
    if plan.roi == "intruder":
        c = np.nanmean(_centres(plan, k, k2), axis=0)
        inside = roi_nodes(plan.cols, plan.rows, c, plan.radius_px)
        if not inside.any():
            return PairJob(k, None, None, None, None, None, nodes, (nz, nx), plan.outside, settings)
        ii, jj = np.flatnonzero(inside.any(axis=1)), np.flatnonzero(inside.any(axis=0))
        i0, i1, j0, j1 = int(ii[0]), int(ii[-1]) + 1, int(jj[0]), int(jj[-1]) + 1
        cols = plan.cols[i0:i1, j0:j1]
        rows = plan.rows[i0:i1, j0:j1]
        # crop so the coarse passes still see whole windows about the box, plus a displacement
        # margin: correlate_pair's deformation and prefiltering cost scales with the crop's area
        pad = settings.windows[0] // 2 + 16
        r0 = max(int(np.floor(rows.min())) - pad, 0)
        r1 = min(int(np.ceil(rows.max())) + pad + 1, shape[0])
        c0 = max(int(np.floor(cols.min())) - pad, 0)
        c1 = min(int(np.ceil(cols.max())) + pad + 1, shape[1])
        a, b = a[r0:r1, c0:c1], b[r0:r1, c0:c1]
        mask = None if mask is None else mask[r0:r1, c0:c1]
        bg = None if plan.background is None else plan.background[r0:r1, c0:c1]
        return PairJob(k, a, b, cols - c0, rows - r0, mask, (i0, i1, j0, j1), (nz, nx), plan.outside, settings,
                       plan.preprocess, bg)
    return PairJob(k, a, b, plan.cols, plan.rows, mask, nodes, (nz, nx), plan.outside, settings,
                   plan.preprocess, plan.background)


def _bad_output(plan: _Plan, k: int) -> PairOutput:
    nz, nx = plan.grid.shape
    nan = np.full((nz, nx), np.nan, np.float32)
    return PairOutput(k, nan, nan.copy(), np.full((nz, nx), Flag.OUTSIDE, np.int8), 0, 0.0, nan.copy(), nan.copy())


# --------------------------------------------------------------------------- output
def _error_kernel(settings):
    """Correlation of the final vectors' errors between lattice nodes (piv.pair.uncertainty.error_correlation):
    what compare needs to propagate u_x_err / u_z_err over many nodes (compare.paired)."""
    from piv.pair.multipass import _AVERAGE
    from piv.pair.uncertainty import error_correlation

    w, step = float(settings.windows[-1]), float(settings.step(len(settings.windows) - 1))
    weights = _AVERAGE.get(settings.correlation_average)
    half = int(np.ceil(w / step - 1e-9)) + (weights is not None)  # the farthest lag with shared pixels
    return error_correlation(weights, window=w, steps=(step, step), half=half)


def _dataset(plan: _Plan, outs: list[PairOutput], *, with_track: bool, input_name: str):
    cal = plan.cal
    fps, mpp = cal["fps"], cal["m_per_px"]
    ks = np.array([o.k for o in outs])
    scale = mpp * fps  # px/frame -> m/s
    u_x = np.stack([o.dcol for o in outs]).astype(np.float32) * np.float32(scale)
    u_z = np.stack([o.drow for o in outs]).astype(np.float32) * np.float32(scale)
    flag = np.stack([o.flag for o in outs])
    u_x_err = np.stack([o.dcol_err for o in outs]).astype(np.float32) * np.float32(scale)
    u_z_err = np.stack([o.drow_err for o in outs]).astype(np.float32) * np.float32(scale)
    t0 = ks / fps
    times = (ks + 0.5) / fps
    kw = {}
    tr = plan.track
    if tr is not None:
        oc, orow = cal["origin_px"]
        kw.update(
            intruder_x=0.5 * (tr.col[ks] + tr.col[ks + 1] - 2 * oc) * mpp,
            intruder_z=0.5 * (tr.row[ks] + tr.row[ks + 1] - 2 * orow) * mpp,
            intruder_v=0.5 * (tr.v_row[ks] + tr.v_row[ks + 1]) * scale,
            intruder_radius=cal["intruder_radius"],
        )
        if with_track:
            nf = tr.n_frames
            kw.update(frame_time=np.arange(nf) / fps, frame_intruder_x=(tr.col - oc) * mpp,
                      frame_intruder_z=(tr.row - orow) * mpp, frame_intruder_v=tr.v_row * scale)
    ds = make_flowfield(
        plan.grid, times, u_x, u_z, flag=flag, u_x_err=u_x_err, u_z_err=u_z_err, source="piv",
        time_bnds=np.stack([t0, t0 + 1.0 / fps], axis=1),
        input=input_name, fps=fps, m_per_px=mpp, origin_px=np.asarray(cal["origin_px"], float),
        config_hash=plan.hash, settings_json=json.dumps(plan.settings.to_dict()),
        roi=plan.roi or "none", smoothing_length=0.5 * plan.settings.windows[-1] * mpp, **kw)
    ds.attrs["u_err_correlation"] = json.dumps(_error_kernel(plan.settings).round(4).tolist())
    if tr is not None:
        if tr.impact_frame is not None:
            ds.attrs["impact_time"] = tr.impact_frame / fps
        if tr.rest_frame is not None:
            ds.attrs["rest_time"] = tr.rest_frame / fps
    ds.attrs["attribute_units"] = json.dumps(RUN_ATTRIBUTE_UNITS)
    return ds


def _first_frames(ds) -> np.ndarray:
    """The first frame of every pair of a FlowField written by run_piv (from ``time_bnds`` and ``fps``)."""
    return np.rint(np.asarray(ds["time_bnds"].values[:, 0], float) * float(ds.attrs.get("fps", np.nan))).astype(int)


def _on_disk(output: Path, *, what: str) -> tuple:
    """(config_hash, first frame of every pair) of a FlowField written by run_piv."""
    import xarray as xr

    try:
        old = xr.open_dataset(output, engine="netcdf4", decode_times=False, decode_timedelta=False)
    except (OSError, ValueError) as exc:
        raise ValueError(f"cannot resume from {output}: not a readable FlowField ({exc}); {what}.") from exc
    with old:
        if "time_bnds" not in old.variables or old.sizes.get("time", 0) == 0:
            return old.attrs.get("config_hash"), set()
        return old.attrs.get("config_hash"), set(_first_frames(old).tolist())


def _done_pairs(output: Path, plan: _Plan, *, what: str = "delete it or drop --resume to start over") -> set:
    old_hash, done = _on_disk(output, what=what)
    if old_hash != plan.hash:
        raise ValueError(
            f"{output} was written with another configuration (config_hash {old_hash} != {plan.hash}): "
            "resume with the same input, calibration and settings, or drop --resume to start over.")
    return done


_CODE = {}


def _code_version() -> dict:
    if not _CODE:
        _CODE.update(granflow=granflow_version(), piv=code_digest(Path(__file__).parent))
    return dict(_CODE)


def input_files(src: FrameSource) -> list[Path]:
    """The files a source reads: its frames (a folder), else the file(s) holding them."""
    if src.kind == "folder":
        return [src.path / name for name in src.names]
    files = getattr(src, "_files", None)
    if callable(files):  # a camera format split in a header and a data file
        return [Path(p) for p in files()]
    return [src.path] if src.path.is_file() else []


def _check_piv_output(output: Path, src: FrameSource, files: list[Path], mask) -> None:
    inputs = [("input folder" if src.path.is_dir() else "input file", src.path),
              ("sidecar", src.meta.get("_sidecar"))]
    if isinstance(mask, (str, os.PathLike)) and mask != AUTO_MASK:
        inputs.append(("mask file", mask))
    inputs += [("input frame", f) for f in files if f.name == output.name]
    check_output(output, kind="file", inputs=inputs)


def _has_errors(path: Path) -> bool:
    """Whether the FlowField at ``path`` carries u_x_err / u_z_err (fields written before they
    existed are resumed without them, so every time slice has the same variables)."""
    import netCDF4

    with netCDF4.Dataset(path) as nc:
        return all(v in nc.variables for v in ERROR_VARS)


def _finished_pairs(partial: Path) -> int:
    import netCDF4

    try:
        with netCDF4.Dataset(partial) as nc:
            return int(nc.dimensions["time"].size)
    except (OSError, KeyError):
        return 0


# ------------------------------------------------------------------------------ run
def run_piv(input, output, *, settings=None, fps=None, m_per_px=None, origin_px=None, intruder_radius=None,
            mask=None, roi=None, workers: int = 1, resume: bool = False, progress: bool = False,
            skip_bad_frames: bool = False, all_frames: bool = False, chunk_pairs: int = 32,
            intruder_margin_px: float = 2.0, preprocess=None, fresh: bool = False, channel: str = "gray",
            triplets: int = 8) -> Path:
    """Turn a frame sequence into a FlowField file (source="piv").

    Parameters
    ----------
    input : path or FrameSource
        Folder of frames, multi-page TIFF, video or camera file (see ``piv.frames.open_frames``).
    output : path
        The ``.nc`` to write, replaced when every pair is done (until then the pairs are in
        ``OUTPUT.parts/``); not an input, not a folder; locked (``OUTPUT.lock``) while the run lasts.
    settings : PIVSettings or dict, optional
        Correlation options (default ``PIVSettings()``).
    fps : float, optional
        Frame rate (Hz); overrides the sidecar.
    m_per_px : float, optional
        Calibration (m per px); overrides the sidecar.
    origin_px : (float, float), optional
        (column, row) of x = z = 0 (px); overrides the sidecar.
    intruder_radius : float, optional
        Intruder radius (m); overrides the sidecar's ``intruder_radius_m``.  When known the
        intruder is tracked, masked, and pairs before impact / after rest are skipped.
    mask : path, polygon, bool array or "auto", optional
        Static mask: an image (nonzero = masked) or polygon (JSON file or list of (x, z) in m);
        "auto" masks what is outside the grain pack (walls, dark border, empty container), found
        from 5 frames spread over the sequence (piv.masks.container_mask).
    roi : {None, "intruder"}
        Correlate only the paper's box about the intruder (+-3R across, -1.5R..4R along z).
    workers : int
        Processes correlating pairs (>= 1; 1 runs in this process).
    resume : bool
        Continue the interrupted run in ``OUTPUT.parts/`` instead of starting over; refused if its
        input frames, configuration or code differ (the change is named).
    progress : bool
        tqdm bars (tracking, pairs/s).
    skip_bad_frames : bool
        Flag pairs using an unreadable frame as outside and go on (default: stop, keeping the
        pairs already written).
    all_frames : bool
        Process every pair, also before impact and after rest.
    chunk_pairs : int
        Pairs per append to ``output`` at the start; later chunks grow to a quarter of the pairs
        already written (at most 256), since each append rewrites the file.  An interruption
        loses at most one chunk.
    intruder_margin_px : float
        Margin (px) added to the intruder radius in its mask.
    preprocess : sequence of str or comma-separated str, optional
        ``piv.preprocess`` steps applied to both frames of every pair, in order: "background"
        (subtract the sequence minimum of 50 frames sampled over the processed span),
        "background-median", "highpass" (skipped when ``settings.highpass`` > 0: the correlation
        high-passes the frames itself), "clahe", "normalize".  Default none.
    channel : {"gray", "red", "green", "blue"}
        What a colour frame gives: its grey mix (default) or the one channel the signal is in
        (``piv.frames.CHANNELS``); recorded in the run's configuration.
    triplets : int
        Frame triplets (k, k+1, k+2), spread over the run, whose extra pair (k, k+2) is correlated
        for the triplet residual |d(k->k+1) + d(k+1->k+2) - d(k->k+2)| (``triplet_residual`` and
        the attribute ``triplet_residual_rms``, m/s): an accuracy figure that needs no truth
        (piv.consistency).  0 skips it; the default 8 costs 8 pairs.
    fresh : bool
        Discard the finished pairs of an interrupted run in ``OUTPUT.parts/`` and start over
        (without it, or ``resume``, such a run is refused rather than lost).

    Returns
    -------
    Path of the FlowField file.
    """

    if int(workers) != workers or workers < 1:
        raise ValueError(f"workers={workers!r} must be a whole number >= 1 (processes).")
    if int(chunk_pairs) != chunk_pairs or chunk_pairs < 1:
        raise ValueError(f"chunk_pairs={chunk_pairs!r} must be a whole number >= 1.")
    if resume and fresh:
        raise ValueError("give --resume (continue the interrupted run) or --fresh (discard it), not both.")
    output = Path(output)
    src = _open(input, channel)
    parts = output.with_name(output.name + ".parts")
    partial, record_path = parts / "pairs.nc", parts / "inputs.json"
    try:
        files = input_files(src)
        _check_piv_output(output, src, files, mask)
        with output_lock(output):
            if parts.exists() and not resume:
                n_done = _finished_pairs(partial) if partial.exists() else 0
                if n_done and not fresh:
                    raise OutputError(
                        f"{parts}/ holds {n_done} finished pairs of an interrupted run: pass --resume to continue "
                        "it, or --fresh to discard them and start over.")
                shutil.rmtree(parts)
            plan = prepare(src, settings=settings, fps=fps, m_per_px=m_per_px, origin_px=origin_px,
                           intruder_radius=intruder_radius, mask=mask, roi=roi, all_frames=all_frames,
                           intruder_margin_px=intruder_margin_px, progress=progress, preprocess=preprocess,
                           triplets=triplets)
            return _run(plan, output, parts, partial, record_path, files, resume=resume, workers=workers,
                        progress=progress, skip_bad_frames=skip_bad_frames, chunk_pairs=chunk_pairs)
    except BaseException:
        src.close()
        raise


def _resume_point(plan: _Plan, output: Path, parts: Path, partial: Path, record_path: Path, files) -> tuple:
    """(pairs still to do, whether the partial file is still to create) of a resumed run."""
    pairs = plan.pairs
    if partial.exists():
        old = read_record(record_path)
        if old is None:
            raise OutputError(f"{parts}/ has no record of the run that wrote it (inputs.json), so it cannot be "
                              "checked against this one: pass --fresh to start over.")
        old_hash, done = _on_disk(partial, what="pass --fresh to start over")
        upto = max(done) + 1 if done else -1  # frames the finished pairs used
        changes = (config_changes(old.get("config", {}), plan.config)
                   + config_changes(old.get("code", {}), _code_version(), what="code")
                   + files_changes(old.get("frames", {}), files, upto=upto))
        if changes or old_hash != plan.hash:
            changes = changes or [f"config_hash {old_hash} -> {plan.hash}"]
            raise ResumeError(f"cannot resume {output}: {'; '.join(changes)}. Resume with the input, settings "
                              "and code the run started with, or pass --fresh to start over.")
        if done:
            pairs = [k for k in pairs if k > max(done)]
            log.info("resuming %s: %d pairs on disk, %d to go", output, len(done), len(pairs))
        return pairs, not done
    if output.exists():  # a finished output (or one from a granflow that wrote in place)
        done = _done_pairs(output, plan)
        if done:
            pairs = [k for k in pairs if k > max(done)]
            if pairs:  # go on in a copy: the output stays as it is until the run is complete
                log.info("resuming %s: %d pairs on disk, %d to go", output, len(done), len(pairs))
                with atomic_path(partial) as tmp:
                    shutil.copyfile(output, tmp)
            return pairs, False
    return pairs, True


def _run(plan: _Plan, output: Path, parts: Path, partial: Path, record_path: Path, files, *, resume, workers,
         progress, skip_bad_frames, chunk_pairs) -> Path:
    from tqdm import tqdm

    src = plan.source
    input_name = str(src.path)
    pairs = plan.pairs
    fresh = True
    if resume:
        pairs, fresh = _resume_point(plan, output, parts, partial, record_path, files)
    if not pairs:
        if partial.exists():  # every pair was done; the run died before putting the file in place
            _add_triplet_residual(plan, partial)
            os.replace(partial, output)
            shutil.rmtree(parts, ignore_errors=True)
        log.info("%s: nothing left to do", output)
        src.close()
        return output
    record = {"config": plan.config, "code": _code_version(), "frames": files_record(files)}
    write_record(record_path, record)
    tr = plan.track
    log.info("%s: %d frames %dx%d px, grid %dx%d nodes (%.4g m), %d pairs to correlate%s", input_name, len(src),
             src.shape[1], src.shape[0], plan.grid.nx, plan.grid.nz, plan.grid.dx, len(pairs),
             "" if tr is None else f", impact at frame {tr.impact_frame}, rest at frame {tr.rest_frame}")
    written = [0]
    buffer: list[PairOutput] = []

    def flush():
        nonlocal fresh
        if not buffer:
            return
        ds = _dataset(plan, buffer, with_track=fresh, input_name=input_name)
        if not fresh and not _has_errors(partial):  # resuming a field written before u_x_err existed
            ds = ds.drop_vars(list(ERROR_VARS))
            for c in ("u_x", "u_z"):
                ds[c].attrs.pop("ancillary_variables", None)
        (write_flowfield if fresh else append_flowfield)(ds, partial)
        fresh = False
        written[0] += len(buffer)
        last = buffer[-1].k
        buffer.clear()
        if files and src.kind == "folder":  # the frame a resume starts from, for its check
            add_samples(record["frames"], files, [last + 1])
            write_record(record_path, record)

    def emit(out: PairOutput):
        buffer.append(out)
        bar.update(1)
        # append_flowfield rewrites the file on each append: let chunks grow with the file
        # (a quarter of what is written, at most 256 pairs) so long runs do not copy O(n^2)
        if len(buffer) >= max(chunk_pairs, min(written[0] // 4, 256)):
            flush()

    cache: dict[int, np.ndarray] = {}

    def frame(j):
        if j not in cache:
            if len(cache) >= 2:
                cache.pop(min(cache))
            cache[j] = src[j]
        return cache[j]

    pool = None
    if workers > 1:
        pool = ProcessPoolExecutor(max_workers=int(workers), mp_context=get_context("fork"))
    inflight: deque = deque()
    bar = tqdm(total=len(pairs), desc="piv", unit="pair", disable=not progress)
    try:
        for k in pairs:
            try:
                a, b = frame(k), frame(k + 1)
            except FrameError as exc:
                if not skip_bad_frames:
                    while inflight:  # everything before the bad pair reaches the file
                        emit(inflight.popleft().result())
                    flush()
                    raise FrameError(
                        f"{exc} -- stopped at pair ({k}, {k + 1}); {written[0]} finished pairs are in {partial}. "
                        "Fix or replace the frame and rerun with --resume, or rerun with --resume "
                        "--skip-bad-frames to flag the pairs that use it invalid and go on.",
                        index=exc.index, name=exc.name) from exc
                log.warning("skipping pair (%d, %d): %s", k, k + 1, exc)
                inflight.append(_Ready(_bad_output(plan, k)))
            else:
                job = _make_job(plan, k, a, b)
                inflight.append(pool.submit(process_pair, job) if pool else _Ready(process_pair(job)))
            while inflight and (inflight[0].done() if pool else True) or len(inflight) > 2 * workers:
                emit(inflight.popleft().result())
        while inflight:
            emit(inflight.popleft().result())
        flush()
        _add_triplet_residual(plan, partial, pool)
        os.replace(partial, output)
        shutil.rmtree(parts)
    except BaseException:
        # keep what is finished: completed results in order, then the file is consistent
        try:
            while inflight and inflight[0].done():
                res = inflight.popleft()
                if getattr(res, "cancelled", lambda: False)() or res.exception() is not None:
                    break  # results must stay contiguous in time
                buffer.append(res.result())
            flush()
        except Exception:  # a secondary failure must not hide the first one
            log.exception("could not save the finished pairs")
        raise
    finally:
        bar.close()
        if pool is not None:
            pool.shutdown(wait=True, cancel_futures=True)
        src.close()
    return output


def _add_triplet_residual(plan: _Plan, partial: Path, pool=None, done: dict | None = None) -> None:
    """Correlate (k, k + 2) for up to ``plan.triplets`` triplets of finished pairs and write the
    triplet residual (piv.consistency) into ``partial``: per node, and its rms over the run.
    ``done`` maps k to the (k, k + 2) PairOutput already correlated elsewhere (:func:`triplet_pairs`)."""
    import netCDF4
    import xarray as xr

    from piv.consistency import pick_triplets, residual_field

    if plan.triplets <= 0:
        return
    with xr.open_dataset(partial, engine="netcdf4", decode_times=False, decode_timedelta=False) as ds:
        if "triplet_residual" in ds.variables:  # a resumed run that died after writing it
            return
        first = _first_frames(ds)
        ks = pick_triplets(first, plan.triplets)
        index = {int(k): i for i, k in enumerate(first)}
        scale = plan.cal["m_per_px"] * plan.cal["fps"]
        stored = {}
        for k in ks:
            for j in (k, k + 1):
                if j not in stored:
                    row = ds.isel(time=index[j])
                    stored[j] = (row["u_x"].values / scale, row["u_z"].values / scale, row["flag"].values)
    jobs, used = [], []
    for k in ks:
        if done is not None:  # correlated by a distributed run; the frames it could not read are missing
            if k in done:
                jobs.append(_Ready(done[k]))
                used.append(k)
            continue
        try:
            a, b = plan.source[k], plan.source[k + 2]
        except FrameError as exc:
            log.warning("triplet residual: skipping frames (%d, %d): %s", k, k + 2, exc)
            continue
        job = _make_job(plan, k, a, b, k2=k + 2)
        jobs.append(pool.submit(process_pair, job) if pool else _Ready(process_pair(job)))
        used.append(k)
    triplets = []
    for k, fut in zip(used, jobs):
        o = fut.result()
        triplets.append((stored[k], stored[k + 1], (o.dcol, o.drow, o.flag)))
    rms_px, samples = residual_field(triplets)
    if samples == 0:
        log.warning("%s: no node measured in all three pairs of any triplet; no triplet residual", partial)
        return
    field = (rms_px * scale).astype(np.float32)
    total = float(np.sqrt(np.nanmean(rms_px ** 2)) * scale)  # nodes weighted alike
    with atomic_path(partial, copy_existing=True) as tmp, netCDF4.Dataset(tmp, "a") as nc:
        var = nc.createVariable("triplet_residual", "f4", ("z", "x"), fill_value=np.float32(np.nan))
        var[:] = field
        var.units = "m s-1"
        var.long_name = "rms over the sampled triplets of |d(1-2) + d(2-3) - d(1-3)| per pair time, a velocity"
        nc.triplet_residual_rms = total
        nc.triplet_samples = samples
        nc.triplet_first_frames = np.asarray(used, np.int32)
    log.info("%s: triplet residual %.3g m/s rms over %d triplets (%d node samples)", partial, total, len(used), samples)


class _Ready:
    """A finished result with the Future interface the ordered queue uses."""

    def __init__(self, value):
        self._value = value

    def done(self):
        return True

    def result(self):
        return self._value

    def exception(self):
        return None


# ------------------------------------------------------------- a run in pieces
def correlate_pairs(plan: _Plan, pairs, *, step: int = 1, bad_frames: str = "raise") -> list[PairOutput]:
    """Correlate the pairs (k, k + ``step``) for ``k`` in ``pairs`` of a :func:`prepare` plan, here and in
    order: one piece of a run whose pieces run elsewhere (``synthetic_data.workflows.batch`` sends the
    plan and a chunk of ``plan.pairs`` to each Dask task); :func:`write_pairs` joins them.

    ``bad_frames``: "raise" a :class:`FrameError` naming the frame, "flag" the pair outside (as
    ``skip_bad_frames``), or "drop" it (the triplets' (k, k + 2), which :func:`run_piv` skips).
    """
    if bad_frames not in ("raise", "flag", "drop"):
        raise ValueError(f"bad_frames={bad_frames!r}: choose raise, flag or drop.")
    out = []
    for k in pairs:
        k = int(k)
        try:
            a, b = plan.source[k], plan.source[k + step]
        except FrameError as exc:
            if bad_frames == "raise":
                raise FrameError(f"{exc} -- in pair ({k}, {k + step}). Fix or replace the frame, or set "
                                 "skip_bad_frames to flag the pairs that use it invalid and go on.",
                                 index=exc.index, name=exc.name) from exc
            log.warning("skipping pair (%d, %d): %s", k, k + step, exc)
            if bad_frames == "flag":
                out.append(_bad_output(plan, k))
            continue
        out.append(process_pair(_make_job(plan, k, a, b, k2=k + step)))
    return out


def triplet_pairs(plan: _Plan) -> list[int]:
    """The first frames k of the triplets whose (k, k + 2) pairs a complete run correlates for its
    triplet residual (the same choice :func:`run_piv` makes from the pairs on disk)."""
    from piv.consistency import pick_triplets

    return pick_triplets(plan.pairs, plan.triplets) if plan.triplets > 0 else []


def write_pairs(plan: _Plan, outputs, output, *, triplets=None) -> Path:
    """Write the FlowField of a plan from its pairs correlated by :func:`correlate_pairs` (``outputs``,
    every pair of ``plan.pairs`` in order) and the (k, k + 2) outputs of :func:`triplet_pairs` (the
    triplet residual): the file :func:`run_piv` writes for the same plan, put in place atomically and
    under ``OUTPUT.lock`` (one writer per output).
    """
    output = Path(output)
    outputs = list(outputs)
    if [o.k for o in outputs] != [int(k) for k in plan.pairs]:
        raise ValueError(f"{output}: write_pairs needs every pair of the plan in order ({len(plan.pairs)} pairs), "
                         f"got {len(outputs)}.")
    _check_piv_output(output, plan.source, input_files(plan.source), None)
    partial = output.with_name(output.name + ".parts") / "pairs.nc"
    with output_lock(output):
        shutil.rmtree(partial.parent, ignore_errors=True)
        partial.parent.mkdir(parents=True)
        write_flowfield(_dataset(plan, outputs, with_track=True, input_name=str(plan.source.path)), partial)
        _add_triplet_residual(plan, partial, done={o.k: o for o in (triplets or [])})
        os.replace(partial, output)
        shutil.rmtree(partial.parent)
    return output


# ------------------------------------------------------------------------------ try
def try_pair(input, k: int, outdir, *, settings=None, fps=None, m_per_px=None, origin_px=None,
             intruder_radius=None, mask=None, roi=None, intruder_margin_px: float = 2.0,
             n_planes: int = 4, preprocess=None, channel: str = "gray") -> dict:
    """Process pair (k, k+1) alone and write diagnostic PNGs into ``outdir``.

    Returns a summary dict: counts of ok/replaced/masked/outside vectors, windows correlated,
    seconds, median displacement (px/frame), and the list of files written.
    """
    from piv.diagnostics import write_diagnostics

    source = _open(input, channel)
    n = len(source)
    if not 0 <= int(k) < n - 1:
        raise ValueError(f"--try {k}: pair index must be in 0..{n - 2} (pair k uses frames k and k+1).")
    k = int(k)
    plan = prepare(source, settings=settings, fps=fps, m_per_px=m_per_px, origin_px=origin_px,
                   intruder_radius=intruder_radius, mask=mask, roi=roi, all_frames=True,
                   intruder_margin_px=intruder_margin_px, track_frames=range(max(k - 2, 0), min(k + 2, n)),
                   preprocess=preprocess)
    a, b = plan.source[k], plan.source[k + 1]
    job = _make_job(plan, k, a, b)
    out = process_pair(job)
    full_mask = plan.static_mask
    if plan.track is not None:
        intr = disk_mask(a.shape, _centres(plan, k), plan.radius_px, margin_px=plan.margin_px)
        full_mask = intr if full_mask is None else full_mask | intr
    if plan.preprocess:  # show the planes of the images actually correlated
        a = apply_preprocess(a, plan.preprocess, background=plan.background)
        b = apply_preprocess(b, plan.preprocess, background=plan.background)
    files = write_diagnostics(a, b, out.dcol, out.drow, out.flag, cols=plan.cols, rows=plan.rows,
                              settings=plan.settings, mask=full_mask, outdir=outdir, n_planes=n_planes,
                              title=f"{plan.source.path.name} pair ({k}, {k + 1})")
    counts = {name: int((out.flag == v).sum()) for v, name in enumerate(("ok", "replaced", "masked", "outside"))}
    ok = out.flag <= 1
    summary = {"pair": k, **counts, "n_correlated": out.n_correlated, "seconds": out.seconds,
               "median_dcol_px": float(np.nanmedian(out.dcol[ok])) if ok.any() else float("nan"),
               "median_drow_px": float(np.nanmedian(out.drow[ok])) if ok.any() else float("nan"),
               "files": [str(f) for f in files]}
    plan.source.close()
    return summary
