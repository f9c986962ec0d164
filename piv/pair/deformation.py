"""Window deformation (:class:`PredictorMode`): both images resampled at q -/+ u(q)/2 (central
difference, Wereley & Meinhart 2001), u the predictor, or offset rigidly by it in whole pixels;
window by window or once over a region (dense, with vectorised runs for the symmetric B-spline
case); the 2 x 2 binning of the first pass.
"""

from __future__ import annotations

import enum

import numpy as np
from numba import njit

from piv.pair.interpolation import Interp, _cubic_weights, _quintic_weights, _sample_any
from piv.pair.predictor import _bilinear_grid, _lattice_weights, _row_half_predictor


class PredictorMode(enum.IntEnum):
    """How a correlation moves its windows by the predictor (``mode`` of the kernels)."""

    NONE = 0  # no predictor yet (the first correlation): windows in place
    DEFORM = 1  # symmetric deformation by the interpolated predictor (PIVSettings.deform)
    OFFSET = 2  # rigid offset by the centre predictor rounded to whole pixels (deform=False)


@njit(cache=True, inline="always")
def _unmasked_pair(mask, ar, ac, br, bc):
    """True when neither sample position (nearest pixel) of the pair is masked."""
    mh, mw = mask.shape
    return not (mask[min(int(ar + 0.5), mh - 1), min(int(ac + 0.5), mw - 1)]
                or mask[min(int(br + 0.5), mh - 1), min(int(bc + 0.5), mw - 1)])


@njit(cache=True, inline="always")
def _sample_both(a, b, mask, use_mask, ar, ac, br, bc, kind):
    """Clamped samples of a at (ar, ac) and b at (br, bc); ok = both on the image and, with
    ``use_mask``, neither on a masked pixel."""
    va, ina = _sample_any(a, ar, ac, kind)
    vb, inb = _sample_any(b, br, bc, kind)
    ok = ina and inb
    if ok and use_mask:
        ok = _unmasked_pair(mask, ar, ac, br, bc)
    return va, vb, ok


@njit(cache=True, inline="always")
def _centre_predictor(pu, pv, pr0, pc0, psr, psc, rc, cc, mode):
    """The predictor (drow, dcol) applied at the window centre (rc, cc) px, then the whole-pixel
    offsets (a row, a col, b row, b col) of PredictorMode.OFFSET (zero for the other modes)."""
    if mode == PredictorMode.NONE:
        return 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    gr = (rc - pr0) / psr
    gc = (cc - pc0) / psc
    ur = _bilinear_grid(pv, gc, gr)
    uc = _bilinear_grid(pu, gc, gr)
    if mode == PredictorMode.OFFSET:
        ir = np.floor(ur + 0.5)
        ic = np.floor(uc + 0.5)
        off_ar = -np.floor(ir / 2.0)
        off_ac = -np.floor(ic / 2.0)
        return ir, ic, off_ar, off_ac, ir + off_ar, ic + off_ac
    return ur, uc, 0.0, 0.0, 0.0, 0.0


@njit(cache=True, inline="always")
def _subtract_good_means(wa, wb, k, good, sa, sb, ng):
    """Window k of wa and wb minus the means of its good samples (sums sa, sb over ng of them); the
    other samples zeroed."""
    w = good.shape[0]
    ma = sa / ng if ng > 0 else 0.0
    mb = sb / ng if ng > 0 else 0.0
    for i in range(w):
        for j in range(w):
            if good[i, j]:
                wa[k, i, j] = wa[k, i, j] - ma
                wb[k, i, j] = wb[k, i, j] - mb
            else:
                wa[k, i, j] = 0.0
                wb[k, i, j] = 0.0


