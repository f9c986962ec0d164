"""Normalised median test, replacement and smoothing on lattices with known content."""

import numpy as np
import pytest

from piv.validate import normalized_median_test, replace_invalid, smooth_field


def _smooth_field(shape=(30, 40), seed=0, noise=0.03):
    rng = np.random.default_rng(seed)
    r, c = np.indices(shape)
    u = 2.0 + 0.05 * c + 0.02 * r + noise * rng.standard_normal(shape)
    v = -1.0 + 0.03 * r + noise * rng.standard_normal(shape)
    return u, v


def test_median_test_flags_injected_outliers_only():
    u, v = _smooth_field()
    rng = np.random.default_rng(1)
    idx = rng.choice(u.size, 25, replace=False)
    u.flat[idx] += rng.choice([-1, 1], 25) * rng.uniform(1.0, 5.0, 25)
    truth = np.zeros(u.shape, bool)
    truth.flat[idx] = True
    out = normalized_median_test(u, v, threshold=2.0, eps=0.1)
    assert np.array_equal(out, truth)


def test_median_test_keeps_noise_and_steep_gradients_at_borders():
    u, v = _smooth_field(noise=0.03)
    assert not normalized_median_test(u, v).any()
    r, c = np.indices((20, 20))
    steep = 0.8 * r.astype(float)                     # 0.8 px per node: strong shear
    assert not normalized_median_test(steep, np.zeros_like(steep)).any()


def test_median_test_ignores_nan_neighbours():
    u, v = _smooth_field()
    u[10, 10] += 3.0
    u[9, 9] = v[9, 9] = np.nan                        # a masked neighbour
    out = normalized_median_test(u, v)
    assert out[10, 10] and not out[9, 9]


def test_residual_is_the_distance_from_the_neighbours_median():
    r, c = np.indices((12, 14)).astype(float)
    out, res = normalized_median_test(0.3 * c - 0.1 * r, 0.2 * r, return_residual=True)
    # linear field: none inside; the border's 3x3 block is shifted inwards, off-centre, so there
    # the residual is one node's change (the test normalises it by the neighbours' spread)
    assert not out.any() and np.allclose(res[1:-1, 1:-1], 0.0, atol=1e-12)
    assert np.all(res[0, 1:-1] > 0.1)
    rng = np.random.default_rng(3)
    u = 0.3 * c + 0.5 * rng.standard_normal(c.shape)
    v = 0.5 * rng.standard_normal(c.shape)
    _, res = normalized_median_test(u, v, return_residual=True)
    # each component: a normal sample minus the median of 8 others, sd ~1.1 sigma; the norm's
    # median (Rayleigh) ~1.18 x that: ~0.65 for sigma = 0.5
    assert 0.45 < np.median(res) < 0.85
    u[:, :3] = np.nan                                 # nodes beside the hole with < 5 neighbours
    _, res = normalized_median_test(u, v, return_residual=True)
    assert np.isnan(res[:, :3]).all() and np.isfinite(res[:, 5:]).all()


def test_balanced_nodes_beside_a_hole_wait_for_a_full_neighbourhood():
    """A steep linear field (1 px a node) beside a hole: the node on the hole's edge has its
    neighbours on one side, whose median lags it by a node's step; unbalanced it is rejected
    (a right vector), balanced it is kept. A real outlier with all 8 neighbours is still caught."""
    r, c = np.indices((9, 12)).astype(float)
    u = 1.0 * c
    v = 0.0 * c
    u[:, :3] = np.nan                                  # the mask
    v[:, :3] = np.nan
    edge = (4, 3)
    assert normalized_median_test(u, v)[edge]          # the false alarm of the plain test
    beside = np.zeros(u.shape, bool)
    beside[:, 3] = True
    assert not normalized_median_test(u, v, balanced=beside)[edge]
    u[4, 6] += 3.0
    beside[:, 5:8] = True
    assert normalized_median_test(u, v, balanced=beside)[4, 6]


def test_median_test_on_vector_norm():
    u, v = _smooth_field()
    v[5, 5] += 2.0                                    # outlier in the other component only
    assert normalized_median_test(u, v)[5, 5]


def test_replace_is_exact_on_linear_fields():
    r, c = np.indices((12, 15)).astype(float)
    u = 0.3 * c - 0.2 * r + 1.0
    v = 0.1 * r
    bad = np.zeros(u.shape, bool)
    bad[3, 4] = bad[7, 9] = bad[5, 12] = True        # isolated interior holes
    ur, vr, left = replace_invalid(np.where(bad, 99.0, u), v, bad)
    assert not left.any()
    assert np.allclose(ur, u, atol=1e-12) and np.allclose(vr, v, atol=1e-12)


