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
from scipy import stats

from compare.decompose import decompose
from compare.field import FlowFieldError, check_same_grid
from compare.kinematics import inertial_number, kinematics
from compare.steady import steady_state

__all__ = ["SUMMARY_KEYS", "PARAMETERS", "Analysis", "analyse", "compare", "penetration_depth",
           "AGREE", "DIFFER", "NOT_JUDGED"]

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
DEFAULT_GRAIN_MASS = 1e-4  # kg, the paper's 0.1 g grain


@dataclass
class Analysis:
    """One FlowField reduced: its steady state, kinematics, decomposition and checklist."""

    label: str
    field: xr.Dataset
    steady: xr.Dataset
    kinematics: xr.Dataset
    decomposition: xr.Dataset
    summary: dict
    problems: list = field(default_factory=list)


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
    s["penetration_depth_m"], why = penetration_depth(ds)
    if why:
        problems.append(f"penetration depth: {why}")
    bad_r = dec["r_over_R"].values[~np.isfinite(dec["a_r"].values)]
    if bad_r.size:
        problems.append("fits: too little valid data at r/R = " + ", ".join(f"{q:.2g}" for q in bad_r))
    for prob in problems:
        log.info("%s: %s", label, prob)
    return Analysis(label=label, field=ds, steady=st, kinematics=kin, decomposition=dec, summary=s,
                    problems=problems)


def _scalar_verdict(vals, cis, ref):
    out = []
    a, ca = vals[ref], cis[ref]
    for k, (b, cb) in enumerate(zip(vals, cis)):
        if k == ref:
            out.append({"difference": 0.0, "verdict": "reference"})
            continue
        if a is None or b is None:
            out.append({"difference": None, "verdict": "not computed"})
            continue
        d = b - a
        if ca is None or cb is None or None in ca or None in cb:
            out.append({"difference": d, "verdict": NOT_JUDGED})
            continue
        # standard deviations from the 95 % intervals (exact for symmetric ones, a fair width otherwise)
        sa = (ca[1] - ca[0]) / (2 * 1.959963984540054)
        sb = (cb[1] - cb[0]) / (2 * 1.959963984540054)
        sig = np.hypot(sa, sb)
        out.append({"difference": d, "sigma": float(sig),
                    "verdict": AGREE if abs(d) <= 1.959963984540054 * sig else DIFFER})
    return out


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
        Significance level of the curve test (chi-square of the differences over the radii).

    Returns
    -------
    dict
        ``labels``; ``curves`` (xarray.Dataset of the parameters, errors and differences from the
        reference on ``(source, r_over_R)``); ``curve_verdicts`` {param: [{label, chi2, dof, p,
        verdict}]}; ``A_rms_difference`` [{label, rms, noise_rms, verdict}]; ``scalars``
        {key: [{label, value, ci, difference, verdict}]}.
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
    curve_verdicts = {}
    for p in PARAMETERS:
        rows = []
        for k, lab in enumerate(labels):
            if k == reference:
                continue
            d = curves[p + "_diff"].values[k]
            e = curves[p + "_diff_err"].values[k]
            ok = np.isfinite(d) & np.isfinite(e) & (e > 0)
            if not ok.any():
                rows.append({"label": lab, "chi2": None, "dof": 0, "p": None, "verdict": "not computed"})
                continue
            chi2 = float(np.sum((d[ok] / e[ok]) ** 2))
            dof = int(ok.sum())
            pval = float(stats.chi2.sf(chi2, dof))
            rows.append({"label": lab, "chi2": chi2, "dof": dof, "p": pval,
                         "max_abs_diff": float(np.max(np.abs(d[ok]))),
                         "verdict": AGREE if pval >= alpha else DIFFER})
        curve_verdicts[p] = rows

    a_rms = []
    for k, a in enumerate(analyses):
        if k == reference:
            continue
        row = {"label": a.label, "rms": None, "noise_rms": None, "verdict": "not computed"}
        sa, sb = ref.steady, a.steady
        if same_grid and sa["A_x"].shape == sb["A_x"].shape and np.isclose(
                sa.attrs["intruder_radius"], sb.attrs["intruder_radius"]):
            dxx = sb["A_x"].values - sa["A_x"].values
            dzz = sb["A_z"].values - sa["A_z"].values
            var = (sa["A_x_err"].values ** 2 + sa["A_z_err"].values ** 2 +
                   sb["A_x_err"].values ** 2 + sb["A_z_err"].values ** 2)
            ok = np.isfinite(dxx) & np.isfinite(dzz) & np.isfinite(var)
            if ok.any():
                rms = float(np.sqrt(np.mean(dxx[ok] ** 2 + dzz[ok] ** 2)))
                noise = float(np.sqrt(np.mean(var[ok])))
                row.update(rms=rms, noise_rms=noise, n_nodes=int(ok.sum()),
                           verdict=AGREE if rms <= 2.0 * noise else DIFFER)
        else:
            row["verdict"] = "not computed (different grids or radii: compare curves against r/R)"
        a_rms.append(row)

    scalars = {}
    for key in SUMMARY_KEYS:
        vals = [a.summary.get(key) for a in analyses]
        cis = [a.summary.get(key + "_ci") for a in analyses]
        verdicts = _scalar_verdict(vals, cis, reference)
        scalars[key] = [dict(label=lab, value=v, ci=c, **vd) for lab, v, c, vd in zip(labels, vals, cis, verdicts)]
    return {"labels": labels, "reference": labels[reference], "curves": curves,
            "curve_verdicts": curve_verdicts, "A_rms_difference": a_rms, "scalars": scalars}