@njit(cache=True)
def _sample_windows(a, b, mask, use_mask, rows, cols, w, pu, pv, pr0, pc0, psr, psc, mode, kind,
                    wa, wb, centre_r, centre_c):
    """Resample and normalise the windows of both images.

    For window n centred at (rows[n], cols[n]) and predictor (pv = drow, pu = dcol) on the
    lattice (pr0, pc0, psr, psc): mode PredictorMode.NONE = no predictor, DEFORM = symmetric
    deformation by the interpolated predictor, OFFSET = rigid offset by the centre predictor rounded
    to whole pixels. Samples outside the image or on masked pixels are zeroed after mean subtraction.
    Writes the predictor actually applied at the centre to centre_r, centre_c.
    """
    n = rows.shape[0]
    h = 0.5 * (w - 1)
    good = np.empty((w, w), dtype=np.bool_)
    for k in range(n):
        rc = rows[k]
        cc = cols[k]
        centre_r[k], centre_c[k], off_ar, off_ac, off_br, off_bc = _centre_predictor(pu, pv, pr0, pc0, psr, psc,
                                                                                     rc, cc, mode)
        sa = 0.0
        sb = 0.0
        ng = 0
        for i in range(w):
            qr = rc + i - h
            for j in range(w):
                qc = cc + j - h
                if mode == PredictorMode.DEFORM:
                    gr = (qr - pr0) / psr
                    gc = (qc - pc0) / psc
                    dr = 0.5 * _bilinear_grid(pv, gc, gr)
                    dc = 0.5 * _bilinear_grid(pu, gc, gr)
                    ar = qr - dr
                    ac = qc - dc
                    br = qr + dr
                    bc = qc + dc
                else:
                    ar = qr + off_ar
                    ac = qc + off_ac
                    br = qr + off_br
                    bc = qc + off_bc
                va, vb, ok = _sample_both(a, b, mask, use_mask, ar, ac, br, bc, kind)
                good[i, j] = ok
                if ok:
                    sa += va
                    sb += vb
                    ng += 1
                wa[k, i, j] = va
                wb[k, i, j] = vb
        _subtract_good_means(wa, wb, k, good, sa, sb, ng)


@njit(cache=True, fastmath=True)
def _deform_dense(a, b, mask, use_mask, R0, C0, nr, nc, pu, pv, pr0, pc0, psr, psc, use_pred, kind,
                  da, db, good):
    """Resample both images on the region rows R0 + i, cols C0 + j (px) at q -/+ u(q)/2.

    ``u`` is the predictor (pu = dcol, pv = drow) interpolated bilinearly from its lattice;
    ``good`` is False where a sample falls off the image or on a masked pixel.
    """
    py, px = pu.shape
    iy, fy = _lattice_weights(R0, nr, pr0, psr, py)
    ix, fx = _lattice_weights(C0, nc, pc0, psc, px)
    hr = np.zeros(nc)
    hc = np.zeros(nc)
    for i in range(nr):
        qr = R0 + i
        if use_pred:
            _row_half_predictor(pu, pv, iy[i], min(iy[i] + 1, py - 1), fy[i], ix, fx, hr, hc)
        for j in range(nc):
            qc = C0 + j
            dr = hr[j]
            dc = hc[j]
            ar = qr - dr
            ac = qc - dc
            br = qr + dr
            bc = qc + dc
            va, vb, ok = _sample_both(a, b, mask, use_mask, ar, ac, br, bc, kind)
            da[i, j] = va
            db[i, j] = vb
            good[i, j] = 1.0 if ok else 0.0


@njit(cache=True, inline="always")
def _dot4(s, t, c0, c1, c2, c3):
    return c0 * s[t] + c1 * s[t + 1] + c2 * s[t + 2] + c3 * s[t + 3]


@njit(cache=True, inline="always")
def _dot6(s, t, c0, c1, c2, c3, c4, c5):
    return c0 * s[t] + c1 * s[t + 1] + c2 * s[t + 2] + c3 * s[t + 3] + c4 * s[t + 4] + c5 * s[t + 5]


