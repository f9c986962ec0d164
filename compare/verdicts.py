"""Verdicts of a comparison as one family of tests (docs/physics.md §5).

Every judged difference gets a p-value against "no difference" from the uncertainties of
compare/errors.py: a scalar (t test, a decay length on log scale), a parameter curve over the radii
(the sum of squared standardised differences against its distribution under the measured
correlation between radii), the steady field ``A`` (the sum of squared differences against its
distribution under the measured spatial correlation).  Holm's step-down procedure then controls the
family-wise error over everything a report judges: "differ" means the whole report would say
"differ" somewhere by chance in at most ``alpha`` of comparisons of equal flows.  Each verdict
carries its effect size and the smallest difference this data could have detected with 80 % power
at the family's strictest level ``alpha / m``.
"""

from __future__ import annotations

import numpy as np
from scipy import stats

__all__ = ["scalar_test", "curve_test", "field_test", "holm", "POWER"]

POWER = 0.8


def _welch_dof(va, dofa, vb, dofb):
    """Welch–Satterthwaite degrees of freedom of a sum of two variances (inf when unknown)."""
    da = dofa if np.isfinite(dofa) and dofa > 0 else np.inf
    db = dofb if np.isfinite(dofb) and dofb > 0 else np.inf
    den = (va**2 / da if va > 0 else 0.0) + (vb**2 / db if vb > 0 else 0.0)
    return float((va + vb) ** 2 / den) if den > 0 else np.inf


def scalar_test(a, sa, dofa, b, sb, dofb, *, alpha_level, log=False) -> dict:
    """Two-sided t test of ``b - a`` with standard errors ``sa``, ``sb`` (on ``log`` scale for lengths).

    Returns ``p``, ``sigma`` (of the difference), ``dof``, ``effect`` (the difference, or the ratio
    ``b / a - 1`` for ``log``) and ``mdd``: the smallest difference (in the quantity's unit, from
    ``a``) detected with 80 % power at ``alpha_level``.
    """
    if log:
        if not (a > 0 and b > 0):
            return {"p": None}
        d, sa, sb = np.log(b / a), sa / a, sb / b
    else:
        d = b - a
    va, vb = sa**2, sb**2
    sig = float(np.sqrt(va + vb))
    if not sig > 0:
        return {"p": None}
    dof = _welch_dof(va, dofa, vb, dofb)
    t = stats.t if np.isfinite(dof) else None
    p = float(2 * (t.sf(abs(d) / sig, dof) if t else stats.norm.sf(abs(d) / sig)))
    qa = t.isf(alpha_level / 2, dof) if t else stats.norm.isf(alpha_level / 2)
    qb = t.ppf(POWER, dof) if t else stats.norm.ppf(POWER)
    mdd = (qa + qb) * sig
    return {"p": p, "sigma": sig, "dof": dof, "effect": float(np.expm1(d) if log else d),
            "mdd": float(a * np.expm1(mdd) if log else mdd)}


def _trace_sq(R, neff):
    """``tr(R^2)`` of a correlation matrix, less the excess its estimate from ``neff`` frames carries.

    A sample correlation ``r`` of ``neff`` frames has ``Var r = (1 - rho^2)^2 / neff`` and
    ``E[r] = rho - rho (1 - rho^2) / (2 neff)`` to first order, so ``E[r^2] = rho^2 + (1 - rho^2)(1 -
    2 rho^2) / neff``: each off-diagonal square is lowered by that excess at ``r`` (the former
    ``K^2 / neff`` took every pair as uncorrelated, 13 % low for 12 radii correlated 0.85 apart and
    20 frames; this is within 2 %, tests/compare/test_verdicts.py).
    """
    K = R.shape[0]
    R2 = R * R
    tr2 = float(np.sum(R2))
    if np.isfinite(neff) and neff > 1:
        r2 = np.clip(R2[~np.eye(K, dtype=bool)], 0.0, 1.0)
        tr2 -= float(np.sum((1.0 - r2) * (1.0 - 2.0 * r2))) / neff
    return min(max(tr2, float(K)), float(K * K))


