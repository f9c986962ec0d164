"""Coarse-graining: DEM trajectories to a FlowField on a given grid (docs/physics.md §3).

The momentum density ``p(x, t) = sum_i m_i v_i phi(x - r_i)`` uses a normalized 2D Gaussian
``phi`` of standard deviation ``width`` truncated at ``cutoff * width`` and renormalised so that
the truncated kernel integrates to one.  The field compared with PIV is ``u = p / rho_bar``
with ``rho_bar`` the *average* areal density of the settled bed (the paper: the local density
vanishes at the free surface and near the intruder).  The nodes are those of a
:class:`compare.field.Grid`, by default the grid of a PIV FlowField (``like=``), so the two
fields align without interpolation.
"""

from __future__ import annotations

import json
import logging

import numpy as np
import xarray as xr
from numba import njit

from compare.field import Flag, FlowFieldError, Grid, check_grid_size, make_flowfield
from compare.provenance import config_hash
from dem.trajectory import KIND_GRAIN, validate_trajectory

__all__ = ["coarse_grain", "bed_grid", "analysis_window", "kernel_normalisation", "deposit_frame", "sampling_error",
           "frame_correlation", "matched_width", "response_width"]

log = logging.getLogger(__name__)

CG_ATTRIBUTE_UNITS = {"cg_err_frame_correlation": "1",
                      "smoothing_length": "m", "grain_mass": "kg", "cg_width": "m", "cg_cutoff": "1 (kernel widths)",
                      "rho_bar": "kg m-2", "penetration_depth_m": "m", "thickness": "m"}


def kernel_normalisation(width: float, cutoff: float) -> float:
    """Prefactor (1/m^2) of the truncated Gaussian so that its integral over the disc is 1.

    ``phi(r) = C exp(-r^2 / (2 w^2))`` for ``r <= cutoff w``; the integral of the untruncated
    Gaussian is ``2 pi w^2``, the truncated one ``2 pi w^2 (1 - exp(-cutoff^2 / 2))``.
    """
    return 1.0 / (2.0 * np.pi * width**2 * (1.0 - np.exp(-0.5 * cutoff**2)))


@njit(cache=True)
def _deposit(x, z, vx, vz, m, x0, z0, dx, nz, nx, width, cutoff, norm, rho, px, pz, count, w2, qx, qz):
    """Add every particle's mass and momentum to the nodes within its cutoff (in place), and the
    moments of the sampling error: ``w2 = sum (m phi)^2``, ``qx = sum m phi v_x^2`` (``qz``).

    The Gaussian is separable: per particle, one row and one column of 1D weights, then a
    product per node (no exp in the inner loop); the circular cutoff is kept exactly.
    """
    rc = cutoff * width
    rc2 = rc * rc
    inv2w2 = 0.5 / (width * width)
    nmax = int(2.0 * rc / dx) + 3
    wxs = np.empty(nmax)
    dx2s = np.empty(nmax)
    for k in range(x.size):
        xk = x[k]
        zk = z[k]
        if not (np.isfinite(xk) and np.isfinite(zk) and np.isfinite(vx[k]) and np.isfinite(vz[k])):
            continue            # absent (a tracked disk not seen, or seen in one frame only: no velocity)
        j0 = max(0, int(np.ceil((xk - rc - x0) / dx)))
        j1 = min(nx - 1, int(np.floor((xk + rc - x0) / dx)))
        i0 = max(0, int(np.ceil((zk - rc - z0) / dx)))
        i1 = min(nz - 1, int(np.floor((zk + rc - z0) / dx)))
        if j1 < j0 or i1 < i0:
            continue
        for j in range(j0, j1 + 1):
            ddx = x0 + j * dx - xk
            dx2s[j - j0] = ddx * ddx
            wxs[j - j0] = np.exp(-ddx * ddx * inv2w2)
        mk = m[k]
        mvx = mk * vx[k]
        mvz = mk * vz[k]
        for i in range(i0, i1 + 1):
            dz = z0 + i * dx - zk
            dz2 = dz * dz
            if dz2 > rc2:
                continue
            wz = norm * np.exp(-dz2 * inv2w2)
            for j in range(j0, j1 + 1):
                if dx2s[j - j0] + dz2 > rc2:
                    continue
                w = wz * wxs[j - j0]
                rho[i, j] += mk * w
                px[i, j] += mvx * w
                pz[i, j] += mvz * w
                count[i, j] += 1
                mw = mk * w  # the grain's weight W = m phi at this node
                w2[i, j] += mw * mw
                qx[i, j] += mvx * w * vx[k]
                qz[i, j] += mvz * w * vz[k]


