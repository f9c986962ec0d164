"""Grain tracking of a video: detection in a process pool, linking as the frames arrive, a trajectory file out.

The output is a trajectory of the shared schema (:mod:`compare.trajectory`, the one DEM runs write), so
``dem.coarse_grain`` and the renderer read it unchanged: dims ``(time, particle)``, ``particle`` a track,
SI units through the video's calibration (``x = (col - origin_col) m_per_px``, ``z`` likewise from the row,
downward; ``t = k / fps``).  A track's position is **NaN in the frames where the disk was not detected**
(before it enters the frame, after it leaves, hidden by the intruder or the mask, or missed for up to
``memory`` frames inside its track).  ``v_x, v_z`` are central differences of the positions over two frames,
one-sided at a track's ends and gaps, NaN where the disk was seen in one frame only.  What a video does not
show is NaN too: ``omega``, ``angle``, ``force`` (the per-grain force proxy would fill ``force``).
Per track: ``radius`` its size class's stated radius (m; the fitted edge radius carries the blur's bias),
``mass = density pi r^2 thickness`` (kg; ``thickness`` and ``density`` default to the scene defaults of
docs/physics.md §1), ``kind`` 0.  ``rho_bar`` (kg m-2) is the tracked mass in the first frame per unit area
of the bed seen in it (the image below z = 0 outside the mask) unless given.  The intruder, when its radius
is known, is tracked by :func:`piv.track.track_intruder` and masked (with ``intruder_margin_px``) for
detection.  Attributes ``source = "tracking"``, ``fps``,
``m_per_px``, ``origin_px``, ``diameters``, ``search_range_px``, ``memory``, ``channel``, ``config_hash``.
"""

from __future__ import annotations

import json
import logging
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from compare.provenance import config_hash, granflow_version
from compare.trajectory import make_trajectory, write_trajectory
from piv.frames import CHANNELS, FrameSource, open_frames
from piv.grains.detect import Detections, detect_disks, floor_level
from piv.grains.follow import follow_block
from piv.grains.link import link_blocks, link_disks
from piv.masks import check_intruder_radius, container_mask, disk_mask, load_static_mask, mask_from_image
from piv.run import AUTO_MASK, _mask_digest, resolve_calibration

__all__ = ["track_grains", "tracks_to_trajectory", "DEFAULT_THICKNESS", "DEFAULT_DENSITY"]

log = logging.getLogger(__name__)

DEFAULT_THICKNESS = 3.18e-3   # m: the scene default grain thickness (docs/physics.md §1)
DEFAULT_DENSITY = 1200.0      # kg m-3: PSM-1, the scene default (docs/physics.md §1)
TRACK_ATTRIBUTE_UNITS = {"fps": "Hz", "m_per_px": "m", "origin_px": "px", "diameters": "m", "search_range_px": "px",
                         "memory": "frames", "refresh": "frames", "profile": "1", "density": "kg m-3",
                         "level": "frame counts", "intruder_margin_px": "px"}

_WORKER: dict = {}


def _init_worker(source, params):
    _WORKER["source"] = source
    _WORKER["params"] = params


def _detect_frames(ks):
    src, p = _WORKER["source"], _WORKER["params"]
    return [(k, _detect_one(src[k], k, p)) for k in ks]


def _frame_mask(shape, k, p):
    mask = p["static"]
    c = p["intruder"]
    if c is not None and np.isfinite(c[k]).all():
        hide = disk_mask(shape, c[k][None, :], p["intruder_px"], margin_px=p["margin"])
        mask = hide if mask is None else (mask | hide)
    return mask


def _detect_one(img, k, p) -> Detections:
    return detect_disks(img, p["radii_px"], mask=_frame_mask(img.shape, k, p), level=p["level"],
                        profile=p["profile"])


def _follow_frames(ks):
    src, p = _WORKER["source"], _WORKER["params"]

    def frames():
        for k in ks:
            img = src[k]
            boxes = []
            c = p["intruder"]
            if c is not None and np.isfinite(c[k]).all():     # disks come out from behind the intruder
                h = p["intruder_px"] + p["margin"] + 4.0 * max(p["radii_px"])
                boxes.append((c[k][1] - h, c[k][1] + h, c[k][0] - h, c[k][0] + h))
            yield k, img, _frame_mask(img.shape, k, p), boxes

    return list(follow_block(frames(), p["radii_px"], level=p["level"], memory=p["memory"],
                             detect_kw={"profile": p["profile"]}))


