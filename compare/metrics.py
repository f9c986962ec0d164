"""Reduce FlowFields to the paper's numbers and compare them, with a verdict per quantity.

:func:`analyse` runs one FlowField through steady state, kinematics and decomposition and
collects the scalar checklist (the ``summary.json`` keys).  :func:`compare` puts any number of
analyses side by side: parameter curves against r/R with their differences and uncertainties,
the RMS difference of ``A`` over the box, decay lengths, penetration depths and inertial
numbers, each with a verdict ("agree within uncertainty", "differ", or "not judged" when an
uncertainty is missing) rather than a bare number.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np
import xarray as xr

from compare.decompose import decompose
from compare.field import FlowFieldError, check_same_grid
from compare.kinematics import inertial_number, kinematics
from compare.steady import steady_state

__all__ = ["SUMMARY_KEYS", "PARAMETERS", "Analysis", "analyse", "compare", "penetration_depth",
           "AGREE", "DIFFER", "NOT_JUDGED", "UNJUDGED"]

log = logging.getLogger(__name__)

#: The keys of ``summary.json`` (an interface: scripts read them).
SUMMARY_KEYS = (
    "A_prime_rms_beneath", "A_prime_rms_max", "correlation_time_s", "divergence_rms_over_shear_rms",
    "max_shear_rate_over_v", "inertial_number", "xi_ar_over_R", "xi_br_over_R", "penetration_depth_m",
)
SUMMARY_UNITS = {
    "A_prime_rms_beneath": "1", "A_prime_rms_max": "1", "correlation_time_s": "s",
    "divergence_rms_over_shear_rms": "1", "max_shear_rate_over_v": "m-1", "inertial_number": "1",
    "xi_ar_over_R": "R", "xi_br_over_R": "R", "penetration_depth_m": "m",
}
PARAMETERS = ("a_r", "b_r", "a_theta", "b_theta")
AGREE, DIFFER, NOT_JUDGED = "agree within uncertainty", "differ", "not judged (no uncertainty)"
#: Reported with an interval but not judged between single runs, and why (docs/physics.md §5, "Verdicts");
#: between ensembles of two runs or more their errors are the spread between runs, and they are judged.
UNJUDGED = {
    "A_prime_rms_max": "not judged (an extreme value: the maximum over thousands of nodes of a field that is "
                       "mostly noise has a spread no bootstrap over a few tens of frames can give; its interval "
                       "is conservative)",
}
DEFAULT_GRAIN_MASS = 1e-4  # kg, the paper's 0.1 g grain


@dataclass
class Analysis:
    """One FlowField reduced: its steady state, kinematics, decomposition and checklist.

    ``errors`` maps a summary key to ``{"se", "dof", "log"}``: its standard error, the effective
    degrees of freedom of that error and whether it is judged on log scale (decay lengths).
    """

    label: str
    field: xr.Dataset
    steady: xr.Dataset
    kinematics: xr.Dataset
    decomposition: xr.Dataset
    summary: dict
    problems: list = field(default_factory=list)
    errors: dict = field(default_factory=dict)
    members: list = field(default_factory=list)  # an ensemble's runs (compare/ensemble.py)
    spread: dict = field(default_factory=dict)  # their standard deviation per summary key


def _ap_errors(st):
    """Standard errors and dof of A'_rms beneath (mean over the region) and at its largest node.

    ``A'_rms`` at a node is ``sqrt(mean_t |A'|^2)``; a frame's share of its noise is
    ``(|A'(t)|^2 - A'_rms^2) / (2 n A'_rms)`` (compare/errors.py), summed with its own time correlation
    (the maximum by compare.errors.max_error).  Squares of the noise have heavy tails: the degrees of
    freedom follow the shares' kurtosis (compare.errors.frames_dof).
    """
    from compare.errors import frames_dof, integrated_time, max_error, sum_variance

    nt = st.sizes["time"]
    out = {}
    if nt < 4:
        return out
    q = st["Ap_x"].values ** 2 + st["Ap_z"].values ** 2
    rms = st["Ap_rms"].values
    cnt = np.maximum(st["n_frames"].values, 1)
    with np.errstate(invalid="ignore", divide="ignore"):
        sh = np.where(np.isfinite(q), q - rms**2, 0.0) / (2 * cnt * rms)
    fin = np.isfinite(rms) & (rms > 0)
    lattice = st["frame_index"].values if "frame_index" in st else np.arange(nt)
    ben = st["beneath"].values & fin
    if ben.any():
        tau = integrated_time(sh[:, ben], lattice)
        s_ben = sh[:, ben].mean(axis=1)
        out["A_prime_rms_beneath"] = (float(np.sqrt(sum_variance(s_ben, tau=tau))), frames_dof(s_ben, tau=tau))
    if fin.any():
        tau = integrated_time(sh[:, fin], lattice)
        out["A_prime_rms_max"] = (max_error(np.where(fin, rms, np.nan), sh, tau=tau), frames_dof(sh[:, fin], tau=tau))
    return out


def _f(x):
    x = float(x)
    return x if np.isfinite(x) else None


def penetration_depth(ds: xr.Dataset, *, stop_fraction: float = 0.05):
    """Final depth (m) of the intruder's lowest point below z = 0, or (None, reason).

    Taken from the attribute ``penetration_depth_m`` when a producer gives it (DEM), else from
    the track when the intruder has come to rest: its mean speed over the last 5 tracked positions
    is below ``stop_fraction`` v0.  Positions, not the tracked speed, decide: a smoothing
    derivative overshoots at the end of a record that stops abruptly.
    """
    if "penetration_depth_m" in ds.attrs:
        return _f(ds.attrs["penetration_depth_m"]), None
    if "intruder_z" not in ds.variables:
        return None, "no intruder track"
    if "frame_intruder_z" in ds.variables:
        t, z, v = ds["frame_time"].values, ds["frame_intruder_z"].values, ds["frame_intruder_v"].values
    else:
        t, z, v = ds["time"].values, ds["intruder_z"].values, ds["intruder_v"].values
    ok = np.isfinite(z) & np.isfinite(v)
    if ok.sum() < 5:
        return None, "fewer than 5 tracked intruder positions"
    v0 = np.nanmax(v[ok])
    t, z = t[ok][-5:], z[ok][-5:]
    v_end = abs(z[-1] - z[0]) / (t[-1] - t[0])
    if not v_end <= stop_fraction * v0:
        return None, (f"the intruder is still moving at the end of the record ({v_end:.3g} m/s over its last "
                      f"5 positions, v0 = {v0:.3g} m/s): the final depth is not in the data")
    return float(z[-1] + float(ds.attrs["intruder_radius"])), None


def analyse(ds: xr.Dataset, *, label: str, grain_mass: float | None = None, h0_over_D: float = 5.0,
            r_over_R=None, steady_kwargs: dict | None = None) -> Analysis:
    """Reduce one FlowField to its steady state, kinematics, fits and the summary checklist.

    Parameters
    ----------
    ds : FlowField
        With intruder variables (errors from :func:`compare.steady.steady_state` propagate:
        missing intruder, intruder never in the bed, no valid frame).
    label : str
        Name of the field in the comparison.
    grain_mass : float, optional
        Grain mass (kg) for the inertial number; default the field's ``grain_mass`` attribute
        (DEM) or 1e-4 kg (the paper's 0.1 g).
    h0_over_D : float
        Drag constant per diameter (kg/m^2), default 5 (paper).
    r_over_R : array, optional
        Fit radii (R), see :func:`compare.decompose.decompose`.
    steady_kwargs : dict, optional
        Options passed to :func:`compare.steady.steady_state`.

    Returns
    -------
    Analysis
        ``summary`` maps every key of :data:`SUMMARY_KEYS` to a float or None, plus
        ``xi_ar_over_R_ci`` / ``xi_br_over_R_ci`` as [low, high]; ``problems`` lists what could
        not be computed and why.
    """
    st = steady_state(ds, name=label, **(steady_kwargs or {}))
    kin = kinematics(st)
    dec = decompose(st, r_over_R=r_over_R)
    problems = []
    if grain_mass is None:
        grain_mass = float(ds.attrs.get("grain_mass", DEFAULT_GRAIN_MASS))
    Ap = st["Ap_rms"].values
    ben = st["beneath"].values & np.isfinite(Ap)
    s = {k: None for k in SUMMARY_KEYS}
    s["A_prime_rms_beneath"] = _f(np.mean(Ap[ben])) if ben.any() else None
    if not ben.any():
        problems.append("A'_rms beneath the intruder: no data in the region beneath the intruder")
    s["A_prime_rms_max"] = _f(np.nanmax(Ap)) if np.isfinite(Ap).any() else None
    s["correlation_time_s"] = _f(st.attrs["correlation_time_s"])
    if s["correlation_time_s"] is None:
        why = (f"A' decorrelates within one frame interval (dt = {st.attrs['dt']:.3g} s): only an upper bound"
               if st.attrs.get("correlation_time_resolved", 1) == 0 else
               "too few consecutive frames or no data beneath the intruder")
        problems.append(f"correlation time: {why}")
    s["divergence_rms_over_shear_rms"] = _f(kin.attrs["divergence_rms_over_shear_rms"])
    s["max_shear_rate_over_v"] = _f(kin.attrs["max_shear_rate_over_v"])
    if s["max_shear_rate_over_v"] is None:
        problems.append("shear rate: no node of the front half-space has a full stencil")
    s["inertial_number"] = _f(inertial_number(s["max_shear_rate_over_v"], grain_mass=grain_mass,
                                              h0_over_D=h0_over_D)) if s["max_shear_rate_over_v"] is not None else None
    for key, pre in (("xi_ar_over_R", "xi_ar"), ("xi_br_over_R", "xi_br")):
        s[key] = _f(dec.attrs[key])
        if s[key] is not None:
            s[key + "_ci"] = [_f(dec.attrs[pre + "_ci_low"]), _f(dec.attrs[pre + "_ci_high"])]
        else:
            problems.append(f"{key}: no exponential decay could be fitted (too few radii with fits, "
                            "or an amplitude consistent with zero)")
    # uncertainties of the scalars (compare/errors.py), each with the dof of its own time correlation
    from compare.errors import t_quantile

    errs = {}
    for key, (se, dof) in _ap_errors(st).items():
        errs[key] = {"se": se, "dof": dof, "log": False}
    nt = kin.attrs.get("n_frames", 0)
    tau_sh = kin.attrs.get("shear_noise_tau_frames", np.nan)
    dof_sh = nt / tau_sh - 1 if np.isfinite(tau_sh) else np.nan
    tau_mx = kin.attrs.get("max_shear_noise_tau_frames", tau_sh)  # the peak's own time (compare/kinematics.py)
    dof_mx = nt / tau_mx - 1 if np.isfinite(tau_mx) else np.nan
    for key, dof in (("max_shear_rate_over_v", dof_mx), ("divergence_rms_over_shear_rms", dof_sh)):
        errs[key] = {"se": kin.attrs.get(key + "_err", np.nan), "dof": dof, "log": False}
    if s["max_shear_rate_over_v"]:
        errs["inertial_number"] = {"se": errs["max_shear_rate_over_v"]["se"] * s["inertial_number"]
                                   / s["max_shear_rate_over_v"], "dof": dof_mx, "log": False}
    for key, pre in (("xi_ar_over_R", "xi_ar"), ("xi_br_over_R", "xi_br")):
        errs[key] = {"se": dec.attrs.get(pre + "_err", np.nan), "dof": dec.attrs.get("noise_dof", np.nan),
                     "log": True}
    errs = {k: e for k, e in errs.items() if s.get(k) is not None and np.isfinite(e["se"]) and e["se"] > 0}
    for key, e in errs.items():
        if not e["log"]:
            h = t_quantile(e["dof"]) * e["se"]
            s[key + "_ci"] = [_f(s[key] - h), _f(s[key] + h)]
    s["penetration_depth_m"], why = penetration_depth(ds)
    if why:
        problems.append(f"penetration depth: {why}")
    bad_r = dec["r_over_R"].values[~np.isfinite(dec["a_r"].values)]
    if bad_r.size:
        problems.append("fits: too little valid data at r/R = " + ", ".join(f"{q:.2g}" for q in bad_r))
    for prob in problems:
        log.info("%s: %s", label, prob)
    return Analysis(label=label, field=ds, steady=st, kinematics=kin, decomposition=dec, summary=s,
                    problems=problems, errors=errs)


def compare(analyses, *, reference: int = 0, require_same_grid: bool = True, alpha: float = 0.05) -> dict:
    """Put analyses side by side against a reference (default the first, e.g. the experiment).

    Parameters
    ----------
    analyses : list of Analysis
    reference : int
        Index of the reference analysis.
    require_same_grid : bool
        Check with :func:`compare.field.check_same_grid` that the fields share one grid (they are
        compared node by node in the box); False compares curves against r/R only.
    alpha : float
        Family-wise error of the verdicts (default 0.05): Holm's procedure over every test the
        comparison makes (compare/verdicts.py).

    Returns
    -------
    dict
        ``labels``; ``curves`` (xarray.Dataset of the parameters, errors and differences from the
        reference on ``(source, r_over_R)``); ``curve_verdicts`` {param: [{label, chi2 (sum of
        squared standardised differences), dof (radii), nu (effective), p, p_holm, rms_diff,
        max_abs_diff, effect, mdd, verdict}]}; ``A_rms_difference`` [{label, rms, noise_rms, p,
        p_holm, mdd, verdict}]; ``scalars`` {key: [{label, value, ci, difference, sigma, p, p_holm,
        effect, mdd, verdict}]}; ``family`` {alpha, method, n_tests, tests, verdict (per label),
        detectable_at (alpha / m), power}.  ``mdd`` is the smallest difference detected with 80 %
        power at ``alpha / m`` (for curves a uniform shift, for ``A`` an rms ``|dA|``, for decay
        lengths in R from the reference's value).
    """
    if not analyses:
        raise ValueError("compare needs at least one Analysis.")
    labels = [a.label for a in analyses]
    if len(set(labels)) != len(labels):
        raise ValueError(f"labels {labels} are not unique; give each field its own --label.")
    ref = analyses[reference]
    same_grid = True
    for a in analyses:
        if a is ref:
            continue
        if require_same_grid:
            check_same_grid(ref.field, a.field, names=(ref.label, a.label))
        else:
            try:
                check_same_grid(ref.field, a.field, names=(ref.label, a.label))
            except FlowFieldError:
                same_grid = False
    rr = ref.decomposition["r_over_R"].values
    for a in analyses:
        if not np.allclose(a.decomposition["r_over_R"].values, rr):
            raise ValueError(f"{a.label}: its fits are on other radii r/R than {ref.label}; use one r_over_R for all.")
    data = {}
    for p in PARAMETERS:
        val = np.stack([a.decomposition[p].values for a in analyses])
        err = np.stack([a.decomposition[p + "_err"].values for a in analyses])
        data[p] = (("source", "r_over_R"), val, {"units": "1"})
        data[p + "_err"] = (("source", "r_over_R"), err, {"units": "1"})
        data[p + "_diff"] = (("source", "r_over_R"), val - val[reference], {"units": "1"})
        data[p + "_diff_err"] = (("source", "r_over_R"), np.hypot(err, err[reference]), {"units": "1"})
    curves = xr.Dataset(data, coords={"source": ("source", labels), "r_over_R": ("r_over_R", rr, {"units": "1"})})
    # every judged difference of every input against the reference is one test of one family
    from compare.errors import quadratic_null
    from compare.verdicts import curve_test, field_test, holm, scalar_test

    n_tests = sum(1 for _ in _judged(analyses, reference, same_grid))
    level = alpha / max(n_tests, 1)  # the family's strictest level, for the detectable differences
    tests = []  # (row, quantity)
    curve_verdicts = {p: [] for p in PARAMETERS}
    a_rms = []
    scalars = {key: [] for key in SUMMARY_KEYS}
    for k, a in enumerate(analyses):
        for key in SUMMARY_KEYS:
            vals = a.summary.get(key)
            row = {"label": a.label, "value": vals, "ci": a.summary.get(key + "_ci")}
            if k == reference:
                row.update(difference=0.0, verdict="reference")
            elif vals is None or ref.summary.get(key) is None:
                row.update(difference=None, verdict="not computed")
            else:
                row["difference"] = vals - ref.summary[key]
                ea, eb = ref.errors.get(key), a.errors.get(key)
                if key in UNJUDGED and not _ensembles(ref, a):
                    row["verdict"] = UNJUDGED[key]
                elif ea is None or eb is None:
                    row["verdict"] = NOT_JUDGED
                else:
                    r = scalar_test(ref.summary[key], ea["se"], ea["dof"], vals, eb["se"], eb["dof"],
                                    alpha_level=level, log=ea["log"])
                    row.update({kk: r[kk] for kk in ("p", "sigma", "effect", "mdd") if kk in r})
                    if r["p"] is None:
                        row["verdict"] = NOT_JUDGED
                    else:
                        tests.append((row, key))
            scalars[key].append(row)
        if k == reference:
            continue
        da, db = ref.decomposition, a.decomposition
        for p in PARAMETERS:
            r = curve_test(da[p].values, da[p + "_cov"].values, _neff(da), db[p].values, db[p + "_cov"].values,
                           _neff(db), alpha_level=level) if p + "_cov" in da and p + "_cov" in db else {"p": None}
            row = {"label": a.label}
            if r["p"] is None:
                row.update(chi2=None, dof=0, p=None, verdict="not computed")
            else:
                row.update(chi2=r["T"], dof=r["K"], nu=r["nu"], p=r["p"], max_abs_diff=r["max_abs_diff"],
                           rms_diff=r["rms_diff"], effect=r["effect"], mdd=r["mdd"])
                tests.append((row, p))
            curve_verdicts[p].append(row)
        row = {"label": a.label, "rms": None, "noise_rms": None, "verdict": "not computed"}
        sa, sb = ref.steady, a.steady
        if same_grid and sa["A_x"].shape == sb["A_x"].shape and np.isclose(
                sa.attrs["intruder_radius"], sb.attrs["intruder_radius"]):
            dxx = sb["A_x"].values - sa["A_x"].values
            dzz = sb["A_z"].values - sa["A_z"].values
            var = [np.stack([st["A_x_err"].values ** 2, st["A_z_err"].values ** 2]) for st in (sa, sb)]
            ok = np.isfinite(dxx) & np.isfinite(dzz) & np.isfinite(var[0] + var[1]).all(axis=0)
            if ok.any() and "Ap_x" in sa and "Ap_x" in sb:
                shares = [np.stack([st["Ap_x"].values, st["Ap_z"].values], axis=1) for st in (sa, sb)]
                sc, nu, mean = quadratic_null(shares, var, ok)
                T = float(np.sum(dxx[ok] ** 2 + dzz[ok] ** 2))
                r = field_test(T, int(ok.sum()), sc, nu, mean, alpha_level=level)
                if r["p"] is not None:
                    row.update(r, n_nodes=int(ok.sum()))
                    tests.append((row, "A"))
        else:
            row["verdict"] = "not computed (different grids or radii: compare curves against r/R)"
        a_rms.append(row)
    # Holm over the family: a "differ" anywhere is a false alarm in at most alpha of equal comparisons
    adj, rej = holm([r["p"] for r, _ in tests], alpha) if tests else ([], [])
    family = []
    for (row, q), pa, rj in zip(tests, adj, rej):
        row["p_holm"] = float(pa)
        row["verdict"] = DIFFER if rj else AGREE
        family.append({"label": row["label"], "quantity": q, "p": row["p"], "p_holm": float(pa),
                       "verdict": row["verdict"], "effect": row.get("effect", row.get("rms")),
                       "smallest_detectable": row.get("mdd")})
    by_label = {lab: (DIFFER if any(f["verdict"] == DIFFER for f in family if f["label"] == lab) else AGREE)
                for lab in labels if lab != labels[reference]}
    return {"labels": labels, "reference": labels[reference], "curves": curves,
            "curve_verdicts": curve_verdicts, "A_rms_difference": a_rms, "scalars": scalars,
            "family": {"alpha": alpha, "method": "holm", "n_tests": len(tests), "tests": family,
                       "verdict": by_label, "detectable_at": level, "power": 0.8}}


def _ensembles(*analyses):
    """Whether every analysis is an ensemble of two runs or more (errors from the spread between runs)."""
    return all(len(a.members) >= 2 for a in analyses)


def _neff(dec):
    """Effective number of independent frames behind a decomposition's errors (inf when unknown)."""
    dof = float(dec.attrs.get("noise_dof", np.nan))
    return dof + 1 if np.isfinite(dof) else np.inf


def _judged(analyses, reference, same_grid):
    """The tests a comparison will make (to size the family before making them)."""
    ref = analyses[reference]
    for k, a in enumerate(analyses):
        if k == reference:
            continue
        for key in SUMMARY_KEYS:
            if key in ref.errors and key in a.errors and (key not in UNJUDGED or _ensembles(ref, a)):
                yield key
        yield from PARAMETERS
        if same_grid:
            yield "A"
