"""Polar decomposition of the steady field and its fits (docs/physics.md §5, docs/design.md, "Geometry").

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

from compare.errors import (
    cubic_weights,
    floor_variance,
    frame_shares,
    integrated_time,
    sample_nodes,
    sample_shares,
    sum_covariance,
    t_quantile,
)
from compare.field import Grid

__all__ = ["polar_components", "fit_profile", "decompose", "decay_length", "DEFAULT_R_OVER_R"]

log = logging.getLogger(__name__)

#: Default radii of the fits, in R: from just outside the intruder to the box's 3R half width.
DEFAULT_R_OVER_R = np.round(np.arange(1.1, 3.01, 0.1), 10)
_Z95 = 1.959963984540054
_SCALE_MADS = 2.0  # soft-L1 scale in residual MADs (fit_profile says why)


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
    # cubic samples (exact for quadratic A; bilinear beside gaps): the errors use the same weights
    idx, w = cubic_weights(grid, r * np.sin(theta), r * np.cos(theta), np.isfinite(A_x) & np.isfinite(A_z))
    ax = sample_nodes(A_x, idx, w)
    az = sample_nodes(A_z, idx, w)
    A_r = np.sin(theta) * ax + np.cos(theta) * az
    A_t = np.cos(theta) * ax - np.sin(theta) * az
    return theta, A_r, A_t


def _model(kind, p, theta):
    return p[0] * (np.cos(p[1] * theta) if kind == "cos" else np.sin(p[1] * theta))


def _jac(kind, p, th, w):
    a, b = p
    if kind == "cos":
        return np.stack([np.cos(b * th) * w, -a * th * np.sin(b * th) * w], axis=1)
    return np.stack([np.sin(b * th) * w, a * th * np.cos(b * th) * w], axis=1)


def fit_profile(theta, f, *, kind: str, min_points: int = 8, min_coverage: float = 0.6,
                f_scale: float | None = None, sigma=None, p0=None):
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
        Soft-L1 scale (default twice the residual spread (MAD) of a first plain fit: at one spread
        the loss bends within the noise itself, and the fit's linearised influence, which the errors
        propagate, overstated the variance of the parameters by 5-10 % and made the curve tests
        conservative (benchmarks/results/stats_calibration.md); at two, samples within the noise
        count nearly as in least squares and outliers still count less).
    sigma : array, optional
        Per-sample standard errors of ``f`` (used as weights when given).
    p0 : (a, b), optional
        Start of the robust fit (skips the search over b and the plain first fit; with the
        ``f_scale`` of an earlier fit).

    Returns
    -------
    dict
        ``a, b, a_err, b_err`` (NaN when not determined; the errors of the fit alone, which takes the
        samples as independent), ``n`` samples used, ``rms`` residual, ``ok`` (the samples used) and
        ``influence`` (2, n): d(a, b) / d(sample), linearised at the solution.
        When ``a`` is consistent with zero (|a| <= 3 a_err) ``b`` is not identifiable: ``b`` is NaN and ``a`` is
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
    # errors floored at a tenth of their median: a noise-free field's round-off errors (1e-17 beside
    # 1e-5) would otherwise make the weights, and the fit, degenerate
    w = 1.0 / np.fmax(sigma[ok], 0.1 * np.median(sigma[ok])) if sigma is not None else np.ones_like(y)

    def resid(p):
        return (_model(kind, p, th) - y) * w

    def jac(p):
        return _jac(kind, p, th, w)

    bounds = ([-5.0, 0.2], [5.0, 4.0])  # b in [0.2, 4]: wider than any flow here
    lo, hi = [b + 1e-9 for b in bounds[0]], [b - 1e-9 for b in bounds[1]]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        if p0 is None or not np.all(np.isfinite(p0)) or f_scale is None:
            # start from a grid over b (the cos/sin fits have local minima), a by linear least squares
            best = None
            for b0 in (0.5, 0.8, 1.0, 1.2, 1.5, 2.0, 3.0):
                basis = np.cos(b0 * th) if kind == "cos" else np.sin(b0 * th)
                den = np.sum((basis * w) ** 2)
                a0 = np.sum(basis * y * w * w) / den if den > 0 else 0.0
                cost = np.sum(resid([a0, b0]) ** 2)
                if best is None or cost < best[0]:
                    best = (cost, a0, b0)
            start = np.clip([best[1], best[2]], lo, hi)
            first = least_squares(resid, start, jac=jac, bounds=bounds, method="trf")
            start = first.x
            scale = f_scale
            if scale is None:
                r0 = first.fun
                mad = 1.4826 * np.median(np.abs(r0 - np.median(r0)))
                scale = max(_SCALE_MADS * mad, 1e-6 * max(1.0, float(np.max(np.abs(y * w)))))
        else:
            start, scale = np.clip(np.asarray(p0, float), lo, hi), f_scale
        sol = least_squares(resid, start, jac=jac, bounds=bounds, method="trf", loss="soft_l1", f_scale=scale)
    J = jac(sol.x)  # the plain Jacobian (least_squares returns the loss-scaled one)
    n, p = th.size, 2
    res = resid(sol.x)
    s2 = np.sum(res**2) / max(n - p, 1)
    if sigma is not None:
        s2 = max(s2, 1.0)  # given errors: never shrink them, inflate when the fit is poorer
    JTJ = J.T @ J
    if not np.all(np.isfinite(JTJ)) or np.linalg.cond(JTJ) > 1e10:
        err = np.array([np.inf, np.inf])  # a and b degenerate (e.g. b -> 0, a b fixed): not determined
    else:
        err = np.sqrt(np.clip(np.diag(np.linalg.inv(JTJ) * s2), 0, None))
    a, b = float(sol.x[0]), float(sol.x[1])
    # influence of each sample on (a, b), linearised at the solution: the soft-L1 loss weighs a
    # sample by psi'(r) = (1 + (r / f_scale)^2)^(-3/2) (compare/errors.py propagates it)
    dw = w * w * (1.0 + (res / scale) ** 2) ** -1.5
    Ju = _jac(kind, sol.x, th, np.ones_like(w))
    with np.errstate(invalid="ignore", over="ignore"):
        try:
            infl = np.linalg.solve(Ju.T @ (Ju * dw[:, None]), (Ju * dw[:, None]).T)
        except np.linalg.LinAlgError:
            infl = np.full((2, n), np.nan)
    out = {"a": a, "b": b, "a_err": float(err[0]), "b_err": float(err[1]), "n": int(n),
           "rms": float(np.sqrt(np.mean((_model(kind, sol.x, th) - y) ** 2))), "f_scale": float(scale),
           "p": (a, b), "ok": ok, "influence": infl}
    if not abs(a) > max(3.0 * out["a_err"], 1e-3):
        # nothing to shape: b is not identifiable; a is refitted with b = 1 (linear least squares)
        basis = (np.cos(th) if kind == "cos" else np.sin(th)) * w
        den = float(np.sum(basis**2))
        a1 = float(np.sum(basis * y * w) / den)
        r1 = basis * a1 - y * w
        s21 = np.sum(r1**2) / max(n - 1, 1)
        if sigma is not None:
            s21 = max(s21, 1.0)
        out.update(a=a1, a_err=float(np.sqrt(s21 / den)), b=np.nan, b_err=np.nan, p=(a, b),
                   rms=float(np.sqrt(np.mean((a1 * (basis / w) - y) ** 2))),
                   influence=np.stack([basis * w / den, np.full(n, np.nan)]))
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
        ``xi`` (R), ``xi_err`` (R, standard error), ``xi_ci`` (low, high) in R (95 %, symmetric in
        log xi), ``C``, ``C_err``, ``n``; NaN when fewer than
        ``min_points`` values, when ``C`` is consistent with zero (nothing decays), or when the
        fit does not converge.
    """
    r = np.asarray(r_over_R, float)
    y = np.asarray(y, float)
    ok = np.isfinite(r) & np.isfinite(y)
    if y_err is not None:
        e = np.asarray(y_err, float)
        ok &= np.isfinite(e) & (e > 0)
    nan = {"xi": np.nan, "xi_err": np.nan, "xi_ci": (np.nan, np.nan), "C": np.nan, "C_err": np.nan,
           "n": int(ok.sum())}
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
    C0 = float(np.clip(C0, -99.0, 99.0)) if np.isfinite(C0) else 0.0
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sol = least_squares(resid, [C0, xi0], bounds=([-100.0, 0.01], [100.0, 100.0]), method="trf")
    if not sol.success:
        return nan
    n = x.size
    s2 = np.sum(sol.fun**2) / max(n - 2, 1)
    if y_err is not None:
        s2 = max(s2, 1.0)
    cov = np.linalg.pinv(sol.jac.T @ sol.jac) * s2
    err = np.sqrt(np.clip(np.diag(cov), 0, None))
    C, xi = float(sol.x[0]), float(sol.x[1])
    # influence of each y on (C, xi), linearised at the solution (compare/errors.py propagates it)
    J = np.stack([np.exp(-x / xi), C * x / xi**2 * np.exp(-x / xi)], axis=1)
    with np.errstate(invalid="ignore", over="ignore"):
        infl = np.linalg.pinv((J * (w * w)[:, None]).T @ J) @ (J * (w * w)[:, None]).T
    out = {"xi": xi, "xi_err": float(err[1]), "C": C, "C_err": float(err[0]), "C_err_fit": float(err[0]),
           "n": int(n), "ok": ok,
           "influence": infl, "step": float(np.min(np.diff(np.unique(x)))) if x.size > 1 else 0.0}
    return _decay_verdict(out, z=_Z95)


