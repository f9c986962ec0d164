"""Paired comparisons (compare/paired.py): the correlated measurement floor against Monte Carlo, and the
error of a difference whose common fluctuations cancel."""

import numpy as np
import pytest
from scipy.ndimage import gaussian_filter

from compare.field import make_flowfield
from compare.metrics import analyse
from compare.paired import correlated_floor, paired_errors
from synthetic_data.analytic_fields import make_field, potential

RADII = np.array([1.5, 2.0, 2.5, 3.0])


def test_correlated_floor_is_the_variance_of_functionals_of_correlated_errors():
    rng = np.random.default_rng(5)
    shape, L = (24, 20), 1.0
    delta = np.zeros((17, 17))
    delta[8, 8] = 1.0
    k = gaussian_filter(delta, L, mode="constant")
    gain = np.sqrt(np.sum(k**2))
    kernel = KERNEL  # Gaussian-smoothed white noise, L = 1 node
    sd = 0.5 + rng.random(shape)
    G = np.stack([gaussian_filter(rng.standard_normal(shape), 2.0).ravel() for _ in range(3)])
    draws = np.stack([(sd * gaussian_filter(rng.standard_normal(shape), L, mode="constant") / gain).ravel()
                      for _ in range(3000)])
    mc = np.cov(draws @ G.T, rowvar=False)
    pred = correlated_floor(G, sd, shape, kernel)
    assert np.diag(pred) == pytest.approx(np.diag(mc), rel=0.1)
    # taken as independent nodes the variance of these smooth functionals is far too small
    assert np.all(np.diag(correlated_floor(G, sd, shape)) < 0.4 * np.diag(mc))


LAG = np.arange(-3, 4)
KERNEL = np.exp(-(LAG[:, None] ** 2 + LAG[None, :] ** 2) / 4.0)  # white noise smoothed over one node


def _smooth_noise(rng, shape):
    delta = np.zeros((17, 17))
    delta[8, 8] = 1.0
    gain = np.sqrt(np.sum(gaussian_filter(delta, 1.0, mode="constant") ** 2))
    return np.stack([gaussian_filter(rng.standard_normal(shape[1:]), 1.0) / gain for _ in range(shape[0])])


def _measured(truth, rng, noise):
    """The truth plus measurement noise of ``noise`` v correlated over one node (as PIV vectors' errors
    are: shared pixels), independent between frames, with u_err saying so."""
    v = truth["intruder_v"].values[:, None, None]
    ux = truth["u_x"].values + noise * v * _smooth_noise(rng, truth["u_x"].shape)
    uz = truth["u_z"].values + noise * v * _smooth_noise(rng, truth["u_z"].shape)
    err = np.broadcast_to(noise * v, ux.shape)
    from compare.field import Grid

    return make_flowfield(Grid.from_dataset(truth), truth["time"].values, ux, uz, source="piv",
                          flag=truth["flag"].values, u_x_err=err, u_z_err=err,
                          intruder_x=truth["intruder_x"].values, intruder_z=truth["intruder_z"].values,
                          intruder_v=truth["intruder_v"].values, intruder_radius=truth.attrs["intruder_radius"])


def test_paired_errors_see_the_measurement_not_the_common_fluctuations():
    rng = np.random.default_rng(3)
    z, ratio = [], []
    for seed in range(2):
        # large fluctuations common to both fields (the grains), small ones of the measurement alone
        truth = make_field(potential, noise=0.15, noise_length=1.0, seed=seed, nt=30)
        a = analyse(_measured(truth, rng, 0.02), label="piv", r_over_R=RADII)
        b = analyse(truth.sel(time=a.steady["time"].values), label="dem", r_over_R=RADII,
                    steady_kwargs={"v_fraction": 0.0})
        pe = paired_errors(a, b, kernel=KERNEL)
        for p in ("a_r", "a_theta"):
            d = a.decomposition[p].values - b.decomposition[p].values
            z += (d / pe[p]).tolist()
            ratio += (pe[p] / a.decomposition[p + "_err"].values).tolist()
        dA = a.steady["A_x"].values - b.steady["A_x"].values
        zA = (dA / pe["A_x"])[np.isfinite(dA)]
        assert 0.8 < np.sqrt(np.mean(zA**2)) < 1.25
    z = np.array(z)
    assert 0.7 < np.sqrt(np.mean(z**2)) < 1.35, np.sqrt(np.mean(z**2))
    assert np.median(ratio) < 0.35  # compare's errors hold the common fluctuations


