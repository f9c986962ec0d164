"""Comparison: verdicts on equal and different fields, grid checks, partly empty fields."""

import numpy as np
import pytest

from compare.field import FlowFieldError
from compare.metrics import AGREE, DIFFER, SUMMARY_KEYS, UNJUDGED, analyse, compare, penetration_depth
from synthetic_data import analytic_fields as af

R = af.R_DEFAULT
SF = af.StreamField(R, xi_a=0.5, xi_b=1.85, beta=0.3)


def test_same_flow_agrees_and_a_different_flow_differs():
    exp = analyse(af.make_field(SF, noise=0.05, holes=0.05, seed=1), label="exp")
    sim = analyse(af.make_field(SF, noise=0.05, holes=0.05, seed=2, source="dem"), label="sim")
    pot = analyse(af.make_field(af.potential, noise=0.05, holes=0.05, seed=3, source="dem"), label="potential")
    c = compare([exp, sim, pot])
    assert c["labels"] == ["exp", "sim", "potential"] and c["reference"] == "exp"
    for p in ("a_r", "b_r", "a_theta", "b_theta"):
        rows = {r["label"]: r for r in c["curve_verdicts"][p]}
        assert rows["sim"]["verdict"] == AGREE, (p, rows["sim"])
        assert rows["potential"]["verdict"] == DIFFER, (p, rows["potential"])
    rms = {r["label"]: r for r in c["A_rms_difference"]}
    assert rms["sim"]["verdict"] == AGREE and rms["potential"]["verdict"] == DIFFER
    xi = {r["label"]: r for r in c["scalars"]["xi_ar_over_R"]}
    assert xi["sim"]["verdict"] == AGREE
    # the maximum of A'_rms is reported with its interval and never judged (no calibrated test exists)
    amax = {r["label"]: r for r in c["scalars"]["A_prime_rms_max"]}
    assert amax["sim"]["verdict"] == UNJUDGED["A_prime_rms_max"] and len(amax["sim"]["ci"]) == 2
    assert all(t["quantity"] not in UNJUDGED for t in c["family"]["tests"])
    assert c["curves"]["a_r_diff"].sel(source="sim").notnull().all()
    assert set(c["scalars"]) == set(SUMMARY_KEYS)
    # summary checklist values are numbers of the right size
    s = exp.summary
    assert s["A_prime_rms_beneath"] == pytest.approx(np.sqrt(2) * 0.05, rel=0.3)
    assert s["xi_ar_over_R"] == pytest.approx(0.5, rel=0.05) and len(s["xi_ar_over_R_ci"]) == 2
    assert s["inertial_number"] == pytest.approx(s["max_shear_rate_over_v"] * np.sqrt(1e-4 / 5.0))


def test_different_grids_and_duplicate_labels_are_clear_errors():
    a = analyse(af.make_field(af.potential), label="a")
    other = af.make_field(af.potential, dx=0.0035)
    b = analyse(other, label="b")
    with pytest.raises(FlowFieldError, match="different grids"):
        compare([a, b])
    loose = compare([a, b], require_same_grid=False)  # curves only
    assert "not computed" in loose["A_rms_difference"][0]["verdict"]
    with pytest.raises(ValueError, match="not unique"):
        compare([a, analyse(af.make_field(af.potential), label="a")])


def test_partly_empty_field_says_what_it_could_not_compute():
    base = af.make_field(af.potential, noise=0.02, seed=4)
    ds = base.copy(deep=True)
    # PIV lost everything more than 2.3 R from the intruder, and the intruder never stops
    X, Z = np.meshgrid(ds.x.values, ds.z.values)
    lost = np.hypot(X[None] - ds.intruder_x.values[:, None, None],
                    Z[None] - ds.intruder_z.values[:, None, None]) > 2.3 * R
    flag = ds.flag.values.copy()
    flag[lost] = 3
    ds["flag"] = ds.flag * 0 + flag
    ds["valid"] = ds.flag == 0
    ds["u_x"] = ds.u_x.where(~lost)
    ds["u_z"] = ds.u_z.where(~lost)
    a = analyse(ds, label="partial")
    assert a.summary["penetration_depth_m"] is None
    assert any("penetration depth" in p for p in a.problems)
    assert any("too little valid data" in p for p in a.problems)
    assert np.isnan(a.decomposition.a_r.values[-1]) and np.isfinite(a.decomposition.a_r.values[0])
    assert a.summary["A_prime_rms_beneath"] is not None


def test_penetration_depth_from_attribute_or_a_stopped_track():
    ds = af.make_field(af.potential, nt=6)
    assert penetration_depth(ds)[0] is None
    ds.attrs["penetration_depth_m"] = 0.42
    assert penetration_depth(ds) == (0.42, None)
    # rest is judged from the last 5 positions (a smoothed speed overshoots at an abrupt stop)
    ds2 = af.make_field(af.potential, nt=9, v_scale=[4, 3, 2, 1, 0.0, 0.0, 0.0, 0.0, 0.0])
    depth, why = penetration_depth(ds2)
    assert why is None and depth == pytest.approx(float(ds2.intruder_z.values[-1]) + R)
    ds3 = af.make_field(af.potential, nt=9, v_scale=[4, 3, 2, 1, 0.5, 0.3, 0.2, 0.1, -0.05])
    depth, why = penetration_depth(ds3)
    assert depth is None and "still moving" in why
