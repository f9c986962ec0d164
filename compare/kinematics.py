"""Kinematics of the steady field: strain rate, shear rate, divergence, vorticity (docs/physics.md §4).

``D = (grad A + grad A^T) / 2`` with eigenvalues ``d1 >= d2``; the shear rate is
``gamma_dot / v = (d1 - d2) / 2`` and the divergence ``tr D``, both in 1/m since ``A`` is
dimensionless.  Derivatives are second-order central differences that respect invalid (NaN)
cells: second-order one-sided where one neighbour is missing, NaN where no stencil exists.
"""

from __future__ import annotations

import logging

import numpy as np
import xarray as xr
from numba import njit
from scipy import stats

__all__ = ["gradient", "strain_rate", "kinematics", "inertial_number"]

log = logging.getLogger(__name__)


@njit(cache=True)
def _derivative_1d(f, h, out):
    """d f / d s along the last axis of a 2D array, NaN-aware, second order."""
    n0, n1 = f.shape
    for i in range(n0):
        for j in range(n1):
            c = f[i, j]
            if not np.isfinite(c):
                out[i, j] = np.nan
                continue
            lft = f[i, j - 1] if j >= 1 else np.nan
            rgt = f[i, j + 1] if j + 1 < n1 else np.nan
            if np.isfinite(lft) and np.isfinite(rgt):
                out[i, j] = (rgt - lft) / (2.0 * h)
                continue
            r2 = f[i, j + 2] if j + 2 < n1 else np.nan
            l2 = f[i, j - 2] if j >= 2 else np.nan
            if np.isfinite(rgt) and np.isfinite(r2):
                out[i, j] = (-3.0 * c + 4.0 * rgt - r2) / (2.0 * h)
            elif np.isfinite(lft) and np.isfinite(l2):
                out[i, j] = (3.0 * c - 4.0 * lft + l2) / (2.0 * h)
            else:
                out[i, j] = np.nan


def gradient(f, *, dx: float) -> tuple[np.ndarray, np.ndarray]:
    """Derivatives ``(df/dz, df/dx)`` of a node field (units of f per m), NaN-aware.

    Parameters
    ----------
    f : array (nz, nx)
        Values on a square lattice (NaN = invalid).
    dx : float
        Node spacing (m).
    """
    f = np.ascontiguousarray(f, dtype=np.float64)
    if f.ndim != 2:
        raise ValueError(f"gradient needs a 2D (z, x) array, got shape {f.shape}.")
    if not (np.isfinite(dx) and dx > 0):
        raise ValueError(f"dx={dx!r} m: give the positive node spacing in metres.")
    ddx = np.empty_like(f)
    _derivative_1d(f, float(dx), ddx)
    tmp = np.empty_like(f.T)
    _derivative_1d(np.ascontiguousarray(f.T), float(dx), tmp)
    return tmp.T.copy(), ddx


def strain_rate(A_x, A_z, *, dx: float) -> dict:
    """Strain-rate tensor, shear rate, divergence and vorticity of a 2D field (1/m for dimensionless A).

    Parameters
    ----------
    A_x, A_z : arrays (nz, nx)
        Field components (x rightward, z downward); NaN = invalid.
    dx : float
        Node spacing (m).

    Returns
    -------
    dict of arrays (nz, nx)
        ``D_xx, D_xz, D_zz``, ``shear_rate = (d1 - d2) / 2``, ``divergence = tr D`` and
        ``vorticity = dA_z/dx - dA_x/dz`` (positive clockwise as viewed, since z points down).
    """
    A_x = np.asarray(A_x, float)
    A_z = np.asarray(A_z, float)
    if A_x.shape != A_z.shape:
        raise ValueError(f"A_x {A_x.shape} and A_z {A_z.shape} must have the same (z, x) shape.")
    dAx_dz, dAx_dx = gradient(A_x, dx=dx)
    dAz_dz, dAz_dx = gradient(A_z, dx=dx)
    Dxx, Dzz = dAx_dx, dAz_dz
    Dxz = 0.5 * (dAx_dz + dAz_dx)
    shear = np.sqrt((0.5 * (Dxx - Dzz)) ** 2 + Dxz**2)  # (d1 - d2) / 2 of the symmetric 2x2 tensor
    return {"D_xx": Dxx, "D_xz": Dxz, "D_zz": Dzz, "shear_rate": shear,
            "divergence": Dxx + Dzz, "vorticity": dAz_dx - dAx_dz}