def deposit_frame(x, z, v_x, v_z, mass, grid: Grid, *, width: float, cutoff: float = 3.0, moments: bool = False):
    """Mass and momentum densities of one frame on the nodes of ``grid``.

    Parameters
    ----------
    x, z : arrays (n,)
        Particle centres (m), z downward.
    v_x, v_z : arrays (n,)
        Particle velocities (m/s).
    mass : array (n,)
        Particle masses (kg).
    grid : Grid
        Nodes (m).
    width : float
        Kernel standard deviation (m).
    cutoff : float
        Truncation radius in units of ``width``.
    moments : bool
        Also return ``w2 = sum (m phi)^2`` (kg^2/m^4) and ``q_x, q_z = sum m phi v^2`` (kg/s^2),
        from which :func:`sampling_error` computes the field's sampling uncertainty.

    Returns
    -------
    rho : array (nz, nx)
        Areal mass density (kg/m^2).
    p_x, p_z : arrays (nz, nx)
        Areal momentum density (kg/(m s)).
    count : int array (nz, nx)
        Number of particles within the cutoff of each node.
    """
    if not (np.isfinite(width) and width > 0):
        raise ValueError(f"width={width!r} m: the kernel width must be a positive length (m).")
    if not (np.isfinite(cutoff) and cutoff > 0):
        raise ValueError(f"cutoff={cutoff!r}: give the truncation radius in kernel widths, e.g. 3.")
    arrs = [np.ascontiguousarray(a, dtype=np.float64) for a in (x, z, v_x, v_z, mass)]
    n = arrs[0].size
    if any(a.shape != (n,) for a in arrs):
        raise ValueError("x, z, v_x, v_z and mass must be 1D arrays of the same length (one entry per particle).")
    rho = np.zeros(grid.shape)
    px = np.zeros(grid.shape)
    pz = np.zeros(grid.shape)
    count = np.zeros(grid.shape, np.int32)
    w2, qx, qz = (np.zeros(grid.shape) for _ in range(3))
    _deposit(*arrs, grid.x0, grid.z0, grid.dx, grid.nz, grid.nx, float(width), float(cutoff),
             kernel_normalisation(width, cutoff), rho, px, pz, count, w2, qx, qz)
    if moments:
        return rho, px, pz, count, w2, qx, qz
    return rho, px, pz, count


def sampling_error(rho, p, q, w2, norm):
    """Standard error (m/s) of a coarse-grained velocity ``p / norm`` from the grains it averages.

    With weights ``W_i = m_i phi(x - r_i)``, the node's velocity is ``sum W_i v_i / norm``
    (``norm`` = rho_bar, or the local ``rho = sum W_i``). Grains whose velocities scatter by
    ``s`` about the kernel's mean give it the variance ``s^2 sum W_i^2 / norm^2``; ``s^2`` is the
    kernel-weighted variance of the grains' velocities, made unbiased by ``1 - sum W^2 / (sum W)^2``
    (one over the effective number of grains in the kernel). A mean flow that varies across the
    kernel adds to ``s``: another arrangement of the grains would sample it elsewhere.

    Parameters
    ----------
    rho, p, q, w2 : arrays
        ``sum W`` (kg/m^2), ``sum W v`` (kg/(m s)), ``sum W v^2`` (kg/s^2), ``sum W^2`` (kg^2/m^4)
        per node, as :func:`deposit_frame` gives them.
    norm : float or array
        What the momentum is divided by (kg/m^2).

    Returns
    -------
    array: the standard error (m/s); NaN where fewer than two effective grains.
    """
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = p / rho
        keep = 1.0 - w2 / rho**2
        var = np.maximum(q / rho - mean**2, 0.0) / keep
        return np.where(keep > 0.5, np.sqrt(var * w2) / norm, np.nan)