def _decay_verdict(out, *, z):
    """The 95 % interval of a decay fit (symmetric in log xi), NaN when no decay is measured."""
    C, xi, xi_err = out["C"], out["xi"], out["xi_err"]
    # "is there a decay" also asks the fit's own residuals: they see points the model misses
    C_err = max(out["C_err"], out.get("C_err_fit", 0.0))
    # a decay length is positive: the interval is symmetric in log(xi) (equal to the Wald one when narrow)
    f = np.exp(z * xi_err / xi) if np.isfinite(xi_err) else np.nan
    out["xi_ci"] = (xi / f, xi * f)
    # no decay measured: an amplitude consistent with zero, or a length at a bound or shorter than
    # the spacing of the radii (then it only describes the first point)
    # (an amplitude below 1e-3 is the bilinear and difference error of clean fields, compare_analytic.md)
    if not abs(C) > 2.0 * C_err or abs(C) < 1e-3 or xi >= 99.0 or xi < max(0.02, 0.5 * out["step"]):
        out["xi"], out["xi_ci"] = np.nan, (np.nan, np.nan)
    return out


def _fit_radii(A_x, A_z, err_x, err_z, x_rel, z_rel, radii, *, min_points, min_coverage):
    """The four parameters and their fit errors at each radius (m); errors of A optional (None).

    Also returns, per radius, ``(theta, fit_r, fit_theta)`` for the propagation of errors.
    """
    names = ("a_r", "b_r", "a_theta", "b_theta")
    vals = {k: np.full(len(radii), np.nan) for k in names + tuple(k + "_err" for k in names)}
    n_used = {"n_r": np.zeros(len(radii), int), "n_theta": np.zeros(len(radii), int)}
    fits = []
    for k, r in enumerate(radii):
        th, A_r, A_t = polar_components(A_x, A_z, x_rel, z_rel, r=r)
        s_r = s_t = None
        if err_x is not None:
            _, xr_, xt_ = polar_components(err_x, np.zeros_like(err_z), x_rel, z_rel, r=r)
            _, zr_, zt_ = polar_components(np.zeros_like(err_x), err_z, x_rel, z_rel, r=r)
            # independent component errors projected on r_hat and theta_hat
            s_r = np.sqrt(xr_**2 + zr_**2)
            s_t = np.sqrt(xt_**2 + zt_**2)
            if not np.isfinite(s_r).any() or np.nanmax(s_r) <= 0:
                s_r = s_t = None
        fit_r = fit_profile(th, np.cos(th) - A_r, kind="cos", min_points=min_points, min_coverage=min_coverage,
                            sigma=s_r)
        fit_t = fit_profile(th, A_t + np.sin(th), kind="sin", min_points=min_points, min_coverage=min_coverage,
                            sigma=s_t)
        fits.append((th, fit_r, fit_t))
        for pre, fit in (("_r", fit_r), ("_theta", fit_t)):
            vals["a" + pre][k] = fit["a"]
            vals["b" + pre][k] = fit["b"]
            vals["a" + pre + "_err"][k] = fit["a_err"]
            vals["b" + pre + "_err"][k] = fit["b_err"]
        n_used["n_r"][k] = fit_r["n"]
        n_used["n_theta"][k] = fit_t["n"]
    return vals, n_used, fits


