"""The error model of the comparison: noise of time means that follows the data's correlation (docs/physics.md §5).

``A`` is a time mean, and every quantity judged downstream (a node of ``A``, a fit parameter, a
decay length, the divergence, a scalar) is, to first order, a linear functional ``q = g . A``.
Its noise is then a sum over frames, ``q - q_true = sum_t s_q(t)`` with ``s_q(t) = g . c(t)`` and
``c(t) = A'(t) / n`` (the frame's share of ``A`` at the nodes where it has data, 0 elsewhere).
Applying ``g`` to whole frames keeps the correlation of the fluctuations in space and between
components (a divergence-free ``A'`` gives divergence shares near zero); the correlation in time
enters through the integrated autocorrelation time of the fluctuations, pooled over the box
(:func:`integrated_time`).  :func:`sum_covariance` is the one estimator of
``Cov(sum_t s)``; the per-vector uncertainties a producer stores (``u_x_err``, ``u_z_err``) give a
floor under it (:func:`floor_variance`).
"""

from __future__ import annotations

import numpy as np

from compare.field import Grid

__all__ = ["frame_lattice", "frame_shares", "integrated_time", "sum_covariance", "sum_variance", "frames_dof",
           "quadratic_null", "bilinear_weights", "cubic_weights", "sample_nodes", "sample_shares", "floor_variance",
           "max_error", "t_quantile"]

def frame_lattice(t, dt) -> np.ndarray:
    """Integer frame index of each time (s) on a lattice of step ``dt`` (s); gaps stay gaps."""
    t = np.asarray(t, float)
    if t.size < 2 or not (np.isfinite(dt) and dt > 0):
        return np.arange(t.size)
    return np.rint((t - t[0]) / dt).astype(int)


def frame_shares(Ap, count, valid_A):
    """Each frame's share ``A'(t) / n`` of the noise of a time mean (0 where the frame has no data).

    Parameters
    ----------
    Ap : array (nt, ...)
        Fluctuations about the mean, NaN where the frame has no data.
    count : array (...)
        Frames with data per node.
    valid_A : bool array (...)
        Nodes where the mean is reported; elsewhere the share is NaN (so stencils and samples that
        would use them are NaN, as for ``A`` itself).
    """
    with np.errstate(invalid="ignore", divide="ignore"):
        c = np.where(np.isfinite(Ap), Ap, 0.0) / np.maximum(count, 1)
    return np.where(valid_A[None], c, np.nan)


def _pooled_acf_lag(z, k):
    """Pooled lag-k autocorrelation of the columns of z (nlat, q; NaN gaps), each column of unit rms."""
    p = z[: z.shape[0] - k] * z[k:]
    good = np.isfinite(p)
    return p[good].mean() if good.sum() >= 2 else np.nan


