"""Grain-scale fields of a trajectory (simulated or tracked) and its video, on a FlowField's grid.

:func:`grain_flowfield` joins the packages: the velocity by :func:`dem.coarse_grain.coarse_grain`, the
granular temperature, D²_min, spin and contact pressure by :func:`dem.grain_fields.grain_fields` with the same
kernel, and, when a video is given, each grain's force from its G² (:mod:`piv.grains.force_proxy`) through a
calibration instead of the trajectory's ``force``.  :func:`calibrate_render` fits that calibration on a video
rendered from a trajectory (``granflow render --photoelastic``), against the contact forces the renderer drew.
docs/physics.md §9 has the definitions and units.
"""

from __future__ import annotations

import json
import logging

import numpy as np

from compare.field import GRAIN_ATTRIBUTE_UNITS, GRAIN_VARS, Grid
from dem.coarse_grain import coarse_grain
from dem.grain_fields import D2MIN_LAG, grain_fields
from dem.trajectory import KIND_GRAIN, validate_trajectory
from piv.grains.force_proxy import ATTRIBUTE_UNITS as G2_UNITS
from piv.grains.force_proxy import RIM_PX, ForceCalibration, gradient_squared, peak_force

__all__ = ["grain_flowfield", "grain_g2", "calibrate_render"]

log = logging.getLogger(__name__)


def _video(video):
    from piv.frames import open_frames

    src = open_frames(video, min_frames=1) if not hasattr(video, "meta") else video
    try:
        m_per_px, origin = float(src.meta["m_per_px"]), tuple(float(v) for v in src.meta["origin_px"])
    except KeyError as exc:
        raise ValueError(f"video {video}: its sidecar lacks {exc.args[0]!r}; G² needs the calibration "
                         "(m_per_px, origin_px) to find the grains in the frames.") from None
    return src, m_per_px, origin


def _check_frames(src, traj):
    if len(src) != traj.sizes["time"]:
        raise ValueError(f"the video has {len(src)} frames and the trajectory {traj.sizes['time']}: G² needs one video "
                         "frame per trajectory frame (render or track the same frames).")


def grain_g2(traj, video, *, rim_px=RIM_PX, frames=None):
    """G² (px^-2) of every grain in every frame of ``video``, at the trajectory's positions.

    ``video``: a folder (or a ``piv.frames`` source) with the sidecar's calibration, frame k showing trajectory
    frame k.  Returns an array (frames, particles): NaN for wall particles, absent grains and disks cut by the
    frame edge.  ``frames``: trajectory frame indices (default all).
    """
    src, m_per_px, (oc, orow) = _video(video)
    _check_frames(src, traj)
    grains = np.asarray(traj["kind"].values) == KIND_GRAIN
    r_px = np.asarray(traj["radius"].values, float) / m_per_px
    idx = np.arange(traj.sizes["time"]) if frames is None else np.asarray(frames, int)
    out = np.full((idx.size, grains.size), np.nan)
    for n, k in enumerate(idx):
        st = traj.isel(time=int(k))
        cols = np.asarray(st["x"].values, float) / m_per_px + oc
        rows = np.asarray(st["z"].values, float) / m_per_px + orow
        img = np.asarray(src[int(k)])
        if img.ndim == 3:
            raise ValueError(f"video frame {k} is colour: open the video with the channel the fringes are measured "
                             "in (piv.frames.open_frames(..., channel='green')).")
        g2 = gradient_squared(img, np.where(grains, cols, np.nan), rows, r_px, rim_px=rim_px)[0]
        out[n] = g2
    return out


def _calibrations(calibration):
    """[(radius m, ForceCalibration)] from one calibration or a mapping radius -> calibration."""
    if isinstance(calibration, ForceCalibration):
        return [(np.nan, calibration)]
    if isinstance(calibration, dict) and calibration and all(isinstance(c, ForceCalibration)
                                                             for c in calibration.values()):
        return sorted((float(r), c) for r, c in calibration.items())
    raise ValueError("calibration must be a piv.grains.force_proxy.ForceCalibration or {radius (m): ForceCalibration} "
                     "(one per disk size: calibrate_render gives it).")


