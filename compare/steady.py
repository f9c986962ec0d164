"""The intruder frame and the dynamic steady state (docs/physics.md §4).

``u(x, t) = v(t) [A(x - x0(t)) + A'(x - x0(t), t)]``: each frame is resampled into a box
that moves with the intruder, divided by the intruder speed ``v(t)`` and averaged over the
frames where the intruder is fully in the bed and fast enough for ``u / v`` to mean something.
The box, the threshold and the "beneath" region are *chosen* defaults (docs/physics.md §4), all
keyword options.  Only :mod:`compare.field` is imported: the analysis never knows whether a
field came from a camera or a simulation.
"""

from __future__ import annotations

import logging
import warnings

import numpy as np
import xarray as xr
from numba import njit

from compare.errors import cubic_weights, frame_shares, integrated_time, sample_nodes
from compare.field import INTRUDER_VARS, Flag, FlowFieldError, Grid, check_grid_size

__all__ = [
    "box_coordinates", "resample_bilinear", "intruder_frame", "select_frames", "steady_state",
    "autocorrelation", "efolding_time",
]

log = logging.getLogger(__name__)


def _name(ds) -> str:
    src = ds.encoding.get("source") or ds.attrs.get("input") or ds.attrs.get("source", "field")
    return str(src)


def box_coordinates(radius: float, dx: float, *, half_width: float = 3.0, above: float = 1.5,
                    below: float = 4.0) -> tuple[np.ndarray, np.ndarray]:
    """Node offsets (m) of the co-moving box: ``x - x0`` in ±half_width R, ``z - z0`` in [-above R, below R].

    Parameters
    ----------
    radius : float
        Intruder radius R (m).
    dx : float
        Node spacing (m), the field's.
    half_width, above, below : float
        Box extent in units of R (defaults ±3R across, 1.5R above to 4R below the centre, *chosen*).
    """
    if not (radius > 0 and dx > 0):
        raise ValueError(f"radius={radius!r} m and dx={dx!r} m must be positive.")
    if not (half_width > 0 and above >= 0 and below > 0):
        raise ValueError("box extents half_width, below (> 0) and above (>= 0) are in units of R.")
    nxh = int(np.floor(half_width * radius / dx + 1e-9))
    na = int(np.floor(above * radius / dx + 1e-9))
    nb = int(np.floor(below * radius / dx + 1e-9))
    check_grid_size(na + nb + 1, 2 * nxh + 1, dx=dx, what=f"the co-moving box of R = {radius:.4g} m",
                    fix="R / dx should be tens of nodes: check the field's grid spacing and intruder_radius (m)")
    return dx * np.arange(-nxh, nxh + 1), dx * np.arange(-na, nb + 1)


@njit(cache=True)
def _bilinear(field, fi, fj, out):
    """Bilinear samples at fractional node indices; a contributing NaN neighbour gives NaN."""
    nz, nx = field.shape
    for k in range(fi.size):
        a = fi[k]
        b = fj[k]
        if not (a >= -1e-9 and a <= nz - 1 + 1e-9 and b >= -1e-9 and b <= nx - 1 + 1e-9):
            out[k] = np.nan
            continue
        i0 = min(max(int(np.floor(a)), 0), max(nz - 2, 0))
        j0 = min(max(int(np.floor(b)), 0), max(nx - 2, 0))
        ta = min(max(a - i0, 0.0), 1.0)
        tb = min(max(b - j0, 0.0), 1.0)
        acc = 0.0
        bad = False
        for di in range(2):
            wa = ta if di == 1 else 1.0 - ta
            if wa <= 1e-12:
                continue
            ii = min(i0 + di, nz - 1)
            for dj in range(2):
                wb = tb if dj == 1 else 1.0 - tb
                if wb <= 1e-12:
                    continue
                jj = min(j0 + dj, nx - 1)
                val = field[ii, jj]
                if not np.isfinite(val):
                    bad = True
                acc += wa * wb * val
        out[k] = np.nan if bad else acc