def test_replace_fills_blocks_and_keeps_masked_nan():
    u, v = _smooth_field(noise=0.0)
    bad = np.zeros(u.shape, bool)
    bad[10:14, 10:14] = True                          # a 4x4 hole: filled from its rim inwards
    masked = np.zeros(u.shape, bool)
    masked[0:3, 0:3] = True
    u_in = np.where(masked, np.nan, u)
    v_in = np.where(masked, np.nan, v)
    ur, vr, left = replace_invalid(u_in, v_in, bad)
    assert not left.any() and np.all(np.isfinite(ur[bad]))
    assert np.abs(ur[bad] - u[bad]).max() < 0.1      # the smooth field's value
    assert np.all(np.isnan(ur[masked]))              # masked nodes are neither used nor filled
    assert np.array_equal(u_in[~bad & ~masked], ur[~bad & ~masked])


def test_plane_replacement_is_exact_beside_a_mask_where_the_mean_lags():
    """Next to a masked region a rejected node's valid neighbours all sit on one side: on a
    linear field their plane is exact, their mean is off by half a gradient step."""
    r, c = np.indices((10, 12)).astype(float)
    u = 0.4 * c - 0.25 * r + 2.0
    v = -0.3 * c + 0.1 * r
    masked = c < 3                                     # the intruder: NaN, never used
    bad = np.zeros(u.shape, bool)
    bad[2, 3] = bad[6, 3] = True                       # rejected vectors on the mask's edge
    bad[8, 9] = True                                   # and one in the open
    u_in = np.where(masked, np.nan, np.where(bad, 99.0, u))
    v_in = np.where(masked, np.nan, v)
    pu, pv, left = replace_invalid(u_in, v_in, bad, method="plane")
    mu, _, _ = replace_invalid(u_in, v_in, bad, method="mean")
    assert not left.any()
    assert np.allclose(pu[bad], u[bad], atol=1e-9) and np.allclose(pv[bad], v[bad], atol=1e-9)
    assert np.all(np.abs(mu[bad][:2] - u[bad][:2]) > 0.1)   # the mean is off on the edge
    assert np.all(np.isnan(pu[masked]))
    assert np.array_equal(pu[~bad & ~masked], u_in[~bad & ~masked])


def test_plane_replacement_falls_back_to_the_mean_without_support():
    """Neighbours on one line (a single lattice row) cannot fix a plane: the mean fill takes over."""
    u = np.arange(8.0)[None, :] * 0.5
    bad = np.zeros(u.shape, bool)
    bad[0, 4] = True
    pu, _, left = replace_invalid(np.where(bad, 99.0, u), u.copy(), bad, method="plane")
    assert not left.any() and pu[0, 4] == pytest.approx(2.0)   # mean of 1.5 and 2.5
    with pytest.raises(ValueError, match="method"):
        replace_invalid(u, u, bad, method="spline")


def test_replace_reports_unreachable_nodes():
    u = np.full((5, 5), np.nan)
    bad = np.ones((5, 5), bool)
    _, _, left = replace_invalid(u, u, bad)
    assert left.all()


def test_smooth_field_preserves_linear_and_damps_noise():
    r, c = np.indices((30, 30)).astype(float)
    lin = 0.1 * c + 0.05 * r
    su, sv = smooth_field(lin, lin, sigma=1.0)
    assert np.allclose(su[5:-5, 5:-5], lin[5:-5, 5:-5], atol=1e-9)
    noise = np.random.default_rng(2).standard_normal((30, 30))
    nu, _ = smooth_field(noise, noise, sigma=1.5)
    assert nu[5:-5, 5:-5].std() < 0.5 * noise.std()
    hole = lin.copy()
    hole[4, 4] = np.nan
    hu, _ = smooth_field(hole, hole, sigma=1.0)
    assert np.isnan(hu[4, 4]) and np.isfinite(hu[4, 5])


@pytest.mark.parametrize("call, words", [
    (lambda: normalized_median_test(np.zeros((3, 3)), np.zeros((3, 4))), "same shape"),
    (lambda: normalized_median_test(np.zeros((3, 3)), np.zeros((3, 3)), threshold=0), "positive"),
    (lambda: normalized_median_test(np.zeros((3, 3)), np.zeros((3, 3)), eps=-1), ">= 0"),
    (lambda: replace_invalid(np.zeros((3, 3)), np.zeros((3, 3)), np.zeros((2, 2), bool)), "one shape"),
    (lambda: normalized_median_test(np.zeros((3, 3)), np.zeros((3, 3)), balanced=np.zeros((2, 3), bool)),
     "one flag per node"),
    (lambda: smooth_field(np.zeros((3, 3)), np.zeros((3, 3)), sigma=0), "positive"),
])
def test_bad_inputs(call, words):
    with pytest.raises(ValueError) as err:
        call()
    assert words in str(err.value)