def _mean_diameter(traj) -> float:
    grains = np.asarray(traj["kind"].values) == KIND_GRAIN
    if not grains.any():
        raise FlowFieldError("trajectory has no grains (kind == 0): nothing to coarse-grain.")
    return float(2.0 * np.mean(np.asarray(traj["radius"].values)[grains]))


def bed_grid(traj, *, dx: float | None = None) -> Grid:
    """A grid covering the bed (walls to walls, one intruder diameter above z = 0 to the floor).

    ``dx`` (m) defaults to the mean grain diameter, the PIV grid size of the paper.
    """
    d = _mean_diameter(traj)
    dx = d if dx is None else float(dx)
    if not dx > 0:
        raise ValueError(f"dx={dx!r} m: give a positive node spacing (m).")
    a = traj.attrs
    x_all = np.asarray(traj["x"].isel(time=0).values)
    z_all = np.asarray(traj["z"].isel(time=0).values)
    x_min = float(a.get("bed_x_min", np.nanmin(x_all)))
    x_max = float(a.get("bed_x_max", np.nanmax(x_all)))
    z_max = float(a.get("bed_depth", np.nanmax(z_all)))
    r_int = float(a["intruder_radius"])   # NaN in a tracked trajectory of a video without an intruder
    z_min = -2.0 * r_int if np.isfinite(r_int) else float(np.nanmin(z_all))
    return Grid.covering(x_min=x_min, x_max=x_max, z_min=z_min, z_max=z_max, dx=dx)


def analysis_window(traj, *, dx: float | None = None, v_fraction: float = 0.15, half_width: float = 3.0,
                    above: float = 1.5, below: float = 4.0, margin: int = 2) -> tuple[Grid, np.ndarray]:
    """The part of a trajectory the steady-state analysis reads (compare.steady.steady_state with the
    same box and ``v_fraction``): (grid, frame indices).

    Frames: the span from the first to the last frame with the intruder submerged (centre deeper
    than R) and moving at ``v_fraction`` of its fastest speed or more; the field keeps the intruder
    track of every frame, so the analysis finds the same speed scale and the same frames.  Grid: the
    nodes of :func:`bed_grid` (same spacing and origin, so each node's value is the one of the full
    field) covering the co-moving box at every one of those frames, plus ``margin`` nodes for the
    box's bilinear resampling.
    """
    from compare.steady import box_coordinates

    full = bed_grid(traj, dx=dx)
    R = float(traj.attrs["intruder_radius"])
    zc = np.asarray(traj["intruder_z"].values, float)
    xc = np.asarray(traj["intruder_x"].values, float)
    v = np.asarray(traj["intruder_v_z"].values, float)
    keep = np.isfinite(zc) & (zc > R) & np.isfinite(v) & (v >= v_fraction * np.nanmax(v)) & (v > 0)
    if not keep.any():
        raise FlowFieldError(f"no frame has the intruder submerged and faster than {v_fraction:g} of its top speed: "
                             "nothing for the analysis; coarse-grain the whole trajectory instead.")
    sel = np.flatnonzero(keep)
    frames = np.arange(sel[0], sel[-1] + 1)
    x_rel, z_rel = box_coordinates(R, full.dx, half_width=half_width, above=above, below=below)
    pad = margin * full.dx
    lo_x, hi_x = np.nanmin(xc[frames]) + x_rel[0] - pad, np.nanmax(xc[frames]) + x_rel[-1] + pad
    lo_z, hi_z = np.nanmin(zc[frames]) + z_rel[0] - pad, np.nanmax(zc[frames]) + z_rel[-1] + pad
    j0 = max(0, int(np.floor((lo_x - full.x0) / full.dx)))
    j1 = min(full.nx - 1, int(np.ceil((hi_x - full.x0) / full.dx)))
    i0 = max(0, int(np.floor((lo_z - full.z0) / full.dx)))
    i1 = min(full.nz - 1, int(np.ceil((hi_z - full.z0) / full.dx)))
    grid = Grid(x0=full.x0 + j0 * full.dx, z0=full.z0 + i0 * full.dx, dx=full.dx, nx=j1 - j0 + 1, nz=i1 - i0 + 1)
    return grid, frames