def resample_bilinear(field, grid: Grid, x, z) -> np.ndarray:
    """Sample a node field at lab positions by bilinear interpolation, NaN where any used node is invalid.

    Parameters
    ----------
    field : array (nz, nx)
        Values on ``grid`` (NaN = invalid).
    grid : Grid
        The field's nodes (m).
    x, z : arrays of one shape
        Sample positions (m).
    """
    field = np.ascontiguousarray(field, dtype=np.float64)
    if field.shape != grid.shape:
        raise ValueError(f"field has shape {field.shape}, the grid {grid.shape}.")
    x = np.asarray(x, float)
    z = np.asarray(z, float)
    if x.shape != z.shape:
        raise ValueError("x and z sample positions must have the same shape.")
    fi = ((z - grid.z0) / grid.dx).ravel()
    fj = ((x - grid.x0) / grid.dx).ravel()
    out = np.empty(fi.size)
    _bilinear(field, fi, fj, out)
    return out.reshape(x.shape)


def _require_intruder(ds, name):
    missing = [v for v in INTRUDER_VARS if v not in ds.variables]
    if missing or "intruder_radius" not in ds.attrs:
        raise FlowFieldError(
            f"{name}: no intruder variables {missing or ''} / attribute intruder_radius: the steady field "
            "lives in the intruder's frame; run PIV with the intruder radius (so it is tracked) or "
            "coarse-grain a trajectory that has an intruder."
        )
    radius = float(ds.attrs["intruder_radius"])
    if not (np.isfinite(radius) and radius > 0):
        raise FlowFieldError(f"{name}: intruder_radius={radius!r} m must be a positive length.")
    return radius


def select_frames(ds: xr.Dataset, *, v_fraction: float = 0.15, v0: float | None = None,
                  name: str | None = None) -> tuple[np.ndarray, dict]:
    """Frames usable for the steady state: intruder fully submerged and ``v >= v_fraction v0``.

    Parameters
    ----------
    ds : FlowField
        With intruder variables.
    v_fraction : float
        Speed threshold as a fraction of ``v0`` (default 0.15, *chosen*, docs/physics.md §4).
    v0 : float, optional
        Reference speed (m/s); default the maximum tracked downward speed.

    Returns
    -------
    keep : bool array (nt,)
    info : dict
        ``v0`` (m/s), ``v_threshold`` (m/s), and counts ``n_frames``, ``n_submerged``, ``n_fast``.
    """
    name = name or _name(ds)
    radius = _require_intruder(ds, name)
    if not 0 <= v_fraction < 1:
        raise ValueError(f"v_fraction={v_fraction!r}: give the speed threshold as a fraction of v0 in [0, 1).")
    v = np.asarray(ds["intruder_v"].values, float)
    zc = np.asarray(ds["intruder_z"].values, float)
    if v0 is None:
        cands = [v]
        if "frame_intruder_v" in ds.variables:
            cands.append(np.asarray(ds["frame_intruder_v"].values, float))
        allv = np.concatenate(cands)
        v0 = float(np.nanmax(allv)) if np.isfinite(allv).any() else np.nan
    if not (np.isfinite(v0) and v0 > 0):
        raise FlowFieldError(f"{name}: the intruder never moves downward (max speed {v0!r} m/s); "
                             "nothing to normalise by.")
    thr = v_fraction * v0
    submerged = np.isfinite(zc) & (zc > radius)
    if not submerged.any():
        raise FlowFieldError(
            f"{name}: the intruder never enters the bed (its centre never goes deeper than R = {radius:.4g} m; "
            f"deepest {np.nanmax(zc) if np.isfinite(zc).any() else float('nan'):.4g} m): no frame for a steady state. "
            "Use a later part of the video/trajectory."
        )
    # never divide by a speed below the threshold (u / v is meaningless as v -> 0)
    fast = np.isfinite(v) & (v >= thr) & (v > 0)
    keep = submerged & fast
    info = {"v0": v0, "v_threshold": thr, "n_frames": int(v.size), "n_submerged": int(submerged.sum()),
            "n_fast": int(fast.sum()), "n_selected": int(keep.sum())}
    return keep, info