@njit(cache=True, fastmath=True)
def _run3(a, b, ia, ja, ib, jb, qr, qc, hr, hc, oa, ob):
    """Cubic B-spline samples of a at (qr - hr[t], qc + t - hc[t]) and of b at q + h along a run of
    pixels t that share their stencils' offsets: a's 4x4 stencil starts at row ia - 1, column
    ja - 1 + t, b's at ib - 1, jb - 1 + t, b's weights are a's reversed. Every tap is then a
    contiguous load in t and the loop vectorises (float32, as the coefficient images)."""
    n = hr.shape[0]
    m = n + 3
    a0 = a[ia - 1, ja - 1:ja - 1 + m]
    a1 = a[ia, ja - 1:ja - 1 + m]
    a2 = a[ia + 1, ja - 1:ja - 1 + m]
    a3 = a[ia + 2, ja - 1:ja - 1 + m]
    b0 = b[ib - 1, jb - 1:jb - 1 + m]
    b1 = b[ib, jb - 1:jb - 1 + m]
    b2 = b[ib + 1, jb - 1:jb - 1 + m]
    b3 = b[ib + 2, jb - 1:jb - 1 + m]
    for t in range(n):
        r0, r1, r2, r3 = _cubic_weights((qr - hr[t]) - ia)
        c0, c1, c2, c3 = _cubic_weights((qc + t - hc[t]) - (ja + t))
        r0, r1, r2, r3 = np.float32(r0), np.float32(r1), np.float32(r2), np.float32(r3)
        c0, c1, c2, c3 = np.float32(c0), np.float32(c1), np.float32(c2), np.float32(c3)
        oa[t] = (r0 * _dot4(a0, t, c0, c1, c2, c3) + r1 * _dot4(a1, t, c0, c1, c2, c3)
                 + r2 * _dot4(a2, t, c0, c1, c2, c3) + r3 * _dot4(a3, t, c0, c1, c2, c3))
        ob[t] = (r3 * _dot4(b0, t, c3, c2, c1, c0) + r2 * _dot4(b1, t, c3, c2, c1, c0)
                 + r1 * _dot4(b2, t, c3, c2, c1, c0) + r0 * _dot4(b3, t, c3, c2, c1, c0))


@njit(cache=True, fastmath=True)
def _run5(a, b, ia, ja, ib, jb, qr, qc, hr, hc, oa, ob):
    """:func:`_run3` for the quintic B-spline (6x6 stencils from row ia - 2, column ja - 2 + t)."""
    n = hr.shape[0]
    m = n + 5
    a0 = a[ia - 2, ja - 2:ja - 2 + m]
    a1 = a[ia - 1, ja - 2:ja - 2 + m]
    a2 = a[ia, ja - 2:ja - 2 + m]
    a3 = a[ia + 1, ja - 2:ja - 2 + m]
    a4 = a[ia + 2, ja - 2:ja - 2 + m]
    a5 = a[ia + 3, ja - 2:ja - 2 + m]
    b0 = b[ib - 2, jb - 2:jb - 2 + m]
    b1 = b[ib - 1, jb - 2:jb - 2 + m]
    b2 = b[ib, jb - 2:jb - 2 + m]
    b3 = b[ib + 1, jb - 2:jb - 2 + m]
    b4 = b[ib + 2, jb - 2:jb - 2 + m]
    b5 = b[ib + 3, jb - 2:jb - 2 + m]
    for t in range(n):
        r0, r1, r2, r3, r4, r5 = _quintic_weights((qr - hr[t]) - ia)
        c0, c1, c2, c3, c4, c5 = _quintic_weights((qc + t - hc[t]) - (ja + t))
        r0, r1, r2, r3, r4, r5 = (np.float32(r0), np.float32(r1), np.float32(r2), np.float32(r3),
                                  np.float32(r4), np.float32(r5))
        c0, c1, c2, c3, c4, c5 = (np.float32(c0), np.float32(c1), np.float32(c2), np.float32(c3),
                                  np.float32(c4), np.float32(c5))
        oa[t] = (r0 * _dot6(a0, t, c0, c1, c2, c3, c4, c5) + r1 * _dot6(a1, t, c0, c1, c2, c3, c4, c5)
                 + r2 * _dot6(a2, t, c0, c1, c2, c3, c4, c5) + r3 * _dot6(a3, t, c0, c1, c2, c3, c4, c5)
                 + r4 * _dot6(a4, t, c0, c1, c2, c3, c4, c5) + r5 * _dot6(a5, t, c0, c1, c2, c3, c4, c5))
        ob[t] = (r5 * _dot6(b0, t, c5, c4, c3, c2, c1, c0) + r4 * _dot6(b1, t, c5, c4, c3, c2, c1, c0)
                 + r3 * _dot6(b2, t, c5, c4, c3, c2, c1, c0) + r2 * _dot6(b3, t, c5, c4, c3, c2, c1, c0)
                 + r1 * _dot6(b4, t, c5, c4, c3, c2, c1, c0) + r0 * _dot6(b5, t, c5, c4, c3, c2, c1, c0))