def _measured_acf(rho, present, n):
    """Expected pooled autocorrelation at lags 1..len(rho), as measured, of series whose true one is ``rho``.

    Each series is mean-removed and normalised by its own rms, so the measured ``r_k`` is a ratio
    of quadratic forms ``x' A_k x / x' x`` of the centred series, whose expectation is neither ``rho_k``
    nor the closed form ``(rho_k - b) / (1 - b)`` of the removed mean alone (``b = tau / n``): the
    ratio lowers it by another O(rho / n), 0.025 at lag 1 for AR(1) of rho 0.5 and 40 frames.  For
    Gaussian series on the frames ``present`` (bool, lattice; up to 600 of them) it is exact:
    ``sum_i c_i (V' A_k V)_ii`` over the eigenpairs ``(lambda_i, V_i)`` of the centred correlation,
    ``c_i = lambda_i int_0^inf (1 + 2 t lambda_i)^-1 prod_j (1 + 2 t lambda_j)^-1/2 dt``.  Beyond,
    the closed form with the ratio's second-order term
    ``(2 / n) (rho_k sum_j rho_j^2 - sum_j rho_j rho_(k-j))``.
    """
    rho = np.asarray(rho, float)
    K = rho.size
    pos = np.flatnonzero(present)
    nlat = int(present.size)
    full = np.zeros(nlat)
    full[0] = 1.0
    full[1: min(K, nlat - 1) + 1] = rho[: nlat - 1]
    if pos.size > 600:
        b = min((1 + 2 * float(np.sum(full[1:] * (1 - np.arange(1, nlat) / n)))) / n, 0.9)
        sym = np.concatenate([rho[::-1], [1.0], rho])
        conv = np.convolve(sym, sym)[sym.size - 1:][1: K + 1]
        return (rho - b) / (1 - b) + 2.0 / n * (rho * float(np.sum(sym**2)) - conv)
    m = pos.size
    C = full[np.abs(pos[:, None] - pos[None, :])]
    M = np.eye(m) - 1.0 / m
    lam, V = np.linalg.eigh(M @ C @ M)
    lam = np.clip(lam, 0.0, None)
    lam *= m / max(lam.sum(), 1e-300)
    u = np.linspace(-12.0, 12.0, 800)  # t = exp(u): the integrand is smooth in log t
    t = np.exp(u)[:, None]
    f = np.exp(-0.5 * np.log1p(2 * t * lam).sum(axis=1, keepdims=True)) * lam / (1 + 2 * t * lam) * t
    c = np.trapezoid(f, u, axis=0)
    Vl = np.zeros((nlat, m))
    Vl[pos] = V
    out = np.full(K, np.nan)
    for k in range(1, min(K, nlat - 1) + 1):
        cnt = int(np.sum(present[:-k] & present[k:]))
        if cnt:
            out[k - 1] = m / cnt * float(np.sum(c * np.sum(Vl[:-k] * Vl[k:], axis=0)))
    return out