def _force_from_g2(g2, radius, calibration):
    cals = _calibrations(calibration)
    if len(cals) == 1:
        return cals[0][1].force(g2)
    radii = np.array([r for r, _ in cals])
    which = np.argmin(np.abs(radius[:, None] - radii[None, :]), axis=1)   # the nearest size class
    out = np.full(g2.shape, np.nan)
    for c, (_, cal) in enumerate(cals):
        sel = which == c
        out[:, sel] = cal.force(g2[:, sel])
    return out


def calibrate_render(traj, video, *, contact_law, rim_px=RIM_PX, frames=None, bins=12):
    """Fit the G² force calibration of each disk size on a video rendered from ``traj``.

    The truth is what the renderer drew: each grain's summed contact-force magnitude (N) from the overlaps of
    its frame through ``contact_law`` (:func:`synthetic_data.photoelastic.contact_forces`, intruder included).

    Returns
    -------
    dict
        ``{radius (m): ForceCalibration}``, each fitted below its :func:`piv.grains.force_proxy.peak_force`.
    """
    from synthetic_data.photoelastic import contact_forces

    traj = validate_trajectory(traj)
    g2 = grain_g2(traj, video, rim_px=rim_px, frames=frames)
    idx = np.arange(traj.sizes["time"]) if frames is None else np.asarray(frames, int)
    radius = np.asarray(traj["radius"].values, float)
    kind = np.asarray(traj["kind"].values)
    r_int = float(traj.attrs["intruder_radius"])
    force = np.full(g2.shape, np.nan)
    for n, k in enumerate(idx):
        st = traj.isel(time=int(k))
        ix, iz = float(st["intruder_x"].values), float(st["intruder_z"].values)
        intr = {"x": ix, "z": iz, "radius": r_int} if np.isfinite(ix) and np.isfinite(iz) else None
        con = contact_forces(np.asarray(st["x"].values, float), np.asarray(st["z"].values, float), radius,
                             law=contact_law, kind=kind, intruder=intr)
        force[n] = np.bincount(con.disk, weights=np.hypot(con.normal, con.tangent), minlength=radius.size)
    out = {}
    grains = kind == KIND_GRAIN
    for r in np.unique(np.round(radius[grains], 9)):
        sel = grains & np.isclose(radius, r, rtol=1e-6)
        g, f = g2[:, sel].ravel(), force[:, sel].ravel()
        out[float(r)] = ForceCalibration.fit(g, f, f_max=peak_force(g, f, bins=bins))
    return out


