"""Decomposition: known parameters and decay lengths of analytic fields, with noise and holes."""

import numpy as np
import pytest

from compare.decompose import decay_length, decompose, fit_profile, polar_components
from compare.steady import steady_state
from synthetic_data import analytic_fields as af

R = af.R_DEFAULT
NOISY = {"noise": 0.05, "holes": 0.1}
# tolerances reached from r = 1.2 R out (dx = R/10, 40 frames; noisy: white noise 0.05 v per component, 10 % holes)
TOL = {False: {"a_r": 3e-3, "b_r": 3e-3, "a_theta": 6e-3, "b_theta": 6e-3},
       True: {"a_r": 8e-3, "b_r": 2e-2, "a_theta": 1.2e-2, "b_theta": 2e-2}}


def _dec(A, noisy, seed=0):
    return decompose(steady_state(af.make_field(A, seed=seed, **(NOISY if noisy else {}))))


def _check(dec, truth, noisy):
    for k, v in truth.items():
        got = dec[k].values
        assert np.all(np.isfinite(got)), k
        q = dec.r_over_R.values
        err = np.abs(got - v)
        # the tolerance from 1.2 R out; next to the intruder (r = 1.1 R, where a_r is small and
        # the ring touches masked nodes) within it plus three standard errors
        assert np.max(err[q >= 1.15]) < TOL[noisy][k], (k, np.max(err[q >= 1.15]))
        assert np.all(err < TOL[noisy][k] + 3 * np.nan_to_num(dec[k + "_err"].values)), k
    if noisy:  # the standard errors are honest: most truths lie within two of them
        for k, v in truth.items():
            inside = np.abs(dec[k].values - v) <= 2 * dec[k + "_err"].values + 1e-3
            assert inside.mean() >= 0.75, (k, inside.mean())


def test_polar_projection_convention():
    x = np.linspace(-0.1, 0.1, 41)
    z = np.linspace(-0.05, 0.12, 35)
    X, Z = np.meshgrid(x, z)
    # A = z_hat: A_r = cos(theta), A_theta = -sin(theta) (docs/design.md)
    th, A_r, A_t = polar_components(np.zeros_like(X), np.ones_like(Z), x, z, r=0.05)
    np.testing.assert_allclose(A_r, np.cos(th), atol=1e-12)
    np.testing.assert_allclose(A_t, -np.sin(th), atol=1e-12)
    assert th[0] == -np.pi / 2 and th[-1] == np.pi / 2
    # theta = +pi/2 is +x (counterclockwise from down as viewed, x right, z down)
    th, A_r, _ = polar_components(np.ones_like(X), np.zeros_like(Z), x, z, r=0.05)
    assert A_r[-1] == pytest.approx(1.0) and A_r[0] == pytest.approx(-1.0)


@pytest.mark.parametrize("noisy", [False, True])
def test_no_motion_and_rigid_co_motion(noisy):
    dec = _dec(af.no_motion, noisy)
    q = dec.r_over_R.values
    _check(dec, {k: np.ones_like(q) for k in ("a_r", "b_r", "a_theta", "b_theta")}, noisy)
    # nothing decays: no decay length is claimed from noise
    assert np.isnan(dec.attrs["xi_ar_over_R"]) and np.isnan(dec.attrs["xi_br_over_R"])
    co = _dec(af.co_motion, noisy)
    for k in ("a_r", "a_theta"):
        assert np.max(np.abs(co[k].values)) < TOL[noisy][k]
    # with nothing to shape, b is not identifiable: an honest NaN
    assert np.all(np.isnan(co.b_r.values)) and np.all(np.isnan(co.b_theta.values))
    assert np.isnan(co.attrs["xi_br_over_R"])


@pytest.mark.parametrize("noisy", [False, True])
def test_potential_flow_parameters(noisy):
    dec = _dec(af.potential, noisy)
    _check(dec, af.potential_params(dec.r_over_R.values), noisy)
    assert np.isnan(dec.attrs["xi_br_over_R"])  # b_r - 1 = 0: nothing decays


@pytest.mark.parametrize("noisy", [False, True])
def test_stream_function_field_parameters_and_decay_lengths(noisy):
    # b_r - 1 decays too: a_r, b_r known exactly (a_theta, b_theta only for constant b below)
    sf = af.StreamField(R, xi_a=0.5, xi_b=1.85, beta=0.3)
    dec = _dec(sf, noisy, seed=1)
    _check(dec, sf.params(dec.r_over_R.values), noisy)
    tol = 0.05 if noisy else 0.01
    assert dec.attrs["xi_ar_over_R"] == pytest.approx(0.5, rel=tol)
    assert dec.attrs["xi_br_over_R"] == pytest.approx(1.85, rel=tol)
    assert dec.attrs["xi_ar_ci_low"] < dec.attrs["xi_ar_over_R"] < dec.attrs["xi_ar_ci_high"]
    # constant b = 1.3: all four parameters known
    sfc = af.StreamField(R, xi_a=0.7, xi_b=None, beta=0.3)
    decc = _dec(sfc, noisy, seed=2)
    _check(decc, sfc.params(decc.r_over_R.values), noisy)
    assert decc.attrs["xi_ar_over_R"] == pytest.approx(0.7, rel=tol)