def _divergence_noise(err_x, err_z, dx):
    """Standard deviation (1/m) of the central-difference divergence from independent node errors."""
    ex = np.asarray(err_x, float) ** 2
    ez = np.asarray(err_z, float) ** 2
    var = np.full(ex.shape, np.nan)
    var[1:-1, 1:-1] = (ex[1:-1, 2:] + ex[1:-1, :-2] + ez[2:, 1:-1] + ez[:-2, 1:-1]) / (4.0 * dx * dx)
    return np.sqrt(var)


def _frame_strain(steady):
    """Strain rate of every frame's share of the noise of ``A`` (compare/errors.py): dict of (nt, nz, nx)."""
    from compare.errors import frame_shares

    cnt = steady["n_frames"].values
    valid = np.isfinite(steady["A_x"].values) & np.isfinite(steady["A_z"].values)
    sx = frame_shares(steady["Ap_x"].values, cnt, valid)
    sz = frame_shares(steady["Ap_z"].values, cnt, valid)
    dx = float(steady.attrs["grid_spacing"])
    per = [strain_rate(a, b, dx=dx) for a, b in zip(sx, sz)]
    return {k: np.stack([p[k] for p in per]) for k in ("D_xx", "D_zz", "D_xz", "divergence")}


def kinematics(steady: xr.Dataset, *, front_only: bool = True, margin: float | None = None,
               alpha: float = 0.05) -> xr.Dataset:
    """Strain rate of the steady field ``A``, a verdict on its divergence, and the errors of its summaries.

    Parameters
    ----------
    steady : xarray.Dataset
        From :func:`compare.steady.steady_state` (``A_x``, ``A_z``, their errors, ``Ap_*``).
    front_only : bool
        Summaries over the front half-space (at and below the centre, ``z_rel >= 0``) outside the
        intruder only (default True).
    margin : float, optional
        Exclude nodes closer than ``(1 + margin) R`` to the centre from the summaries.  Default:
        (the field's ``smoothing_length`` + one node) / R (0 if absent): within one smoothing length of the
        surface a node averages grains with the empty intruder, so ``u = p / rho_bar`` (DEM) or the
        window (PIV) sees a density step that reads as divergence.
    alpha : float
        Level of the "divergence zero within noise" test (default 0.05).

    Returns
    -------
    xarray.Dataset
        Maps ``shear_rate``, ``divergence``, ``vorticity``, ``D_xx``, ``D_xz``, ``D_zz`` (1/m),
        ``divergence_noise`` (1/m: the divergence of every frame's share of ``A``, summed with the
        noise's time correlation, compare/errors.py), and attributes ``shear_rms``,
        ``divergence_rms``, ``divergence_noise_rms``, ``divergence_noise_rms_split_half`` (a
        model-free check: half the RMS difference of the two time halves), ``divergence_zero_p``
        (p-value of ``sum div^2`` against its noise-only distribution) and
        ``divergence_zero_within_noise`` (1 when ``p >= alpha``, NaN without a noise estimate),
        ``divergence_rms_over_shear_rms``, ``max_shear_rate_over_v`` (1/m) and the standard errors
        ``*_err`` of the last two (linearised).
    """
    from compare.errors import integrated_time, max_error, quadratic_null, sum_variance

    dx = float(steady.attrs["grid_spacing"])
    R = float(steady.attrs["intruder_radius"])
    if margin is None:  # the smoothing layer, widened by the one node the difference stencil reaches
        smooth = float(steady.attrs.get("smoothing_length", 0.0))
        margin = (smooth + dx) / R if smooth > 0 else 0.0
    k = strain_rate(steady["A_x"].values, steady["A_z"].values, dx=dx)
    X, Z = np.meshgrid(steady["x_rel"].values, steady["z_rel"].values)
    region = X**2 + Z**2 >= ((1.0 + margin) * R) ** 2
    if front_only:
        region &= Z >= 0
    div = k["divergence"]
    sh = k["shear_rate"]
    ok = region & np.isfinite(div) & np.isfinite(sh)
    nan = float("nan")
    shear_rms = float(np.sqrt(np.mean(sh[ok] ** 2))) if ok.any() else nan
    div_rms = float(np.sqrt(np.mean(div[ok] ** 2))) if ok.any() else nan
    ratio = div_rms / shear_rms if shear_rms > 0 else nan
    max_shear = float(np.max(sh[ok])) if ok.any() else nan
    noise = np.full(div.shape, nan)
    noise_rms = p_zero = within = max_err = ratio_err = tau_div = tau_sh = tau_max = nan
    nt = steady.sizes.get("time", 0)
    if "Ap_x" in steady and nt >= 4 and ok.any():
        lattice = steady["frame_index"].values if "frame_index" in steady else np.arange(nt)
        fr = _frame_strain(steady)
        ddiv = fr["divergence"]
        good = ok & np.isfinite(ddiv).all(axis=0)
        # the divergence of the fluctuations decorrelates faster than they do: its own time
        tau_div = integrated_time(ddiv[:, good], lattice) if good.any() else 1.0
        noise = np.sqrt(sum_variance(ddiv, tau=tau_div, n=nt))
        if "A_x_err_meas" in steady:  # the producers' per-vector uncertainties: a floor
            floor = _divergence_noise(steady["A_x_err_meas"].values, steady["A_z_err_meas"].values, dx)
            noise = np.where(np.isfinite(floor), np.fmax(noise, floor), noise)
        okn = good & np.isfinite(noise)
        if okn.any():
            noise_rms = float(np.sqrt(np.mean(noise[okn] ** 2)))
            c, nu, _ = quadratic_null([ddiv[:, None]], [noise[None] ** 2], okn)
            if np.isfinite(c):
                p_zero = float(stats.chi2.sf(np.sum(div[okn] ** 2) / c, nu))
                within = float(p_zero >= alpha)
            # errors of the summaries: the frames' shares of the shear (max: compare.errors.max_error)
            half = 0.5 * (k["D_xx"] - k["D_zz"])
            with np.errstate(invalid="ignore", divide="ignore"):
                dsh = (half * 0.5 * (fr["D_xx"] - fr["D_zz"]) + k["D_xz"] * fr["D_xz"]) / sh
            tau_sh = integrated_time(np.nan_to_num(dsh[:, good]), lattice)
            # the maximum's own time: the shares within 2 nodes of the peak (the intruder's surface,
            # where the noise moves past fastest) decorrelate faster than the region's pooled ones
            # (1.45 against 2.02 frames with frames correlated 0.5, stats_calibration.md)
            iz, ix = np.unravel_index(np.argmax(np.where(good, sh, -np.inf)), sh.shape)
            near = np.zeros_like(good)
            near[max(iz - 2, 0): iz + 3, max(ix - 2, 0): ix + 3] = True
            tau_max = integrated_time(np.nan_to_num(dsh[:, good & near]), lattice)
            max_err = max_error(np.where(good, sh, np.nan), dsh, tau=tau_max, n=nt)
            # the divergence is mostly noise: Var(sum div^2) = 2 tr(S^2) + 4 (mu' S mu) is that of a
            # quadratic form (mu' S mu from the data, less the tr(S^2) its noise adds); the shear,
            # mostly signal, is linearised
            T = float(np.sum(div[okn] ** 2))
            q = float(sum_variance(np.sum(np.where(okn, div * np.nan_to_num(ddiv), 0), axis=(1, 2)), tau=tau_div, n=nt))
            tr2 = c * c * nu if np.isfinite(c) else 0.0
            var_rel_div = (2 * tr2 + 4 * max(q - tr2, 0.0)) / (4 * T * T) if T > 0 else nan
            nok = int(ok.sum())
            s_sh = np.nansum(np.where(ok, sh * dsh, 0), axis=(1, 2)) / (nok * shear_rms * shear_rms)
            ratio_err = float(ratio * np.sqrt(var_rel_div + sum_variance(s_sh, tau=tau_sh, n=nt)))
    split_rms = nan
    if "A_half_x" in steady:
        d0 = strain_rate(steady["A_half_x"].values[0], steady["A_half_z"].values[0], dx=dx)["divergence"]
        d1 = strain_rate(steady["A_half_x"].values[1], steady["A_half_z"].values[1], dx=dx)["divergence"]
        oks = ok & np.isfinite(d0) & np.isfinite(d1)
        if oks.any():
            # each half has twice the variance of the full mean: sd(full) = rms(d0 - d1) / 2
            split_rms = float(np.sqrt(np.mean((d0 - d1)[oks] ** 2)) / 2.0)
    d2 = ("z_rel", "x_rel")
    inv_m = {"units": "m-1"}
    out = xr.Dataset(
        {name: (d2, arr, dict(inv_m, long_name=name.replace("_", " ") + " of A")) for name, arr in k.items()},
        coords={"z_rel": steady["z_rel"], "x_rel": steady["x_rel"]},
    )
    out["divergence_noise"] = (d2, noise, dict(inv_m, long_name="standard deviation of the divergence from noise"))
    out["summary_region"] = (d2, ok, {"long_name": "nodes used in the summaries"})
    out.attrs.update({
        "summary_margin_over_R": float(margin),
        "intruder_radius": R, "grid_spacing": dx, "shear_rms": shear_rms, "divergence_rms": div_rms,
        "divergence_noise_rms": noise_rms, "divergence_noise_rms_split_half": split_rms,
        "divergence_zero_p": p_zero, "divergence_zero_within_noise": within,
        "divergence_rms_over_shear_rms": ratio, "divergence_rms_over_shear_rms_err": ratio_err,
        "max_shear_rate_over_v": max_shear, "max_shear_rate_over_v_err": max_err,
        "divergence_noise_tau_frames": tau_div, "shear_noise_tau_frames": tau_sh,
        "max_shear_noise_tau_frames": tau_max, "n_frames": nt,
    })
    return out


