"""The verdicts' statistics on seeded synthetic data: the null of a curve test."""

import numpy as np
import pytest

from compare.verdicts import _trace_sq


@pytest.mark.parametrize("neff", [20, 40])
def test_trace_of_the_squared_correlation_between_radii_is_unbiased(neff):
    # 12 radii correlated 0.85 apart (as adjacent radii share nodes), estimated from neff frames:
    # tr(R^2) sets the null's effective number of radii; the estimate squared is 4 % high at 20
    # frames, and the correction that took every pair as uncorrelated made it 13 % low
    K = 12
    idx = np.arange(K)
    Rt = 0.85 ** np.abs(idx[:, None] - idx[None, :])
    L = np.linalg.cholesky(Rt)
    rng = np.random.default_rng(3)
    got = []
    for _ in range(300):
        x = rng.standard_normal((neff, K)) @ L.T
        C = np.cov(x.T)
        d = np.sqrt(np.diag(C))
        got.append(_trace_sq(C / np.outer(d, d), neff))
    assert np.mean(got) == pytest.approx(np.sum(Rt**2), rel=0.02)