def _static_mask(mask, source, cal):
    shape = source.shape
    if mask is None:
        return None
    if isinstance(mask, str) and mask == AUTO_MASK:
        pick = np.unique(np.linspace(0, len(source) - 1, min(len(source), 5)).round().astype(int))
        return container_mask([source[int(j)] for j in pick])
    if isinstance(mask, np.ndarray):
        return mask_from_image(mask, shape=shape, name="mask")
    return load_static_mask(mask, shape=shape, m_per_px=cal["m_per_px"], origin_px=cal["origin_px"])


def _velocity(p, fps):
    """Central differences over two frames (one-sided where a neighbour is missing) (units of p per s)."""
    v = np.full_like(p, np.nan)
    fwd = p[2:] - p[1:-1]
    bwd = p[1:-1] - p[:-2]
    v[1:-1] = 0.5 * (fwd + bwd)
    v[1:-1] = np.where(np.isnan(v[1:-1]), np.where(np.isnan(fwd), bwd, fwd), v[1:-1])
    if p.shape[0] > 1:
        v[0] = p[1] - p[0]
        v[-1] = p[-1] - p[-2]
    return v * fps


def tracks_to_trajectory(df, *, n_frames: int, cal: dict, thickness: float = DEFAULT_THICKNESS,
                         density: float = DEFAULT_DENSITY, rho_bar: float | None = None, bed_area_m2=None,
                         intruder=None, attrs=None, class_radii_m=None):
    """The trajectory dataset of linked detections (see the module docstring for the conventions).

    Parameters
    ----------
    df : pandas.DataFrame
        From :func:`piv.grains.link.link_disks` (px, frames).
    n_frames : int
        Frames of the video (the time axis).
    cal : dict
        ``fps`` (Hz), ``m_per_px`` (m), ``origin_px`` (col, row) px, ``intruder_radius`` (m or None).
    thickness, density : float
        Grain thickness (m) and material density (kg m-3), for the masses.
    rho_bar : float, optional
        Average areal density of the bed (kg m-2); default the first frame's tracked mass over ``bed_area_m2``.
    bed_area_m2 : float, optional
        Area of the bed seen in the first frame (m^2), for the default ``rho_bar``.
    intruder : dict, optional
        Per-frame ``intruder_x``, ``intruder_z``, ``intruder_v_x``, ``intruder_v_z`` (m, m s-1).
    attrs : dict, optional
        More attributes.
    class_radii_m : sequence of float, optional
        Radius of each size class (m): a track's radius is its class's; default the median fitted radius.
    """
    fps, mpp = float(cal["fps"]), float(cal["m_per_px"])
    oc, orow = cal["origin_px"]
    n = int(df["track"].max()) + 1 if len(df) else 0
    x = np.full((n_frames, n), np.nan)
    z = np.full((n_frames, n), np.nan)
    if len(df):
        f, t = df["frame"].to_numpy(int), df["track"].to_numpy(int)
        x[f, t] = (df["col"].to_numpy() - oc) * mpp
        z[f, t] = (df["row"].to_numpy() - orow) * mpp
        if class_radii_m is None:
            radius = df.groupby("track")["radius"].median().reindex(np.arange(n)).to_numpy() * mpp
        else:   # the size class's stated radius: the fitted edge radius carries the blur's bias (about +0.5 px)
            cr = np.asarray(class_radii_m, float)
            votes = np.zeros((n, cr.size), np.int64)        # each track's class: the one most of its detections had
            np.add.at(votes, (t, df["size_class"].to_numpy(int)), 1)
            radius = cr[votes.argmax(axis=1)]
    else:
        radius = np.zeros(0)
    mass = density * np.pi * radius ** 2 * thickness
    if rho_bar is None:
        seen = np.isfinite(x[0]) & (z[0] > 0) if n_frames else np.zeros(n, bool)
        if not (bed_area_m2 and bed_area_m2 > 0 and seen.any()):
            raise ValueError("rho_bar cannot be measured: no tracked grain below z = 0 in the first frame; give "
                             "rho_bar (--rho-bar KG_M2: the bed's average areal density) or check --origin-px.")
        rho_bar = float(mass[seen].sum() / bed_area_m2)
    nan = np.full((n_frames, n), np.nan, np.float32)
    a = {"intruder_radius": float(cal["intruder_radius"]) if cal.get("intruder_radius") else float("nan"),
         "rho_bar": float(rho_bar), "thickness": float(thickness), "source": "tracking", "output_fps": fps,
         "fps": fps, "m_per_px": mpp, "origin_px": np.asarray([oc, orow], float), "density": float(density)}
    a.update(attrs or {})
    ds = make_trajectory(np.arange(n_frames) / fps, radius=radius, mass=mass, kind=np.zeros(n, np.int8),
                         intruder=intruder, attrs=a, x=x, z=z, v_x=_velocity(x, fps), v_z=_velocity(z, fps),
                         omega=nan, angle=nan, force=nan)
    ds["particle"].attrs["long_name"] = "track id (one disk while it is tracked)"
    units = json.loads(ds.attrs["attribute_units"])
    units.update(TRACK_ATTRIBUTE_UNITS)
    ds.attrs["attribute_units"] = json.dumps(units)
    return ds


