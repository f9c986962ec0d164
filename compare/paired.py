"""Errors of a paired comparison: two fields of one realisation (PIV of a rendered DEM run and that run's
own coarse-graining), whose common fluctuations cancel in their difference (docs/physics.md §5).

compare's standard errors (compare/errors.py) are those of each field's steady field ``A`` as an estimate
of the flow's: they hold the grains' own fluctuations ``A'``.  Two fields that see the same grains share
those fluctuations, so the error of their difference is that of the per-frame difference alone:
``q_a - q_b = g . mean_t (A_a(t) - A_b(t))`` to first order, whose noise is the frame-to-frame scatter of
the difference, summed with its own autocorrelation time (compare.errors.sum_covariance), with the
measured field's per-vector uncertainties as a floor -- propagated with the spatial correlation its
producer states (``u_err_correlation``: neighbouring PIV vectors share pixels), not as independent nodes.
"""

from __future__ import annotations

import json

import numpy as np

from compare.decompose import _fit_radii, _fit_series, decay_length
from compare.errors import bilinear_weights, frame_shares, integrated_time, sum_covariance, sum_variance
from compare.field import Grid

__all__ = ["error_kernel", "correlated_floor", "paired_errors", "is_measured", "paired_reference",
           "paired_verdicts"]

PARAMETERS = ("a_r", "b_r", "a_theta", "b_theta")


def error_kernel(ds):
    """The spatial correlation of a field's per-vector errors between lattice nodes ((2h+1, 2h+1), 1 at
    lag 0) from its attribute ``u_err_correlation`` (JSON), or None (independent nodes)."""
    raw = ds.attrs.get("u_err_correlation")
    if raw is None:
        return None
    k = np.asarray(json.loads(raw) if isinstance(raw, str) else raw, float)
    if k.ndim != 2 or k.shape[0] != k.shape[1] or k.shape[0] % 2 != 1:
        raise ValueError(f"u_err_correlation has shape {k.shape}: it must be a square kernel of odd side "
                         "(lags -h..h nodes), 1 at its centre.")
    return k


def correlated_floor(G, sd, shape, kernel=None):
    """Covariance (q, q) of the functionals ``G`` (q, nodes) of a field whose node errors have the standard
    deviations ``sd`` (nodes) and the lattice correlation ``kernel`` (None: independent nodes)."""
    from scipy import ndimage

    H = np.nan_to_num(np.asarray(G, float)) * np.nan_to_num(np.asarray(sd, float).ravel())[None]
    if kernel is None:
        return H @ H.T
    K = np.stack([ndimage.correlate(h.reshape(shape), kernel, mode="constant").ravel() for h in H])
    return H @ K.T


def _functionals(fits, radii, grid):
    """(G_x, G_z): rows (parameter, radius) in PARAMETERS x radii order, the linearised fits as linear
    functionals of the box's A_x and A_z nodes (NaN rows where a fit has no influence)."""
    nn = grid.nx * grid.nz
    Gx = np.full((4, len(radii), nn), np.nan)
    Gz = np.full_like(Gx, np.nan)
    for k, (r, (th, fit_r, fit_t)) in enumerate(zip(radii, fits)):
        idx, w = bilinear_weights(grid, r * np.sin(th), r * np.cos(th))
        s, c = np.sin(th), np.cos(th)
        for j, fit, (px, pz) in ((0, fit_r, (-s, -c)), (2, fit_t, (c, -s))):
            if "influence" not in fit:
                continue
            ok = fit["ok"]
            for q in range(2):
                coef = fit["influence"][q]
                if not np.all(np.isfinite(coef)):
                    continue
                gx, gz = np.zeros(nn), np.zeros(nn)
                np.add.at(gx, idx[ok], (coef * px[ok])[:, None] * w[ok])
                np.add.at(gz, idx[ok], (coef * pz[ok])[:, None] * w[ok])
                Gx[j + q, k], Gz[j + q, k] = gx, gz
    return Gx.reshape(4 * len(radii), nn), Gz.reshape(4 * len(radii), nn)


