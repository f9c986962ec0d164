"""The error model: calibrated intervals under spatially correlated noise, time correlation, divergence noise."""

import numpy as np
import pytest
from scipy import stats
from scipy.ndimage import gaussian_filter

from compare.decompose import decompose
from compare.kinematics import kinematics
from compare.steady import steady_state
from synthetic_data import analytic_fields as af

R = af.R_DEFAULT
SF = af.StreamField(R, xi_a=0.7, xi_b=None, beta=0.3)  # b constant: all four parameters known
RADII = np.array([1.5, 2.0, 2.5])


def _noisy(clean, seed, *, sigma=0.05, length=1.0):
    """``clean`` plus noise of sd ``sigma`` v per component, white smoothed over ``length`` nodes, per frame.

    Built here rather than with make_field(noise_length=...) so that the same test runs on older
    trees (it fails there: their intervals ignored the correlation).
    """
    rng = np.random.default_rng(seed)
    ds = clean.copy(deep=True)
    delta = np.zeros((17, 17))
    delta[8, 8] = 1.0
    gain = np.sqrt(np.sum(gaussian_filter(delta, length, mode="constant") ** 2))
    v = ds["intruder_v"].values[:, None, None]
    for c in ("u_x", "u_z"):
        e = gaussian_filter(rng.standard_normal(ds[c].shape), (0, length, length), mode="reflect") / gain
        ds[c] = ds[c] + sigma * v * e  # NaN (masked, outside) stays NaN
    return ds


def test_intervals_cover_the_truth_under_spatially_correlated_noise():
    # 40 realisations of noise correlated over one node (as PIV windows and CG kernels make it); the
    # intervals that took the samples as independent gave a normalised error spread of 1.17 (issue 15).
    # The truth is the noise-free field's result: at R/dx = 6 the method's own discretisation error
    # (about 0.3 standard errors here) is no noise, and no noise model should contain it.
    clean = af.make_field(SF, dx=R / 6, nt=20)
    radii = np.round(np.arange(1.3, 2.71, 0.2), 2)  # (20 frames at R/dx = 6: near 93-94 %)
    ref = decompose(steady_state(clean), r_over_R=radii)
    truth = {p: ref[p].values for p in SF.params(radii)}
    z, covered = {p: [] for p in truth}, []
    for seed in range(40):
        dec = decompose(steady_state(_noisy(clean, seed)), r_over_R=radii)
        # the 95 % interval: t quantile of the errors' effective degrees of freedom (normal if not given)
        q = stats.t.ppf(0.975, dec.attrs["noise_dof"]) if "noise_dof" in dec.attrs else 1.96
        for p, t in truth.items():
            z[p].append((dec[p].values - t) / dec[p + "_err"].values)
            covered.extend(np.abs(z[p][-1]) <= q)
    allz = np.concatenate([np.ravel(v) for v in z.values()])
    assert np.isfinite(allz).all()
    assert 0.93 <= np.mean(covered) <= 0.97, (np.mean(covered), {p: float(np.std(v)) for p, v in z.items()})
    assert np.std(allz) <= 1.1  # (a t distribution of 19 dof has sd 1.06)


def test_integrated_time_of_independent_and_correlated_frames():
    from compare.errors import integrated_time

    rng = np.random.default_rng(0)
    for rho, want in ((0.0, 1.0), (0.5, 3.0)):
        e = rng.standard_normal((200, 300))
        x = e.copy()
        for t in range(1, 200):
            x[t] = rho * x[t - 1] + np.sqrt(1 - rho**2) * e[t]
        x -= x.mean(axis=0)
        assert integrated_time(x, np.arange(200)) == pytest.approx(want, rel=0.1)


@pytest.mark.parametrize("rho", [0.3, 0.5])
def test_variance_of_a_mean_of_40_correlated_frames_is_unbiased(rho):
    # the pooled autocorrelation of mean-removed series, each normalised by its own rms, is biased
    # low by O(rho / n) beyond the removed mean (a ratio): tau of 40 AR(1) frames came out 2-3 % low,
    # which a test over ~1000 effective nodes sees (issue 15); and the window sums sum_k rho_k where
    # 40 frames have sum_k (1 - k / n) rho_k
    from compare.errors import integrated_time, sum_variance

    n, q = 40, 100
    rng = np.random.default_rng(5)
    true = (1 + 2 * sum((1 - k / n) * rho**k for k in range(1, n))) / n  # Var of the mean, unit variance
    ratio = []
    for _ in range(40):
        x = np.empty((n, q))
        x[0] = rng.standard_normal(q)
        for t in range(1, n):
            x[t] = rho * x[t - 1] + np.sqrt(1 - rho**2) * rng.standard_normal(q)
        s = (x - x.mean(axis=0)) / n
        ratio.append(np.mean(sum_variance(s, tau=integrated_time(s, np.arange(n)))) / true)
    assert np.mean(ratio) == pytest.approx(1.0, abs=0.015)