def intruder_frame(ds: xr.Dataset, *, frames=None, half_width: float = 3.0, above: float = 1.5,
                   below: float = 4.0, use_replaced: bool = True) -> xr.Dataset:
    """Resample the frames into the box that moves with the intruder (lab-frame velocities, m/s).

    Parameters
    ----------
    ds : FlowField
    frames : bool or int array, optional
        Which time indices (default all).
    half_width, above, below : float
        Box extent in units of R (see :func:`box_coordinates`).
    use_replaced : bool
        Treat replaced (interpolated) vectors as data (default True; PIV outliers replaced by
        the median of their neighbours, as usual); masked and outside ones are always invalid.

    Returns
    -------
    xarray.Dataset
        ``u_x``, ``u_z`` (time, z_rel, x_rel) in m/s, NaN where a used node is invalid; also
        ``u_x_err``, ``u_z_err`` (m/s) when the field carries them.
    """
    name = _name(ds)
    radius = _require_intruder(ds, name)
    grid = Grid.from_dataset(ds)
    try:
        x_rel, z_rel = box_coordinates(radius, grid.dx, half_width=half_width, above=above, below=below)
    except FlowFieldError as exc:
        raise FlowFieldError(f"{name}: {exc}") from None
    idx = np.arange(ds.sizes["time"]) if frames is None else np.flatnonzero(np.asarray(frames)) \
        if np.asarray(frames).dtype == bool else np.asarray(frames, int)
    check_grid_size(z_rel.size, x_rel.size, frames=idx.size, bytes_per_node=4 * 8, dx=grid.dx,
                    what=f"{name}: the co-moving box of R = {radius:.4g} m",
                    fix="R / dx should be tens of nodes: check the field's grid spacing and intruder_radius (m)")
    flag = np.asarray(ds["flag"].values)
    xc = np.asarray(ds["intruder_x"].values, float)
    zc = np.asarray(ds["intruder_z"].values, float)
    comps = ["u_x", "u_z"] + (["u_x_err", "u_z_err"] if "u_x_err" in ds.variables and "u_z_err" in ds.variables
                              else [])
    src = {c: np.asarray(ds[c].values, float) for c in comps}
    out = {c: np.full((idx.size, z_rel.size, x_rel.size), np.nan) for c in comps}
    X, Z = np.meshgrid(x_rel, z_rel)
    for n, k in enumerate(idx):
        good = (flag[k] == Flag.OK) | ((flag[k] == Flag.REPLACED) if use_replaced else False)
        if not np.isfinite(xc[k]) or not np.isfinite(zc[k]):
            continue
        # the vectors by cubic convolution (exact for quadratic fields: bilinear samples flattened the
        # curved flow beside the intruder, compare.errors.cubic_weights), bilinear beside gaps; an
        # uncertainty bilinearly (an upper bound of its vector's, which cubic weights would not give)
        vel = [np.where(good, src[c][k], np.nan) for c in ("u_x", "u_z")]
        ci, cw = cubic_weights(grid, X + xc[k], Z + zc[k], np.isfinite(vel[0]) & np.isfinite(vel[1]))
        for c in comps:
            if c in ("u_x", "u_z"):
                out[c][n] = sample_nodes(vel[c == "u_z"], ci, cw).reshape(X.shape)
            else:
                out[c][n] = resample_bilinear(np.where(good, src[c][k], np.nan), grid, X + xc[k], Z + zc[k])
    coords = {
        "time": ("time", np.asarray(ds["time"].values, float)[idx], {"units": "s"}),
        "z_rel": ("z_rel", z_rel, {"units": "m", "long_name": "depth below the intruder centre, z - z0"}),
        "x_rel": ("x_rel", x_rel, {"units": "m", "long_name": "offset from the intruder centre, x - x0"}),
    }
    return xr.Dataset(
        {**{c: (("time", "z_rel", "x_rel"), out[c], {"units": "m s-1"}) for c in comps},
         "intruder_v": ("time", np.asarray(ds["intruder_v"].values, float)[idx], {"units": "m s-1"})},
        coords=coords, attrs={"intruder_radius": radius, "grid_spacing": grid.dx})


def autocorrelation(series, *, max_lag: int) -> np.ndarray:
    """Pooled normalised autocorrelation of series (nt, npoints) with NaN gaps, lags 0..max_lag (frames).

    ``C(k) = <a(t) a(t+k)> / <a(t)^2>`` with the averages over all valid pairs of all points.
    """
    a = np.asarray(series, float)
    if a.ndim == 1:
        a = a[:, None]
    nt = a.shape[0]
    c = np.full(max_lag + 1, np.nan)
    ok0 = np.isfinite(a)
    den = np.nansum(a[ok0] ** 2) / max(ok0.sum(), 1)
    if not den > 0:
        return c
    for k in range(min(max_lag, nt - 1) + 1):
        p = a[: nt - k] * a[k:]
        good = np.isfinite(p)
        if good.sum() >= 2:
            c[k] = p[good].mean() / den
    return c