def _fit_series(fits, radii, shares, meas_var, grid):
    """Each frame's share of the noise of every fit parameter (nt, 4, nr) and the floor variances (4, nr).

    A parameter is ``influence . samples`` to first order, and a sample is a bilinear mix of nodes
    projected on r_hat or theta_hat, so the frames' shares of ``A`` (compare/errors.py) map to the
    parameters through the same weights; so do the per-node measurement variances (the floor).
    """
    nt = shares[0].shape[0]
    series = np.full((nt, 4, len(radii)), np.nan)
    floor = np.zeros((4, len(radii)))
    flat = [sh.reshape(nt, -1) for sh in shares]
    valid = (np.isfinite(shares[0][0]) & np.isfinite(shares[1][0]))  # as A (frame_shares: NaN elsewhere)
    for k, (r, (th, fit_r, fit_t)) in enumerate(zip(radii, fits)):
        idx, w = cubic_weights(grid, r * np.sin(th), r * np.cos(th), valid)
        sx, sz = sample_shares(flat[0], idx, w), sample_shares(flat[1], idx, w)
        s, c = np.sin(th), np.cos(th)
        # d f_r = -(sin dA_x + cos dA_z), d f_theta = cos dA_x - sin dA_z (per sample)
        for j, fit, (px, pz) in ((0, fit_r, (-s, -c)), (2, fit_t, (c, -s))):
            if "influence" not in fit:
                continue
            ok = fit["ok"]
            dy = px[ok] * sx[:, ok] + pz[ok] * sz[:, ok]
            series[:, j:j + 2, k] = dy @ fit["influence"].T
            if meas_var is not None:
                for q in range(2):
                    coef = fit["influence"][q]
                    gx = np.zeros(flat[0].shape[1])
                    gz = np.zeros_like(gx)
                    np.add.at(gx, idx[ok], (coef * px[ok])[:, None] * w[ok])
                    np.add.at(gz, idx[ok], (coef * pz[ok])[:, None] * w[ok])
                    floor[j + q, k] = float(floor_variance(gx, meas_var[0]) + floor_variance(gz, meas_var[1]))
    return series, floor


