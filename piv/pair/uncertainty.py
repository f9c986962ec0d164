"""Per-vector uncertainty of the final pass by correlation statistics (Wieneke 2015; docs/physics.md §7).

At the true displacement the correlation peak is symmetric, ``C(+1) = C(-1)``.  Written pixel by
pixel, ``C(+1) - C(-1) = sum_x [a(x) b(x + e) - a(x + e) b(x)]`` (``e`` one pixel along an axis), a
sum whose terms vanish one by one where the windows match and scatter where noise or a changing
texture (photoelastic fringes) makes them differ.  Their scatter gives the variance of the
asymmetry, and the three-point fit turns an asymmetry into a displacement: ``sigma_d =
sigma_dC / (4 C1 ln(C0 / C1))`` for the Gaussian (``sigma_dC / (4 (C0 - C1))`` for the parabola),
``C1`` the mean of the two neighbours.  Wieneke deforms the images again by the final vector so
the windows match; here window b is shifted by the vector's residual instead, to first order
(``b + r . grad b`` after a whole-pixel roll), which needs no further resampling.  With
correlation averaging the fitted plane is the weighted sum of a 3 x 3 block of overlapping
windows: the per-pixel variance is the weighted mean of theirs, multiplied by ``sum_y W(y)^2``,
W the summed weight of the windows covering pixel y.  ``lag = 1`` adds the terms' covariances with
their 8 neighbouring pixels (a particle image or a fringe spans several pixels).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from piv.pair.peak import Subpixel, _offset3

__all__ = ["window_uncertainty", "replaced_uncertainty"]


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
def _asymmetry_variance(d, lag, box):
    """Variance of the sum of the terms d (w x w) about their mean: the larger of the independent
    terms' and the one with their covariances within ``lag`` px (a (2 lag + 1)^2 box, by
    separable running sums; ``box`` a w x w work array)."""
    w = d.shape[0]
    m = 0.0
    for i in range(w):
        for j in range(w):
            m += d[i, j]
    m /= w * w
    v0 = 0.0
    for i in range(w):
        for j in range(w):
            d[i, j] -= m
            v0 += d[i, j] * d[i, j]
    if lag == 0:
        return v0
    for i in range(w):  # box[i, j] = sum over |dj| <= lag of d[i, j + dj]
        for j in range(w):
            s = 0.0
            for j2 in range(max(j - lag, 0), min(j + lag + 1, w)):
                s += d[i, j2]
            box[i, j] = s
    v = 0.0
    for i in range(w):
        for j in range(w):
            s = 0.0
            for i2 in range(max(i - lag, 0), min(i + lag + 1, w)):
                s += box[i2, j]
            v += d[i, j] * s
    return max(v0, v)


@njit(cache=True, fastmath=True)
def _window_statistics(wa, wb, planes, method, lag, out):
    """out[k] = (C0, C1 rows, C1 columns, var dC rows, var dC columns) of window k, its b shifted
    onto a by the peak of ``planes[k]`` (whole pixels rolled, the rest to first order)."""
    n, w, _ = wa.shape
    at = np.empty((w, w))
    bt = np.empty((w, w))
    d = np.empty((w, w))
    box = np.empty((w, w))
    for k in range(n):
        bi, bj = _argmax2(planes[k])
        c0 = planes[k, bi, bj]
        orow = _offset3(planes[k, (bi - 1) % w, bj], c0, planes[k, (bi + 1) % w, bj], method)
        ocol = _offset3(planes[k, bi, (bj - 1) % w], c0, planes[k, bi, (bj + 1) % w], method)
        ma = 0.0
        mb = 0.0
        for i in range(w):
            for j in range(w):
                ma += wa[k, i, j]
                mb += wb[k, i, j]
        ma /= w * w
        mb /= w * w
        for i in range(w):
            for j in range(w):
                # b(x + s0 + r) ~ b(x + s0) + r . grad b (central differences, circular)
                ii, jj = (i + bi) % w, (j + bj) % w
                gr = 0.5 * (wb[k, (ii + 1) % w, jj] - wb[k, (ii - 1) % w, jj])
                gc = 0.5 * (wb[k, ii, (jj + 1) % w] - wb[k, ii, (jj - 1) % w])
                bt[i, j] = wb[k, ii, jj] - mb + orow * gr + ocol * gc
                at[i, j] = wa[k, i, j] - ma
        s0 = 0.0
        for i in range(w):
            for j in range(w):
                s0 += at[i, j] * bt[i, j]
        out[k, 0] = s0
        for axis in range(2):
            s1 = 0.0
            for i in range(w):
                for j in range(w):
                    i2 = (i + 1) % w if axis == 0 else i
                    j2 = j if axis == 0 else (j + 1) % w
                    p = at[i, j] * bt[i2, j2]
                    q = at[i2, j2] * bt[i, j]
                    s1 += p + q
                    d[i, j] = p - q
            out[k, 1 + axis] = 0.5 * s1
            out[k, 3 + axis] = _asymmetry_variance(d, lag, box)


@njit(cache=True)
def _combine(st, sel, nx, ny, weights, w, sr, sc, method, sig_r, sig_c):
    """sig_r[k], sig_c[k] (px): the fit's standard error for window k from the statistics of the
    windows summed into its plane (weights[|di|, |dj|], lattice steps sr, sc px)."""
    n = st.shape[0]
    where = np.full(nx * ny, -1, dtype=np.int64)
    for k in range(n):
        where[sel[k]] = k
    tot = np.empty(5)
    for k in range(n):
        i0, j0 = sel[k] // nx, sel[k] % nx
        tot[:] = 0.0
        gsum = 0.0
        ww = 0.0  # sum_y W(y)^2 / w^2
        for di in range(-1, 2):
            for dj in range(-1, 2):
                i, j = i0 + di, j0 + dj
                if i < 0 or i >= ny or j < 0 or j >= nx or where[i * nx + j] < 0:
                    continue
                gm = weights[abs(di), abs(dj)]
                if gm == 0.0:
                    continue
                gsum += gm
                tot += gm * st[where[i * nx + j]]
                for ei in range(-1, 2):
                    for ej in range(-1, 2):
                        i2, j2 = i0 + ei, j0 + ej
                        if i2 < 0 or i2 >= ny or j2 < 0 or j2 >= nx or where[i2 * nx + j2] < 0:
                            continue
                        oi = max(0.0, w - abs(di - ei) * sr)
                        oj = max(0.0, w - abs(dj - ej) * sc)
                        ww += gm * weights[abs(ei), abs(ej)] * oi * oj / (w * w)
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


LAG = 3  # the default lag of window_uncertainty (px)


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
    lag : {0, 1}
        Asymmetry terms independent (0) or correlated with their 8 neighbours (1).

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
    out = np.array(err, dtype=np.float64, copy=True)
    ny, nx = replaced.shape
    res2 = np.where(good & np.isfinite(residual), np.asarray(residual, float) ** 2, np.nan)
    for i, j in zip(*np.nonzero(replaced)):
        sl = (slice(max(i - 2, 0), i + 3), slice(max(j - 2, 0), j + 3))
        ok = good[sl] & np.isfinite(err[0][sl]) & np.isfinite(err[1][sl])
        r2 = res2[sl][np.isfinite(res2[sl])]
        if not ok.any():
            out[:, i, j] = np.nan
            continue
        interp = 0.5 * float(np.mean(r2)) if r2.size else 0.0
        for c in range(2):
            out[c, i, j] = np.sqrt(float(np.mean(err[c][sl][ok] ** 2)) + interp)
    return out