def test_divergence_noise_is_the_rms_of_a_divergence_free_field():
    # correlated in space (2 nodes) and from frame to frame: independent-node propagation overstated it
    ds = af.make_field(SF, noise=0.05, holes=0.05, seed=4, noise_length=2.0, noise_rho=0.5)
    kin = kinematics(steady_state(ds))
    assert kin.attrs["divergence_noise_rms"] == pytest.approx(kin.attrs["divergence_rms"], rel=0.2)
    assert kin.attrs["divergence_zero_within_noise"] == 1


def test_per_vector_uncertainties_are_a_floor():
    ds = af.make_field(SF, dx=R / 6, nt=20, noise=0.01, seed=1)
    big = 0.2 * np.abs(ds["intruder_v"].values)[:, None, None] * np.isfinite(ds["u_x"].values)
    ds["u_x_err"] = ds["u_x"] * 0 + big
    ds["u_z_err"] = ds["u_z"] * 0 + big
    st = steady_state(ds)
    st0 = steady_state(ds.drop_vars(["u_x_err", "u_z_err"]))
    # 0.2 v per vector over 20 frames: 0.2 / sqrt(20) on A, far above what the 0.01 scatter says
    med = np.nanmedian(st["A_x_err"].values)
    assert med == pytest.approx(0.2 / np.sqrt(20), rel=0.15) and med > 5 * np.nanmedian(st0["A_x_err"].values)
    d, d0 = decompose(st, r_over_R=RADII), decompose(st0, r_over_R=RADII)
    assert np.all(d["a_r_err"].values > 3 * d0["a_r_err"].values)


def test_integrated_time_of_a_correlation_faster_than_exponential():
    # the divergence and shear of moving, smoothed noise decorrelate like a Gaussian in the lag; an
    # exponential fitted to the leading lags overstated tau by 17 % here (5 % on the calibration's
    # divergence, which made its test reject 1 % instead of 5 %)
    from compare.errors import integrated_time

    rng = np.random.default_rng(1)
    h = np.exp(-0.5 * (np.arange(-6, 7) / 1.0) ** 2)
    h /= np.sqrt(np.sum(h**2))
    acf = np.correlate(h, h, "full")  # lags -12..12
    k = np.abs(np.arange(-12, 13))
    want = np.sum(acf * (1 - k / 40))  # 3.45 frames: tau of 40 frames (3.54 for many)
    got = []
    for _ in range(10):
        e = rng.standard_normal((52, 300))
        x = np.stack([np.convolve(e[:, j], h, mode="valid") for j in range(300)], axis=1)
        got.append(integrated_time(x - x.mean(axis=0), np.arange(40)))
    assert np.mean(got) == pytest.approx(want, rel=0.05)


@pytest.mark.parametrize("peak", [0.0, 10.0])
def test_error_of_a_maximum_whether_nodes_tie_or_one_dominates(peak):
    # the maximum of 200 nodes of equal truth (pure noise, as A'_rms of a uniform noise) spreads far
    # less than any node; the bootstrap of max(values + W) alone gave twice its spread (issue 15)
    from compare.errors import max_error

    rng = np.random.default_rng(2)
    mu = np.zeros(200)
    mu[7] = peak / np.sqrt(40)  # peak in units of the mean's noise
    maxima, errs = [], []
    for _ in range(200):
        x = mu + rng.standard_normal((40, 200))
        v = x.mean(axis=0)
        maxima.append(v.max())
        errs.append(max_error(v, (x - v) / 40, tau=1.0))
    assert np.sqrt(np.mean(np.square(errs))) == pytest.approx(np.std(maxima), rel=0.12)


def test_degrees_of_freedom_follow_the_kurtosis_of_the_shares():
    # a squared noise (|A'|^2 of two normal components: exponential, kurtosis 9) estimates its own
    # variance from 40 frames as well as about 9 normal frames would (the sample kurtosis of 40
    # frames is biased low: about 16 here, still far from the 39 of normal shares)
    from compare.errors import frames_dof

    rng = np.random.default_rng(4)
    x = rng.standard_normal((40, 500))
    q = x**2 + rng.standard_normal((40, 500)) ** 2
    assert frames_dof(x - x.mean(axis=0), tau=1.0) == pytest.approx(39.0)
    assert 8.0 < frames_dof(q - q.mean(axis=0), tau=1.0) < 20.0
    assert frames_dof(x - x.mean(axis=0), tau=2.0) == pytest.approx(19.0)
