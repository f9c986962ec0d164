"""Polar decomposition of the steady field and its fits (PHYSICS.md 5, DESIGN.md geometry).

About the intruder centre, ``theta`` is measured counterclockwise from the downward z axis as
viewed (x right, z down): ``r_hat = sin(theta) x_hat + cos(theta) z_hat``,
``theta_hat = cos(theta) x_hat - sin(theta) z_hat``.  On the front half-space
``-pi/2 <= theta <= pi/2`` and per radius,

    f_r     = cos(theta) - A_r     = a_r cos(b_r theta)
    f_theta = A_theta + sin(theta) = a_theta sin(b_theta theta)

are fitted by robust least squares; ``1 - a_r`` and ``b_r - 1`` are then fitted by
``C exp(-(r - R) / xi)`` to give the decay lengths ``xi_ar``, ``xi_br`` (in units of R).
"""

from __future__ import annotations

import logging
import warnings

import numpy as np
import xarray as xr
from scipy.optimize import least_squares

from compare.field import Grid
from compare.steady import resample_bilinear

__all__ = ["polar_components", "fit_profile", "decompose", "decay_length", "DEFAULT_R_OVER_R"]

log = logging.getLogger(__name__)

#: Default radii of the fits, in R: from just outside the intruder to the box's 3R half width.
DEFAULT_R_OVER_R = np.round(np.arange(1.1, 3.01, 0.1), 10)
_Z95 = 1.959963984540054


def polar_components(A_x, A_z, x_rel, z_rel, *, r, n_theta=None):
    """Sample ``A`` on a half circle of radius ``r`` and project it on ``r_hat``, ``theta_hat``.

    Parameters
    ----------
    A_x, A_z : arrays (nz, nx)
        Steady field on the box lattice (dimensionless, NaN = invalid).
    x_rel, z_rel : arrays (nx,), (nz,)
        Box node offsets from the centre (m), uniform spacing.
    r : float
        Radius (m).
    n_theta : int, optional
        Samples over [-pi/2, pi/2]; default about one per node spacing of arc (so that the
        samples are roughly independent and the fit errors honest).

    Returns
    -------
    theta : array (n,)  (rad)
    A_r, A_theta : arrays (n,)  (NaN where invalid)
    """
    dx = float(x_rel[1] - x_rel[0])
    grid = Grid(float(x_rel[0]), float(z_rel[0]), dx, len(x_rel), len(z_rel))
    if n_theta is None:
        n_theta = max(9, int(np.ceil(np.pi * r / dx)) + 1)
    theta = np.linspace(-np.pi / 2, np.pi / 2, int(n_theta))
    xs = r * np.sin(theta)
    zs = r * np.cos(theta)
    ax = resample_bilinear(A_x, grid, xs, zs)
    az = resample_bilinear(A_z, grid, xs, zs)
    A_r = np.sin(theta) * ax + np.cos(theta) * az
    A_t = np.cos(theta) * ax - np.sin(theta) * az
    return theta, A_r, A_t


def _model(kind, p, theta):
    return p[0] * (np.cos(p[1] * theta) if kind == "cos" else np.sin(p[1] * theta))