def efolding_time(c, dt: float) -> tuple[float, float]:
    """E-folding time and first zero crossing (s) of an autocorrelation sampled every ``dt`` (s).

    Linear interpolation between lags; NaN when the curve never falls below the level.
    """
    out = []
    for level in (np.exp(-1.0), 0.0):
        t = np.nan
        for k in range(1, len(c)):
            if not (np.isfinite(c[k]) and np.isfinite(c[k - 1])):
                break
            if c[k] <= level:
                frac = (c[k - 1] - level) / (c[k - 1] - c[k]) if c[k - 1] != c[k] else 0.0
                t = dt * (k - 1 + frac)
                break
        out.append(t)
    return out[0], out[1]


def steady_state(
    ds: xr.Dataset,
    *,
    half_width: float = 3.0,
    above: float = 1.5,
    below: float = 4.0,
    v_fraction: float = 0.15,
    v0: float | None = None,
    use_replaced: bool = True,
    min_fraction: float = 0.25,
    beneath: tuple[float, float] = (1.0, 2.5),
    beneath_half_width: float = 1.0,
    probe_depths: tuple[float, ...] = (1.25, 1.5, 2.0),
    name: str | None = None,
) -> xr.Dataset:
    """The steady field ``A``, the fluctuations ``A'`` and the steady-state diagnostics of one FlowField.

    Parameters
    ----------
    ds : FlowField
        With intruder variables (``intruder_x``, ``intruder_z`` in m, ``intruder_v`` in m/s).
    half_width, above, below : float
        Co-moving box in units of R (default ±3R across, 1.5R above to 4R below the centre).
    v_fraction : float
        Frames with ``v < v_fraction v0`` are never used (default 0.15).
    v0 : float, optional
        Reference speed (m/s); default the maximum tracked speed.
    use_replaced : bool
        Use replaced (interpolated) vectors (default True).
    min_fraction : float
        ``A`` is reported at a box node only where at least this fraction of the selected frames
        has data (default 0.25, *chosen*).
    beneath : (float, float)
        Depth range below the centre, in R, of the region "beneath the intruder" (default 1R-2.5R, *chosen*).
    beneath_half_width : float
        Half width of that region in R (default 1).
    probe_depths : tuple of float
        Depths below the centre (R) on the axis of the probe points whose A'_z series and
        correlation times are reported (the paper's three points beneath the intruder).
    name : str, optional
        Name of the field in error messages (default its file or source).

    Returns
    -------
    xarray.Dataset
        ``A_x, A_z`` (1), ``A_x_err, A_z_err`` (1, standard errors, compare/errors.py), ``A_x_err_meas``,
        ``A_z_err_meas`` (1, from ``u_x_err``, ``u_z_err`` alone; NaN without them), ``n_frames``;
        ``Ap_x, Ap_z`` (time, z_rel, x_rel), ``Ap_rms`` (RMS of |A'|), ``Ap_beneath`` (time,
        spatial mean of |A'| beneath), ``acf`` (lag), ``probe_Ap_z`` (time, probe),
        ``A_thirds_x/z`` (third, ...), ``A_half_x/z`` (half, ...), ``thirds_rms_diff`` and
        ``thirds_noise_rms`` (pair); attributes ``correlation_time_s``, ``zero_crossing_time_s``,
        ``v0``, ``v_threshold``, ``n_selected``, ``intruder_radius``, ``grid_spacing``, ``dt``,
        ``noise_tau_frames`` (integrated autocorrelation time of the noise of A, frames).
        ``correlation_time_s`` is NaN (and ``correlation_time_resolved`` 0) when ``A'`` decorrelates
        within one frame interval ``dt``: the frames then only bound it from above.
    """
    name = name or _name(ds)
    radius = _require_intruder(ds, name)
    if not 0 < min_fraction <= 1:
        raise ValueError(f"min_fraction={min_fraction!r}: a fraction of the selected frames in (0, 1].")
    keep, info = select_frames(ds, v_fraction=v_fraction, v0=v0, name=name)
    if not keep.any():
        raise FlowFieldError(
            f"{name}: no valid frame for the steady state: of {info['n_frames']} frames, {info['n_submerged']} "
            f"have the intruder submerged and {info['n_fast']} move faster than {info['v_threshold']:.3g} m/s "
            f"({v_fraction:.0%} of v0 = {info['v0']:.3g} m/s), none both. Lower v_fraction or give more frames."
        )
    box = intruder_frame(ds, frames=keep, half_width=half_width, above=above, below=below,
                         use_replaced=use_replaced)
    has_data = np.isfinite(box["u_x"].values).reshape(box.sizes["time"], -1).any(axis=1)
    if not has_data.any():
        raise FlowFieldError(
            f"{name}: no valid frame: the {int(keep.sum())} selected frames have no valid vector inside the "
            "intruder box (all masked or outside); check the field's flags and the intruder track."
        )
    box = box.isel(time=np.flatnonzero(has_data))
    v = box["intruder_v"].values
    assert np.all(v >= info["v_threshold"]) and np.all(v > 0)  # guaranteed by select_frames
    ux = box["u_x"].values / v[:, None, None]
    uz = box["u_z"].values / v[:, None, None]
    nsel = ux.shape[0]
    t = box["time"].values
    dt = float(np.median(np.diff(t))) if nsel > 1 else np.nan

    both = np.isfinite(ux) & np.isfinite(uz)
    count = both.sum(axis=0)
    need = max(1, int(np.ceil(min_fraction * nsel)))
    enough = count >= need
    with np.errstate(invalid="ignore", divide="ignore"):
        A_x = np.where(enough, np.nansum(np.where(both, ux, 0), axis=0) / count, np.nan)
        A_z = np.where(enough, np.nansum(np.where(both, uz, 0), axis=0) / count, np.nan)
    Ap_x = np.where(both & enough, ux - A_x, np.nan)
    Ap_z = np.where(both & enough, uz - A_z, np.nan)
    with np.errstate(invalid="ignore"):
        mag = np.sqrt(Ap_x**2 + Ap_z**2)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        Ap_rms = np.sqrt(np.nanmean(mag**2, axis=0))
        Ap_x_rms = np.sqrt(np.nanmean(Ap_x**2, axis=0))
        Ap_z_rms = np.sqrt(np.nanmean(Ap_z**2, axis=0))

    x_rel = box["x_rel"].values
    z_rel = box["z_rel"].values
    X, Z = np.meshgrid(x_rel, z_rel)
    beneath_mask = (np.abs(X) <= beneath_half_width * radius) & (Z >= beneath[0] * radius) & \
        (Z <= beneath[1] * radius) & (X**2 + Z**2 >= radius**2)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        Ap_beneath = np.nanmean(np.where(beneath_mask[None], mag, np.nan).reshape(nsel, -1), axis=1)

    # correlation time: pooled autocorrelation of both components at the nodes beneath, on the
    # integer frame lattice (gaps in the selection become NaN, never closed up)
    tau = zero = np.nan
    resolved = 1
    lags = np.zeros(1)
    acf = np.full(1, np.nan)
    probe_tau = np.full(len(probe_depths), np.nan)
    k_of_t = np.rint((t - t[0]) / dt).astype(int) if nsel > 1 and dt > 0 else np.zeros(nsel, int)
    nlat = int(k_of_t.max()) + 1
    probe_i = [int(np.argmin(np.abs(z_rel - d * radius))) for d in probe_depths]
    probe_j = int(np.argmin(np.abs(x_rel)))
    probe_series = np.stack([Ap_z[:, i, probe_j] for i in probe_i], axis=1) if probe_i else np.zeros((nsel, 0))
    if nsel > 2 and dt > 0:
        lat = np.full((nlat, int(beneath_mask.sum()) * 2), np.nan)
        lat[k_of_t] = np.concatenate([Ap_x[:, beneath_mask], Ap_z[:, beneath_mask]], axis=1)
        max_lag = max(1, nlat // 2)
        acf = autocorrelation(lat, max_lag=max_lag)
        lags = dt * np.arange(acf.size)
        tau, zero = efolding_time(acf, dt)
        if np.isfinite(tau) and tau < dt:
            resolved = 0  # decorrelated within one frame interval: only an upper bound, dt
            tau = np.nan
        for p in range(probe_series.shape[1]):
            s = np.full(nlat, np.nan)
            s[k_of_t] = probe_series[:, p]
            tp = efolding_time(autocorrelation(s, max_lag=max_lag), dt)[0]
            probe_tau[p] = tp if tp >= dt else np.nan

    # noise of A (compare/errors.py): each frame's share A'/n, summed with the integrated
    # autocorrelation time of the shares pooled over the box; the producer's per-vector
    # uncertainties, when stored, are a floor (they miss nothing A' sees, but A' may be short)
    shares = [frame_shares(Ap_x, count, enough), frame_shares(Ap_z, count, enough)]
    flat = np.concatenate([sh.reshape(nsel, -1) for sh in shares], axis=1)
    tau_A = integrated_time(flat[:, np.isfinite(flat).all(axis=0)], k_of_t)
    n_eff_factor = 1.0 / tau_A
    scale = tau_A / max(1.0 - tau_A / nsel, 0.1)
    meas = [np.full(count.shape, np.nan)] * 2
    if "u_x_err" in box:
        with np.errstate(invalid="ignore", divide="ignore"):
            meas = [np.where(enough, np.sqrt(np.nansum(np.where(both, (box[c].values / v[:, None, None]) ** 2, 0),
                                                       axis=0)) / np.maximum(count, 1), np.nan)
                    for c in ("u_x_err", "u_z_err")]
    A_x_err, A_z_err = (np.where(enough, np.sqrt(np.fmax(np.nansum(sh**2, axis=0) * scale, m**2)), np.nan)
                        for sh, m in zip(shares, meas))

    def _subset_mean(sel):
        """Mean of u/v over a subset of frames, its count and the within-subset variance of |A'|."""
        ok = both[sel]
        c = ok.sum(axis=0)
        with np.errstate(invalid="ignore", divide="ignore"):
            ax = np.where(c > 0, np.where(ok, ux[sel], 0).sum(axis=0) / c, np.nan)
            az = np.where(c > 0, np.where(ok, uz[sel], 0).sum(axis=0) / c, np.nan)
            dev = np.where(ok, (ux[sel] - ax) ** 2 + (uz[sel] - az) ** 2, 0).sum(axis=0)
            var = np.where(c > 1, dev / np.maximum(c - 1, 1), np.nan)
        return ax, az, c, var

    # the dynamic steady-state test: A over three bins of v (early = fastest, late = slowest)
    edges = np.linspace(v.min(), v.max(), 4)
    bins = np.clip(np.searchsorted(edges, v, side="right") - 1, 0, 2)
    bins = 2 - bins  # third 0 = fastest = earliest
    thirds = [_subset_mean(bins == b) for b in range(3)]
    pairs = [(0, 1), (1, 2), (0, 2)]
    rms_diff = np.full(3, np.nan)
    noise_rms = np.full(3, np.nan)
    for p, (a, b) in enumerate(pairs):
        ax, az, ca, va = thirds[a]
        bx, bz, cb, vb = thirds[b]
        ok = np.isfinite(ax) & np.isfinite(bx) & enough & np.isfinite(va) & np.isfinite(vb)
        if ok.sum() >= 1:
            rms_diff[p] = np.sqrt(np.mean((ax - bx)[ok] ** 2 + (az - bz)[ok] ** 2))
            # expected from the fluctuations within each third (not the total A', which would
            # contain any systematic change between thirds)
            var = va[ok] / np.maximum(ca[ok] * n_eff_factor, 1) + vb[ok] / np.maximum(cb[ok] * n_eff_factor, 1)
            noise_rms[p] = np.sqrt(np.mean(var))
    # split halves in time, for a model-free noise estimate downstream
    order = np.argsort(t)
    half = np.zeros(nsel, int)
    half[order[nsel // 2:]] = 1
    halves = [_subset_mean(half == h) for h in range(2)]
    d3 = ("time", "z_rel", "x_rel")
    d2 = ("z_rel", "x_rel")
    one = {"units": "1"}
    out = xr.Dataset(
        {
            "A_x": (d2, A_x, {"units": "1", "long_name": "steady field A, x component (u_x / v)"}),
            "A_z": (d2, A_z, {"units": "1", "long_name": "steady field A, z component (u_z / v, downward)"}),
            "A_x_err": (d2, A_x_err, {"units": "1", "long_name": "standard error of A_x"}),
            "A_z_err": (d2, A_z_err, {"units": "1", "long_name": "standard error of A_z"}),
            "A_x_err_meas": (d2, meas[0], {"units": "1", "long_name": "standard error of A_x from u_x_err alone"}),
            "A_z_err_meas": (d2, meas[1], {"units": "1", "long_name": "standard error of A_z from u_z_err alone"}),
            "n_frames": (d2, count.astype(np.int32), {"units": "1", "long_name": "frames with data"}),
            "Ap_x": (d3, Ap_x, {"units": "1", "long_name": "fluctuation A' x"}),
            "Ap_z": (d3, Ap_z, {"units": "1", "long_name": "fluctuation A' z"}),
            "Ap_rms": (d2, Ap_rms, {"units": "1", "long_name": "RMS over time of |A'|"}),
            "Ap_x_rms": (d2, Ap_x_rms, one),
            "Ap_z_rms": (d2, Ap_z_rms, one),
            "beneath": (d2, beneath_mask, {"long_name": "region beneath the intruder"}),
            "Ap_beneath": ("time", Ap_beneath,
                           {"units": "1", "long_name": "spatial mean of |A'| beneath the intruder"}),
            "intruder_v": ("time", v, {"units": "m s-1", "long_name": "intruder downward speed"}),
            "frame_index": ("time", k_of_t, {"units": "1", "long_name": "frame number on the lattice of step dt"}),
            "acf": ("lag", acf, {"units": "1", "long_name": "autocorrelation of A' beneath the intruder"}),
            "probe_Ap_z": (("time", "probe"), probe_series, {"units": "1", "long_name": "A'_z at probe points"}),
            "probe_tau": ("probe", probe_tau, {"units": "s", "long_name": "e-folding time of A'_z at probe"}),
            "A_thirds_x": (("third",) + d2, np.stack([th[0] for th in thirds]), one),
            "A_thirds_z": (("third",) + d2, np.stack([th[1] for th in thirds]), one),
            "thirds_n": ("third", np.array([int((bins == b).sum()) for b in range(3)]), one),
            "thirds_v_min": ("third", np.array([v[bins == b].min() if (bins == b).any() else np.nan
                                                for b in range(3)]), {"units": "m s-1"}),
            "thirds_v_max": ("third", np.array([v[bins == b].max() if (bins == b).any() else np.nan
                                                for b in range(3)]), {"units": "m s-1"}),
            "thirds_rms_diff": ("pair", rms_diff, {"units": "1", "long_name": "RMS |A_i - A_j| over the box"}),
            "thirds_noise_rms": ("pair", noise_rms, {"units": "1", "long_name": "expected RMS from noise"}),
            "A_half_x": (("half",) + d2, np.stack([h[0] for h in halves]), one),
            "A_half_z": (("half",) + d2, np.stack([h[1] for h in halves]), one),
        },
        coords={
            "time": ("time", t, {"units": "s"}),
            "z_rel": box["z_rel"], "x_rel": box["x_rel"],
            "lag": ("lag", lags, {"units": "s"}),
            "probe_z_rel": ("probe", z_rel[probe_i] if probe_i else np.zeros(0), {"units": "m"}),
            "pair": ("pair", np.array(["early-middle", "middle-late", "early-late"])),
        },
        attrs={
            "intruder_radius": radius, "grid_spacing": float(box.attrs["grid_spacing"]),
            "v0": info["v0"], "v_threshold": info["v_threshold"], "n_selected": nsel,
            "n_frames_total": info["n_frames"], "dt": dt, "correlation_time_s": tau,
            "zero_crossing_time_s": zero, "noise_tau_frames": tau_A,
            "correlation_time_resolved": resolved, "source": ds.attrs.get("source", ""), "name": name,
            "smoothing_length": float(ds.attrs.get("smoothing_length", 0.0)),
            "min_count": need,
        },
    )
    return out
