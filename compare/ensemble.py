"""Ensembles: several runs of one kind (experiments, DEM seeds) reduced to one Analysis (docs/physics.md §5).

:func:`ensemble` averages the analyses of a group: the parameter curves, the decay lengths, the
scalars and the steady field ``A``.  With two runs or more its uncertainties are those of the
ensemble mean from the spread between the runs (standard deviation / sqrt(k), ``k - 1`` degrees of
freedom): that spread holds everything that differs between runs (packing, seed, lighting), which
the noise within one run cannot see.  The result goes through :func:`compare.metrics.compare`
unchanged, so groups are judged against each other by the same family of tests.  Its steady state
keeps the first run's fluctuations (for the figures and the shape of the spatial correlation); its
``A``, errors, decomposition and summary are the ensemble's.
"""

from __future__ import annotations

import dataclasses
import warnings

import numpy as np

from compare.errors import t_quantile
from compare.kinematics import kinematics
from compare.metrics import PARAMETERS, SUMMARY_KEYS, Analysis

__all__ = ["ensemble"]


def _mean_se(stack):
    """Mean over axis 0, standard error of the mean (NaN unless every run has a value)."""
    s = np.asarray(stack, float)
    k = s.shape[0]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        m = s.mean(axis=0)
        se = s.std(axis=0, ddof=1) / np.sqrt(k)
    return m, se


def ensemble(analyses, *, label: str) -> Analysis:
    """One Analysis of a group of runs (see the module docstring); a single run is returned relabelled.

    Parameters
    ----------
    analyses : list of Analysis
        The runs, on one grid and with the same fit radii.
    label : str
        The group's label.

    Returns
    -------
    Analysis
        ``summary`` holds the ensemble means (a key is None unless every run has it) and their 95 %
        intervals; ``errors`` the standard errors from the spread, ``k - 1`` dof; ``members``
        the runs' labels and ``spread`` the standard deviation between runs of every summary key.
    """
    analyses = list(analyses)
    if not analyses:
        raise ValueError(f"group {label!r} has no runs; give at least one FlowField per group.")
    if len(analyses) == 1:
        return dataclasses.replace(analyses[0], label=label, members=[analyses[0].label])
    k = len(analyses)
    first = analyses[0]
    rr = first.decomposition["r_over_R"].values
    for a in analyses[1:]:
        if not np.allclose(a.decomposition["r_over_R"].values, rr):
            raise ValueError(f"group {label!r}: {a.label} has its fits on other radii than {first.label}.")
        if a.steady["A_x"].shape != first.steady["A_x"].shape:
            raise ValueError(f"group {label!r}: {a.label} has another co-moving box than {first.label} "
                             "(grid spacing or intruder radius differ); group runs of one set-up.")
    dof = k - 1
    dec = first.decomposition.copy()
    for p in PARAMETERS:
        vals = np.stack([a.decomposition[p].values for a in analyses])
        m, se = _mean_se(vals)
        dec[p] = ("r", m, dec[p].attrs)
        dec[p + "_err"] = ("r", se, dec[p + "_err"].attrs)
        dev = (vals - m) / np.sqrt(k)
        dec[p + "_cov"] = (("r", "r_"), dev.T @ dev / dof, dec[p + "_cov"].attrs)
    for key in ("xi_ar", "xi_br"):
        m, se = _mean_se([a.decomposition.attrs[key + "_over_R"] for a in analyses])
        f = np.exp(t_quantile(dof) * se / m) if m > 0 else np.nan
        dec.attrs.update({key + "_over_R": float(m), key + "_err": float(se), key + "_ci_low": float(m / f),
                          key + "_ci_high": float(m * f)})
    dec.attrs.update(noise_dof=float(dof), ensemble_runs=k)
    st = first.steady.copy()
    for c in ("A_x", "A_z"):
        m, se = _mean_se([a.steady[c].values for a in analyses])
        st[c] = (st[c].dims, m, st[c].attrs)
        st[c + "_err"] = (st[c].dims, se, st[c + "_err"].attrs)
    st = st.drop_vars([v for v in ("A_x_err_meas", "A_z_err_meas") if v in st])
    summary, errors, spread = {}, {}, {}
    for key in SUMMARY_KEYS:
        vals = [a.summary.get(key) for a in analyses]
        if any(v is None for v in vals):
            summary[key] = None
            continue
        m, se = _mean_se(vals)
        summary[key] = float(m)
        spread[key] = float(se * np.sqrt(k))
        if se > 0:  # every key, depth and correlation time too: the spread between runs is their error
            log = key.startswith("xi_")
            errors[key] = {"se": float(se), "dof": float(dof), "log": log}
            if log:
                summary[key + "_ci"] = [dec.attrs[key[:5] + "_ci_low"], dec.attrs[key[:5] + "_ci_high"]]
            else:
                h = t_quantile(dof) * se
                summary[key + "_ci"] = [float(m - h), float(m + h)]
    errors = {key: e for key, e in errors.items() if np.isfinite(e["se"]) and e["se"] > 0}
    problems = [f"{a.label}: {p}" for a in analyses for p in a.problems]
    return Analysis(label=label, field=first.field, steady=st, kinematics=kinematics(st), decomposition=dec,
                    summary=summary, problems=problems, errors=errors, members=[a.label for a in analyses],
                    spread=spread)
