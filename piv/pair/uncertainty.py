"""Per-vector uncertainty of the final PIV pass (docs/physics.md §7): correlation statistics
(Wieneke 2015) within each window, the scatter of neighbouring windows, and replaced vectors'.

*Correlation statistics.* At the true displacement the correlation peak is symmetric,
``C(+1) = C(-1)``.  Written pixel by pixel, ``C(+1) - C(-1) = sum_x [a(x) b(x + e) - a(x + e) b(x)]``
(``e`` one pixel along an axis), a sum whose terms vanish one by one where the windows match and
scatter where noise makes them differ.  Their scatter gives the variance of the asymmetry, and the
three-point fit turns an asymmetry into a displacement: ``sigma_d = sigma_dC / (4 C1 ln(C0 / C1))``
for the Gaussian (``sigma_dC / (4 (C0 - C1))`` for the parabola), ``C1`` the mean of the two
neighbours.  Wieneke deforms the images again by the final vector so the windows match; here
window b is shifted by the vector's residual instead, to first order (``b + r . grad b`` after a
whole-pixel roll), which needs no further resampling.  With correlation averaging the fitted plane
is the weighted sum of a 3 x 3 block of overlapping windows: the per-pixel variance is the weighted
mean of theirs, multiplied by ``sum_y W(y)^2``, W the summed weight of the windows covering pixel y.

*Scatter.* A texture that changes between the frames (photoelastic fringes) moves a window's peak
coherently over the whole window, which no statistic inside it sees; windows that share no pixel
see other fringes, so the second differences of the windows' own vectors two lattice steps apart
measure it (:func:`scatter_uncertainty`).  A vector's uncertainty is the larger of the two.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from piv.pair.peak import Subpixel, _offset3

__all__ = ["window_uncertainty", "scatter_uncertainty", "replaced_uncertainty", "error_correlation"]


@njit(cache=True)
def _argmax2(plane):
    h, w = plane.shape
    bi, bj, best = 0, 0, plane[0, 0]
    for i in range(h):
        for j in range(w):
            if plane[i, j] > best:
                best = plane[i, j]
                bi, bj = i, j
    return bi, bj


@njit(cache=True, fastmath=True)
def _asymmetry_variance(d, axis, lag):
    """Variance of the sum of the terms d (w x w) about their mean: independent terms (lag 0), or
    with the covariance of neighbours along ``axis`` (lag 1), which white noise makes negative:
    pixel i's noise enters the terms at i - e and i with opposite signs. Float32 within a row,
    float64 across rows, and one loop per axis without branches: the rows vectorise (2.6 x faster)."""
    w = d.shape[0]
    m = 0.0
    for i in range(w):
        r = np.float32(0.0)
        for j in range(w):
            r += d[i, j]
        m += r
    m = np.float32(m / (w * w))
    v0 = 0.0
    v1 = 0.0
    for i in range(w):
        r0 = np.float32(0.0)
        r1 = np.float32(0.0)
        if axis == 0 and i + 1 < w:
            for j in range(w):
                x = d[i, j] - m
                r0 += x * x
                r1 += x * (d[i + 1, j] - m)
        elif axis == 0:
            for j in range(w):
                x = d[i, j] - m
                r0 += x * x
        else:
            for j in range(w - 1):
                x = d[i, j] - m
                r0 += x * x
                r1 += x * (d[i, j + 1] - m)
            x = d[i, w - 1] - m
            r0 += x * x
        v0 += r0
        v1 += r1
    if lag == 0:
        return v0
    return max(v0 + 2.0 * v1, 0.25 * v0)  # a floor against the rare sample that cancels


@njit(cache=True, fastmath=True, inline="always")
def _products(at, bt, axis, d):
    """d = a(x) b(x + e) - a(x + e) b(x) (e one pixel along ``axis``, circular); returns the sum of
    both products. Written without index tables so the rows vectorise."""
    w = at.shape[0]
    s1 = 0.0
    for i in range(w):
        i2 = (i + 1) % w if axis == 0 else i
        r = np.float32(0.0)
        if axis == 0:
            for j in range(w):
                p = at[i, j] * bt[i2, j]
                q = at[i2, j] * bt[i, j]
                r += p + q
                d[i, j] = p - q
        else:
            for j in range(w - 1):
                p = at[i, j] * bt[i, j + 1]
                q = at[i, j + 1] * bt[i, j]
                r += p + q
                d[i, j] = p - q
            p = at[i, w - 1] * bt[i, 0]
            q = at[i, 0] * bt[i, w - 1]
            r += p + q
            d[i, w - 1] = p - q
        s1 += r
    return s1


@njit(cache=True, fastmath=True)
def _window_statistics(wa, wb, planes, method, lag, out):
    """out[k] = (C0, C1 rows, C1 columns, var dC rows, var dC columns) of window k, its b shifted
    onto a by the peak of ``planes[k]`` (whole pixels rolled, the rest to first order)."""
    n, w, _ = wa.shape
    at = np.empty((w, w), dtype=np.float32)  # float32 rows vectorise; sums over rows in float64
    bt = np.empty((w, w), dtype=np.float32)
    rb = np.empty((w + 2, w + 2), dtype=np.float32)  # b rolled by the whole-pixel peak, wrapped by one
    d = np.empty((w, w), dtype=np.float32)
    ri = np.empty(w + 2, dtype=np.int64)
    ci = np.empty(w + 2, dtype=np.int64)
    for k in range(n):
        bi, bj = _argmax2(planes[k])
        c0 = planes[k, bi, bj]
        orow = np.float32(_offset3(planes[k, (bi - 1) % w, bj], c0, planes[k, (bi + 1) % w, bj], method))
        ocol = np.float32(_offset3(planes[k, bi, (bj - 1) % w], c0, planes[k, bi, (bj + 1) % w], method))
        ma = 0.0
        mb = 0.0
        for i in range(w):
            for j in range(w):
                ma += wa[k, i, j]
                mb += wb[k, i, j]
        ma = np.float32(ma / (w * w))
        mb = np.float32(mb / (w * w))
        # the roll through index tables: a modulo per sample (an integer division) cost more than the rest
        for i in range(w + 2):
            ri[i] = (i - 1 + bi) % w
            ci[i] = (i - 1 + bj) % w
        for i in range(w + 2):
            ii = ri[i]
            for j in range(w + 2):
                rb[i, j] = wb[k, ii, ci[j]]
        for i in range(w):
            for j in range(w):
                # b(x + s0 + r) ~ b(x + s0) + r . grad b (central differences, circular)
                gr = np.float32(0.5) * (rb[i + 2, j + 1] - rb[i, j + 1])
                gc = np.float32(0.5) * (rb[i + 1, j + 2] - rb[i + 1, j])
                bt[i, j] = rb[i + 1, j + 1] - mb + orow * gr + ocol * gc
                at[i, j] = wa[k, i, j] - ma
        s0 = 0.0
        for i in range(w):
            r = np.float32(0.0)
            for j in range(w):
                r += at[i, j] * bt[i, j]
            s0 += r
        out[k, 0] = s0
        for axis in range(2):
            out[k, 1 + axis] = 0.5 * _products(at, bt, axis, d)
            out[k, 3 + axis] = _asymmetry_variance(d, axis, lag)


@njit(cache=True)
def _combine(st, sel, nx, ny, weights, w, sr, sc, method, sig_r, sig_c):
    """sig_r[k], sig_c[k] (px): the fit's standard error for window k from the statistics of the
    windows summed into its plane (weights[|di|, |dj|], lattice steps sr, sc px)."""
    n = st.shape[0]
    where = np.full(nx * ny, -1, dtype=np.int64)
    for k in range(n):
        where[sel[k]] = k
    tot = np.empty(5)
    gain = np.full(512, np.nan)  # sum_y W(y)^2 / w^2 by which of the 3 x 3 block's windows are there
    for k in range(n):
        i0, j0 = sel[k] // nx, sel[k] % nx
        tot[:] = 0.0
        gsum = 0.0
        there = 0
        for di in range(-1, 2):
            for dj in range(-1, 2):
                i, j = i0 + di, j0 + dj
                if i < 0 or i >= ny or j < 0 or j >= nx or where[i * nx + j] < 0:
                    continue
                there |= 1 << (3 * (di + 1) + dj + 1)
                gm = weights[abs(di), abs(dj)]
                if gm == 0.0:
                    continue
                gsum += gm
                m = where[i * nx + j]
                for q in range(5):
                    tot[q] += gm * st[m, q]
        if np.isnan(gain[there]):
            ww = 0.0
            for di in range(-1, 2):
                for dj in range(-1, 2):
                    gm = weights[abs(di), abs(dj)]
                    if gm == 0.0 or not there >> (3 * (di + 1) + dj + 1) & 1:
                        continue
                    for ei in range(-1, 2):
                        for ej in range(-1, 2):
                            if not there >> (3 * (ei + 1) + ej + 1) & 1:
                                continue
                            oi = max(0.0, w - abs(di - ei) * sr)
                            oj = max(0.0, w - abs(dj - ej) * sc)
                            ww += gm * weights[abs(ei), abs(ej)] * oi * oj / (w * w)
            gain[there] = ww
        ww = gain[there]
        c0 = tot[0]
        for axis in range(2):
            c1 = tot[1 + axis]
            var = tot[3 + axis] / gsum * ww if gsum > 0.0 else np.nan
            if method == Subpixel.GAUSS3 and c1 > 1e-6 * c0 and c0 > c1:
                slope = 4.0 * c1 * np.log(c0 / c1)
            else:
                slope = 4.0 * (c0 - c1)
            s = np.sqrt(var) / slope if (slope > 0.0 and c0 > 0.0) else np.nan
            if axis == 0:
                sig_r[k] = s
            else:
                sig_c[k] = s


LAG = 1  # the default lag of window_uncertainty (px)


def window_uncertainty(wa, wb, planes, *, sel, nx, ny, weights=None, steps=(1.0, 1.0), method=0, lag=None):
    """Standard error (px) of the sub-pixel peak of each final window.

    Parameters
    ----------
    wa, wb : float32 arrays (n, w, w)
        The windows as correlated (deformed; intensity units).
    planes : float32 array (n, w, w)
        The planes whose peaks gave the vectors (the averaged ones with correlation averaging).
    sel : int array (n,)
        Flat lattice index of each window (ascending); ``nx, ny`` the lattice shape.
    weights : 2 x 2 array, optional
        Correlation-averaging weights ``[|di|, |dj|]`` (None: each window alone).
    steps : (float, float)
        Lattice steps (rows, columns) in px: how much neighbouring windows overlap.
    method : int
        piv.pair.peak.Subpixel code of the fit (the centroid is treated as the parabola).
    lag : {0, 1}, optional
        Asymmetry terms independent (0) or correlated with their neighbours along the axis (1;
        default :data:`LAG`).

    Returns
    -------
    sig_r, sig_c : float arrays (n,)
        Standard errors of the row and column displacement (px); NaN without a positive peak.
    """
    n = wa.shape[0]
    sig_r = np.full(n, np.nan)
    sig_c = np.full(n, np.nan)
    if n == 0:
        return sig_r, sig_c
    st = np.zeros((n, 5))
    _window_statistics(wa, wb, planes, int(method), int(LAG if lag is None else lag), st)
    wts = np.array([[1.0, 0.0], [0.0, 0.0]]) if weights is None else np.asarray(weights, dtype=np.float64)
    _combine(st, np.ascontiguousarray(sel, dtype=np.int64), int(nx), int(ny), wts, float(wa.shape[-1]),
             float(steps[0]), float(steps[1]), int(method), sig_r, sig_c)
    return sig_r, sig_c


def replaced_uncertainty(err, replaced, good, residual):
    """Standard uncertainty (px) of replaced vectors: how far the fill may lie from the flow there.

    A replaced vector is the plane (or mean) through its valid neighbours, so it carries their
    measurement error, which overlapping windows share rather than average out (the rms of the
    valid 5 x 5 neighbours' errors, not divided by their number), and the interpolation's error,
    which is the neighbours' disagreement with their own neighbours' median (the normalised median
    test's residual, px, both components: half its square per component), averaged over them.

    Parameters
    ----------
    err : float array (2, ny, nx)
        (column, row) standard errors (px) of the measured vectors.
    replaced, good : bool arrays (ny, nx)
        Nodes replaced, and nodes measured and kept.
    residual : float array (ny, nx)
        Normalised median test residual (px), NaN where not judged.

    Returns
    -------
    float array (2, ny, nx): ``err`` with the replaced nodes filled (NaN without a valid neighbour).
    """
    from scipy import ndimage

    def mean5(x, use):  # mean of x over the nodes ``use`` of each 5 x 5 neighbourhood
        with np.errstate(invalid="ignore", divide="ignore"):
            return (ndimage.uniform_filter(np.where(use, x, 0.0), 5, mode="constant")
                    / ndimage.uniform_filter(use.astype(float), 5, mode="constant"))

    out = np.array(err, dtype=np.float64, copy=True)
    res2 = np.where(np.isfinite(residual), np.asarray(residual, float), 0.0) ** 2
    judged = good & np.isfinite(residual)
    interp = np.where(judged.any(), np.nan_to_num(mean5(res2, judged)), 0.0)
    ok = good & np.isfinite(err[0]) & np.isfinite(err[1])
    for c in range(2):
        with np.errstate(invalid="ignore"):
            fill = np.sqrt(mean5(np.nan_to_num(err[c]) ** 2, ok) + 0.5 * interp)
        out[c][replaced] = fill[replaced]  # NaN where no valid neighbour
    return out


def _averaging_gain(weights, w, step):
    """sqrt(sum_mm' g_m g_m' overlap_mm') / sum_m g_m: the error of a weighted mean of the 3 x 3
    block's windows over one window's, their errors correlated as their shared pixels."""
    g = np.array([[weights[abs(i)][abs(j)] for j in (-1, 0, 1)] for i in (-1, 0, 1)], float)
    offs = [(i, j) for i in range(3) for j in range(3)]
    ww = 0.0
    for a in offs:
        for b in offs:
            ov = max(0.0, 1 - abs(a[0] - b[0]) * step[0] / w) * max(0.0, 1 - abs(a[1] - b[1]) * step[1] / w)
            ww += g[a] * g[b] * ov
    return np.sqrt(ww) / g.sum()


def error_correlation(weights=None, window=16, steps=(8.0, 8.0), half=3):
    """Correlation of the final vectors' errors between lattice nodes (1 at lag 0): ``(2 half + 1)^2``.

    Overlapping windows share pixels, and with correlation averaging a vector is the weighted mean of
    its 3 x 3 block of windows, so the errors of neighbouring vectors are not independent.  Windows
    ``d`` lattice steps apart share ``max(0, 1 - |d| step / window)`` of their pixels per axis, and a
    window's error is a sum over its pixels, so two windows' errors correlate as their shared area;
    two vectors' as ``sum_mm' g_m g_m' overlap(m, m' + lag)`` over their blocks (the expression of
    :func:`_averaging_gain` at a lag).  At 50 % overlap with the 4 / 2 / 1 weights it is 0.75 at one
    node, 0.30 at two, 0.05 at three (per axis; the 2D kernel is the product): a mean over many nodes
    has about (1 + 2 (0.75 + 0.30 + 0.05))^2 = 10 times the variance independent nodes would give.
    """
    g = np.array([[1.0]]) if weights is None else np.array(
        [[weights[abs(i)][abs(j)] for j in (-1, 0, 1)] for i in (-1, 0, 1)], float)
    b = g.shape[0] // 2
    lags = np.arange(-half, half + 1)

    def cov(li, lj):
        tot = 0.0
        for ai in range(-b, b + 1):
            for aj in range(-b, b + 1):
                for bi in range(-b, b + 1):
                    for bj in range(-b, b + 1):
                        di, dj = ai - bi - li, aj - bj - lj
                        ov = max(0.0, 1 - abs(di) * steps[0] / window) * max(0.0, 1 - abs(dj) * steps[1] / window)
                        tot += g[ai + b, aj + b] * g[bi + b, bj + b] * ov
        return tot

    c = np.array([[cov(i, j) for j in lags] for i in lags])
    return c / c[half, half]


def scatter_uncertainty(ou, ov, good, *, weights=None, window=16, steps=(8.0, 8.0)):
    """Standard error (px) of the final vectors from the scatter of the windows' own vectors.

    Windows k = ceil(window / step) lattice steps apart share no pixel (k = 2 at 50 % overlap), so the
    second difference ``e(i - k) - 2 e(i) + e(i + k)`` of their own vectors along a lattice axis has 6 times the
    variance of one window's error (a linear flow cancels); its mean square over the 3 x 3
    neighbourhood, both axes, gives a window's error, which the correlation averaging shrinks by
    :func:`_averaging_gain`.  A texture that changes between the frames (photoelastic fringes) errs
    coherently over a whole window, which no statistic within the window sees, but neighbouring
    windows see other fringes.

    Parameters
    ----------
    ou, ov : float arrays (ny, nx)
        The windows' own (column, row) displacements (px), before correlation averaging.
    good : bool array (ny, nx)
        Windows correlated with a peak.
    weights : 2 x 2 array, optional
        The correlation-averaging weights (None: none).
    window : int
        Window size (px); ``steps`` the lattice steps (rows, columns) px.

    Returns
    -------
    float array (2, ny, nx): (column, row) standard errors (px); NaN with fewer than 4 second differences.
    """
    from scipy import ndimage

    gain = 1.0 if weights is None else _averaging_gain(weights, float(window), steps)
    out = np.full((2,) + ou.shape, np.nan)
    for c, u in enumerate((ou, ov)):
        u = np.where(good, u, np.nan)
        s2 = np.zeros(u.shape)
        cnt = np.zeros(u.shape)
        for axis in (0, 1):
            k = max(1, int(np.ceil(window / steps[axis] - 1e-9)))  # steps to the first window sharing no pixel
            if u.shape[axis] <= 2 * k:
                continue
            d = np.full(u.shape, np.nan)
            mid, lo, hi = ([slice(None)] * 2 for _ in range(3))
            mid[axis], lo[axis], hi[axis] = slice(k, -k), slice(0, -2 * k), slice(2 * k, None)
            d[tuple(mid)] = u[tuple(lo)] - 2 * u[tuple(mid)] + u[tuple(hi)]
            ok = np.isfinite(d)
            s2 += ndimage.uniform_filter(np.where(ok, d * d, 0.0), 3, mode="constant")
            cnt += ndimage.uniform_filter(ok.astype(float), 3, mode="constant")
        with np.errstate(invalid="ignore", divide="ignore"):
            out[c] = np.where(cnt * 9 >= 4, np.sqrt(s2 / cnt / 6.0) * gain, np.nan)
    return out