@njit(cache=True, inline="always")
def _run_end(hr, hc, qr, C0, j, ia, oc):
    """First pixel after j of the row whose a sample (qr - hr[e], C0 + e - hc[e]) does not have
    integer parts (ia, oc + e), i.e. whose stencil is not pixel j's shifted by e - j columns."""
    e = j + 1
    while e < hr.shape[0] and np.floor(qr - hr[e]) == ia and np.floor(C0 + e - hc[e]) == oc + e:
        e += 1
    return e


@njit(cache=True, inline="always")
def _sample_pair(a, b, mask, use_mask, qr, qc, dr, dc, kind):
    """General (clamped) samples of a at q - d and b at q + d; ok = both on the image and unmasked."""
    va, vb, ok = _sample_both(a, b, mask, use_mask, qr - dr, qc - dc, qr + dr, qc + dc, kind)
    return va, vb, 1.0 if ok else 0.0


@njit(cache=True)
def _sample_span(a, b, mask, use_mask, qr, qc, hr, hc, kind, da, db, good):
    """:func:`_sample_pair` for the pixels qc + t (t < len(hr)) of row qr, into da, db, good[t]."""
    for t in range(hr.shape[0]):
        da[t], db[t], good[t] = _sample_pair(a, b, mask, use_mask, qr, qc + t, hr[t], hc[t], kind)


@njit(cache=True)
def _any_masked(mask, i0, j0, n):
    """Any masked pixel in rows i0, i0 + 1, columns j0 .. j0 + n: the nearest pixels of a run's
    samples whose integer parts are (i0, j0 + t), t < n."""
    hit = False
    for i in range(i0, i0 + 2):
        for j in range(j0, j0 + n + 1):
            hit |= mask[i, j]
    return hit


@njit(cache=True)
def _mask_run(mask, qr, qc, hr, hc, good):
    """Zero ``good`` where either sample's nearest pixel is masked (pixels qc + t of row qr)."""
    for t in range(hr.shape[0]):
        if not _unmasked_pair(mask, qr - hr[t], qc + t - hc[t], qr + hr[t], qc + t + hc[t]):
            good[t] = 0.0