def _covariance_with_floor(S, floor, tau, n):
    """Covariance of the sums of the series ``S`` (nt, q), its diagonal raised to ``floor`` (q) keeping
    the correlations."""
    good = np.isfinite(S).all(axis=0)
    q = S.shape[1]
    cov = np.full((q, q), np.nan)
    if good.any():
        c = sum_covariance(S[:, good], tau=tau, n=n)
        sd = np.sqrt(np.diag(c))
        new = np.sqrt(np.fmax(np.diag(c), floor[good]))
        with np.errstate(invalid="ignore", divide="ignore"):
            corr = np.where(np.outer(sd, sd) > 0, c / np.outer(sd, sd), 0.0)
        np.fill_diagonal(corr, 1.0)
        cov[np.ix_(good, good)] = corr * np.outer(new, new)
    return cov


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
        (dimensionless), ``n_r``, ``n_theta`` samples used; on ``(r, r_)``: ``*_cov`` (their
        covariance between radii); on ``(r, theta)``: ``f_r``, ``f_theta`` data for plots;
        attributes ``xi_ar_over_R``, ``xi_br_over_R`` with ``*_err`` and ``*_ci_low/high`` (95 %,
        units of R), ``noise_tau_frames`` and ``noise_dof``.  The errors are those of the fits'
        frames (compare/errors.py): each frame's share of ``A`` carried through the linearised
        fits, with the integrated autocorrelation time of those shares; without frames, the
        fits' own.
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
    ex = steady["A_x_err"].values if have_err else None
    ez = steady["A_z_err"].values if have_err else None
    kw = {"min_points": min_points, "min_coverage": min_coverage}
    vals, n_used, fits = _fit_radii(A_x, A_z, ex, ez, x_rel, z_rel, rr * R, **kw)
    names = ("a_r", "b_r", "a_theta", "b_theta")
    covs = {p: np.diag(vals[p + "_err"] ** 2) for p in names}
    tau, nt = np.nan, 0
    if "Ap_x" in steady and steady.sizes.get("time", 0) >= 4:
        nt = steady.sizes["time"]
        cnt, valid = steady["n_frames"].values, np.isfinite(A_x) & np.isfinite(A_z)
        shares = [frame_shares(steady[c].values, cnt, valid) for c in ("Ap_x", "Ap_z")]
        meas = None
        if "A_x_err_meas" in steady and np.isfinite(steady["A_x_err_meas"].values).any():
            meas = [np.nan_to_num(steady[c].values.ravel() ** 2) for c in ("A_x_err_meas", "A_z_err_meas")]
        grid = Grid(float(x_rel[0]), float(z_rel[0]), float(x_rel[1] - x_rel[0]), len(x_rel), len(z_rel))
        series, floor = _fit_series(fits, rr * R, shares, meas, grid)
        flat = series.reshape(nt, -1)
        lattice = steady["frame_index"].values if "frame_index" in steady else np.arange(nt)
        # the fits' own time correlation (pooled over all of them): large-scale patterns of the
        # fluctuations need not decorrelate as fast as single nodes
        tau = integrated_time(flat[:, np.isfinite(flat).all(axis=0)], lattice)
        for j, p in enumerate(names):
            covs[p] = _covariance_with_floor(series[:, j], floor[j], tau, nt)
            vals[p + "_err"] = np.sqrt(np.diag(covs[p]))
    dof = nt / tau - 1.0 if np.isfinite(tau) else np.nan
    zq = t_quantile(dof)
    decays = {}
    for key, p, sign in (("ar", "a_r", -1.0), ("br", "b_r", 1.0)):
        d = decay_length(rr, sign * (vals[p] - 1.0), vals[p + "_err"])
        if "influence" in d and np.isfinite(tau):
            ok = d["ok"]
            G = d["influence"]  # (C, xi) from the y at the radii used, whose covariance is that of p
            c = G @ np.nan_to_num(covs[p][np.ix_(ok, ok)]) @ G.T
            d["C_err"], d["xi_err"] = (float(np.sqrt(max(c[i, i], 0.0))) for i in range(2))
            d = _decay_verdict(d, z=zq)
        decays[key] = d
    dar, dbr = decays["ar"], decays["br"]
    n_theta_plot = 61
    theta_plot = np.linspace(-np.pi / 2, np.pi / 2, n_theta_plot)
    fr_plot = np.full((rr.size, n_theta_plot), np.nan)
    ft_plot = np.full((rr.size, n_theta_plot), np.nan)
    for k, q in enumerate(rr):
        thp, A_rp, A_tp = polar_components(A_x, A_z, x_rel, z_rel, r=q * R, n_theta=n_theta_plot)
        fr_plot[k] = np.cos(thp) - A_rp
        ft_plot[k] = A_tp + np.sin(thp)
    units = {"units": "1"}
    ds = xr.Dataset(
        {**{k: ("r", v, dict(units, long_name=k.replace("_err", " standard error"))) for k, v in vals.items()},
         **{p + "_cov": (("r", "r_"), covs[p], dict(units, long_name=f"covariance of {p} between radii"))
            for p in names}},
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
        "xi_ar_err": dar["xi_err"], "xi_br_err": dbr["xi_err"],
        "C_ar": dar["C"], "C_br": dbr["C"], "noise_tau_frames": tau, "noise_dof": dof, "n_frames": nt,
    })
    return ds