def inertial_number(shear_rate_over_v, *, grain_mass: float = 1e-4, h0_over_D: float = 5.0):
    """The paper's inertial number estimate ``I = gamma_dot sqrt(m / P)``.

    With ``P ~ F / D`` and ``F ~ h0 v^2`` the speed cancels: ``I = (gamma_dot / v) sqrt(m / (h0 / D))``.

    Parameters
    ----------
    shear_rate_over_v : float or array
        ``gamma_dot / v`` (1/m), e.g. the maximum of the shear-rate map (paper: ~20 /m).
    grain_mass : float
        Mass of one grain (kg); default 1e-4 kg (the paper's 0.1 g).
    h0_over_D : float
        Drag constant per intruder diameter (kg/m^2); default 5 (paper, circular noses).

    Returns
    -------
    float or array
        I (dimensionless); the paper's numbers give ~0.09.
    """
    if not (grain_mass > 0 and h0_over_D > 0):
        raise ValueError("grain_mass (kg) and h0_over_D (kg/m^2) must be positive.")
    return np.asarray(shear_rate_over_v, float) * np.sqrt(grain_mass / h0_over_D) if np.ndim(shear_rate_over_v) \
        else float(shear_rate_over_v) * float(np.sqrt(grain_mass / h0_over_D))