@njit(cache=True, fastmath=True)
def _deform_symmetric(a, b, mask, use_mask, R0, C0, nr, nc, pu, pv, pr0, pc0, psr, psc, da, db, good, order):
    """:func:`_deform_dense` for the cubic (order 3, Interp.BSPLINE) or quintic (5, BSPLINE5) B-spline on a
    whole-pixel region.

    Symmetric deformation samples a at q - d and b at q + d with q on whole pixels, so b's
    fraction is 1 minus a's and its weights are a's reversed (the B-spline is even). The
    predictor is smooth, so consecutive pixels of a row mostly share the integer part of d:
    such runs go through :func:`_run3` / :func:`_run5`, which vectorise. Samples near the
    border take the clamped general path.
    """
    py, px = pu.shape
    iy, fy = _lattice_weights(R0, nr, pr0, psr, py)
    ix, fx = _lattice_weights(C0, nc, pc0, psc, px)
    h, w = a.shape
    kind = Interp.BSPLINE if order == 3 else Interp.BSPLINE5
    lo = order // 2  # stencil taps before the sample (lo + 1 after it)
    hr = np.empty(nc)
    hc = np.empty(nc)
    for i in range(nr):
        qr = R0 + i
        _row_half_predictor(pu, pv, iy[i], min(iy[i] + 1, py - 1), fy[i], ix, fx, hr, hc)
        j = 0
        while j < nc:
            qc = C0 + j
            ia = int(np.floor(qr - hr[j]))
            ja = int(np.floor(qc - hc[j]))
            e = _run_end(hr, hc, qr, C0, j, ia, ja - j)
            n = e - j
            # b: integer part 2q - floor(a) - 1 (fraction 1 - a's)
            ib = int(2.0 * qr) - ia - 1
            jb = int(2.0 * qc) - ja - 1
            # pixels t0 <= t < t1 of the run have all taps (lo before, lo + 1 after) inside
            t0 = n
            t1 = n
            if min(ia, ib) >= lo and max(ia, ib) + lo + 1 < h:
                t0 = min(max(lo - min(ja, jb), 0), n)
                t1 = max(min(w - 1 - lo - max(ja, jb), n), t0)
            s0 = j + t0
            s1 = j + t1
            _sample_span(a, b, mask, use_mask, qr, qc, hr[j:s0], hc[j:s0], kind,
                         da[i, j:s0], db[i, j:s0], good[i, j:s0])
            _sample_span(a, b, mask, use_mask, qr, C0 + s1, hr[s1:e], hc[s1:e], kind,
                         da[i, s1:e], db[i, s1:e], good[i, s1:e])
            if t1 > t0:
                args = (ia, ja + t0, ib, jb + t0, qr, qc + t0, hr[s0:s1], hc[s0:s1], da[i, s0:s1], db[i, s0:s1])
                if order == 3:
                    _run3(a, b, *args)
                else:
                    _run5(a, b, *args)
                good[i, s0:s1] = 1.0
                if use_mask and (_any_masked(mask, ia, ja + t0, t1 - t0) or _any_masked(mask, ib, jb + t0, t1 - t0)):
                    _mask_run(mask, qr, qc + t0, hr[s0:s1], hc[s0:s1], good[i, s0:s1])
            j = e


@njit(cache=True)
def _deform_dense3(a, b, mask, use_mask, R0, C0, nr, nc, pu, pv, pr0, pc0, psr, psc, da, db, good):
    """:func:`_deform_symmetric` with the cubic B-spline (Interp.BSPLINE)."""
    _deform_symmetric(a, b, mask, use_mask, R0, C0, nr, nc, pu, pv, pr0, pc0, psr, psc, da, db, good, 3)


@njit(cache=True)
def _deform_dense5(a, b, mask, use_mask, R0, C0, nr, nc, pu, pv, pr0, pc0, psr, psc, da, db, good):
    """:func:`_deform_symmetric` with the quintic B-spline (Interp.BSPLINE5)."""
    _deform_symmetric(a, b, mask, use_mask, R0, C0, nr, nc, pu, pv, pr0, pc0, psr, psc, da, db, good, 5)


@njit(cache=True)
def _bin2(x):
    """2 x 2 block means of an image region (even sides), float32."""
    h, w = x.shape
    out = np.empty((h // 2, w // 2), dtype=np.float32)
    for i in range(h // 2):
        for j in range(w // 2):
            out[i, j] = 0.25 * (x[2 * i, 2 * j] + x[2 * i, 2 * j + 1] + x[2 * i + 1, 2 * j] + x[2 * i + 1, 2 * j + 1])
    return out