def track_grains(input, output, *, diameters, fps=None, m_per_px=None, origin_px=None, intruder_radius=None,
                 mask=None, channel: str = "gray", search_range_px: float | None = None, memory: int = 2,
                 thickness: float = DEFAULT_THICKNESS, density: float = DEFAULT_DENSITY, rho_bar=None,
                 level=None, workers: int = 1, intruder_margin_px: float = 2.0, frames=None,
                 progress: bool = False, refresh: int | None = None, profile: bool = True) -> Path:
    """Detect, link and write every disk of a video as a trajectory (``granflow track``).

    Parameters
    ----------
    input : path or FrameSource
        Folder of frames, multi-page TIFF, video or camera file (``piv.frames.open_frames``).
    output : path
        Trajectory netCDF to write (atomically).
    diameters : sequence of float
        Disk diameter of each size class (m), e.g. the scene's ``[bed] diameters``.
    fps, m_per_px, origin_px, intruder_radius :
        Calibration (Hz, m, px, m); default the sidecar's (as ``granflow piv``).
    mask : path, array or "auto", optional
        Static mask, as ``granflow piv --mask``.
    channel : {"gray", "red", "green", "blue"}
        Which channel of colour frames to detect on.
    search_range_px : float, optional
        Linking search radius (px, see :func:`piv.grains.link.link_disks`); default 0.3 of the smallest diameter.
    memory : int
        Frames a disk may be missed and keep its track.
    thickness, density, rho_bar : float
        Grain thickness (m), density (kg m-3), bed areal density (kg m-2; default measured).
    level : float, optional
        Disk-body floor level (frame counts) for :func:`detect_disks`; default measured on the first frame.
    workers : int
        Detection processes (linking runs in this one as their results arrive).
    intruder_margin_px : float
        Margin of the intruder's mask (px).
    frames : int, optional
        Track only the first N frames.
    progress : bool
        tqdm progress bar.
    refresh : int, optional
        Follow the disks (:mod:`piv.grains.follow`): the full-frame detector on the first two frames of every
        block of ``refresh`` frames, each disk sought at its prediction in the others, blocks joined by trackpy;
        a disk entering during a block is found at the next.  None: the full detector on every frame, every
        frame linked by trackpy.
    profile : bool
        End each detection with the edge-model fit (:mod:`piv.grains.profile_fit`; ``False`` is faster and
        keeps the edge-ring fit's centres).
    """
    from tqdm.auto import tqdm

    from piv.track import track_intruder

    if channel not in CHANNELS:
        raise ValueError(f"channel={channel!r}: choose one of {', '.join(CHANNELS)}.")
    source = input if isinstance(input, FrameSource) else open_frames(input, channel=channel, min_frames=1)
    where = str(source.path)
    cal = resolve_calibration(source.meta, fps=fps, m_per_px=m_per_px, origin_px=origin_px,
                              intruder_radius=intruder_radius, where=where)
    d = np.atleast_1d(np.asarray(diameters, float))
    if d.size == 0 or not np.all(np.isfinite(d) & (d > 0)) or (d.size > 1 and not np.all(np.diff(d) > 0)):
        raise ValueError(f"diameters={diameters!r}: give each size class's disk diameter in metres, increasing "
                         "(e.g. --diameters 0.0043 0.006).")
    radii_px = 0.5 * d / cal["m_per_px"]
    if search_range_px is None:
        search_range_px = 0.6 * radii_px[0]
    if int(workers) != workers or workers < 1:
        raise ValueError(f"workers={workers!r} must be a whole number >= 1.")
    if refresh is not None and (int(refresh) != refresh or refresh < 3):
        raise ValueError(f"refresh={refresh!r} must be a whole number of frames >= 3 (or None: detect every frame).")
    n = len(source) if frames is None else min(int(frames), len(source))
    static = _static_mask(mask, source, cal)
    centres, r_int_px = None, None
    if cal["intruder_radius"] is not None:
        r_int_px = check_intruder_radius(cal["intruder_radius"], m_per_px=cal["m_per_px"], shape=source.shape,
                                         where=where)
        tr = track_intruder(source, radius_px=r_int_px, surface_row=cal["origin_px"][1], frames=range(n))
        centres = np.column_stack([tr.col, tr.row])[:n]
    if level is None:
        first = _detect_mask_first(source, static, centres, r_int_px, intruder_margin_px)
        level = floor_level(source[0], radii_px, mask=first)
    params = {"static": static, "intruder": centres, "intruder_px": r_int_px, "margin": float(intruder_margin_px),
              "radii_px": radii_px, "level": float(level), "profile": bool(profile), "memory": int(memory)}
    cfg = {"diameters": d.tolist(), "cal": {k: (list(v) if isinstance(v, tuple) else v) for k, v in cal.items()},
           "mask": _mask_digest(mask), "channel": channel, "search_range_px": float(search_range_px),
           "memory": int(memory), "level": float(level), "n_frames": n, "shape": list(source.shape),
           "intruder_margin_px": float(intruder_margin_px), "refresh": refresh, "profile": bool(profile)}
    size = 4 if refresh is None else int(refresh)
    chunks = [list(range(i, min(i + size, n))) for i in range(0, n, size)]
    work = _detect_frames if refresh is None else _follow_frames

    def detections():
        bar = tqdm(total=n, desc="track", unit="frame", disable=not progress)
        if workers == 1:
            _init_worker(source, params)
            results = map(work, chunks)
            pool = None
        else:
            pool = ProcessPoolExecutor(workers, initializer=_init_worker, initargs=(source, params))
            results = pool.map(work, chunks)
        try:
            for chunk in results:
                bar.update(len(chunk))
                yield chunk
        finally:
            bar.close()
            if pool is not None:
                pool.shutdown(cancel_futures=True)

    if refresh is None:
        df = link_disks((kd for chunk in detections() for kd in chunk), search_range_px=float(search_range_px),
                        memory=int(memory))
    else:
        df = link_blocks(detections(), search_range_px=float(search_range_px))
    area = None
    if rho_bar is None:
        rows = np.arange(source.shape[0])[:, None]
        bed = np.broadcast_to(rows > cal["origin_px"][1], source.shape).copy()
        if static is not None:
            bed &= ~static
        if centres is not None and np.isfinite(centres[0]).all():
            bed &= ~disk_mask(source.shape, centres[0][None, :], r_int_px, margin_px=0.0)
        area = float(bed.sum()) * cal["m_per_px"] ** 2
    intr = None
    if centres is not None:
        mpp, (oc, orow) = cal["m_per_px"], cal["origin_px"]
        intr = {"intruder_x": (tr.col[:n] - oc) * mpp, "intruder_z": (tr.row[:n] - orow) * mpp,
                "intruder_v_x": tr.v_col[:n] * mpp * cal["fps"], "intruder_v_z": tr.v_row[:n] * mpp * cal["fps"]}
    ds = tracks_to_trajectory(df, n_frames=n, cal=cal, thickness=thickness, density=density, rho_bar=rho_bar,
                              bed_area_m2=area, intruder=intr, class_radii_m=0.5 * d,
                              attrs={"diameters": d, "search_range_px": float(search_range_px), "memory": int(memory),
                                     "refresh": int(refresh or 1), "profile": int(bool(profile)),
                                     "level": float(level), "channel": channel, "input": where,
                                     "intruder_margin_px": float(intruder_margin_px),
                                     "config_hash": config_hash(cfg), "granflow_version": granflow_version(),
                                     "title": "granflow grain tracking"})
    log.info("%s: %d detections in %d frames linked into %d tracks", where, len(df), n, ds.sizes["particle"])
    return write_trajectory(ds, Path(output))


def _detect_mask_first(source, static, centres, r_int_px, margin):
    m = static
    if centres is not None and np.isfinite(centres[0]).all():
        hide = disk_mask(source.shape, centres[0][None, :], r_int_px, margin_px=margin)
        m = hide if m is None else (m | hide)
    return m
