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