def _deviations(x, z, v_x, v_z, u_x, u_z, grid: Grid) -> np.ndarray:
    """(n, 2) velocities (m/s) of grains minus the coarse-grained field at their centres (bilinear
    between nodes; NaN where a neighbouring node has no value or the grain is off the grid)."""
    fi, fj = (z - grid.z0) / grid.dx, (x - grid.x0) / grid.dx
    inside = (fi >= 0) & (fi <= grid.nz - 1) & (fj >= 0) & (fj <= grid.nx - 1)
    fi, fj = np.where(inside, fi, 0.0), np.where(inside, fj, 0.0)  # absent grains (NaN): any node, dropped below
    i = np.clip(np.floor(fi).astype(np.int64), 0, max(grid.nz - 2, 0))
    j = np.clip(np.floor(fj).astype(np.int64), 0, max(grid.nx - 2, 0))
    i1, j1 = np.minimum(i + 1, grid.nz - 1), np.minimum(j + 1, grid.nx - 1)
    a, b = fi - i, fj - j
    out = np.full((x.size, 2), np.nan)
    for c, (v, u) in enumerate(((v_x, u_x), (v_z, u_z))):
        f = ((1 - a) * ((1 - b) * u[i, j] + b * u[i, j1]) + a * ((1 - b) * u[i1, j] + b * u[i1, j1]))
        out[inside, c] = (v - f)[inside]
    return out


def frame_correlation(pairs) -> float:
    """Correlation (1) between successive frames of the grains' deviations from the coarse-grained
    field, pooled over frame pairs and both components: how far the sampling error of one frame
    persists into the next (0: independent frames; a grain keeps its velocity fluctuation for about
    its collision time). ``pairs``: iterable of (dev_t, dev_t+1) arrays from :func:`_deviations`."""
    sab = saa = sbb = 0.0
    for a, b in pairs:
        ok = np.isfinite(a) & np.isfinite(b)
        sab += float(np.sum(a[ok] * b[ok]))
        saa += float(np.sum(a[ok] ** 2))
        sbb += float(np.sum(b[ok] ** 2))
    return sab / np.sqrt(saa * sbb) if saa > 0 and sbb > 0 else float("nan")


def _frame_indices(frames, nt: int) -> np.ndarray:
    if frames is None:
        return np.arange(nt)
    if isinstance(frames, slice):
        return np.arange(nt)[frames]
    idx = np.atleast_1d(np.asarray(frames))
    if idx.dtype.kind not in "iu":
        raise ValueError(f"frames={frames!r}: give frame indices (integers), a slice, or None for all.")
    if idx.size and (idx.min() < -nt or idx.max() >= nt):
        raise ValueError(f"frames: indices must lie in [0, {nt}); the trajectory has {nt} frames.")
    idx = np.unique(np.where(idx < 0, idx + nt, idx))
    return idx