def _pair(seed, scale=1.0):
    """A DEM-like truth with large grain fluctuations and the PIV-like measurement of the same grains
    (its velocities times ``scale``: 1 measures them right, 0.95 shrinks them by 5 %)."""
    import json

    rng = np.random.default_rng(seed)
    truth = make_field(potential, noise=0.15, noise_length=1.0, seed=seed, nt=30)
    meas = _measured(truth, rng, 0.02)
    meas["u_x"].values *= scale
    meas["u_z"].values *= scale
    meas.attrs["u_err_correlation"] = json.dumps(KERNEL.tolist())
    return meas, truth


def _judged(meas, truth):
    from compare.metrics import compare
    from compare.report import _pair_verdicts

    a = analyse(meas, label="piv", r_over_R=RADII)
    b = analyse(truth, label="dem", r_over_R=RADII)
    comp = compare([a, b])
    return comp, _pair_verdicts(comp, [meas, truth], ["piv", "dem"], [a, b], ["dem"])


def test_paired_verdicts_of_equal_flows_agree_and_are_not_stuck_at_one():
    comp, pc = _judged(*_pair(7))
    assert pc["family"]["verdict"]["dem"] == comp["family"]["verdict"]["dem"] == "agree within uncertainty"
    paired = {t["quantity"]: t for t in pc["family"]["tests"] if t.get("paired")}
    assert {"a_r", "b_r", "a_theta", "b_theta", "A"} <= set(paired)
    # unpaired, the grains' common fluctuations count twice: p = 1; paired they cancel
    assert np.median([t["p"] for t in comp["family"]["tests"] if t["quantity"] in ("a_r", "a_theta", "A")]) > 0.99
    assert np.median([paired[p]["p"] for p in ("a_r", "a_theta", "A")]) < 0.99
    assert pc["family"]["paired"] == ["dem"] and pc["family"]["n_tests"] == comp["family"]["n_tests"]


def test_paired_verdicts_see_a_shrinkage_that_the_grains_fluctuations_hide():
    # the measured velocities 5 % low: only the pair's errors, free of the common fluctuations, see it
    comp, pc = _judged(*_pair(7, scale=0.95))
    assert comp["family"]["verdict"]["dem"] == "agree within uncertainty"
    assert pc["family"]["verdict"]["dem"] == "differ"
    a_r = next(r for r in pc["curve_verdicts"]["a_r"] if r["label"] == "dem")
    assert a_r["paired"] and a_r["verdict"] == "differ"


def test_paired_reference_takes_the_measured_fields_gaps_and_times():
    from compare.paired import is_measured, paired_reference

    meas, truth = _pair(2)
    meas["u_x"].values[3, 5, 6] = np.nan
    ref = paired_reference(meas, truth.isel(time=slice(None, None, -1)))  # any time order
    assert np.isnan(ref["u_x"].values[3, 5, 6]) and ref["flag"].values[3, 5, 6] == 3
    assert np.array_equal(ref["time"].values, meas["time"].values)
    assert is_measured(meas) and not is_measured(truth.assign_attrs(source="dem"))
    with pytest.raises(ValueError, match="mid-pair times"):
        paired_reference(meas, truth.isel(time=slice(1, None)))


def test_report_pairs_the_inputs_of_the_references_realisation():
    from compare.report import _paired_labels

    meas, truth = _pair(2)
    other = truth.copy()
    meas.attrs["realisation"] = truth.attrs["realisation"] = "run-1"
    other.attrs["realisation"] = "run-2"
    fields, labels = [meas, truth, other], ["piv", "dem", "dem2"]
    assert _paired_labels(fields, labels, None) == ["dem"]
    assert _paired_labels(fields, labels, ["dem2"]) == ["dem2"]
    with pytest.raises(ValueError, match="not the label"):
        _paired_labels(fields, labels, ["piv"])