def _with_floor(c, floor):
    """``c`` with its diagonal raised to ``floor``, keeping its correlations."""
    sd = np.sqrt(np.clip(np.diag(c), 0, None))
    new = np.sqrt(np.fmax(np.diag(c), np.diag(floor)))
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = np.where(np.outer(sd, sd) > 0, c / np.outer(sd, sd), 0.0)
    np.fill_diagonal(corr, 1.0)
    return corr * np.outer(new, new)


def paired_errors(a, b, *, kernel=None, min_points: int = 8, min_coverage: float = 0.6) -> dict:
    """Standard errors of ``q_a - q_b`` for two analyses of one realisation, fitted on the same radii.

    Parameters
    ----------
    a, b : compare.metrics.Analysis
        The measured field (PIV; its per-vector uncertainties give the floor) and the reference of the
        same grains (DEM), both reduced on the same box lattice and the same frames (e.g. ``b`` made
        from the frames ``a.steady`` selected).
    kernel : array, optional
        Spatial correlation of ``a``'s node errors; default its attribute ``u_err_correlation``.

    Returns
    -------
    dict
        ``A_x``, ``A_z`` (nz, nx): the errors of ``A_a - A_b`` per node; ``a_r`` ... ``b_theta`` (radii):
        those of the parameters, and ``<p>_cov`` their covariance between radii; ``xi_ar``, ``xi_br``
        (R): those of the decay lengths of ``a`` (fitted with ``a``'s errors, ``b``'s curves alike);
        ``tau_frames``, ``dof``: the difference's integrated autocorrelation time and its degrees of freedom;
        ``shares`` (time, 2, nz, nx): the difference's frame shares of ``A_x``, ``A_z``.
    """
    sa, sb = a.steady, b.steady
    if sa["A_x"].shape != sb["A_x"].shape or sa.sizes["time"] != sb.sizes["time"] or not np.allclose(
            sa["time"].values, sb["time"].values):
        raise ValueError(f"{a.label} and {b.label}: a paired comparison needs the same box lattice and the same "
                         "frames; reduce the reference on the frames the measured field selected.")
    kernel = error_kernel(a.field) if kernel is None else np.asarray(kernel, float)
    nt = sa.sizes["time"]
    R = float(sa.attrs["intruder_radius"])
    rr = a.decomposition["r_over_R"].values
    valid = np.isfinite(sa["A_x"].values) & np.isfinite(sb["A_x"].values)
    cnt = np.minimum(sa["n_frames"].values, sb["n_frames"].values)
    shares = [frame_shares(sa[c].values - sb[c].values, cnt, valid) for c in ("Ap_x", "Ap_z")]
    lattice = sa["frame_index"].values if "frame_index" in sa else np.arange(nt)
    flat = np.concatenate([s.reshape(nt, -1) for s in shares], axis=1)
    tau_A = integrated_time(flat[:, np.isfinite(flat).all(axis=0)], lattice)
    out = {"shares": np.stack(shares, axis=1)}
    meas = [np.nan_to_num(sa[c].values) for c in ("A_x_err_meas", "A_z_err_meas")]
    for c, sh, m in zip(("A_x", "A_z"), shares, meas):
        out[c] = np.where(valid, np.sqrt(np.fmax(sum_variance(sh, tau=tau_A), m**2)), np.nan)
    x_rel, z_rel = sa["x_rel"].values, sa["z_rel"].values
    grid = Grid(float(x_rel[0]), float(z_rel[0]), float(x_rel[1] - x_rel[0]), len(x_rel), len(z_rel))
    _, _, fits = _fit_radii(sa["A_x"].values, sa["A_z"].values, sa["A_x_err"].values, sa["A_z_err"].values, x_rel,
                            z_rel, rr * R, min_points=min_points, min_coverage=min_coverage)
    series, _ = _fit_series(fits, rr * R, shares, None, grid)
    fl = series.reshape(nt, -1)
    good = np.isfinite(fl).all(axis=0)
    tau = integrated_time(fl[:, good], lattice) if good.any() else np.nan
    cov = np.full((fl.shape[1],) * 2, np.nan)
    if good.any():
        cov[np.ix_(good, good)] = sum_covariance(fl[:, good], tau=tau, n=nt)
    Gx, Gz = _functionals(fits, rr * R, grid)
    floor = correlated_floor(Gx, meas[0], grid.shape, kernel) + correlated_floor(Gz, meas[1], grid.shape, kernel)
    ok = good & np.isfinite(Gx).all(axis=1)
    full = np.full_like(cov, np.nan)
    full[np.ix_(ok, ok)] = _with_floor(cov[np.ix_(ok, ok)], floor[np.ix_(ok, ok)])
    nr = rr.size
    for j, p in enumerate(PARAMETERS):
        blk = slice(j * nr, (j + 1) * nr)
        out[p + "_cov"] = full[blk, blk]
        out[p] = np.sqrt(np.diag(full[blk, blk]))
    dec = a.decomposition
    for key, p, sign in (("xi_ar", "a_r", -1.0), ("xi_br", "b_r", 1.0)):
        d = decay_length(rr, sign * (dec[p].values - 1.0), dec[p + "_err"].values)
        out[key] = np.nan
        if "influence" in d:
            use = d["ok"]
            g = d["influence"][1]
            c = out[p + "_cov"][np.ix_(use, use)]
            if np.isfinite(c).all():
                out[key] = float(np.sqrt(max(g @ c @ g, 0.0)))
    out["tau_frames"], out["dof"] = tau, (nt / tau - 1.0 if np.isfinite(tau) else np.nan)
    return out