def test_too_little_data_gives_nan_not_a_number():
    st = steady_state(af.make_field(af.potential))
    X, Z = np.meshgrid(st.x_rel.values, st.z_rel.values)
    cut = st.copy(deep=True)
    far = np.hypot(X, Z) > 2.45 * R
    cut["A_x"] = cut.A_x.where(~far)
    cut["A_z"] = cut.A_z.where(~far)
    half = cut.copy(deep=True)
    dec = decompose(cut)
    q = dec.r_over_R.values
    assert np.all(np.isnan(dec.a_r.values[q > 2.5])) and np.all(np.isfinite(dec.a_r.values[q < 2.4]))
    # one side of theta = 0 missing: no fit (the shape is not constrained)
    half["A_x"] = half.A_x.where(X <= 0)
    assert np.all(np.isnan(decompose(half).a_r.values))


def test_fit_profile_is_robust_and_decay_length_has_honest_ci():
    rng = np.random.default_rng(0)
    th = np.linspace(-np.pi / 2, np.pi / 2, 60)
    y = 0.7 * np.cos(1.4 * th) + rng.normal(0, 0.01, th.size)
    y[[5, 20, 41]] += 1.0  # outliers
    fit = fit_profile(th, y, kind="cos")
    assert fit["a"] == pytest.approx(0.7, abs=0.01) and fit["b"] == pytest.approx(1.4, abs=0.02)
    fit = fit_profile(th, 0.9 * np.sin(0.8 * th), kind="sin")
    assert fit["a"] == pytest.approx(0.9, abs=1e-6) and fit["b"] == pytest.approx(0.8, abs=1e-6)
    assert np.isnan(fit_profile(th[:5], y[:5], kind="cos")["a"])
    q = np.linspace(1.1, 3.0, 20)
    cover = 0
    for seed in range(20):
        r2 = np.random.default_rng(seed)
        yy = 0.8 * np.exp(-(q - 1) / 0.6) + r2.normal(0, 0.01, q.size)
        d = decay_length(q, yy, np.full(q.size, 0.01))
        cover += d["xi_ci"][0] <= 0.6 <= d["xi_ci"][1]
    assert cover >= 16  # a 95 % interval covers the truth in (nearly) 19 of 20 cases
    assert np.isnan(decay_length(q, np.zeros_like(q) + 1e-4 * np.sin(q), np.full(q.size, 0.01))["xi"])


def test_fit_errors_from_the_linearised_influence_match_the_spread_of_the_fits():
    # the errors of a_r, b_r, ... propagate each frame's share through the fit's linearised influence;
    # with the soft-L1 scale at one residual spread the loss bends within the noise and the influence
    # overstated the variance by 20 % (curve tests too conservative, issue 15); at two, within 12 %
    from compare.decompose import fit_profile

    rng = np.random.default_rng(3)
    th = np.linspace(-np.pi / 2, np.pi / 2, 40)
    sig = 0.02
    est, var = [], []
    for _ in range(600):
        y = 0.8 * np.cos(1.3 * th) + sig * rng.standard_normal(th.size)
        f = fit_profile(th, y, kind="cos", sigma=np.full(th.size, sig))
        est.append((f["a"], f["b"]))
        var.append(np.sum(f["influence"] ** 2, axis=1) * sig**2)
    ratio = np.var(est, axis=0) / np.mean(var, axis=0)
    assert np.all((ratio > 0.88) & (ratio < 1.12)), ratio


def test_cubic_samples_leave_no_discretisation_bias_in_a_theta():
    # bilinear samples (of the frames onto the co-moving box and of A onto the half circles) flatten
    # the curved profiles next to the intruder: a_theta came out 0.0019 low at 1.4 R (0.7 standard
    # errors of the calibration's noise); cubic convolution is exact for quadratic fields
    sfc = af.StreamField(R, xi_a=0.7, xi_b=None, beta=0.3)
    q = np.array([1.4, 1.6, 2.0, 2.5])
    dec = decompose(steady_state(af.make_field(sfc, nt=10)), r_over_R=q)
    truth = sfc.params(q)
    for k in ("a_r", "b_r", "a_theta", "b_theta"):
        assert np.max(np.abs(dec[k].values - truth[k])) < 2e-4, k