def integrated_time(S, lattice, *, n: int | None = None) -> float:
    """Integrated autocorrelation time (frames) of the series ``S`` (nt, q), pooled over its columns.

    The pooled autocorrelation ``r_k`` (each column normalised to unit rms, so every series counts
    alike) of series whose mean was removed is biased low at every lag: by about ``b = tau / n``
    for the removed mean, ``r_k = (rho_k - b) / (1 - b)``, and by the normalisation (a ratio: another
    O(rho / n)).  An exponential ``exp(-k / tau_e)`` is fitted to the leading lags (down to 0.1) as
    they are expected to be measured (:func:`_expected_acf`, exact for Gaussian series); the
    difference between its expected and its true autocorrelation is the bias removed from ``r_k``
    (the closed form above beyond 600 frames).  The corrected ``rho_k`` is summed over its initial
    monotone sequence (Geyer 1992: the lags while it is positive and not above the lag before) and the
    fitted exponential beyond, each lag weighted by the share of frame pairs it has
    (``1 - k / n`` without gaps): ``tau = 1 + 2 sum_k (n_k / n) rho_k``, so that
    ``Var(sum_t s) = sum_t s^2 tau / (1 - tau / n)`` (:func:`sum_covariance`) is unbiased at any ``n``
    (the sum of ``rho_k`` alone is the limit of many frames, 3 % high for rho 0.5 and 40 frames).
    The window matters for the derivatives of the noise (divergence, shear), whose correlation
    falls faster than exponentially: the exponential alone overstated their ``tau`` by 5 %
    (benchmarks/results/stats_calibration.md).
    """
    from scipy.optimize import minimize_scalar

    S = np.asarray(S, float)
    if S.ndim == 1:
        S = S[:, None]
    nt = S.shape[0]
    n = nt if n is None else n
    lattice = np.asarray(lattice, int)
    if nt < 4:
        return 1.0
    with np.errstate(invalid="ignore", divide="ignore"):
        rms = np.sqrt(np.mean(S**2, axis=0))
    keep = np.isfinite(rms) & (rms > 0)
    if not keep.any():
        return 1.0
    nlat = int(lattice.max()) + 1
    z = np.full((nlat, int(keep.sum())), np.nan)
    z[lattice] = S[:, keep] / rms[keep]
    meas = []
    for k in range(1, max(2, nlat // 4)):
        r = _pooled_acf_lag(z, k)
        if not np.isfinite(r):
            break
        meas.append(r)
    if not meas:
        return 1.0
    meas = np.array(meas)
    lead = np.flatnonzero(meas < 0.1)
    nfit = int(lead[0] + 1) if lead.size else meas.size
    lags = np.arange(1.0, meas.size + 1)

    present = np.zeros(nlat, bool)
    present[lattice] = True
    pairs = np.array([np.sum(present[:-k] & present[k:]) for k in range(1, nlat)], float) / n  # n_k / n

    def model(log_te):  # the closed form of the measured autocorrelation (the removed mean only)
        e1 = np.exp(-1.0 / np.exp(log_te))
        b = min((1 + 2 * float(np.sum(pairs * e1 ** np.arange(1, nlat)))) / n, 0.9)
        return (e1**lags - b) / (1 - b)

    res = minimize_scalar(lambda q: np.sum((model(q)[:nfit] - meas[:nfit]) ** 2),
                          bounds=(np.log(1e-3), np.log(max(nlat, 2.0))), method="bounded")
    e1 = np.exp(-1.0 / float(np.exp(res.x)))
    every = np.arange(1.0, nlat)
    est = e1**every  # the true autocorrelation at every lag, first from the exponential
    for _ in range(3):  # rho = r - (E[r | est] - est): the bias at the last estimate, model-free
        rho = meas - (_measured_acf(est, present, n)[: meas.size] - est[: meas.size])
        stop = np.flatnonzero(~(rho > 0) | (rho > np.concatenate([[1.0], rho[:-1]])))
        K = int(stop[0]) if stop.size else rho.size  # lags 1..K summed as measured
        tot = float(np.sum(pairs[:K] * rho[:K]))
        # where the sequence was cut by noise or the last lag, not by reaching zero: the exponential's tail
        cut = (not stop.size or rho[K] > 0) and e1 < 1 - 1e-12
        last = rho[K - 1] if K else 1.0
        if cut and K < pairs.size:
            tot += last * float(np.sum(pairs[K:] * e1 ** np.arange(1, pairs.size - K + 1)))
        tau = float(min(1 + 2 * tot, 0.5 * n))
        est = np.concatenate([rho[:K], last * e1 ** np.arange(1, nlat - K) if cut else np.zeros(nlat - 1 - K)])
    return tau


def sum_covariance(S, *, tau: float, n: int | None = None) -> np.ndarray:
    """``Cov(sum_t s(t))`` of series ``S`` (nt, q) with integrated time ``tau`` (frames): (q, q).

    ``sum_t s s^T`` counts each frame once; ``tau`` (:func:`integrated_time`) turns that into the
    variance of a sum of correlated frames, and ``1 / (1 - tau / n)`` undoes the removed mean.
    """
    S = np.nan_to_num(np.asarray(S, float))
    if S.ndim == 1:
        S = S[:, None]
    n = S.shape[0] if n is None else n
    return (S.T @ S) * tau / max(1.0 - tau / n, 0.1)


def sum_variance(S, *, tau: float, n: int | None = None) -> np.ndarray:
    """The diagonal of :func:`sum_covariance`: ``Var(sum_t s)`` of each column of ``S`` (nt, ...)."""
    S = np.asarray(S, float)
    n = S.shape[0] if n is None else n
    return np.nansum(S**2, axis=0) * tau / max(1.0 - tau / n, 0.1)


def frames_dof(S, *, tau: float, n: int | None = None) -> float:
    """Degrees of freedom of :func:`sum_variance` from frames' shares ``S`` (nt, ...) of kurtosis ``k``.

    ``sum_t s^2`` over ``n / tau`` effective frames has a relative variance ``(k - 1) tau / n``, so
    ``dof = 2 n / (tau (k - 1)) - 1``: ``n / tau - 1`` for normal shares (``k = 3``), fewer for the
    heavy-tailed shares of a squared noise (``|A'|^2``: ``k`` near 9 at one node, which made the
    t test of ``A'_rms`` beneath reject 12 % of equal pairs at 5 %).  ``k`` is pooled over the columns
    and taken as at least 3.
    """
    S = np.asarray(S, float).reshape(len(S), -1)
    n = S.shape[0] if n is None else n
    m2 = np.nanmean(S**2, axis=0)
    ok = np.isfinite(m2) & (m2 > 0)
    if not ok.any() or not tau > 0:
        return np.nan
    kurt = float(np.mean(np.nanmean(S[:, ok] ** 4, axis=0) / m2[ok] ** 2))
    return float(max(2.0 * n / (tau * max(kurt - 1.0, 2.0)) - 1.0, 1.0))  # never more than normal shares


def _xcorr(a, b, shape):
    """``sum_i a(i) b(i + d)`` for every lag d (FFT, zero padded), summed over leading axes: (P, Q)."""
    fa = np.fft.rfft2(a, s=shape)
    fb = np.fft.rfft2(b, s=shape)
    x = np.conj(fa) * fb
    while x.ndim > 2:
        x = x.sum(axis=0)
    return np.fft.irfft2(x, s=shape)


def quadratic_null(shares, variances, mask, *, max_lag: int = 8, small: float = 0.05):
    """Null distribution of ``T = sum_{i in mask, c} e_c(i)^2`` for the noise ``e`` of independent fields.

    ``T ~ s chi2(nu)`` (Satterthwaite: ``s nu = E[T]``, ``2 s^2 nu = Var[T] = 2 tr(Sigma^2)``).
    ``Sigma`` between nodes ``i`` and ``j`` is ``sqrt(v(i) v(j)) rho(j - i)``, with ``rho`` the spatial
    correlation of the frame shares (and between components) measured over the mask at lags up to
    the first ring where every ``|rho| < small`` (at most ``max_lag`` nodes): the effective number of
    independent nodes ``nu`` then follows the data, where a covariance estimated from a few tens
    of effective frames could not.

    Parameters
    ----------
    shares : list of arrays (nt_k, C, nz, nx)
        Each field's frame shares (NaN or 0 outside the data).
    variances : list of arrays (C, nz, nx)
        Each field's variance of ``e`` per node and component.
    mask : bool array (nz, nx)
        Nodes in the statistic.

    Returns
    -------
    (s, nu, E[T])
    """
    mask = np.asarray(mask, bool)
    nz, nx = mask.shape
    shape = (2 * nz, 2 * nx)
    m = mask.astype(float)
    cnt = np.rint(_xcorr(m, m, shape))
    S = [np.where(mask, np.nan_to_num(np.asarray(x, float)), 0.0) for x in shares]
    sd = [np.where(mask, np.sqrt(np.nan_to_num(np.asarray(v, float))), 0.0) for v in variances]
    C = S[0].shape[1]
    mean = float(sum(np.sum(x**2) for x in sd))
    rho = []  # per source: (C, C, P, Q)
    with np.errstate(invalid="ignore", divide="ignore"):
        for x in S:
            e = np.array([np.sum(x[:, c] ** 2) / max(mask.sum(), 1) for c in range(C)])
            r = np.zeros((C, C) + shape)
            for c in range(C):
                for d in range(C):
                    if e[c] > 0 and e[d] > 0:
                        r[c, d] = np.where(cnt > 0, _xcorr(x[:, c], x[:, d], shape) / np.maximum(cnt, 1), 0.0) \
                            / np.sqrt(e[c] * e[d])
            rho.append(r)
    # lag window: rings of Chebyshev radius L until every |rho| < small
    di = np.fft.fftfreq(shape[0], 1.0 / shape[0]).astype(int)[:, None]
    dj = np.fft.fftfreq(shape[1], 1.0 / shape[1]).astype(int)[None, :]
    ring = np.maximum(np.abs(di), np.abs(dj))
    L = 0
    for L in range(1, min(max_lag, max(nz, nx) - 1) + 1):
        on = ring == L
        if max(float(np.max(np.abs(r[:, :, on]))) for r in rho) < small:
            L -= 1
            break
    win = (ring <= L) & (cnt > 0)
    tr2 = 0.0
    for a in range(len(S)):
        for b in range(len(S)):
            for c in range(C):
                for d in range(C):
                    w = _xcorr(sd[a][c] * sd[b][c], sd[a][d] * sd[b][d], shape)
                    tr2 += float(np.sum((rho[a][c, d] * rho[b][c, d] * w)[win]))
    if not (mean > 0 and tr2 > 0):
        return np.nan, np.nan, mean
    return tr2 / mean, mean**2 / tr2, mean


def max_error(values, shares, *, tau: float, n: int | None = None, draws: int = 200) -> float:
    """Standard error of ``max_i values_i`` by an antithetic multiplier bootstrap of the frames' shares (nt, N).

    A maximum is no linear functional: which node is largest changes with the noise, and when many
    nodes come close its spread is far below that of any one node (an extreme value).  Each draw
    ``W = sum_t w_t s(t)`` (``w`` standard normal, scaled for the time correlation ``tau``) has the
    noise of ``values``, and ``values + W``, ``values - W`` are two fields with independent noise
    (``values`` holds one noise already, ``W`` another of the same covariance): half the difference
    of their maxima has the spread of the maximum of one field, with the noise's spatial
    correlation, whether one node dominates or many tie (the spread of ``max(values + W)`` alone
    mixes in the fixed noise of ``values`` and overstated the error of a maximum of pure noise
    twofold).  Exact when the spread of the maximum scales with the noise's (one node, or a tie);
    between the two it is a little low.  Seeded: reproducible.
    """
    v = np.asarray(values, float).ravel()
    S = np.nan_to_num(np.asarray(shares, float).reshape(len(shares), -1))
    ok = np.isfinite(v)
    if not ok.any():
        return np.nan
    n = S.shape[0] if n is None else n
    rng = np.random.default_rng(0)
    w = rng.standard_normal((draws, S.shape[0])) * np.sqrt(tau / max(1.0 - tau / n, 0.1))
    W = w @ S[:, ok]
    half = 0.5 * (np.max(v[ok] + W, axis=1) - np.max(v[ok] - W, axis=1))
    return float(np.sqrt(np.mean(half**2)))


def t_quantile(dof, q: float = 0.975) -> float:
    """Student-t quantile for ``dof`` effective degrees of freedom (normal when large or unknown)."""
    from scipy import stats

    if not (np.isfinite(dof) and dof > 0):
        return float(stats.norm.ppf(q))
    return float(stats.t.ppf(q, max(dof, 1.0)))


def bilinear_weights(grid: Grid, x, z):
    """Node indices (k, 4) into ``grid``'s flattened (z, x) array and weights (k, 4) of bilinear samples.

    The same stencil as :func:`compare.steady.resample_bilinear` (edge cells clamped); samples outside
    the grid get weight 0 (they are NaN there and never used).
    """
    fi = (np.asarray(z, float).ravel() - grid.z0) / grid.dx
    fj = (np.asarray(x, float).ravel() - grid.x0) / grid.dx
    nz, nx = grid.shape
    i0 = np.clip(np.floor(fi).astype(int), 0, max(nz - 2, 0))
    j0 = np.clip(np.floor(fj).astype(int), 0, max(nx - 2, 0))
    ta = np.clip(fi - i0, 0.0, 1.0)
    tb = np.clip(fj - j0, 0.0, 1.0)
    i1 = np.minimum(i0 + 1, nz - 1)
    j1 = np.minimum(j0 + 1, nx - 1)
    idx = np.stack([i0 * nx + j0, i0 * nx + j1, i1 * nx + j0, i1 * nx + j1], axis=1)
    w = np.stack([(1 - ta) * (1 - tb), (1 - ta) * tb, ta * (1 - tb), ta * tb], axis=1)
    inside = (fi >= -1e-9) & (fi <= nz - 1 + 1e-9) & (fj >= -1e-9) & (fj <= nx - 1 + 1e-9)
    return idx, np.where(inside[:, None], w, 0.0)


def _keys(t):
    """Keys' cubic convolution weights (a = -1/2) of the nodes at offsets -1, 0, 1, 2 from a sample at ``t``."""
    t = t[:, None]
    return np.concatenate([(-t**3 + 2 * t**2 - t) / 2, (3 * t**3 - 5 * t**2 + 2) / 2,
                           (-3 * t**3 + 4 * t**2 + t) / 2, (t**3 - t**2) / 2], axis=1)


def cubic_weights(grid: Grid, x, z, valid):
    """Node indices (k, 16) into ``grid``'s flattened (z, x) array and weights (k, 16) of cubic samples.

    Keys' cubic convolution over the 4 x 4 nodes around each sample: exact for quadratic fields,
    where bilinear interpolation misses ``t (1 - t) h^2 f'' / 2`` (it flattened the curved profiles of
    ``A`` next to the intruder and biased ``a_theta`` low by 0.7 standard errors at 1.2 R,
    benchmarks/results/stats_calibration.md).  Where the 4 x 4 stencil leaves the grid or meets an
    invalid node (``valid``, bool (nz, nx)) the sample is bilinear (:func:`bilinear_weights`, padded
    with zero weights); outside the grid every weight is 0.
    """
    nz, nx = grid.shape
    fi = (np.asarray(z, float).ravel() - grid.z0) / grid.dx
    fj = (np.asarray(x, float).ravel() - grid.x0) / grid.dx
    i1 = np.floor(fi).astype(int)
    j1 = np.floor(fj).astype(int)
    ii = i1[:, None] + np.arange(-1, 3)
    jj = j1[:, None] + np.arange(-1, 3)
    ok = (ii.min(axis=1) >= 0) & (ii.max(axis=1) < nz) & (jj.min(axis=1) >= 0) & (jj.max(axis=1) < nx)
    idx = (np.clip(ii, 0, nz - 1)[:, :, None] * nx + np.clip(jj, 0, nx - 1)[:, None, :]).reshape(-1, 16)
    w = (_keys(fi - i1)[:, :, None] * _keys(fj - j1)[:, None, :]).reshape(-1, 16)
    ok &= np.asarray(valid, bool).ravel()[idx].all(axis=1)
    bidx, bw = bilinear_weights(grid, x, z)
    pad_i = np.concatenate([bidx, np.repeat(bidx[:, :1], 12, axis=1)], axis=1)
    pad_w = np.concatenate([bw, np.zeros((bw.shape[0], 12))], axis=1)
    return np.where(ok[:, None], idx, pad_i), np.where(ok[:, None], w, pad_w)


def sample_nodes(field, idx, w):
    """Samples ``sum_f w[k, f] field[idx[k, f]]`` of a node field (nz, nx): NaN where a used node is NaN or
    the sample is outside the grid (all weights 0)."""
    f = np.asarray(field, float).ravel()[idx]
    with np.errstate(invalid="ignore"):
        out = np.sum(np.where(w != 0, f * w, 0.0), axis=1)
        bad = ~np.isfinite(np.where(w != 0, f, 0.0)).all(axis=1) | ~(np.abs(w).sum(axis=1) > 0)
    return np.where(bad, np.nan, out)


def sample_shares(shares_flat, idx, w):
    """Bilinear samples of every frame's shares (nt, nodes) at the stencils ``idx, w``: (nt, k)."""
    return np.einsum("tkf,kf->tk", np.nan_to_num(shares_flat[:, idx]), w)


def floor_variance(G, E_flat) -> np.ndarray:
    """Variance of ``G @ A`` (G: (q, nodes)) from independent per-node measurement variances ``E``."""
    return (np.asarray(G) ** 2) @ np.nan_to_num(E_flat)