def is_measured(ds) -> bool:
    """Whether a FlowField is the measured side of a pair: it states per-vector uncertainties and is not a
    simulation's coarse-graining (``source`` other than "dem")."""
    return "u_x_err" in ds and ds.attrs.get("source") != "dem"


def paired_reference(measured, reference):
    """``reference`` on ``measured``'s times and nodes, NaN (flag OUTSIDE) wherever ``measured`` has no
    vector, so both means average the same frames at each node (the pairing paired_errors needs).

    Raises ``ValueError`` when the two do not share their times or grid.
    """
    from compare.field import Flag, check_same_grid

    check_same_grid(measured, reference, names=("measured", "reference"))
    t = measured["time"].values
    missing = ~np.isin(np.round(t, 9), np.round(reference["time"].values, 9))
    if missing.any():
        raise ValueError(f"a paired comparison needs the reference at the measured field's times: "
                         f"{int(missing.sum())} of its {t.size} times (first {t[missing][0]:.6g} s) are not in the "
                         "reference; coarse-grain the DEM run at the PIV's mid-pair times (like=the PIV field).")
    ref = reference.sel(time=t, method="nearest").copy(deep=True)
    gap = ~(np.isfinite(measured["u_x"].values) & np.isfinite(measured["u_z"].values))
    for c in ("u_x", "u_z", "u_x_err", "u_z_err"):
        if c in ref:
            ref[c].values[gap] = np.nan
    ref["flag"].values[gap & (ref["flag"].values < Flag.MASKED)] = Flag.OUTSIDE
    if "valid" in ref:
        ref["valid"].values[:] = ref["flag"].values == Flag.OK
    return ref