def grain_flowfield(traj, *, like=None, grid: Grid | None = None, width=None, cutoff=3.0, frames=None, dx=None,
                    video=None, calibration=None, rim_px=RIM_PX, lag=D2MIN_LAG, neighbour_cutoff=None):
    """A trajectory coarse-grained into a FlowField carrying the grain-scale fields beside the velocity.

    Parameters
    ----------
    traj : xarray.Dataset
        A trajectory (DEM, or tracked: NaN where a grain is absent; ``omega`` NaN where unknown).
    like, grid, width, cutoff, frames, dx :
        As :func:`dem.coarse_grain.coarse_grain`; the grain fields use the same grid and kernel.
    video : path or frame source, optional
        The frames the trajectory shows (frame k = trajectory frame k, sidecar calibration): the force of each
        grain then comes from its G² through ``calibration``, as an experiment has it.  Without a video the
        trajectory's ``force`` (N) is used when it has any non-zero value (the DEM's), else no pressure.
    calibration : ForceCalibration or {radius (m): ForceCalibration}
        Needed with ``video`` (:func:`calibrate_render`, or a calibration experiment's).
    rim_px : float
        G²'s rim (px).
    lag, neighbour_cutoff :
        D²_min lag (frames) and neighbour distance (m), as :func:`dem.grain_fields.grain_fields`.

    Returns
    -------
    xarray.Dataset
        The FlowField of :func:`coarse_grain` plus ``granular_temperature``, ``d2min``, ``spin`` (when the
        trajectory has angular velocities) and ``contact_pressure`` (:data:`compare.field.GRAIN_VARS`), with
        attributes ``d2min_lag`` (s), ``d2min_cutoff`` (m), ``grain_cg_width`` (m),
        ``contact_force_source`` (``"trajectory"`` or ``"G2"``) and the G² calibration's ``g2_*``.
    """
    traj = validate_trajectory(traj)
    if video is not None and calibration is None:
        raise ValueError("a video gives forces only through a G² calibration: pass calibration= "
                         "(calibrate_render(traj, video, contact_law=...) for a render).")
    ff = coarse_grain(traj, grid, like=like, width=width, cutoff=cutoff, frames=frames, dx=dx)
    g = Grid.from_dataset(ff)
    w = float(ff.attrs["cg_width"])
    t_all = np.asarray(traj["time"].values, float)
    idx = np.searchsorted(t_all, np.asarray(ff["time"].values, float))
    half = int(lag) // 2
    lo, hi = max(int(idx.min()) - half, 0), min(int(idx.max()) - half + int(lag), t_all.size - 1)
    span = np.arange(lo, hi + 1)
    grains = np.asarray(traj["kind"].values) == KIND_GRAIN
    sub = traj.isel(time=span, particle=np.flatnonzero(grains))

    def arr(name):
        return np.asarray(sub[name].values, float)

    pos = np.stack([arr("x"), arr("z")], axis=-1)
    vel = np.stack([arr("v_x"), arr("v_z")], axis=-1)
    radius = np.asarray(sub["radius"].values, float)
    omega = arr("omega")
    source = None
    force = None
    if video is not None:
        g2 = grain_g2(traj, video, rim_px=rim_px, frames=span)[:, grains]
        force = _force_from_g2(g2, radius, calibration)
        source = "G2"
    elif np.nanmax(np.abs(arr("force")), initial=0.0) > 0:
        force, source = arr("force"), "trajectory"
    out = grain_fields(pos, vel, radius, g, width=w, mass=np.asarray(sub["mass"].values, float),
                       omega=omega if np.isfinite(omega).any() and np.nanmax(np.abs(omega)) > 0 else None,
                       force=force, cutoff=cutoff, lag=lag, neighbour_cutoff=neighbour_cutoff)
    attrs = out.pop("attrs")
    keep = idx - lo
    for name, val in out.items():
        unit, ln = GRAIN_VARS[name]
        ff[name] = (("time", "z", "x"), val[keep].astype(np.float32), {"units": unit, "long_name": ln})
    dt = float(np.median(np.diff(t_all))) if t_all.size > 1 else float("nan")
    # frames and pixels stay inside the producers: the lag in seconds, G² per metre squared
    ff.attrs.update(d2min_lag=attrs["d2min_lag_frames"] * dt, d2min_cutoff=attrs["d2min_cutoff"], grain_cg_width=w)
    units = json.loads(ff.attrs["attribute_units"])
    units.update(GRAIN_ATTRIBUTE_UNITS)
    if source is not None:
        ff.attrs["contact_force_source"] = source
    if source == "G2":
        per_m2 = _video(video)[1] ** -2.0  # px^-2 -> m^-2
        for _r, cal in _calibrations(calibration)[:1]:
            ff.attrs.update({k: v * per_m2 if G2_UNITS[k] == "px-2" else v for k, v in cal.to_attrs().items()})
        units.update({k: "m-2" if u == "px-2" else u for k, u in G2_UNITS.items()})
    ff.attrs["attribute_units"] = json.dumps(units)
    log.info("grain fields %s on %d frames (force from %s)", sorted(out), keep.size, source or "nowhere")
    return ff