def curve_test(a, cov_a, neff_a, b, cov_b, neff_b, *, alpha_level) -> dict:
    """Test two parameter curves over the radii: ``T = sum (d_k / sigma_k)^2`` against ``s chi2(nu)``.

    ``s`` and ``nu`` match the mean ``K`` and variance ``2 tr(R^2)`` of ``T`` under the correlation
    ``R`` between radii (adjacent radii share nodes, so they are far from independent); the noise of
    the variances themselves enters through an F distribution with the frames' degrees of freedom.
    Returns ``T``, ``K``, ``nu``, ``p``, ``rms_diff``, ``max_abs_diff``, ``effect`` (rms of
    ``d / sigma``) and ``mdd``: the smallest uniform shift of the curve detected with 80 % power.
    """
    d = np.asarray(b, float) - np.asarray(a, float)
    C = np.asarray(cov_a, float) + np.asarray(cov_b, float)
    ok = np.isfinite(d) & np.isfinite(np.diag(C)) & (np.diag(C) > 0)
    ok &= np.isfinite(np.where(ok[:, None] & ok[None, :], C, 0.0)).all(axis=0)
    if not ok.any():
        return {"p": None, "K": 0}
    d, C = d[ok], C[np.ix_(ok, ok)]
    v = np.diag(C)
    R = C / np.sqrt(np.outer(v, v))
    K = d.size
    neff = np.nanmin([neff_a, neff_b]) if np.isfinite([neff_a, neff_b]).any() else np.inf
    tr2 = _trace_sq(R, neff)
    s, nu = tr2 / K, K * K / tr2
    T = float(np.sum(d * d / v))
    dof = max(neff - 1, 1.0) if np.isfinite(neff) else np.inf
    p = float(stats.f.sf(T / K, nu, dof) if np.isfinite(dof) else stats.chi2.sf(T / s, nu))
    # smallest uniform shift delta with power 0.8: T ~ normal(K + delta^2 sum 1/v, 2 tr2 + 4 delta^2 u'Ru)
    crit = K * stats.f.isf(alpha_level, nu, dof) if np.isfinite(dof) else s * stats.chi2.isf(alpha_level, nu)
    u = 1 / np.sqrt(v)
    suv, uRu = float(np.sum(1 / v)), float(u @ R @ u)

    def power(delta):
        return stats.norm.sf((crit - K - delta**2 * suv) / np.sqrt(2 * tr2 + 4 * delta**2 * uRu))

    lo, hi = 0.0, 10.0 * np.sqrt(crit / suv) + 1e-12
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if power(mid) < POWER else (lo, mid)
    return {"T": T, "K": int(K), "nu": float(nu), "p": p, "rms_diff": float(np.sqrt(np.mean(d * d))),
            "max_abs_diff": float(np.max(np.abs(d))), "effect": float(np.sqrt(T / K)), "mdd": float(hi)}


def field_test(T, n_nodes, s, nu, mean, *, alpha_level) -> dict:
    """Test ``T = sum |dA|^2`` over ``n_nodes`` against ``s chi2(nu)`` (compare.errors.quadratic_null).

    Returns ``p``, ``rms`` (of ``|dA|``), ``noise_rms`` (expected from noise) and ``mdd``: the
    smallest rms ``|dA|`` detected with 80 % power (a difference spread evenly over the nodes).
    """
    if not (np.isfinite(s) and np.isfinite(nu) and n_nodes > 0):
        return {"p": None}
    p = float(stats.chi2.sf(T / s, nu))
    crit = s * stats.chi2.isf(alpha_level, nu)
    sd0 = s * np.sqrt(2 * nu)
    mdd = np.sqrt(max(crit + stats.norm.ppf(POWER) * sd0 - mean, 0.0) / n_nodes)
    return {"p": p, "rms": float(np.sqrt(T / n_nodes)), "noise_rms": float(np.sqrt(mean / n_nodes)),
            "mdd": float(mdd), "nu": float(nu)}


def holm(pvals, alpha: float = 0.05):
    """Holm's step-down adjusted p-values (same order as ``pvals``) and which are rejected at ``alpha``."""
    p = np.asarray(pvals, float)
    m = p.size
    order = np.argsort(p)
    adj = np.empty(m)
    run = 0.0
    for k, i in enumerate(order):
        run = max(run, min(1.0, (m - k) * p[i]))
        adj[i] = run
    return adj, adj <= alpha
