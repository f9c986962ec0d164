"""Grain fields side by side (compare.grains) and their place in the contract; the report's section itself is
checked in tests/compare/test_report.py (its module fixture already pays for one report)."""

import numpy as np
import pytest

from compare.field import FlowFieldError, validate
from compare.grains import grain_comparison
from synthetic_data import analytic_fields as af

SF = af.StreamField(af.R_DEFAULT, xi_a=0.5, xi_b=1.85, beta=0.3)
SMALL = {"dx": 0.005, "nt": 12, "noise": 0.03}


def _with_grains(ds, *, scale, seed, spin=False):
    rng = np.random.default_rng(seed)
    shape = ds["u_x"].shape
    X = np.broadcast_to(ds["x"].values[None, None, :], shape)
    base = 0.01 * (1 + np.exp(-(X / 0.05) ** 2))                      # m2 s-2, a hot column
    out = ds.copy()
    out["granular_temperature"] = (("time", "z", "x"), scale * base * (1 + 0.01 * rng.standard_normal(shape)),
                                   {"units": "m2 s-2"})
    out["d2min"] = (("time", "z", "x"), scale * 1e-8 * base / 0.01, {"units": "m2"})
    if spin:
        out["spin"] = (("time", "z", "x"), np.full(shape, 2.0), {"units": "rad s-1"})
    return validate(out)


def test_grain_comparison_numbers():
    a = _with_grains(af.make_field(SF, seed=1, **SMALL), scale=1.0, seed=1)
    b = _with_grains(af.make_field(SF, seed=2, source="dem", **SMALL), scale=1.1, seed=2, spin=True)
    g = grain_comparison([a, b], ["exp", "sim"])
    assert list(g) == ["granular_temperature", "d2min", "spin"]
    t = g["granular_temperature"]["rows"]
    assert t[0]["rms_difference"] is None and t[1]["compared_on"] == "nodes and times"
    assert abs(t[1]["relative_rms_difference"] - 0.1) < 0.01 and t[1]["correlation"] > 0.95
    assert g["spin"]["rows"][0]["mean"] is None and g["spin"]["rows"][1]["mean"] == pytest.approx(2.0)
    bad = a.copy()
    bad["d2min"] = bad["d2min"].assign_attrs(units="px2")
    with pytest.raises(FlowFieldError, match="d2min must be in 'm2'"):
        validate(bad)