def fit_profile(theta, f, *, kind: str, min_points: int = 8, min_coverage: float = 0.6,
                f_scale: float | None = None, sigma=None):
    """Fit ``f = a cos(b theta)`` (kind "cos") or ``a sin(b theta)`` (kind "sin") robustly.

    Parameters
    ----------
    theta : array (rad)
    f : array (dimensionless), NaN where missing
    kind : {"cos", "sin"}
    min_points : int
        Fewer valid samples give NaN (an honest "too little data").
    min_coverage : float
        Fraction of [-pi/2, pi/2] the valid samples must span, on both sides of theta = 0.
    f_scale : float, optional
        Soft-L1 scale (default from the residual spread of a first plain fit).
    sigma : array, optional
        Per-sample standard errors of ``f`` (used as weights when given).

    Returns
    -------
    dict
        ``a, b, a_err, b_err`` (NaN when not determined), ``n`` samples used, ``rms`` residual.
        When ``a`` is consistent with zero ``b`` is not identifiable: ``b`` is NaN and ``a`` is
        refitted with ``b = 1``.
    """
    if kind not in ("cos", "sin"):
        raise ValueError(f"kind={kind!r}: 'cos' for f_r or 'sin' for f_theta.")
    theta = np.asarray(theta, float)
    f = np.asarray(f, float)
    ok = np.isfinite(theta) & np.isfinite(f)
    if sigma is not None:
        sigma = np.asarray(sigma, float)
        ok &= np.isfinite(sigma) & (sigma > 0)
    nan = {"a": np.nan, "b": np.nan, "a_err": np.nan, "b_err": np.nan, "n": int(ok.sum()), "rms": np.nan}
    if ok.sum() < min_points:
        return nan
    th = theta[ok]
    y = f[ok]
    span = min(-th.min(), th.max()) if th.min() < 0 < th.max() else 0.0
    if 2 * span < min_coverage * np.pi:
        return nan
    w = 1.0 / sigma[ok] if sigma is not None else np.ones_like(y)

    def resid(p):
        return (_model(kind, p, th) - y) * w

    # start from a grid over b (the cos/sin fits have local minima), a by linear least squares
    best = None
    for b0 in (0.5, 0.8, 1.0, 1.2, 1.5, 2.0):
        basis = np.cos(b0 * th) if kind == "cos" else np.sin(b0 * th)
        den = np.sum((basis * w) ** 2)
        a0 = np.sum(basis * y * w * w) / den if den > 0 else 0.0
        cost = np.sum(resid([a0, b0]) ** 2)
        if best is None or cost < best[0]:
            best = (cost, a0, b0)
    p0 = np.array([best[1], best[2]])
    bounds = ([-5.0, 0.0], [5.0, 4.0])
    p0 = np.clip(p0, [b + 1e-9 for b in bounds[0]], [b - 1e-9 for b in bounds[1]])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        first = least_squares(resid, p0, bounds=bounds, method="trf")
        scale = f_scale
        if scale is None:
            r0 = first.fun
            mad = 1.4826 * np.median(np.abs(r0 - np.median(r0)))
            scale = max(mad, 1e-6 * max(1.0, float(np.max(np.abs(y * w)))))
        sol = least_squares(resid, first.x, bounds=bounds, method="trf", loss="soft_l1", f_scale=scale)
    J = sol.jac
    n, p = th.size, 2
    res = resid(sol.x)
    s2 = np.sum(res**2) / max(n - p, 1)
    if sigma is not None:
        s2 = max(s2, 1.0)  # given errors: never shrink them, inflate when the fit is poorer
    try:
        cov = np.linalg.pinv(J.T @ J) * s2
        err = np.sqrt(np.clip(np.diag(cov), 0, None))
    except np.linalg.LinAlgError:
        err = np.array([np.nan, np.nan])
    a, b = float(sol.x[0]), float(sol.x[1])
    out = {"a": a, "b": b, "a_err": float(err[0]), "b_err": float(err[1]), "n": int(n),
           "rms": float(np.sqrt(np.mean((_model(kind, sol.x, th) - y) ** 2)))}
    if not abs(a) > max(2.0 * out["a_err"], 1e-3):
        # nothing to shape: b is not identifiable; a is refitted with b = 1 (linear least squares)
        basis = (np.cos(th) if kind == "cos" else np.sin(th)) * w
        den = float(np.sum(basis**2))
        a1 = float(np.sum(basis * y * w) / den)
        r1 = basis * a1 - y * w
        s21 = np.sum(r1**2) / max(n - 1, 1)
        if sigma is not None:
            s21 = max(s21, 1.0)
        out.update(a=a1, a_err=float(np.sqrt(s21 / den)), b=np.nan, b_err=np.nan,
                   rms=float(np.sqrt(np.mean((a1 * (basis / w) - y) ** 2))))
    return out


