"""Video folders: numbered frames plus the ``granflow.json`` sidecar that ``piv`` reads.

Layout (docs/design.md): ``frame_00000.tif`` ... (16-bit TIFF, or PNG) and
``granflow.json`` with ``fps`` (Hz), ``m_per_px`` (m), ``origin_px`` (px, column and row),
optional ``intruder_radius_m`` (m) and ``truth`` (relative path of the ground truth),
``bit_depth``, ``n_frames``, ``frame_pattern`` and ``generator``.

Every file is written atomically (a temporary beside the target, then a rename), and the
sidecar is written last, so a folder with a sidecar is complete.  :func:`render_trajectory`
records what it renders (``.granflow-render.json``: trajectory digest, camera, options, code) before
the first frame, resumes by skipping frames already on disk when asked and that record matches,
refuses to discard an interrupted render unless ``fresh``, renders over a finished one in a new
folder that replaces it only on success, and holds ``FOLDER.lock`` while it runs.

Two looks: the default photoelastic-like disks of :mod:`synthetic_data.render` (fringes from each
particle's summed ``force``), or, with ``photoelastic=PhotoelasticStyle(...)`` and the scene's
``contact_law``, the physical image model of :mod:`synthetic_data.photoelastic`: every frame's contacts
found by overlap, each disk's stress field from its contact forces, a circular polariscope, and the
camera of :mod:`synthetic_data.sensor`, so the fringes change from frame to frame as the forces do.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import os
import re
import shutil
from pathlib import Path

import numpy as np

from compare.netcdf import atomic_path
from compare.outputs import (
    OutputError,
    ResumeError,
    check_output,
    code_digest,
    config_changes,
    output_lock,
    read_record,
    replace_folder,
    staging_folder,
    write_record,
)
from compare.provenance import granflow_version
from piv.sidecar import SIDECAR, read_sidecar, write_sidecar

from .camera import Camera
from .render import BIT_DEPTHS, DiskStyle, _intruder_to_px, render_frame

__all__ = ["write_video_folder", "render_trajectory", "FORMATS", "frame_pattern"]

log = logging.getLogger(__name__)

FORMATS = ("tif", "png")
GENERATOR = "granflow synthetic_data"
RENDER_RECORD = ".granflow-render.json"  # what a render_trajectory run renders, written before its first frame
_OURS = re.compile(r"^(frame_\d{5}\.(tif|png)|truth\.nc|" + re.escape(SIDECAR) + ")$")
_TEMP = re.compile(r"^\.\.?(frame_\d{5}\.(tif|png)|truth\.nc|granflow\.json|granflow-render\.json)\.\w+\.tmp")


def frame_pattern(fmt="tif") -> str:
    """File name pattern of the frames, e.g. ``frame_{:05d}.tif``."""
    if fmt not in FORMATS:
        raise ValueError(f"fmt={fmt!r}: use 'tif' (16-bit TIFF) or 'png'.")
    return "frame_{:05d}." + fmt


def _check_frame(frame, k, camera, bit_depth):
    frame = np.asarray(frame)
    if frame.ndim != 2:
        raise ValueError(f"frame {k} has shape {frame.shape}: frames must be 2D grey images (rows, columns).")
    if frame.shape != camera.shape:
        raise ValueError(f"frame {k} has shape {frame.shape} but the camera is {camera.shape} (rows, columns): "
                         "render with the same Camera or pass the matching one.")
    want = np.uint8 if bit_depth == 8 else np.uint16
    if frame.dtype != want:
        raise ValueError(f"frame {k} is {frame.dtype}; bit_depth={bit_depth} needs {np.dtype(want).name} "
                         "(render with bit_depth=..., or convert with synthetic_data.render.to_bit_depth).")
    if bit_depth == 12 and frame.max(initial=0) > 4095:
        raise ValueError(f"frame {k} has values above 4095, impossible at bit_depth=12.")
    return frame


def _write_frame(path: Path, frame):
    import cv2

    # cv2 picks the format from the extension, so the temporary keeps it
    with atomic_path(path, suffix=f".tmp{path.suffix}") as tmp:
        if not cv2.imwrite(str(tmp), frame):
            raise OSError(f"{path}: OpenCV could not write the frame (disk full or bad folder?).")


def _sidecar(camera, *, n_frames, bit_depth, fmt, intruder_radius=None, truth=None) -> dict:
    meta = camera.to_sidecar()
    if intruder_radius is not None:
        if not (np.isfinite(intruder_radius) and intruder_radius > 0):
            raise ValueError(f"intruder_radius={intruder_radius!r} must be a positive radius in metres.")
        meta["intruder_radius_m"] = float(intruder_radius)
    if truth is not None:
        meta["truth"] = str(truth)
    meta.update({"bit_depth": int(bit_depth), "n_frames": int(n_frames), "frame_pattern": frame_pattern(fmt),
                 "generator": GENERATOR})
    return meta


def _write_truth(folder: Path, truth) -> str | None:
    """Record the ground truth: a Dataset is written to ``truth.nc``; a path is kept relative to ``folder``."""
    if truth is None:
        return None
    import xarray as xr

    if isinstance(truth, xr.Dataset):
        with atomic_path(folder / "truth.nc") as tmp:
            truth.to_netcdf(tmp, engine="netcdf4")
        return "truth.nc"
    p = Path(truth)
    if p.is_absolute():
        try:
            return str(p.relative_to(folder.resolve()))
        except ValueError:
            raise ValueError(f"truth={truth!s} must lie inside the video folder {folder} "
                             "(or pass a Dataset).") from None
    return str(p)


def write_video_folder(folder, frames, *, camera, truth=None, intruder_radius=None, bit_depth=16, fmt="tif",
                       progress=False):
    """Write frames and the ``granflow.json`` sidecar into ``folder`` (created if needed).

    Parameters
    ----------
    folder : path
        Target folder.
    frames : iterable of 2D arrays, or a 3D array (frame, row, column)
        uint8 frames for ``bit_depth=8``, uint16 for 12 (values <= 4095) and 16, of shape ``camera.shape``.
    camera : Camera
        Supplies fps (Hz), m_per_px (m), origin_px (px).
    truth : xarray.Dataset or path, optional
        Ground truth: a Dataset is written to ``truth.nc`` in the folder; a path is recorded relative to it.
    intruder_radius : float, optional
        The intruder's known radius (m), recorded as ``intruder_radius_m``.
    bit_depth : {8, 12, 16}
        Bits per pixel of the frames.
    fmt : {"tif", "png"}
        Frame file format.
    progress : bool
        Show a tqdm bar.

    Returns
    -------
    Path of the folder.
    """
    from tqdm import tqdm

    if not isinstance(camera, Camera):
        raise ValueError("camera must be a synthetic_data.camera.Camera (it supplies fps, m_per_px, origin_px).")
    if bit_depth not in BIT_DEPTHS:
        raise ValueError(f"bit_depth={bit_depth!r}: use 8, 12 or 16.")
    pattern = frame_pattern(fmt)
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    n = 0
    for k, frame in enumerate(tqdm(frames, desc="frames", unit="frame", disable=not progress)):
        _write_frame(folder / pattern.format(k), _check_frame(frame, k, camera, bit_depth))
        n += 1
    if n == 0:
        raise ValueError("no frames given: pass a non-empty sequence of 2D images.")
    rel = _write_truth(folder, truth)
    write_sidecar(folder, _sidecar(camera, n_frames=n, bit_depth=bit_depth, fmt=fmt,
                                   intruder_radius=intruder_radius, truth=rel))
    return folder


# --------------------------------------------------------------------------- trajectories
def _frame_indices(frames, nt):
    if frames is None:
        return np.arange(nt)
    if np.isscalar(frames):
        if int(frames) != frames or frames < 1:
            raise ValueError(f"frames={frames!r}: give a positive number of frames or a list of indices.")
        return np.arange(min(int(frames), nt))
    idx = np.asarray(frames, dtype=int).ravel()
    if idx.size == 0 or idx.min() < 0 or idx.max() >= nt:
        raise ValueError(f"frames must be indices in [0, {nt - 1}] of the trajectory's time axis.")
    if idx.size > 1 and not np.all(np.diff(idx) > 0):
        raise ValueError("frame indices must increase strictly.")
    return idx


def _truth_dataset(traj, idx, camera):
    """Ground truth beside the frames: the states (and the intruder track) of every rendered frame."""

    keep = [v for v in ("x", "z", "v_x", "v_z", "omega", "angle", "force", "radius", "kind",
                        "intruder_x", "intruder_z", "intruder_v_x", "intruder_v_z", "intruder_angle")
            if v in traj.variables]
    ds = traj[keep].isel(time=idx).load()
    for v in ("x", "z", "v_x", "v_z", "omega", "angle", "force"):
        if v in ds:
            ds[v] = ds[v].astype(np.float32)
    ds = ds.assign_coords(frame=("time", np.arange(idx.size, dtype=np.int32)))
    ds["frame"].attrs.update(units="1", long_name="frame number in the video folder")
    ds.attrs = {k: v for k, v in traj.attrs.items() if isinstance(v, (str, int, float, np.number))}
    ds.attrs.update(truth_of="video frames rendered by granflow synthetic_data", fps=camera.fps,
                    m_per_px=camera.m_per_px, origin_px=np.asarray(camera.origin_px, float))
    for v in ds.data_vars:
        ds[v].encoding = {}
    return ds


def render_trajectory(traj, camera, folder, *, frames=None, progress=False, bit_depth=16, fmt="tif", seed=0,
                      style=None, exposure=None, blur_samples=5, noise=True, resume=False, truth=True,
                      margin_px=40.0, fresh=False, photoelastic=None, contact_law=None, sensor=None):
    """Render a ``dem.trajectory`` dataset frame by frame into a video folder.

    Parameters
    ----------
    traj : xarray.Dataset or path
        A trajectory (dem/trajectory.py schema); half of ``force`` (N, the summed contact-force magnitudes)
        is the diametral load that sets the fringes (two opposite contacts), ``kind`` 1 (wall
        particles) are drawn too, the intruder from ``intruder_x/z/angle`` and the ``intruder_radius``,
        ``intruder_shape`` attributes (rows with NaN intruder position draw none).
    camera : Camera
        Its ``fps`` must match the spacing of the rendered frames' times.
    folder : path
        Output video folder.
    frames : int or sequence of int, optional
        The first N frames, or explicit time indices (increasing); default all.
    progress : bool
        tqdm progress bar.
    bit_depth : {8, 12, 16}
    fmt : {"tif", "png"}
    seed : int
        Sensor-noise seed (frame k uses a seed derived from it and k).
    style : DiskStyle, optional
    exposure : float, optional
        Exposure time (s) for motion blur: each frame averages ``blur_samples`` renders along
        ``x + v_x t``, ``angle + omega t`` for t in [0, exposure]. Default: no blur.
    blur_samples : int
    noise : bool
    resume : bool
        Keep frames already in the folder (same names) and render only the missing ones; refused
        (naming the change) if the folder's record of its render differs from this one.
    truth : bool
        Write the rendered frames' states and intruder track to ``truth.nc`` beside the frames.
    margin_px : float
        Particles farther than this outside the frame are skipped (px).
    fresh : bool
        Discard the frames of an interrupted render in ``folder`` (without it, or ``resume``, such
        a folder is refused).  A finished render in ``folder`` is replaced only once the new one is
        complete; a folder holding frame files this function did not write is refused.
    photoelastic : PhotoelasticStyle, optional
        Render the physical image model instead (one channel: frames are grey): fringes from the stress field
        of every disk's contacts, found by overlap in each frame with ``contact_law`` (``force`` is not used;
        an ogive intruder loads the grains through its nose circle). ``style`` is then ignored.
    contact_law : ContactLaw, optional
        The scene's stiffness and law (:class:`synthetic_data.photoelastic.ContactLaw`); needed with
        ``photoelastic``.
    sensor : Sensor, optional
        The camera of the photoelastic mode (blur, supersampling, noise, illumination; ``bit_depth`` and
        ``noise`` above override its own). Default: ``Sensor()`` with the illumination of ``DiskStyle()``.

    Returns
    -------
    Path of the folder.
    """
    from compare.trajectory import open_trajectory, validate_trajectory

    if not isinstance(camera, Camera):
        raise ValueError("camera must be a synthetic_data.camera.Camera.")
    if bit_depth not in BIT_DEPTHS:
        raise ValueError(f"bit_depth={bit_depth!r}: use 8, 12 or 16.")
    if exposure is not None and not (np.isfinite(exposure) and 0 < exposure <= 1.0 / camera.fps):
        raise ValueError(f"exposure={exposure!r} s must be positive and at most one frame interval "
                         f"({1.0 / camera.fps:.3g} s).")
    if int(seed) != seed or seed < 0:
        raise ValueError(f"seed={seed!r} must be a whole number >= 0.")
    if resume and fresh:
        raise ValueError("give --resume (continue the interrupted render) or --fresh (discard it), not both.")
    folder = Path(folder)
    traj_path = Path(traj) if isinstance(traj, (str, os.PathLike)) else None
    check_output(folder, kind="folder", inputs=[("trajectory", traj_path)])
    if traj_path is not None and traj_path.resolve().parent == folder.resolve() and _OURS.match(traj_path.name):
        raise OutputError(f"-o {folder}: the render writes {folder / traj_path.name}, which is the trajectory "
                          f"{traj_path}: write the video to another folder.")
    if not isinstance(traj, (str, os.PathLike)):
        traj = validate_trajectory(traj)
    else:
        traj = open_trajectory(traj)
    nt = traj.sizes["time"]
    idx = _frame_indices(frames, nt)
    times = np.asarray(traj["time"].values, float)[idx]
    if idx.size > 1:
        dt = np.diff(times)
        if not np.allclose(dt, dt[0], rtol=1e-3, atol=0):
            raise ValueError("the frames to render are not evenly spaced in time; pick evenly spaced indices.")
        if not np.isclose(1.0 / dt[0], camera.fps, rtol=1e-3):
            raise ValueError(f"the trajectory frames are {dt[0]:.6g} s apart ({1 / dt[0]:.6g} Hz) but the camera "
                             f"runs at {camera.fps} Hz: pass Camera(fps={1 / dt[0]:.6g}) or pick other frames.")
    look = _photoelastic_look(photoelastic, contact_law, sensor, bit_depth=bit_depth, noise=noise)
    style = style or DiskStyle()
    record = {"trajectory": _trajectory_digest(traj), "frames": [int(idx.size), _digest(idx.astype(np.int64))],
              "camera": {**camera.to_sidecar(), "shape": list(camera.shape)}, "bit_depth": int(bit_depth),
              "fmt": fmt, "seed": int(seed), "style": dataclasses.asdict(style), "exposure": exposure,
              "blur_samples": int(blur_samples), "noise": bool(noise), "truth": bool(truth),
              "margin_px": float(margin_px),
              **({"photoelastic": {k: dataclasses.asdict(v) for k, v in look.items()}} if look else {}),
              "code": {"granflow": granflow_version(), "synthetic_data": code_digest(Path(__file__).parent)}}
    with output_lock(folder):
        target = _render_target(folder, record, resume=resume, fresh=fresh)
        try:
            _render_into(target, traj, camera, idx, times, progress=progress, bit_depth=bit_depth, fmt=fmt,
                         seed=seed, style=style, exposure=exposure, blur_samples=blur_samples, noise=noise,
                         resume=resume, truth=truth, margin_px=margin_px, look=look)
        except BaseException:
            if target != folder:  # a replacement being built: the old folder stays as it was
                shutil.rmtree(target, ignore_errors=True)
            raise
        if target != folder:
            for entry in folder.iterdir():  # what the old folder held that a render does not write stays
                if not (_OURS.match(entry.name) or _TEMP.match(entry.name) or entry.name == RENDER_RECORD):
                    os.rename(entry, target / entry.name)
            replace_folder(target, folder)
    return folder


def _digest(arr) -> str:
    return hashlib.sha256(np.ascontiguousarray(arr).tobytes()).hexdigest()[:20]


def _trajectory_digest(traj) -> str:
    """Digest of a trajectory's times, attributes and particle positions at its first, middle and last frames."""
    h = hashlib.sha256()
    h.update(np.asarray(traj["time"].values, np.float64).tobytes())
    h.update(json.dumps({k: str(v) for k, v in sorted(traj.attrs.items())}).encode())
    nt = traj.sizes["time"]
    for k in sorted({0, nt // 2, nt - 1}):
        for v in ("x", "z", "radius"):
            if v in traj.variables:
                var = traj[v].isel(time=k) if "time" in traj[v].dims else traj[v]
                h.update(np.ascontiguousarray(np.asarray(var.values, np.float64)).tobytes())
    return h.hexdigest()[:20]


def _render_target(folder: Path, record: dict, *, resume: bool, fresh: bool) -> Path:
    """The folder to render into: ``folder`` itself (new, or resumed), or a new one to replace it."""
    marker = folder / RENDER_RECORD
    ours = sorted(p.name for p in folder.iterdir() if _OURS.match(p.name)) if folder.is_dir() else []
    meta = None
    if (folder / SIDECAR).is_file():
        try:
            meta = read_sidecar(folder)
        except Exception:  # noqa: BLE001 - a broken sidecar is simply not one of ours
            meta = None
    finished = meta is not None and meta.get("generator") == GENERATOR
    if not ours and not marker.exists():  # new, or holding nothing a render writes
        folder.mkdir(parents=True, exist_ok=True)
        write_record(marker, record)
        return folder
    if marker.exists() and resume:
        old = read_record(marker)
        changes = config_changes(old, record)
        if changes:
            raise ResumeError(f"cannot resume the render in {folder}: {'; '.join(changes)}. Resume with the "
                              "trajectory, camera and options it started with, or pass --fresh to start over.")
        return folder
    if not finished and not marker.exists():
        raise OutputError(f"{folder} holds {ours[0]} and no granflow.json of a granflow render: it is not a video "
                          "folder this command wrote; render into a new or empty folder.")
    if resume:
        raise OutputError(f"{folder} has no record of the render that made it ({RENDER_RECORD}), so --resume cannot "
                          "check it: render without --resume to replace it.")
    if not finished and not fresh:
        n = sum(1 for name in ours if name.startswith("frame_"))
        raise OutputError(f"{folder} holds {n} frames of an interrupted render: pass --resume to continue it, or "
                          "--fresh to discard them and start over.")
    stage = staging_folder(folder)
    write_record(stage / RENDER_RECORD, record)
    return stage


def _photoelastic_look(photoelastic, contact_law, sensor, *, bit_depth, noise):
    """The photoelastic mode's style, contact law and sensor, checked; None for the default look."""
    from .photoelastic import ContactLaw, PhotoelasticStyle
    from .sensor import Sensor

    if photoelastic is None:
        if contact_law is not None or sensor is not None:
            raise ValueError("contact_law and sensor belong to the photoelastic mode: pass photoelastic="
                             "PhotoelasticStyle() too, or leave them out.")
        return None
    if not isinstance(photoelastic, PhotoelasticStyle):
        raise ValueError("photoelastic must be a synthetic_data.photoelastic.PhotoelasticStyle.")
    if len(photoelastic.channels) != 1:
        raise ValueError("video folders hold grey frames: give the photoelastic style one channel "
                         "(e.g. channels=MONO).")
    if not isinstance(contact_law, ContactLaw):
        raise ValueError("the photoelastic mode needs contact_law=ContactLaw(k, law, d_mean) from the scene "
                         "(granflow render --photoelastic reads it from the trajectory's scene).")
    if sensor is None:
        ds = DiskStyle()
        sensor = Sensor(full_well=ds.full_well, read_noise=ds.read_noise, vignetting=ds.vignetting, tilt=ds.tilt)
    if not isinstance(sensor, Sensor):
        raise ValueError("sensor must be a synthetic_data.sensor.Sensor.")
    return {"style": photoelastic, "law": contact_law,
            "sensor": sensor.replace(bit_depth=bit_depth, noise=bool(noise), jpeg_quality=None)}


def _photoelastic_frame(look, camera, x, z, radius, angle, ids, kind, intruder, *, seed, end=None, blur_samples=1):
    """One frame of the photoelastic mode: contacts by overlap, fringes, camera (motion blur: mean of renders)."""
    from .photoelastic import contact_forces, render_disks
    from .sensor import expose

    con = contact_forces(x, z, radius, law=look["law"], kind=kind, intruder=intruder)
    states = [(x, z, angle, intruder)]
    if end is not None:
        states = []
        for k in range(int(blur_samples)):
            f = (k + 0.5) / blur_samples
            it = None
            if intruder is not None:
                it = dict(intruder)
                e = end["intruder"] or intruder
                it.update(x=intruder["x"] + f * (e["x"] - intruder["x"]),
                          z=intruder["z"] + f * (e["z"] - intruder["z"]))
            states.append((x + f * (end["x"] - x), z + f * (end["z"] - z), angle + f * (end["angle"] - angle), it))
    acc = None
    for xs, zs, an, it in states:
        cols, rows = camera.px_from_m(xs, zs)
        img = render_disks(cols, rows, radius / camera.m_per_px, shape=camera.shape, m_per_px=camera.m_per_px,
                           contacts=con, angle=an, ids=ids, style=look["style"],
                           intruder=_intruder_to_px(it, camera) if it is not None else None,
                           supersample=look["sensor"].supersample)
        acc = img if acc is None else acc + img
    return expose(acc / len(states), look["sensor"], seed=seed)


def _render_into(folder, traj, camera, idx, times, *, progress, bit_depth, fmt, seed, style, exposure,
                 blur_samples, noise, resume, truth, margin_px, look=None):
    from tqdm import tqdm

    pattern = frame_pattern(fmt)
    radius = np.asarray(traj["radius"].values, float)
    kind_all = np.asarray(traj["kind"].values) if "kind" in traj.variables else None
    ids_all = np.arange(radius.size)
    r_int = float(traj.attrs["intruder_radius"])
    shape = str(traj.attrs.get("intruder_shape", "disk"))
    tail = traj.attrs.get("intruder_tail_length")
    x_lo, z_lo = camera.m_from_px(-margin_px, -margin_px)
    x_hi, z_hi = camera.m_from_px(camera.width_px - 1 + margin_px, camera.height_px - 1 + margin_px)

    # per-time intruder variables are small: read once (per-particle states are read frame by frame)
    track = {v: np.asarray(traj[v].values, float) for v in
             ("intruder_x", "intruder_z", "intruder_angle", "intruder_v_x", "intruder_v_z")}

    def intruder_at(k, t_off=0.0):
        ix, iz = float(track["intruder_x"][k]), float(track["intruder_z"][k])
        if not (np.isfinite(ix) and np.isfinite(iz)):
            return None
        ia = float(np.nan_to_num(track["intruder_angle"][k]))
        if t_off:
            ix += t_off * float(np.nan_to_num(track["intruder_v_x"][k]))
            iz += t_off * float(np.nan_to_num(track["intruder_v_z"][k]))
        d = {"x": ix, "z": iz, "radius": r_int, "angle": ia, "shape": shape}
        if tail is not None:
            d["tail"] = float(tail)
        return d

    written = skipped = 0
    for n, k in enumerate(tqdm(idx, desc="render", unit="frame", disable=not progress)):
        path = folder / pattern.format(n)
        if resume and path.exists():
            skipped += 1
            continue
        state = traj.isel(time=int(k))         # lazy files read one frame, not the whole variable
        x = np.asarray(state["x"].values, float)
        z = np.asarray(state["z"].values, float)
        vis = (np.isfinite(x) & np.isfinite(z) & (x + radius > x_lo) & (x - radius < x_hi)
               & (z + radius > z_lo) & (z - radius < z_hi))
        if not np.isfinite(x[vis]).all():
            raise ValueError(f"trajectory frame {k}: non-finite particle positions.")
        ang = np.nan_to_num(np.asarray(state["angle"].values, float))[vis]
        # `force` sums the contact-force magnitudes; a disk held by two opposite contacts carries half of
        # that as its diametral load, which is what fringe_order takes
        load = 0.5 * np.maximum(np.nan_to_num(np.asarray(state["force"].values, float)), 0.0)[vis]
        end = None
        if exposure is not None:
            vx = np.nan_to_num(np.asarray(state["v_x"].values, float))[vis]
            vz = np.nan_to_num(np.asarray(state["v_z"].values, float))[vis]
            om = np.nan_to_num(np.asarray(state["omega"].values, float))[vis]
            end = {"x": x[vis] + exposure * vx, "z": z[vis] + exposure * vz, "angle": ang + exposure * om,
                   "intruder": intruder_at(k, exposure)}
        try:
            if look is not None:
                img = _photoelastic_frame(look, camera, x[vis], z[vis], radius[vis], ang, ids_all[vis],
                                          kind_all[vis] if kind_all is not None else None, intruder_at(k),
                                          seed=int(seed) * 1_000_003 + int(k), end=end, blur_samples=blur_samples)
            else:
                img = render_frame(x[vis], z[vis], radius[vis], camera=camera, angle=ang, load=load,
                                   intruder=intruder_at(k), seed=int(seed) * 1_000_003 + int(k), bit_depth=bit_depth,
                                   ids=ids_all[vis], end_state=end, blur_samples=blur_samples, style=style,
                                   noise=noise)
        except ValueError as exc:
            raise ValueError(f"trajectory frame {k} (time {times[n]:.6g} s): {exc}") from exc
        _write_frame(path, img)
        written += 1
    log.info("rendered %d frames into %s (%d already there)", written, folder, skipped)
    rel = None
    if truth:
        rel = _write_truth(folder, _truth_dataset(traj, idx, camera))
    write_sidecar(folder, _sidecar(camera, n_frames=idx.size, bit_depth=bit_depth, fmt=fmt,
                                   intruder_radius=r_int, truth=rel))