def _paired_rows(comp, label, a, b, pe, a_is_reference, level):
    """The tests of ``label`` against the reference that the pair's errors can judge, made again with them:
    {(kind, key): new row fields}."""
    from compare.errors import quadratic_null
    from compare.verdicts import curve_test, field_test, scalar_test

    sign = -1.0 if a_is_reference else 1.0  # the comparison's differences are label - reference
    dof = float(pe["dof"]) if np.isfinite(pe["dof"]) else np.inf
    out = {}
    for p in PARAMETERS:
        va, vb = a.decomposition[p].values, b.decomposition[p].values
        lo, hi = (va, vb) if a_is_reference else (vb, va)
        r = curve_test(lo, pe[p + "_cov"], dof + 1, hi, np.zeros_like(pe[p + "_cov"]), np.inf, alpha_level=level)
        if r["p"] is not None:
            out["curve", p] = {"chi2": r["T"], "dof": r["K"], "nu": r["nu"], "p": r["p"], "rms_diff": r["rms_diff"],
                               "max_abs_diff": r["max_abs_diff"], "effect": r["effect"], "mdd": r["mdd"]}
    for key, pre in (("xi_ar_over_R", "xi_ar"), ("xi_br_over_R", "xi_br")):
        xa, xb = a.summary.get(key), b.summary.get(key)
        if xa is None or xb is None or not np.isfinite(pe[pre]):
            continue
        lo, hi = (xa, xb) if a_is_reference else (xb, xa)
        r = scalar_test(lo, pe[pre] * lo / xa, dof, hi, 0.0, np.inf, alpha_level=level, log=True)
        if r["p"] is not None:
            out["scalar", key] = {k: r[k] for k in ("p", "sigma", "effect", "mdd")}
    sa, sb = a.steady, b.steady
    dxx, dzz = sign * (sa["A_x"].values - sb["A_x"].values), sign * (sa["A_z"].values - sb["A_z"].values)
    var = np.stack([pe["A_x"] ** 2, pe["A_z"] ** 2])
    ok = np.isfinite(dxx) & np.isfinite(dzz) & np.isfinite(var).all(axis=0)
    if ok.any():
        sc, nu, mean = quadratic_null([pe["shares"]], [var], ok)
        r = field_test(float(np.sum(dxx[ok] ** 2 + dzz[ok] ** 2)), int(ok.sum()), sc, nu, mean, alpha_level=level)
        if r["p"] is not None:
            out["field", "A"] = {**r, "n_nodes": int(ok.sum())}
    return out


def paired_verdicts(comp, label, a, b, pe, *, a_is_reference: bool, alpha: float = 0.05) -> dict:
    """``comp`` (compare.metrics.compare) with the tests of ``label`` against the reference judged with the
    errors of the pair (:func:`paired_errors` ``pe`` of the measured analysis ``a`` and the reference
    ``b`` reduced on its frames and gaps): the four curves, the decay lengths and ``A``.  Their common
    fluctuations cancel, so these tests see the measurement's error alone where compare's treat the two
    as independent (conservative: p near 1).  Holm's procedure is then run again over the whole family;
    the other tests keep their p-values.  Returns a new dict; each re-judged row carries ``paired: True``.
    """
    import copy

    from compare.metrics import AGREE, DIFFER
    from compare.verdicts import holm

    comp = copy.deepcopy({k: v for k, v in comp.items() if k != "curves"}) | {"curves": comp.get("curves")}
    fam = comp["family"]
    level = fam["alpha"] / max(fam["n_tests"], 1)
    new = _paired_rows(comp, label, a, b, pe, a_is_reference, level)
    rows = []  # (row, quantity) of every judged test, in the family's order
    for key, lst in comp["scalars"].items():
        rows += [(r, key) for r in lst if "p_holm" in r]
    for p, lst in comp["curve_verdicts"].items():
        rows += [(r, p) for r in lst if "p_holm" in r]
    rows += [(r, "A") for r in comp["A_rms_difference"] if "p_holm" in r]
    for r, q in rows:
        kind = "curve" if q in PARAMETERS else "field" if q == "A" else "scalar"
        if r["label"] == label and (kind, q) in new:
            r.update(new[kind, q], paired=True)
    if not rows:
        return comp
    adj, rej = holm([r["p"] for r, _ in rows], alpha)
    tests = []
    for (r, q), pa, rj in zip(rows, adj, rej):
        r["p_holm"], r["verdict"] = float(pa), DIFFER if rj else AGREE
        tests.append({"label": r["label"], "quantity": q, "p": r["p"], "p_holm": float(pa), "verdict": r["verdict"],
                      "effect": r.get("effect", r.get("rms")), "smallest_detectable": r.get("mdd"),
                      "paired": bool(r.get("paired", False))})
    fam.update(tests=tests, verdict={lab: DIFFER if any(t["verdict"] == DIFFER for t in tests if t["label"] == lab)
                                     else AGREE for lab in fam["verdict"]})
    fam.setdefault("paired", []).append(label)
    return comp