def decay_length(r_over_R, y, y_err=None, *, min_points: int = 4):
    """Fit ``y = C exp(-(r/R - 1) / xi)`` (xi in units of R) with a 95 % confidence interval.

    Parameters
    ----------
    r_over_R : array
        Radii in units of R.
    y : array
        ``1 - a_r`` or ``b_r - 1`` (dimensionless), NaN where missing.
    y_err : array, optional
        Standard errors of ``y`` (weights).

    Returns
    -------
    dict
        ``xi`` (R), ``xi_ci`` (low, high) in R, ``C``, ``C_err``, ``n``; NaN when fewer than
        ``min_points`` values, when ``C`` is consistent with zero (nothing decays), or when the
        fit does not converge.
    """
    r = np.asarray(r_over_R, float)
    y = np.asarray(y, float)
    ok = np.isfinite(r) & np.isfinite(y)
    if y_err is not None:
        e = np.asarray(y_err, float)
        ok &= np.isfinite(e) & (e > 0)
    nan = {"xi": np.nan, "xi_ci": (np.nan, np.nan), "C": np.nan, "C_err": np.nan, "n": int(ok.sum())}
    if ok.sum() < min_points:
        return nan
    x = r[ok] - 1.0
    yy = y[ok]
    w = 1.0 / e[ok] if y_err is not None else np.ones_like(yy)
    if y_err is not None:  # floor tiny errors so one noiseless point cannot dominate
        w = 1.0 / np.maximum(e[ok], 1e-3 * max(np.max(np.abs(yy)), 1e-12))

    def resid(p):
        return (p[0] * np.exp(-x / p[1]) - yy) * w

    pos = yy > 0
    if pos.sum() >= 2:
        slope, icpt = np.polyfit(x[pos], np.log(yy[pos]), 1)
        xi0 = -1.0 / slope if slope < 0 else 1.0
        C0 = np.exp(icpt)
    else:
        xi0, C0 = 1.0, float(np.max(yy)) if yy.size else 0.0
    xi0 = float(np.clip(xi0, 0.02, 50.0))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sol = least_squares(resid, [C0, xi0], bounds=([-10.0, 0.01], [10.0, 100.0]), method="trf")
    if not sol.success:
        return nan
    n = x.size
    s2 = np.sum(sol.fun**2) / max(n - 2, 1)
    if y_err is not None:
        s2 = max(s2, 1.0)
    cov = np.linalg.pinv(sol.jac.T @ sol.jac) * s2
    err = np.sqrt(np.clip(np.diag(cov), 0, None))
    C, xi = float(sol.x[0]), float(sol.x[1])
    out = {"xi": xi, "xi_ci": (xi - _Z95 * err[1], xi + _Z95 * err[1]), "C": C, "C_err": float(err[0]),
           "n": int(n)}
    if abs(C) <= 2.0 * err[0] or abs(C) < 1e-6 or xi >= 99.0:
        out["xi"], out["xi_ci"] = np.nan, (np.nan, np.nan)
    return out