def _mask_intruder(flag, grid: Grid, xc: float, zc: float, radius: float, shape: str,
                   tail_length: float | None = None) -> None:
    """Flag the nodes covered by the intruder masked (in place): the disk, and an ogive's tail.

    Only the bounding box of the intruder is touched.  The ogive's rectangular tail (the nose's
    width, trailing upward from the centre) has length ``tail_length`` (m); unknown (None) masks
    it up to the grid's top.
    """
    ogive = shape == "ogive"
    top = zc - radius
    if ogive:
        top = grid.z0 if tail_length is None or not np.isfinite(tail_length) else min(top, zc - tail_length)
    j0 = max(0, int(np.floor((xc - radius - grid.x0) / grid.dx)))
    j1 = min(grid.nx, int(np.ceil((xc + radius - grid.x0) / grid.dx)) + 1)
    i1 = min(grid.nz, int(np.ceil((zc + radius - grid.z0) / grid.dx)) + 1)
    i0 = max(0, int(np.floor((top - grid.z0) / grid.dx)))
    if j1 <= j0 or i1 <= i0:
        return
    X = grid.x[None, j0:j1]
    Z = grid.z[i0:i1, None]
    inside = (X - xc) ** 2 + (Z - zc) ** 2 < radius**2
    if ogive:
        inside = inside | ((np.abs(X - xc) < radius) & (Z <= zc) & (Z >= top))
    flag[i0:i1, j0:j1][inside] = Flag.MASKED


def matched_width(like: xr.Dataset) -> float:
    """Kernel width (m) matched to a PIV field's final window: the Gaussian with a square window's variance.

    A window of side W averages with the variance of a uniform box, W^2 / 12 per axis, so
    sigma = W / sqrt(12).  benchmarks/closure.py measures that this (or 0.5 d) brings the
    coarse-grained field closest to the PIV of the same grains; the docs/physics.md default (one
    grain diameter) smooths about three times more than a 16 px window at 2.5 px/mm.
    """
    half = float(like.attrs.get("smoothing_length", 0.0))
    if not half > 0:
        raise ValueError("the field has no smoothing_length attribute (half its final PIV window, m): "
                         "give the kernel width in metres instead of 'matched'.")
    return 2.0 * half / np.sqrt(12.0)


def response_width(like: xr.Dataset) -> float:
    """Kernel width (m) with the variance of a PIV field's vector response: the final window and its
    correlation averaging.

    With correlation averaging a vector is the weighted mean of the 3 x 3 block of windows one lattice step
    ``s`` apart (weights 1 / 2 / 1 per axis for "binomial", 1 / 1 / 1 for "box"), so its response per axis
    is the box window convolved with those offsets: variance ``W^2 / 12 + s^2 / 2`` (binomial) or
    ``W^2 / 12 + 2 s^2 / 3`` (box).  At 16 px windows and 50 % overlap on 0.4 mm/px, 2.92 mm against
    :func:`matched_width`'s 1.85 mm; on PIV of the rendered demo run the coarse-grained field (local density)
    then lies 0.019 px rms from the vectors' window truth, frame by frame, against 0.043 px with 1.85 mm and
    0.056 px with the default width (benchmarks/results/stats_calibration_piv.md).  Fields without the
    PIV settings (``settings_json``) get :func:`matched_width`.
    """
    w_box = matched_width(like)
    try:
        st = json.loads(like.attrs["settings_json"])
    except (KeyError, TypeError, ValueError):
        return w_box
    W = 2.0 * float(like.attrs["smoothing_length"])
    s = W * (1.0 - float(st.get("overlap", 0.5)))
    spread = {"binomial": 0.5, "box": 2.0 / 3.0}.get(st.get("correlation_average", "none"), 0.0)
    return float(np.sqrt(w_box**2 + spread * s * s))


