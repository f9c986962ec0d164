"""Grain-scale fields of several FlowFields side by side: granular temperature, D²_min, spin, contact pressure.

Only fields that carry a variable of :data:`compare.field.GRAIN_VARS` take part (a PIV field has none; a
coarse-grained DEM or tracked trajectory does, docs/physics.md §9).  Per variable and field: the mean over the
nodes and times with data; against the reference field (when it carries the variable too): the rms difference
and the correlation over the nodes both have, node by node in time when the two share their times (a DEM
coarse-grained ``like=`` the experiment, a tracking of the same frames), else of the time-mean maps.
"""

from __future__ import annotations

import warnings

import numpy as np

from compare.field import GRAIN_VARS

__all__ = ["grain_comparison", "grain_variables"]


def grain_variables(fields) -> list[str]:
    """The grain-field names any of ``fields`` carries, in the contract's order."""
    return [v for v in GRAIN_VARS if any(v in f.variables for f in fields)]


def _time_mean(a):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)   # all-NaN nodes stay NaN
        return np.nanmean(a, axis=0)


def grain_comparison(fields, labels, *, reference=0) -> dict:
    """``{variable: {"unit", "rows": [{label, mean, nodes, rms_difference, relative_rms_difference,
    correlation, compared_on}]}}`` for every grain variable any field carries (an empty dict when none does).

    ``mean`` is in the variable's unit over all finite values; ``rms_difference`` (unit) and
    ``relative_rms_difference`` (over the reference's rms on the same nodes) and ``correlation`` (Pearson, 1)
    are None for the reference and for fields without the variable or on another grid.
    """
    fields, labels = list(fields), list(labels)
    ref = fields[reference]
    out = {}
    for v in grain_variables(fields):
        rows = []
        for k, (lab, f) in enumerate(zip(labels, fields)):
            row = {"label": lab, "mean": None, "nodes": 0, "rms_difference": None, "relative_rms_difference": None,
                   "correlation": None, "compared_on": None}
            if v in f.variables:
                a = np.asarray(f[v].values, float)
                fin = np.isfinite(a)
                row["nodes"] = int(fin.any(axis=0).sum())
                row["mean"] = float(a[fin].mean()) if fin.any() else None
                if k != reference and v in ref.variables and ref[v].shape[1:] == f[v].shape[1:]:
                    b = np.asarray(ref[v].values, float)
                    same_t = b.shape == a.shape and np.allclose(ref["time"].values, f["time"].values, rtol=0,
                                                                 atol=1e-9)
                    x, y = (a, b) if same_t else (_time_mean(a), _time_mean(b))
                    ok = np.isfinite(x) & np.isfinite(y)
                    if ok.sum() > 2:
                        d = x[ok] - y[ok]
                        rms_ref = float(np.sqrt(np.mean(y[ok] ** 2)))
                        row.update(rms_difference=float(np.sqrt(np.mean(d**2))),
                                   relative_rms_difference=float(np.sqrt(np.mean(d**2))) / rms_ref
                                   if rms_ref > 0 else None,
                                   correlation=float(np.corrcoef(x[ok], y[ok])[0, 1])
                                   if np.std(x[ok]) > 0 and np.std(y[ok]) > 0 else None,
                                   compared_on="nodes and times" if same_t else "time-mean maps")
            rows.append(row)
        out[v] = {"unit": GRAIN_VARS[v][0], "long_name": GRAIN_VARS[v][1], "reference": labels[reference],
                  "rows": rows}
    return out