def decompose(steady: xr.Dataset, *, r_over_R=None, min_points: int = 8, min_coverage: float = 0.6,
              use_errors: bool = True) -> xr.Dataset:
    """Per-radius fits of ``a_r, b_r, a_theta, b_theta`` and the decay lengths ``xi_ar``, ``xi_br``.

    Parameters
    ----------
    steady : xarray.Dataset
        From :func:`compare.steady.steady_state` (``A_x``, ``A_z`` on ``z_rel``, ``x_rel``;
        attribute ``intruder_radius`` in m).
    r_over_R : array, optional
        Radii in units of R (default 1.1 to 3.0 in steps of 0.1).
    min_points, min_coverage : see :func:`fit_profile`.
    use_errors : bool
        Weight the samples by the standard errors of A when the steady state has them.

    Returns
    -------
    xarray.Dataset
        On dim ``r`` (m; coordinate ``r_over_R``): ``a_r, b_r, a_theta, b_theta`` and ``*_err``
        (dimensionless), ``n_r``, ``n_theta`` samples used; on ``(r, theta)``: ``f_r``, ``f_theta``
        data for plots; attributes ``xi_ar_over_R``, ``xi_br_over_R`` with ``*_ci_low/high``.
    """
    R = float(steady.attrs["intruder_radius"])
    rr = DEFAULT_R_OVER_R if r_over_R is None else np.asarray(r_over_R, float)
    if rr.ndim != 1 or rr.size == 0 or np.any(rr <= 0):
        raise ValueError("r_over_R must be a 1D array of positive radii in units of R.")
    x_rel = steady["x_rel"].values
    z_rel = steady["z_rel"].values
    A_x = steady["A_x"].values
    A_z = steady["A_z"].values
    have_err = use_errors and "A_x_err" in steady and np.isfinite(steady["A_x_err"].values).any()
    n_theta_plot = 61
    theta_plot = np.linspace(-np.pi / 2, np.pi / 2, n_theta_plot)
    names = ("a_r", "b_r", "a_theta", "b_theta")
    vals = {k: np.full(rr.size, np.nan) for k in names + tuple(k + "_err" for k in names)}
    n_used = {"n_r": np.zeros(rr.size, int), "n_theta": np.zeros(rr.size, int)}
    fr_plot = np.full((rr.size, n_theta_plot), np.nan)
    ft_plot = np.full((rr.size, n_theta_plot), np.nan)
    for k, q in enumerate(rr):
        r = q * R
        th, A_r, A_t = polar_components(A_x, A_z, x_rel, z_rel, r=r)
        s_r = s_t = None
        if have_err:
            ex, ez = steady["A_x_err"].values, steady["A_z_err"].values
            _, xr_, xt_ = polar_components(ex, np.zeros_like(ez), x_rel, z_rel, r=r)
            _, zr_, zt_ = polar_components(np.zeros_like(ex), ez, x_rel, z_rel, r=r)
            # independent component errors projected on r_hat and theta_hat
            s_r = np.sqrt(xr_**2 + zr_**2)
            s_t = np.sqrt(xt_**2 + zt_**2)
            if not np.isfinite(s_r).any() or np.nanmax(s_r) <= 0:
                s_r = s_t = None
        f_r = np.cos(th) - A_r
        f_t = A_t + np.sin(th)
        fit_r = fit_profile(th, f_r, kind="cos", min_points=min_points, min_coverage=min_coverage, sigma=s_r)
        fit_t = fit_profile(th, f_t, kind="sin", min_points=min_points, min_coverage=min_coverage, sigma=s_t)
        for pre, fit in (("_r", fit_r), ("_theta", fit_t)):
            vals["a" + pre][k] = fit["a"]
            vals["b" + pre][k] = fit["b"]
            vals["a" + pre + "_err"][k] = fit["a_err"]
            vals["b" + pre + "_err"][k] = fit["b_err"]
        n_used["n_r"][k] = fit_r["n"]
        n_used["n_theta"][k] = fit_t["n"]
        thp, A_rp, A_tp = polar_components(A_x, A_z, x_rel, z_rel, r=r, n_theta=n_theta_plot)
        fr_plot[k] = np.cos(thp) - A_rp
        ft_plot[k] = A_tp + np.sin(thp)
    dar = decay_length(rr, 1.0 - vals["a_r"], vals["a_r_err"])
    dbr = decay_length(rr, vals["b_r"] - 1.0, vals["b_r_err"])
    units = {"units": "1"}
    ds = xr.Dataset(
        {k: ("r", v, dict(units, long_name=k.replace("_err", " standard error"))) for k, v in vals.items()},
        coords={"r": ("r", rr * R, {"units": "m", "long_name": "distance from the intruder centre"}),
                "r_over_R": ("r", rr, {"units": "1", "long_name": "r / R"}),
                "theta": ("theta", theta_plot, {"units": "rad",
                                                "long_name": "angle counterclockwise from downward z"})},
    )
    for k, v in n_used.items():
        ds[k] = ("r", v, {"units": "1", "long_name": "samples used in the fit"})
    ds["f_r"] = (("r", "theta"), fr_plot, {"units": "1", "long_name": "cos(theta) - A_r"})
    ds["f_theta"] = (("r", "theta"), ft_plot, {"units": "1", "long_name": "A_theta + sin(theta)"})
    ds.attrs.update({
        "intruder_radius": R,
        "xi_ar_over_R": dar["xi"], "xi_ar_ci_low": dar["xi_ci"][0], "xi_ar_ci_high": dar["xi_ci"][1],
        "xi_br_over_R": dbr["xi"], "xi_br_ci_low": dbr["xi_ci"][0], "xi_br_ci_high": dbr["xi_ci"][1],
        "C_ar": dar["C"], "C_br": dbr["C"],
    })
    return ds