def coarse_grain(
    traj: xr.Dataset,
    grid: Grid | None = None,
    *,
    like: xr.Dataset | None = None,
    width: float | None = None,
    cutoff: float = 3.0,
    frames=None,
    dx: float | None = None,
    local_density: bool = False,
    normalise: str = "rho_bar",
    progress: bool = False,
) -> xr.Dataset:
    """Coarse-grain a trajectory into a FlowField (``source="dem"``, or ``"tracking"`` for tracked grains).

    Parameters
    ----------
    traj : xarray.Dataset
        A trajectory (``dem.trajectory``): positions (m), velocities (m/s), masses (kg),
        attribute ``rho_bar`` (kg/m^2).
    grid : Grid, optional
        Nodes (m).  Default: the grid of ``like``, else :func:`bed_grid` with spacing ``dx``.
    like : xarray.Dataset, optional
        A FlowField (typically PIV) whose grid to use, so both fields align node by node.
    width : float, optional
        Gaussian kernel standard deviation (m); default the mean grain diameter (docs/physics.md §3).
    cutoff : float
        Kernel truncation radius in units of ``width`` (default 3, *chosen*).
    frames : None, slice or int array
        Trajectory frame indices to coarse-grain (default all).
    dx : float, optional
        Node spacing (m) of the default bed grid (ignored when ``grid`` or ``like`` is given).
    local_density : bool
        Also return the local areal density ``rho`` (kg/m^2) as a variable.
    normalise : {"rho_bar", "local"}
        Divide the momentum by the bed's average density (the paper's choice, default) or by
        the local density (where it is at least 1 % of ``rho_bar``).
    progress : bool
        Draw a tqdm bar over frames.

    Returns
    -------
    xarray.Dataset
        FlowField with ``u_x``, ``u_z`` (m/s), their sampling uncertainty ``u_x_err``, ``u_z_err``
        (m/s, :func:`sampling_error`) and how it persists from one output frame to the next
        (attribute ``cg_err_frame_correlation``, :func:`frame_correlation`; NaN without two successive
        frames), flags (outside where no grain lies within the
        cutoff, masked inside the intruder), intruder variables at the field times and
        attributes ``intruder_radius``, ``penetration_depth_m`` (m), ``grain_mass`` (kg, mean),
        ``cg_width`` (m), ``cg_cutoff``.
    """
    validate_trajectory(traj)
    if grid is not None and like is not None:
        raise ValueError("give either grid= or like=, not both.")
    if like is not None:
        grid = Grid.from_dataset(like)
    elif grid is None:
        grid = bed_grid(traj, dx=dx)
    if not isinstance(grid, Grid):
        raise ValueError(f"grid must be a compare.field.Grid, got {type(grid).__name__}.")
    if normalise not in ("rho_bar", "local"):
        raise ValueError(f"normalise={normalise!r}: use 'rho_bar' (the paper) or 'local'.")
    rho_bar = float(traj.attrs["rho_bar"])
    if not (np.isfinite(rho_bar) and rho_bar > 0):
        raise FlowFieldError(f"trajectory attribute rho_bar={rho_bar!r} kg/m^2 must be positive.")
    width = _mean_diameter(traj) if width is None else float(width)
    if not (np.isfinite(width) and width > 0):
        raise ValueError(f"width={width!r} m: give a positive kernel width in metres.")
    if width < 0.5 * grid.dx:
        log.warning("kernel width %.3g m is below half the node spacing %.3g m: the field will alias.",
                    width, grid.dx)
    nt_all = traj.sizes["time"]
    idx = _frame_indices(frames, nt_all)
    if idx.size == 0:
        raise ValueError("frames selects no frame; give at least one frame index.")

    kind = np.asarray(traj["kind"].values)
    grains = kind == KIND_GRAIN  # wall particles are fixed: not part of the flowing bed
    mass = np.asarray(traj["mass"].values, float)[grains]
    radius = float(traj.attrs["intruder_radius"])
    shape = str(traj.attrs.get("intruder_shape", "disk"))
    tail = float(traj.attrs["intruder_tail_length"]) if "intruder_tail_length" in traj.attrs else None
    t_all = np.asarray(traj["time"].values, float)
    ix_all = np.asarray(traj["intruder_x"].values, float)
    iz_all = np.asarray(traj["intruder_z"].values, float)
    iv_all = np.asarray(traj["intruder_v_z"].values, float)

    nt = idx.size
    # u_x, u_z, flag, valid and their copies into the FlowField per frame; rho, p_x, p_z, count once
    check_grid_size(grid.nz, grid.nx, frames=nt, bytes_per_node=58 + 8 * bool(local_density) + 52 / nt, dx=grid.dx,
                    what="coarse-grain grid", fix=f"give --dx in metres (default the mean grain diameter, "
                    f"{_mean_diameter(traj):.3g} m), or fewer --frames")
    u_x = np.full((nt,) + grid.shape, np.nan)
    u_z = np.full_like(u_x, np.nan)
    err_x = np.full_like(u_x, np.nan)  # sampling uncertainty (m/s), sampling_error
    err_z = np.full_like(u_x, np.nan)
    flag = np.full(u_x.shape, Flag.OUTSIDE, np.int8)
    rho_out = np.full_like(u_x, np.nan) if local_density else None

    it = idx
    if progress:
        from tqdm.auto import tqdm

        it = tqdm(idx, desc="coarse-grain", unit="frame")
    dev_pairs = []  # grains' deviations from the field in successive output frames
    prev = None
    for n, k in enumerate(it):
        k = int(k)
        xg, zg = np.asarray(traj["x"][k].values)[grains], np.asarray(traj["z"][k].values)[grains]
        vxg, vzg = np.asarray(traj["v_x"][k].values)[grains], np.asarray(traj["v_z"][k].values)[grains]
        rho, px, pz, count, w2, qx, qz = deposit_frame(xg, zg, vxg, vzg, mass, grid, width=width, cutoff=cutoff,
                                                       moments=True)
        have = count > 0
        if normalise == "local":
            have &= rho >= 0.01 * rho_bar
        f = flag[n]
        f[have] = Flag.OK
        if np.isfinite(ix_all[k]) and np.isfinite(iz_all[k]):
            _mask_intruder(f, grid, ix_all[k], iz_all[k], radius, shape, tail)
        ok = f == Flag.OK
        norm = rho_bar if normalise == "rho_bar" else rho[ok]
        u_x[n][ok] = px[ok] / norm
        u_z[n][ok] = pz[ok] / norm
        err_x[n][ok] = sampling_error(rho[ok], px[ok], qx[ok], w2[ok], norm)
        err_z[n][ok] = sampling_error(rho[ok], pz[ok], qz[ok], w2[ok], norm)
        dev = _deviations(xg, zg, vxg, vzg, u_x[n], u_z[n], grid)
        if prev is not None and prev[0] == k - 1:
            dev_pairs.append((prev[1], dev))
        prev = (k, dev)
        if local_density:
            rho_out[n][have] = rho[have]

    extra = {}
    if local_density:
        extra["rho"] = xr.DataArray(rho_out, dims=("time", "z", "x"),
                                    attrs={"units": "kg m-2", "long_name": "coarse-grained areal mass density"})
    attrs = {k: traj.attrs[k] for k in ("penetration_depth_m", "scene", "intruder_shape", "thickness")
             if k in traj.attrs}
    has_intruder = np.isfinite(iz_all).any()
    ff = make_flowfield(
        grid, t_all[idx], u_x, u_z, source="tracking" if traj.attrs.get("source") == "tracking" else "dem", flag=flag,
        u_x_err=err_x, u_z_err=err_z,
        intruder_x=ix_all[idx] if has_intruder else None,
        intruder_z=iz_all[idx] if has_intruder else None,
        intruder_v=iv_all[idx] if has_intruder else None,
        frame_time=t_all if has_intruder else None,
        frame_intruder_x=ix_all if has_intruder else None,
        frame_intruder_z=iz_all if has_intruder else None,
        frame_intruder_v=iv_all if has_intruder else None,
        intruder_radius=radius,
        extra_vars=extra,
        input=str(traj.encoding.get("source", traj.attrs.get("scene", ""))) or None,
        config_hash=config_hash({"traj": traj.attrs.get("config_hash", ""), "width": width, "cutoff": cutoff,
                                 "grid": grid.to_attrs(), "normalise": normalise}),
        grain_mass=float(np.mean(mass)) if mass.size else None,
        cg_width=width, cg_cutoff=float(cutoff), cg_normalise=normalise, rho_bar=rho_bar,
        smoothing_length=2.0 * width, cg_err_frame_correlation=frame_correlation(dev_pairs),
        **attrs,
    )
    units = json.loads(ff.attrs["attribute_units"])
    units.update(CG_ATTRIBUTE_UNITS)
    ff.attrs["attribute_units"] = json.dumps(units)
    return ff
