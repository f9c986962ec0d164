"""Multipass FFT cross-correlation of one image pair with window offset and symmetric deformation.

Pixel convention (DESIGN.md): pixel (row i, column j) has its centre at (i, j); a window of
``w`` px centred at ``c`` (fractional allowed) covers the samples ``c + k - (w - 1)/2``,
``k = 0 .. w-1``. Displacements are in px per frame pair, ``drow`` downward.

Each pass k correlates windows ``windows[k]`` on a lattice of step ``windows[k] (1 - overlap)``
covering the requested nodes; the last pass uses the caller's nodes. From the second
correlation on, both images are resampled at ``q -/+ u(q)/2`` (central difference, Wereley &
Meinhart 2001), ``u`` the previous pass's validated field interpolated bilinearly, so the
measured displacement belongs to the window centre at the pair's mid-time. The final pass
resamples with a quintic B-spline by default (Unser 1999; prefiltered once per pair): on
3 px particles its resampling bias is ~3x below the cubic B-spline's and ~15x below bilinear's.
Whole-pixel lattice steps deform the covered region once and cut the overlapping windows out of
it; other lattices resample window by window. Masked windows are never correlated, nor are
windows without texture (intensity std below ``settings.min_texture`` of the image's, from
summed-area tables: air, the crater), which come out OUTSIDE. Final vectors with a weak
energy-normalised peak (absolute floor, or far below the pass's median) are rejected; where
they cluster they are dropped (OUTSIDE) rather than interpolated from neighbours as unreliable.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
from numba import njit

from compare.field import FLAG_MASKED, FLAG_OK, FLAG_OUTSIDE, FLAG_REPLACED
from piv.settings import PIVSettings
from piv.subpixel import METHOD_CODES, _find_peaks_kernel
from piv.validate import normalized_median_test, replace_invalid, smooth_field

__all__ = ["PairResult", "correlate_pair", "correlate_windows", "pass_lattices"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class PairResult:
    """Result of :func:`correlate_pair` on the caller's nodes (shape (nz, nx)).

    Attributes
    ----------
    dcol, drow : float arrays
        Displacement (px per frame pair; ``drow`` downward), NaN where not measured.
    flag : int8 array
        compare.field FLAG_OK / FLAG_REPLACED / FLAG_MASKED / FLAG_OUTSIDE.
    peak_ratio : float array
        First/second correlation peak of the last correlation (dimensionless), NaN where masked.
    n_correlated : int
        Windows actually correlated, summed over all passes and iterations.
    n_rejected : int
        Final vectors that failed validation (replaced or dropped).
    peak_height : float array or None
        Correlation peak of the last correlation normalised by the windows' energies,
        ``max corr / sqrt(sum a'^2 sum b'^2)`` (dimensionless, <= 1; 1 = identical windows), NaN
        where masked: comparable between windows and pairs.
    n_blank : int
        Final windows without texture (``settings.min_texture``): not correlated, flagged OUTSIDE.
    incoherence : float
        Median over the final vectors of their distance from their neighbours' median (px; the
        normalised median test's residual): zero on a smooth field, ~0.01 px on clean images.
        Above ``settings.max_incoherence`` every vector of the pair is flagged OUTSIDE.
    correlated : tuple of (int, int)
        (FFT size px, windows) of every correlation of the pair, pass by pass and iteration by
        iteration (``n_correlated`` is the sum of the counts; a binned first pass is at half size).
    """

    dcol: np.ndarray
    drow: np.ndarray
    flag: np.ndarray
    peak_ratio: np.ndarray
    n_correlated: int
    n_rejected: int = 0
    peak_height: np.ndarray | None = None
    n_blank: int = 0
    incoherence: float = float("nan")
    correlated: tuple = ()


@dataclass(frozen=True)
class _Lattice:
    """A regular lattice of window centres: origin (px), step (px), shape (ny, nx)."""

    r0: float
    c0: float
    sr: float
    sc: float
    ny: int
    nx: int

    def centres(self):
        rows = self.r0 + self.sr * np.arange(self.ny)
        cols = self.c0 + self.sc * np.arange(self.nx)
        return np.broadcast_to(rows[:, None], (self.ny, self.nx)), np.broadcast_to(cols[None, :], (self.ny, self.nx))


# ----------------------------------------------------------------------------- numba kernels
@njit(cache=True, inline="always")
def _weights(t, kind):
    """4 taps at -1, 0, 1, 2 for fraction t in [0, 1): kind 0 Keys cubic (a = -0.5), 1 cubic B-spline."""
    if kind == 0:
        t2 = t * t
        t3 = t2 * t
        w0 = -0.5 * t3 + t2 - 0.5 * t
        w1 = 1.5 * t3 - 2.5 * t2 + 1.0
        w2 = -1.5 * t3 + 2.0 * t2 + 0.5 * t
        w3 = 0.5 * t3 - 0.5 * t2
    else:
        s = 1.0 - t
        w0 = s * s * s / 6.0
        w1 = (4.0 - 6.0 * t * t + 3.0 * t * t * t) / 6.0
        w2 = (4.0 - 6.0 * s * s + 3.0 * s * s * s) / 6.0
        w3 = t * t * t / 6.0
    return w0, w1, w2, w3


@njit(cache=True, inline="always")
def _sample_img(img, r, c, kind):
    """Sample ``img`` at (r, c) px; kind 0 Keys cubic, 1 B-spline (img prefiltered), 2 bilinear.

    Returns (value, inside); off-image positions give (0, False). Taps beyond the border are
    clamped to the edge pixel.
    """
    h, w = img.shape
    if r < 0.0 or c < 0.0 or r > h - 1 or c > w - 1:
        return 0.0, False
    i = int(r)
    j = int(c)
    if i > h - 2:
        i = h - 2
    if j > w - 2:
        j = w - 2
    fr = r - i
    fc = c - j
    if kind == 2:
        v00 = img[i, j]
        v01 = img[i, j + 1]
        v10 = img[i + 1, j]
        v11 = img[i + 1, j + 1]
        top = v00 + fc * (v01 - v00)
        bot = v10 + fc * (v11 - v10)
        return top + fr * (bot - top), True
    r0, r1, r2, r3 = _weights(fr, kind)
    c0, c1, c2, c3 = _weights(fc, kind)
    jm = max(j - 1, 0)
    jp = min(j + 2, w - 1)
    acc = 0.0
    for di in range(4):
        ii = min(max(i - 1 + di, 0), h - 1)
        wr = r0 if di == 0 else (r1 if di == 1 else (r2 if di == 2 else r3))
        row = c0 * img[ii, jm] + c1 * img[ii, j] + c2 * img[ii, j + 1] + c3 * img[ii, jp]
        acc += wr * row
    return acc, True


@njit(cache=True, inline="always")
def _clamp_index(g, n):
    """Lattice cell and weight for fractional index g; up to one cell of linear extrapolation
    beyond the edge nodes (so edge windows see the local gradient), clamped further out."""
    if n < 2:
        return 0, 0.0
    if g < -1.0:
        g = -1.0
    if g > n:
        g = float(n)
    k = int(np.floor(g))
    if k < 0:
        k = 0
    if k > n - 2:
        k = n - 2
    return k, g - k


@njit(cache=True, inline="always")
def _bilinear_grid(f, x, y):
    """Bilinear interpolation of a lattice field at fractional index (y, x)."""
    ny, nx = f.shape
    i, fy = _clamp_index(y, ny)
    j, fx = _clamp_index(x, nx)
    i1 = min(i + 1, ny - 1)
    j1 = min(j + 1, nx - 1)
    top = f[i, j] + fx * (f[i, j1] - f[i, j])
    bot = f[i1, j] + fx * (f[i1, j1] - f[i1, j])
    return top + fy * (bot - top)


@njit(cache=True)
def _sample_windows(a, b, mask, use_mask, rows, cols, w, pu, pv, pr0, pc0, psr, psc, mode, kind,
                    wa, wb, centre_r, centre_c):
    """Resample and normalise the windows of both images.

    For window n centred at (rows[n], cols[n]) and predictor (pv = drow, pu = dcol) on the
    lattice (pr0, pc0, psr, psc): mode 0 = no predictor, 1 = symmetric deformation by the
    interpolated predictor, 2 = rigid offset by the centre predictor rounded to whole pixels.
    Samples outside the image or on masked pixels are zeroed after mean subtraction.
    Writes the predictor actually applied at the centre to centre_r, centre_c.
    """
    n = rows.shape[0]
    h = 0.5 * (w - 1)
    good = np.empty((w, w), dtype=np.bool_)
    for k in range(n):
        rc = rows[k]
        cc = cols[k]
        off_ar = 0.0
        off_ac = 0.0
        off_br = 0.0
        off_bc = 0.0
        if mode == 0:
            centre_r[k] = 0.0
            centre_c[k] = 0.0
        else:
            gr = (rc - pr0) / psr
            gc = (cc - pc0) / psc
            ur = _bilinear_grid(pv, gc, gr)
            uc = _bilinear_grid(pu, gc, gr)
            if mode == 2:
                ir = np.floor(ur + 0.5)
                ic = np.floor(uc + 0.5)
                off_ar = -np.floor(ir / 2.0)
                off_ac = -np.floor(ic / 2.0)
                off_br = ir + off_ar
                off_bc = ic + off_ac
                centre_r[k] = ir
                centre_c[k] = ic
            else:
                centre_r[k] = ur
                centre_c[k] = uc
        sa = 0.0
        sb = 0.0
        ng = 0
        for i in range(w):
            qr = rc + i - h
            for j in range(w):
                qc = cc + j - h
                if mode == 1:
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
                va, ina = _sample_any(a, ar, ac, kind)
                vb, inb = _sample_any(b, br, bc, kind)
                ok = ina and inb
                if ok and use_mask:
                    ok = _unmasked_pair(mask, ar, ac, br, bc)
                good[i, j] = ok
                if ok:
                    sa += va
                    sb += vb
                    ng += 1
                wa[k, i, j] = va
                wb[k, i, j] = vb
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


@njit(cache=True, inline="always")
def _spline_fast(img, r, c):
    """Cubic B-spline value of coefficient image ``img`` at (r, c), 4x4 stencil inside the image."""
    i = int(r)
    j = int(c)
    t = r - i
    s = 1.0 - t
    r0 = s * s * s * (1.0 / 6.0)
    r3 = t * t * t * (1.0 / 6.0)
    r1 = (4.0 - 6.0 * t * t + 3.0 * t * t * t) * (1.0 / 6.0)
    r2 = 1.0 - r0 - r1 - r3
    t = c - j
    s = 1.0 - t
    c0 = s * s * s * (1.0 / 6.0)
    c3 = t * t * t * (1.0 / 6.0)
    c1 = (4.0 - 6.0 * t * t + 3.0 * t * t * t) * (1.0 / 6.0)
    c2 = 1.0 - c0 - c1 - c3
    return (r0 * (c0 * img[i - 1, j - 1] + c1 * img[i - 1, j] + c2 * img[i - 1, j + 1] + c3 * img[i - 1, j + 2])
            + r1 * (c0 * img[i, j - 1] + c1 * img[i, j] + c2 * img[i, j + 1] + c3 * img[i, j + 2])
            + r2 * (c0 * img[i + 1, j - 1] + c1 * img[i + 1, j] + c2 * img[i + 1, j + 1] + c3 * img[i + 1, j + 2])
            + r3 * (c0 * img[i + 2, j - 1] + c1 * img[i + 2, j] + c2 * img[i + 2, j + 1] + c3 * img[i + 2, j + 2]))


@njit(cache=True, inline="always")
def _b5(x):
    """Quintic B-spline at |x| (< 3)."""
    x = abs(x)
    if x < 1.0:
        x2 = x * x
        return 0.55 - 0.5 * x2 + 0.25 * x2 * x2 - x2 * x2 * x / 12.0
    if x < 2.0:
        x2 = x * x
        return (0.425 + 0.625 * x - 1.75 * x2 + 1.25 * x2 * x - 0.375 * x2 * x2 + x2 * x2 * x / 24.0)
    if x < 3.0:
        y = 3.0 - x
        return y * y * y * y * y / 120.0
    return 0.0


@njit(cache=True, inline="always")
def _b5_inner(x):
    """beta5 on [0, 1)."""
    x2 = x * x
    return 0.55 - 0.5 * x2 + 0.25 * x2 * x2 - x2 * x2 * x / 12.0


@njit(cache=True, inline="always")
def _b5_mid(x):
    """beta5 on [1, 2)."""
    x2 = x * x
    return 0.425 + 0.625 * x - 1.75 * x2 + 1.25 * x2 * x - 0.375 * x2 * x2 + x2 * x2 * x / 24.0


@njit(cache=True, inline="always")
def _quintic_weights(t):
    """Weights of the taps at -2 .. 3 for a fraction t in [0, 1) (they sum to 1)."""
    s = 1.0 - t
    s2 = s * s
    t2 = t * t
    w0 = s2 * s2 * s / 120.0
    w5 = t2 * t2 * t / 120.0
    w1 = _b5_mid(1.0 + t)
    w4 = _b5_mid(2.0 - t)
    w2 = _b5_inner(t)
    w3 = 1.0 - w0 - w1 - w2 - w4 - w5
    return w0, w1, w2, w3, w4, w5


@njit(cache=True, inline="always")
def _spline5_fast(img, r, c):
    """Quintic B-spline value of coefficient image ``img`` at (r, c), 6x6 stencil inside the image."""
    i = int(r)
    j = int(c)
    r0, r1, r2, r3, r4, r5 = _quintic_weights(r - i)
    c0, c1, c2, c3, c4, c5 = _quintic_weights(c - j)
    return (r0 * _row6(img, i - 2, j, c0, c1, c2, c3, c4, c5) + r1 * _row6(img, i - 1, j, c0, c1, c2, c3, c4, c5)
            + r2 * _row6(img, i, j, c0, c1, c2, c3, c4, c5) + r3 * _row6(img, i + 1, j, c0, c1, c2, c3, c4, c5)
            + r4 * _row6(img, i + 2, j, c0, c1, c2, c3, c4, c5) + r5 * _row6(img, i + 3, j, c0, c1, c2, c3, c4, c5))


@njit(cache=True, inline="always")
def _row6(img, ii, j, c0, c1, c2, c3, c4, c5):
    return (c0 * img[ii, j - 2] + c1 * img[ii, j - 1] + c2 * img[ii, j] + c3 * img[ii, j + 1]
            + c4 * img[ii, j + 2] + c5 * img[ii, j + 3])


@njit(cache=True, inline="always")
def _spline5_clamped(img, r, c):
    h, w = img.shape
    i = int(r)
    j = int(c)
    rw = _quintic_weights(r - i)
    cw = _quintic_weights(c - j)
    acc = 0.0
    for di in range(6):
        ii = min(max(i - 2 + di, 0), h - 1)
        row = 0.0
        for dj in range(6):
            jj = min(max(j - 2 + dj, 0), w - 1)
            row += cw[dj] * img[ii, jj]
        acc += rw[di] * row
    return acc


@njit(cache=True, inline="always")
def _sample_any(img, r, c, kind):
    h, w = img.shape
    if kind == 1 and r >= 1.0 and c >= 1.0 and r < h - 3 and c < w - 3:
        return _spline_fast(img, r, c), True
    if kind == 3:
        if r < 0.0 or c < 0.0 or r > h - 1 or c > w - 1:
            return 0.0, False
        if r >= 2.0 and c >= 2.0 and r < h - 4 and c < w - 4:
            return _spline5_fast(img, r, c), True
        return _spline5_clamped(img, r, c), True
    return _sample_img(img, r, c, kind)


@njit(cache=True)
def _lattice_weights(q0, n, p0, ps, np_):
    """Bilinear index and weight along one axis for positions q0 + i (px) on a lattice p0 + ps k."""
    idx = np.empty(n, dtype=np.int64)
    wt = np.empty(n)
    for i in range(n):
        k, f = _clamp_index((q0 + i - p0) / ps, np_)
        idx[i] = k
        wt[i] = f
    return idx, wt


@njit(cache=True)
def _row_half_predictor(pu, pv, y0, y1, wy, ix, fx, hr, hc):
    """Half the predictor (drow in hr, dcol in hc, px) along one region row: the lattice rows
    y0, y1 are blended once (weight wy), then each pixel interpolates between lattice columns
    ix[j], ix[j] + 1 (weight fx[j]). Bilinear, as per pixel, at a fraction of the work."""
    px = pu.shape[1]
    rv = np.empty(px)
    ru = np.empty(px)
    for x in range(px):
        rv[x] = pv[y0, x] + wy * (pv[y1, x] - pv[y0, x])
        ru[x] = pu[y0, x] + wy * (pu[y1, x] - pu[y0, x])
    for j in range(ix.shape[0]):
        x0 = ix[j]
        x1 = min(x0 + 1, px - 1)
        hr[j] = 0.5 * (rv[x0] + fx[j] * (rv[x1] - rv[x0]))
        hc[j] = 0.5 * (ru[x0] + fx[j] * (ru[x1] - ru[x0]))


@njit(cache=True, inline="always")
def _unmasked_pair(mask, ar, ac, br, bc):
    """True when neither sample position (nearest pixel) of the pair is masked."""
    mh, mw = mask.shape
    return not (mask[min(int(ar + 0.5), mh - 1), min(int(ac + 0.5), mw - 1)]
                or mask[min(int(br + 0.5), mh - 1), min(int(bc + 0.5), mw - 1)])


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
            va, ina = _sample_any(a, ar, ac, kind)
            vb, inb = _sample_any(b, br, bc, kind)
            ok = ina and inb
            if ok and use_mask:
                ok = _unmasked_pair(mask, ar, ac, br, bc)
            da[i, j] = va
            db[i, j] = vb
            good[i, j] = 1.0 if ok else 0.0


@njit(cache=True, inline="always")
def _cubic_weights(t):
    """Cubic B-spline weights of the taps at -1 .. 2 for a fraction t in [0, 1) (as _spline_fast)."""
    s = 1.0 - t
    w0 = s * s * s * (1.0 / 6.0)
    w3 = t * t * t * (1.0 / 6.0)
    w1 = (4.0 - 6.0 * t * t + 3.0 * t * t * t) * (1.0 / 6.0)
    w2 = 1.0 - w0 - w1 - w3
    return w0, w1, w2, w3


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
    va, ina = _sample_any(a, qr - dr, qc - dc, kind)
    vb, inb = _sample_any(b, qr + dr, qc + dc, kind)
    ok = ina and inb
    if ok and use_mask:
        ok = _unmasked_pair(mask, qr - dr, qc - dc, qr + dr, qc + dc)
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
    """:func:`_deform_dense` for the cubic (order 3, kind 1) or quintic (5, kind 3) B-spline on a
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
    kind = 1 if order == 3 else 3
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
    """:func:`_deform_symmetric` with the cubic B-spline (kind 1)."""
    _deform_symmetric(a, b, mask, use_mask, R0, C0, nr, nc, pu, pv, pr0, pc0, psr, psc, da, db, good, 3)


@njit(cache=True)
def _deform_dense5(a, b, mask, use_mask, R0, C0, nr, nc, pu, pv, pr0, pc0, psr, psc, da, db, good):
    """:func:`_deform_symmetric` with the quintic B-spline (kind 3)."""
    _deform_symmetric(a, b, mask, use_mask, R0, C0, nr, nc, pu, pv, pr0, pc0, psr, psc, da, db, good, 5)


@njit(cache=True, fastmath=True, inline="always")
def _copy_window(src, i0, j0, w, dst, k):
    """Copy one window out of the region."""
    for i in range(w):
        for j in range(w):
            dst[k, i, j] = src[i0 + i, j0 + j]


@njit(cache=True, fastmath=True)
def _extract_windows_all_good(da, db, r_start, c_start, w, wa, wb):
    """As _extract_windows for windows whose samples are all good: plain copies, which keep
    their means (the correlation removes them by zeroing the DC bin, _conj_mul)."""
    for k in range(r_start.shape[0]):
        _copy_window(da, r_start[k], c_start[k], w, wa, k)
        _copy_window(db, r_start[k], c_start[k], w, wb, k)


@njit(cache=True, fastmath=True)
def _bad_columns(good):
    """cnt[i, j]: bad samples (good == 0) in column j above row i; column-wise, so it vectorises
    (a window needs w differences instead of a summed-area table's sequential row sums)."""
    nr, nc = good.shape
    cnt = np.zeros((nr + 1, nc), dtype=np.int32)
    for i in range(nr):
        for j in range(nc):
            cnt[i + 1, j] = cnt[i, j] + (good[i, j] == 0.0)
    return cnt


@njit(cache=True, inline="always")
def _window_bad(cnt, i0, j0, w):
    """Bad samples in the w x w window starting at (i0, j0), from :func:`_bad_columns`."""
    n = 0
    for j in range(j0, j0 + w):
        n += cnt[i0 + w, j] - cnt[i0, j]
    return n


@njit(cache=True)
def _windows_clean(cnt, r_start, c_start, w, out):
    """out[k] = window k (start row/col in the region) has no bad sample, from :func:`_bad_columns`."""
    for k in range(r_start.shape[0]):
        out[k] = _window_bad(cnt, r_start[k], c_start[k], w) == 0


@njit(cache=True, fastmath=True, inline="always")
def _copy_masked(da, db, good, i0, j0, w, wa, wb, k):
    """Window k of a and b with the good samples' means subtracted and the others zeroed.
    Copies g * x while summing, then subtracts in the (cache-hot) window copy."""
    sa = 0.0
    sb = 0.0
    ng = 0.0
    for i in range(w):
        rsa = np.float32(0.0)  # float32 within a row (vectorises), float64 across rows
        rsb = np.float32(0.0)
        rn = np.float32(0.0)
        for j in range(w):
            g = good[i0 + i, j0 + j]
            x = g * da[i0 + i, j0 + j]
            y = g * db[i0 + i, j0 + j]
            wa[k, i, j] = x
            wb[k, i, j] = y
            rsa += x
            rsb += y
            rn += g
        sa += rsa
        sb += rsb
        ng += rn
    ma = np.float32(sa / ng) if ng > 0 else np.float32(0.0)
    mb = np.float32(sb / ng) if ng > 0 else np.float32(0.0)
    for i in range(w):
        for j in range(w):
            g = good[i0 + i, j0 + j]
            wa[k, i, j] -= g * ma
            wb[k, i, j] -= g * mb


@njit(cache=True, fastmath=True)
def _extract_windows(da, db, good, cnt, r_start, c_start, w, wa, wb):
    """Copy windows (start row/col in the region, px) out of the deformed region, subtract the
    mean of the good samples (``good`` = 1.0, else 0.0) and zero the others.
    ``cnt`` = ``_bad_columns(good)``."""
    for k in range(r_start.shape[0]):
        i0 = r_start[k]
        j0 = c_start[k]
        if _window_bad(cnt, i0, j0, w) == 0:
            # all good (most windows): a plain copy, the mean is removed in _conj_mul
            _copy_window(da, i0, j0, w, wa, k)
            _copy_window(db, i0, j0, w, wb, k)
        else:
            _copy_masked(da, db, good, i0, j0, w, wa, wb, k)


@njit(cache=True)
def _lattice_at(pu, pv, pr0, pc0, psr, psc, rows, cols, out_r, out_c):
    """Predictor (drow, dcol) interpolated bilinearly at the given centres (px)."""
    for k in range(rows.shape[0]):
        gr = (rows[k] - pr0) / psr
        gc = (cols[k] - pc0) / psc
        out_r[k] = _bilinear_grid(pv, gc, gr)
        out_c[k] = _bilinear_grid(pu, gc, gr)


@njit(cache=True)
def _masked_fraction(bad_cum, rows, cols, w, out):
    """Fraction of each window's w x w box (rounded to whole pixels) that is masked or off-image."""
    H = bad_cum.shape[0] - 1
    W = bad_cum.shape[1] - 1
    h = 0.5 * (w - 1)
    for k in range(rows.shape[0]):
        i0 = int(np.floor(rows[k] - h + 0.5))
        j0 = int(np.floor(cols[k] - h + 0.5))
        i1 = i0 + w
        j1 = j0 + w
        ci0 = min(max(i0, 0), H)
        ci1 = min(max(i1, 0), H)
        cj0 = min(max(j0, 0), W)
        cj1 = min(max(j1, 0), W)
        inside = (ci1 - ci0) * (cj1 - cj0)
        masked = bad_cum[ci1, cj1] - bad_cum[ci0, cj1] - bad_cum[ci1, cj0] + bad_cum[ci0, cj0]
        out[k] = (w * w - inside + masked) / (w * w)


@njit(cache=True)
def _mask_counts(mask):
    """Summed-area table (H+1, W+1) of the masked pixels (numpy's two cumsums cost 8x more)."""
    H, W = mask.shape
    out = np.zeros((H + 1, W + 1), dtype=np.int64)
    col = np.zeros(W, dtype=np.int64)
    for i in range(H):
        for j in range(W):
            col[j] += mask[i, j]
        r = 0
        for j in range(W):
            r += col[j]
            out[i + 1, j + 1] = r
    return out


@njit(cache=True)
def _block_moments(a, b, gr, gc):
    """Summed-area tables (4, H/gr + 1, W/gc + 1) of a, a^2, b, b^2 summed over blocks of gr x gc
    pixels (float64; gr, gc divide H, W)."""
    H, W = a.shape
    nr, nc = H // gr, W // gc
    out = np.zeros((4, nr + 1, nc + 1))
    for i in range(H):
        bi = i // gr + 1
        for bj in range(nc):
            s0 = 0.0
            s1 = 0.0
            s2 = 0.0
            s3 = 0.0
            for j in range(bj * gc, (bj + 1) * gc):
                x = np.float64(a[i, j])
                y = np.float64(b[i, j])
                s0 += x
                s1 += x * x
                s2 += y
                s3 += y * y
            out[0, bi, bj + 1] += s0
            out[1, bi, bj + 1] += s1
            out[2, bi, bj + 1] += s2
            out[3, bi, bj + 1] += s3
    for q in range(4):
        for i in range(1, nr + 1):
            for j in range(1, nc + 1):
                out[q, i, j] += out[q, i - 1, j] + out[q, i, j - 1] - out[q, i - 1, j - 1]
    return out


def _box_edges(centres, w, size):
    """Whole-pixel box edges (clipped to [0, size]) of the windows of w px at these centres (px)."""
    start = np.floor(np.asarray(centres) - 0.5 * (w - 1) + 0.5).astype(np.int64)
    return np.clip(np.concatenate((start, start + w)), 0, size)


def _texture_tables(a, b, lats, windows):
    """(sat, gr, gc): the :func:`_block_moments` of both frames on blocks of gr x gc px, g the
    greatest common divisor of the image size and of every window box edge of every pass. Every
    box is then a union of whole blocks, and the tables shrink by gr gc (8 x 8 on the default
    lattices: 0.5 MB instead of 33 MB to write for a 1024^2 pair)."""
    H, W = a.shape
    er = [_box_edges(lt.r0 + lt.sr * np.arange(lt.ny), w, H) for lt, w in zip(lats, windows)]
    ec = [_box_edges(lt.c0 + lt.sc * np.arange(lt.nx), w, W) for lt, w in zip(lats, windows)]
    gr = int(np.gcd.reduce(np.concatenate(er + [[H]])))
    gc = int(np.gcd.reduce(np.concatenate(ec + [[W]])))
    return _block_moments(a, b, gr, gc), gr, gc


@njit(cache=True)
def _window_std(sat, gr, gc, rows, cols, w, out):
    """Smaller of the two frames' intensity std over each window's whole-pixel box (clipped to
    the image), from the block tables of :func:`_texture_tables`."""
    H = (sat.shape[1] - 1) * gr
    W = (sat.shape[2] - 1) * gc
    h = 0.5 * (w - 1)
    for k in range(rows.shape[0]):
        r0 = int(np.floor(rows[k] - h + 0.5))
        c0 = int(np.floor(cols[k] - h + 0.5))
        i0 = min(max(r0, 0), H)
        j0 = min(max(c0, 0), W)
        i1 = min(max(r0 + w, 0), H)
        j1 = min(max(c0 + w, 0), W)
        n = (i1 - i0) * (j1 - j0)
        if n == 0:
            out[k] = 0.0
            continue
        i0 //= gr
        i1 //= gr
        j0 //= gc
        j1 //= gc
        s = np.empty(4)
        for q in range(4):
            s[q] = sat[q, i1, j1] - sat[q, i0, j1] - sat[q, i1, j0] + sat[q, i0, j0]
        va = max(s[1] / n - (s[0] / n) ** 2, 0.0)
        vb = max(s[3] / n - (s[2] / n) ** 2, 0.0)
        out[k] = np.sqrt(min(va, vb))


_INTERP_CODES = {"cubic": 0, "bspline": 1, "linear": 2, "bspline5": 3}


# B-spline prefilter poles and gains (Unser 1999; Thevenaz, Blu & Unser 2000)
_POLES = {3: (np.sqrt(3.0) - 2.0,), 5: (-0.43057534709997379, -0.043096288203264652)}
_GAIN = {3: 6.0, 5: 120.0}
_ROW_BLOCK = 16  # rows per block in _prefilter_rows (measured fastest of 4-64)


@njit(cache=True)
def _iir_cols(x, poles):
    """The prefilter recursion along axis 0, in place, sweeping whole rows (cache friendly,
    vectorises). Works in the dtype of x and poles (float32: half the memory traffic)."""
    ny, nx = x.shape
    for z in poles:
        horizon = min(ny, int(np.ceil(np.log(1e-10) / np.log(abs(z)))))
        first = np.zeros(nx)
        zk = 1.0
        for k in range(horizon):
            for j in range(nx):
                first[j] += zk * x[k, j]
            zk *= z
        for j in range(nx):
            x[0, j] = first[j]
        for i in range(1, ny):
            for j in range(nx):
                x[i, j] = x[i, j] + z * x[i - 1, j]
        for j in range(nx):
            x[ny - 1, j] = (z / (z * z - 1.0)) * (x[ny - 1, j] + z * x[ny - 2, j])
        for i in range(ny - 2, -1, -1):
            for j in range(nx):
                x[i, j] = z * (x[i + 1, j] - x[i, j])


@njit(cache=True)
def _prefilter_cols(x, poles, gain):
    """B-spline coefficients along axis 0 (mirror boundary), in place: gain, then :func:`_iir_cols`."""
    ny, nx = x.shape
    for i in range(ny):
        for j in range(nx):
            x[i, j] *= gain
    _iir_cols(x, poles)


@njit(cache=True)
def _prefilter_rows(x, out, poles, gain):
    """B-spline coefficients along axis 1 (mirror boundary), in out's dtype. The recursion is
    sequential along the contiguous axis and does not vectorise: blocks of rows go transposed
    through :func:`_prefilter_cols` (the same arithmetic, bit for bit; ~3x faster)."""
    ny, nx = x.shape
    buf = np.empty((nx, _ROW_BLOCK), dtype=out.dtype)
    for i0 in range(0, ny, _ROW_BLOCK):
        nb = min(_ROW_BLOCK, ny - i0)
        if nb < _ROW_BLOCK:
            buf = np.empty((nx, nb), dtype=out.dtype)
        for k in range(nx):
            for r in range(nb):
                buf[k, r] = x[i0 + r, k]
        _prefilter_cols(buf, poles, gain)
        for r in range(nb):
            for k in range(nx):
                out[i0 + r, k] = buf[k, r]


def _spline_coefficients(img, order=3):
    """B-spline coefficients (order 3 or 5) of an image, so that the spline interpolates the pixels.

    Computed in float32 (the precision they are stored in; ~2e-7 relative from float64): both
    axes' gains are applied in the row pass, so the column pass is the bare recursion."""
    if min(img.shape) < 4:
        return np.ascontiguousarray(img, dtype=np.float32)
    poles = np.array(_POLES[order], dtype=np.float32)
    out = np.empty(img.shape, dtype=np.float32)
    _prefilter_rows(img, out, poles, _GAIN[order] ** 2)
    _iir_cols(out, poles)
    return out


# ----------------------------------------------------------------------------- FFT
@njit(cache=True, fastmath=True)
def _conj_mul(fa, fb, w, energy):
    """fa <- conj(fa) * fb in place (one pass over the spectra instead of numpy's two), DC bins
    zeroed first: the correlation of the mean-subtracted windows, whatever their means.

    On the way, energy[k] = sqrt(Ea Eb), the windows' energies about their means (intensity^2),
    by Parseval from the half spectra (rfft along the last axis, of length w: the bins strictly
    between 0 and w/2 stand for two), so that extracting a window is a plain copy."""
    n, p, q = fa.shape
    g = np.full(q, np.float32(2.0))
    g[0] = 1.0
    if w % 2 == 0:
        g[q - 1] = 1.0
    norm = 1.0 / (w * w)
    for k in range(n):
        fa[k, 0, 0] = 0.0
        fb[k, 0, 0] = 0.0
        ea = 0.0
        eb = 0.0
        for i in range(p):
            ra = np.float32(0.0)  # float32 within a row (vectorises), float64 across rows
            rb = np.float32(0.0)
            for j in range(q):
                x = fa[k, i, j]
                y = fb[k, i, j]
                ra += g[j] * (x.real * x.real + x.imag * x.imag)
                rb += g[j] * (y.real * y.real + y.imag * y.imag)
                fa[k, i, j] = x.conjugate() * y
            ea += ra
            eb += rb
        energy[k] = np.sqrt(ea * eb) * norm


def _fft_scipy(wa, wb, energy):
    import scipy.fft as sfft

    w = wa.shape[-1]
    fa = sfft.rfft2(wa, axes=(-2, -1), workers=1).reshape(-1, w, w // 2 + 1)
    fb = sfft.rfft2(wb, axes=(-2, -1), workers=1).reshape(-1, w, w // 2 + 1)
    _conj_mul(fa, fb, w, energy)
    return sfft.irfft2(fa, s=(w, w), axes=(1, 2), workers=1, overwrite_x=True)


def _fft_numpy(wa, wb, energy):
    w = wa.shape[-1]
    fa = np.fft.rfft2(wa.reshape(-1, w, w)).astype(np.complex64)
    fb = np.fft.rfft2(wb.reshape(-1, w, w)).astype(np.complex64)
    _conj_mul(fa, fb, w, energy)
    return np.fft.irfft2(fa, s=(w, w)).astype(np.float32)


def _fft_cv2(wa, wb, energy):
    """One cv2.dft / mulSpectrums / idft per window (OpenCV has no batched 2D DFT)."""
    import cv2

    w = wa.shape[-1]
    wa = wa.reshape(-1, w, w)
    wb = wb.reshape(-1, w, w)
    out = np.empty_like(wa)
    for k in range(wa.shape[0]):
        fa = cv2.dft(wa[k], flags=cv2.DFT_COMPLEX_OUTPUT)
        fb = cv2.dft(wb[k], flags=cv2.DFT_COMPLEX_OUTPUT)
        fa[0, 0] = fb[0, 0] = 0.0  # as _conj_mul: the windows' means removed
        energy[k] = np.sqrt(np.sum(fa.astype(np.float64) ** 2) * np.sum(fb.astype(np.float64) ** 2)) / (w * w)
        prod = cv2.mulSpectrums(fb, fa, 0, conjB=True)
        out[k] = cv2.idft(prod, flags=cv2.DFT_REAL_OUTPUT | cv2.DFT_SCALE)
    return out


# Windows per batch, so that a batch's windows, spectra and planes go from extraction to peak
# search in cache and no fresh 50 MB of buffers are paged in per pass. The FFT's working set
# grows as w^2 and its per-window work as w^2 log w against a fixed cost per call: measured on one
# core (2 MB L2), batches of 1024 / 64 / 16 windows of 16 / 32 / 64 px were within 5 % of the
# fastest, whole stacks 30-50 % slower, and 64 px windows fell off a cliff above 16 a batch.
def _batch_size(w):
    return max(16, (1 << 26) // w ** 4)


# "auto" = scipy: batched scipy.fft was the fastest for 16-64 px windows on one core
# (benchmarks/results/piv_tradeoff.md, FFT backends table).
_FFT = {"scipy": _fft_scipy, "numpy": _fft_numpy, "cv2": _fft_cv2}


def correlate_windows(wa, wb, *, fft: str = "auto", energy=None):
    """Circular cross-correlation planes of two stacks of windows (zero shift at index (0, 0)).

    Parameters
    ----------
    wa, wb : float32 arrays (..., w, w)
        Windows (image intensity units), any leading shape (a strided view of an image's
        windows is read in place by the scipy backend); their means are removed (the DC bin
        is zeroed).
    fft : {"auto", "scipy", "numpy", "cv2"}
        Implementation of the FFTs ("auto" = batched scipy.fft, the fastest measured).
    energy : float64 array (n,), optional
        Filled with sqrt(Ea Eb), the windows' energies about their means (intensity^2).

    Returns
    -------
    planes : float32 array (n, w, w), n the product of the leading dimensions;
    ``planes[k, i, j] = sum_x wa'[k, x] wb'[k, x + (i, j)]`` (circular), ``'`` the window minus
    its mean.
    """
    if wa.shape != wb.shape or wa.ndim < 3 or wa.shape[-1] != wa.shape[-2]:
        raise ValueError(f"wa and wb must be stacks (..., w, w) of one shape, got {wa.shape} and {wb.shape}.")
    name = "scipy" if fft == "auto" else fft
    if name not in _FFT:
        raise ValueError(f"fft={fft!r}: choose one of {tuple(_FFT) + ('auto',)}.")
    n = int(np.prod(wa.shape[:-2]))
    if energy is None:
        energy = np.empty(n)
    elif energy.shape != (n,):
        raise ValueError(f"energy must have shape ({n},), got {energy.shape}.")
    return _FFT[name](wa, wb, energy)


def _final_lattice(cols, rows, shape):
    cols = np.asarray(cols, dtype=np.float64)
    rows = np.asarray(rows, dtype=np.float64)
    if cols.ndim != 2 or cols.shape != rows.shape or cols.size == 0:
        raise ValueError(
            f"cols and rows must be 2D arrays (nz, nx) of one shape (e.g. from Grid.node_pixels), "
            f"got {cols.shape} and {rows.shape}."
        )
    if not (np.all(np.isfinite(cols)) and np.all(np.isfinite(rows))):
        raise ValueError("cols and rows (px) must be finite.")
    H, W = shape
    if cols.min() < 0 or rows.min() < 0 or cols.max() > W - 1 or rows.max() > H - 1:
        raise ValueError(
            f"window centres must lie inside the {H}x{W} image (cols in [0, {W - 1}], rows in [0, {H - 1}] px); "
            f"got cols in [{cols.min():.2f}, {cols.max():.2f}], rows in [{rows.min():.2f}, {rows.max():.2f}]: "
            "shrink the Grid or fix m_per_px/origin_px."
        )
    ny, nx = cols.shape
    c_line = cols[0]
    r_line = rows[:, 0]
    sc = float(c_line[1] - c_line[0]) if nx > 1 else 1.0
    sr = float(r_line[1] - r_line[0]) if ny > 1 else 1.0
    tol = 1e-6 * max(1.0, abs(sc), abs(sr))
    lat = _Lattice(float(r_line[0]), float(c_line[0]), sr, sc, ny, nx)
    rr, cc = lat.centres()
    if not (sc > 0 and sr > 0 and np.allclose(rr, rows, rtol=0, atol=tol) and np.allclose(cc, cols, rtol=0, atol=tol)):
        raise ValueError(
            "cols and rows must form a regular lattice increasing along x and z (as Grid.node_pixels "
            "returns): cols constant down each column and evenly spaced, rows likewise."
        )
    return lat


def _coarse_lattice(final, w, step, shape):
    """Regular lattice of windows ``w`` covering the final nodes' area, whole-pixel windows inside the image."""
    H, W = shape
    if w > H or w > W:
        raise ValueError(f"window size {w} px exceeds the {H}x{W} image; use smaller windows.")
    out = []
    for lo_c, hi_c, size in (
        (final.r0, final.r0 + final.sr * (final.ny - 1), H),
        (final.c0, final.c0 + final.sc * (final.nx - 1), W),
    ):
        # window starts (whole pixels) such that window centres span the final nodes
        s0 = max(0, int(np.floor(lo_c - (w - 1) / 2)))
        s1 = min(size - w, int(np.ceil(hi_c - (w - 1) / 2)))
        if s1 < s0:
            s1 = s0
        n = int(np.floor((s1 - s0) / step)) + 1
        shift = ((s1 - s0) - (n - 1) * step) // 2
        if (s1 - s0) - (n - 1) * step > 0 and s0 + shift + (n - 1) * step + step <= size - w:
            n += 1  # one more window so the lattice reaches past the last node
            shift = max(0, ((s1 - s0) - (n - 1) * step) // 2)
        out.append((s0 + shift + (w - 1) / 2, n))
    (r0, ny), (c0, nx) = out
    return _Lattice(float(r0), float(c0), float(step), float(step), ny, nx)


def _lattices(final, settings, shape):
    """The _Lattice of every pass: the coarse ones, then the final one."""
    last = len(settings.windows) - 1
    return [final if k == last else _coarse_lattice(final, w, settings.step(k), shape)
            for k, w in enumerate(settings.windows)]


def pass_lattices(cols, rows, *, shape, settings: PIVSettings):
    """The lattice of window centres of every pass: list of (window px, rows, cols) arrays."""
    lats = _lattices(_final_lattice(cols, rows, shape), settings, shape)
    return [(w, *lat.centres()) for w, lat in zip(settings.windows, lats)]


# ----------------------------------------------------------------------------- driver
def _is_whole(x):
    return abs(x - round(x)) < 1e-6


def _region(lat, active, w):
    """Region (R0, C0, nrows, ncols) px spanned by the active windows of a whole-step lattice,
    and each window's start (row, col) index inside it."""
    m = active // lat.nx
    n = active % lat.nx
    sr = int(round(lat.sr))
    sc = int(round(lat.sc))
    h = 0.5 * (w - 1)
    m0, m1, n0, n1 = m.min(), m.max(), n.min(), n.max()
    R0 = lat.r0 + lat.sr * m0 - h
    C0 = lat.c0 + lat.sc * n0 - h
    nr = sr * (m1 - m0) + w
    nc = sc * (n1 - n0) + w
    r_start = np.ascontiguousarray((m - m0) * sr, dtype=np.int64)
    c_start = np.ascontiguousarray((n - n0) * sc, dtype=np.int64)
    return (float(R0), float(C0), int(nr), int(nc)), r_start, c_start


def _region_buffers(lat, active, w):
    """_region of the active windows and float32 buffers for its deformed a, b and good samples."""
    reg, r_start, c_start = _region(lat, active, w)
    da = np.empty((reg[2], reg[3]), dtype=np.float32)
    return reg, r_start, c_start, da, np.empty_like(da), np.empty_like(da)


def _whole_pixel_region(reg, shape):
    """(row, col) of the region's first pixel if it starts on whole pixels and lies inside the image."""
    R0, C0, nr, nc = reg
    i0, j0 = int(round(R0)), int(round(C0))
    if abs(R0 - i0) > 1e-9 or abs(C0 - j0) > 1e-9:
        return None
    if i0 < 0 or j0 < 0 or i0 + nr > shape[0] or j0 + nc > shape[1]:
        return None
    return i0, j0


def _check_images(a, b, mask):
    a = np.asarray(a)
    b = np.asarray(b)
    if a.ndim != 2 or b.ndim != 2:
        raise ValueError(f"a and b must be 2D grey images, got shapes {a.shape} and {b.shape}; convert colour frames to grey.")
    if a.shape != b.shape:
        raise ValueError(f"a and b must have the same shape, got {a.shape} and {b.shape}.")
    if a.dtype.kind not in "uif" or b.dtype.kind not in "uif":
        raise ValueError(f"a and b must be numeric images, got dtypes {a.dtype} and {b.dtype}.")
    a = np.ascontiguousarray(a, dtype=np.float32)
    b = np.ascontiguousarray(b, dtype=np.float32)
    if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))):
        raise ValueError("a and b contain NaN or inf pixels; replace them (e.g. by 0) and mask them instead.")
    if mask is not None:
        mask = np.asarray(mask)
        if mask.shape != a.shape:
            raise ValueError(f"mask has shape {mask.shape} but the images are {a.shape}; give a mask of the image size.")
        mask = np.ascontiguousarray(mask, dtype=np.bool_)
    return a, b, mask


@njit(cache=True)
def _curved(dr, dc, threshold, out):
    """out[i, j]: the change (dr, dc) (NaN = no window) curves by more than threshold along a line of
    three nodes through (i, j), or, where an in-lattice neighbour is missing, differs from one."""
    ny, nx = dr.shape
    for i in range(ny):
        for j in range(nx):
            out[i, j] = False
            if np.isnan(dr[i, j]):
                continue
            curv = 0.0
            step = 0.0
            hole = False
            for q in range(4):
                di = (0, 1, 1, 1)[q]
                dj = (1, 0, 1, -1)[q]
                sr = 0.0  # sum of the two sides' differences from the centre: the second difference
                sc = 0.0
                ok = 0
                for a, b in ((i + di, j + dj), (i - di, j - dj)):
                    if 0 <= a < ny and 0 <= b < nx:
                        if np.isnan(dr[a, b]):
                            hole = True
                        else:
                            er = dr[a, b] - dr[i, j]
                            ec = dc[a, b] - dc[i, j]
                            step = max(step, np.hypot(er, ec))
                            sr += er
                            sc += ec
                            ok += 1
                if ok == 2:
                    curv = max(curv, np.hypot(sr, sc))
            out[i, j] = curv > threshold or (hole and step > threshold)


def _windows_to_refine(pu, pv, plat, lat, rows, cols, active, applied, threshold):
    """Which ``active`` windows (bool array) to correlate again, from the predictor's change since
    they were last correlated, at their centre and their 8 neighbours' (with 50 % overlap, on the
    window's edge). A change that is uniform or linear across a window does not move the
    correlation's answer at its centre (the peak measures the mean shift over the window), so the
    test is on its curvature: the second difference along a line of three windows above
    ``threshold`` px. Where a neighbour is missing (beside the mask) the curvature is unknown and
    the largest difference from a neighbour is used instead; off the lattice's edge there is only
    the curvature along the edge."""
    r = np.empty(active.size)
    c = np.empty(active.size)
    _lattice_at(pu, pv, plat.r0, plat.c0, plat.sr, plat.sc, rows, cols, r, c)
    dr = np.full(lat.ny * lat.nx, np.nan)
    dc = np.full(lat.ny * lat.nx, np.nan)
    dr[active] = r - applied[0]
    dc[active] = c - applied[1]
    out = np.empty((lat.ny, lat.nx), dtype=np.bool_)
    _curved(dr.reshape(lat.ny, lat.nx), dc.reshape(lat.ny, lat.nx), float(threshold), out)
    return out.ravel()[active]


def _beside_mask_holes(holes, masked):
    """Nodes outside ``holes`` that touch an 8-connected run of holes reaching a ``masked`` node
    (None without a mask)."""
    if not masked.any():
        return None
    from scipy import ndimage

    eight = np.ones((3, 3), dtype=bool)
    lab, _ = ndimage.label(holes, structure=eight)
    reach = np.zeros(lab.max() + 1, dtype=bool)
    reach[lab[masked]] = True
    reach[0] = False
    return ndimage.binary_dilation(reach[lab], structure=eight) & ~holes


def _validate_pass(du, dv, ratio, height, skip, blank, masked, settings, final):
    """Rejected vectors of one pass: no peak, low peak ratio, the normalised median test, and
    on the final pass a low normalised peak (absolute, or relative to the pass's median).
    The peak-height tests stay off on the predictor passes: large windows in a strong gradient
    correlate worse yet still give the right mean, and a hole there spoils the next pass's
    predictor (measured: 3 % outliers around the cylinder with them on every pass).
    ``skip``: windows not correlated, of which ``blank`` lacked texture and the rest were masked;
    ``masked``: each window's masked fraction."""
    bad = ~np.isfinite(du) | ~np.isfinite(dv)
    if settings.min_peak_ratio > 1.0:
        bad |= ~(ratio >= settings.min_peak_ratio)
    weak = np.zeros_like(bad)
    if final and settings.min_peak_height > 0.0:
        weak |= ~(height >= settings.min_peak_height)
    if final and settings.peak_height_drop > 0.0:
        hs = height[~skip & np.isfinite(height)]
        if hs.size:
            # a partly masked window loses the grains cut by the mask edge: its share of
            # unmasked pixels lowers the bar in proportion. In noisy images the heights spread
            # widely without the vectors being wrong: the bar never rises above 4 robust
            # standard deviations under the median (measured: 26 % of good vectors lost at
            # noise 0.2 of full scale without this guard)
            med = float(np.median(hs))
            spread = 1.4826 * float(np.median(np.abs(hs - med)))
            bar = min(settings.peak_height_drop * med, med - 4.0 * spread) * (1.0 - masked)
            weak |= ~(height >= bar)
    weak &= ~skip
    bad |= weak
    bad &= ~skip
    u = np.where(bad | skip, np.nan, du)
    v = np.where(bad | skip, np.nan, dv)
    # beside the intruder a node's valid neighbours sit on one side, in the steepest gradient of the
    # flow, and their median lags it: right vectors failed the test there (particles round a 40 px
    # cylinder: 8 of 9 replaced vectors had been within 0.25 px of the flow). Nodes that border the
    # holes reaching the mask are judged only with all 8 neighbours valid
    balanced = _beside_mask_holes(bad | skip, skip & ~blank)
    outlier, residual = normalized_median_test(u, v, threshold=settings.median_threshold, eps=settings.median_eps,
                                               return_residual=True, balanced=balanced)
    return bad | outlier, weak, residual


def correlate_pair(a, b, *, cols, rows, settings: PIVSettings, mask=None) -> PairResult:
    """Displacement field of one image pair at the given window centres.

    Parameters
    ----------
    a, b : 2D arrays (H, W)
        First and second frame (any intensity units; converted to float32, not modified).
    cols, rows : float arrays (nz, nx)
        Column and row (px) of the final-pass window centres, a regular lattice
        (``Grid.node_pixels``); fractional positions are honoured exactly.
    settings : PIVSettings
        Window sequence, overlap, iterations, sub-pixel estimator and validation options.
    mask : bool array (H, W), optional
        True on pixels to ignore (intruder, static mask). Windows whose masked fraction
        (off-image pixels count as masked) exceeds ``settings.mask_fraction`` (in the
        predictor passes ``settings.predictor_mask_fraction``) are not correlated; masked
        pixels of the other windows are zeroed after mean subtraction.

    Returns
    -------
    PairResult
        ``dcol, drow`` (px per frame pair, NaN where not measured), ``flag``, ``peak_ratio``,
        ``n_correlated``, ``n_rejected``, ``peak_height``, ``n_blank``.
    """
    if not isinstance(settings, PIVSettings):
        raise ValueError(f"settings must be a piv.settings.PIVSettings, got {type(settings).__name__}.")
    a, b, mask = _check_images(a, b, mask)
    shape = a.shape
    final = _final_lattice(cols, rows, shape)
    use_mask = mask is not None
    mask_arr = mask if use_mask else np.zeros((1, 1), dtype=np.bool_)
    bad = _mask_counts(mask) if use_mask else np.zeros((shape[0] + 1, shape[1] + 1), dtype=np.int64)
    method = METHOD_CODES[settings.subpixel]
    kind = _INTERP_CODES[settings.interpolation]
    kind_pred = _INTERP_CODES[settings.predictor_interpolation]
    npass = len(settings.windows)
    lats = _lattices(final, settings, shape)
    sat = None
    if settings.min_texture > 0.0:
        sat, gr, gc = _texture_tables(a, b, lats, settings.windows)
        ref_std = _image_std(a, b, mask)
    coeffs = {}  # B-spline coefficients per order, computed once per pair when first needed
    a_s = b_s = None
    # predictor on its lattice: (dcol, drow) arrays and the lattice
    pu = np.zeros((1, 1))
    pv = np.zeros((1, 1))
    plat = final
    have_pred = False
    correlated = []  # (FFT size px, windows) of each correlation
    for k, w in enumerate(settings.windows):
        last_pass = k == npass - 1
        lat = lats[k]
        rr, cc = lat.centres()
        rflat = np.ascontiguousarray(rr.ravel())
        cflat = np.ascontiguousarray(cc.ravel())
        frac = np.empty(rflat.size)
        _masked_fraction(bad, rflat, cflat, w, frac)
        bar = settings.mask_fraction if last_pass else settings.predictor_mask_fraction
        skip = (frac > bar).reshape(lat.ny, lat.nx)
        blank = np.zeros_like(skip)
        if sat is not None:
            sd = np.empty(rflat.size)
            _window_std(sat, gr, gc, rflat, cflat, w, sd)
            # windows without texture: not correlated, OUTSIDE in the result (MASKED wins)
            blank = (sd < settings.min_texture * ref_std).reshape(lat.ny, lat.nx) & ~skip
            skip = skip | blank
        active = np.flatnonzero(~skip.ravel())
        aligned = _is_whole(lat.sr) and _is_whole(lat.sc) and active.size > 0
        if aligned:
            region = _region_buffers(lat, active, w)
        applied = None  # (drow, dcol) predictor each active window was last correlated with
        raw = None  # that correlation's (du, dv, ratio, height) over the lattice, before validation
        for it in range(settings.iterations[k]):
            last = last_pass and it == settings.iterations[k] - 1
            mode = 0 if not have_pred else (1 if settings.deform else 2)
            pick = None  # later iterations: only the windows whose predictor has moved
            if raw is not None and mode == 1 and settings.refine_threshold > 0.0:
                pick = _windows_to_refine(pu, pv, plat, lat, rflat[active], cflat[active], active, applied,
                                          settings.refine_threshold * w)
                if pick.all():
                    pick = None
                elif not pick.any() and not last_pass:
                    break  # nothing moved: the predictor stays as it is
            sel = active if pick is None else active[pick]
            n = sel.size
            # the last pass resamples with settings.interpolation, earlier ones (which only feed
            # the predictor) with settings.predictor_interpolation; mode 0/2 read whole pixels
            if mode != 1:
                kk = 2
            else:
                kk = kind if last_pass else kind_pred
            if kk in (1, 3):
                order = 3 if kk == 1 else 5
                if order not in coeffs:
                    coeffs[order] = (_spline_coefficients(a, order), _spline_coefficients(b, order))
                a_s, b_s = coeffs[order]
            ia, ib = (a_s, b_s) if kk in (1, 3) else (a, b)
            debias = settings.debias == "all" or (settings.debias == "predictor" and not last_pass)
            pr, pc, energy, ddr, ddc, p1, p2 = (np.empty(n) for _ in range(7))
            if not aligned or n == 0:
                groups = [(np.arange(n), None)]
            elif pick is None:
                groups = [(np.arange(n), region)]
            else:  # a few windows: each cluster of them is deformed over its own bounding region
                groups = [(pos, _region_buffers(lat, sel[pos], w)) for pos in _clusters(sel, lat)]
            for pos, where in groups:
                out = _correlate_set(ia, ib, a, b, mask_arr, use_mask, lat, w, sel[pos], rflat, cflat,
                                     where, mode, kk, pu, pv, plat, method, debias, settings.fft,
                                     binned=settings.bin_first_pass and k == 0 and npass > 1)
                for dst, x in zip((pr, pc, energy, ddr, ddc, p1, p2), out[:7]):
                    dst[pos] = x
            correlated.append((out[7], n))
            with np.errstate(invalid="ignore", divide="ignore"):
                ok = (energy > 0) & (p1 > 0)
                ratio_a = np.where(ok, p1 / np.maximum(p2, 1e-12 * np.abs(p1)), 0.0)
                ratio_a = np.where(ok & (p2 <= 0), np.inf, ratio_a)
            if pick is None:
                du, dv, ratio, height = (np.full(lat.ny * lat.nx, np.nan) for _ in range(4))
                applied = (pr, pc)
            else:  # the other windows keep their last correlation
                du, dv, ratio, height = (x.copy() for x in raw)
                applied[0][pick] = pr
                applied[1][pick] = pc
            du[sel] = np.where(ok, pc + ddc, np.nan)
            dv[sel] = np.where(ok, pr + ddr, np.nan)
            ratio[sel] = ratio_a
            with np.errstate(invalid="ignore", divide="ignore"):
                # energy normalisation: peak heights comparable between windows and pairs
                height[sel] = np.where(energy > 0, p1 / energy, 0.0)
            raw = (du.copy(), dv.copy(), ratio.copy(), height.copy())
            du = du.reshape(lat.ny, lat.nx)
            dv = dv.reshape(lat.ny, lat.nx)
            ratio = ratio.reshape(lat.ny, lat.nx)
            height = height.reshape(lat.ny, lat.nx)
            rejected, weak, residual = _validate_pass(du, dv, ratio, height, skip, blank,
                                                      frac.reshape(lat.ny, lat.nx), settings, last)
            if last:
                log.debug("pair done: %d windows correlated, %d of %d final vectors rejected, %d masked",
                          sum(m for _, m in correlated), int(rejected.sum()), rejected.size, int(skip.sum()))
                return _finish(du, dv, ratio, rejected, weak, skip, blank, settings, correlated, height, residual)
            # predictor for the next correlation: every node filled (masked ones too)
            if settings.predictor_filter:
                du, dv = _box_filter_complete(du, dv, ~(rejected | skip))
            fu, fv, left = replace_invalid(du, dv, rejected | skip)
            if left.all():
                fu = np.zeros_like(fu)
                fv = np.zeros_like(fv)
            else:
                fu[left] = np.nanmean(fu)
                fv[left] = np.nanmean(fv)
            pu, pv, plat = (fu, fv, lat) if settings.predictor_field == "bilinear" else _refined_predictor(fu, fv, lat)
            have_pred = True
    raise AssertionError("unreachable: the last pass returns")


def _clusters(sel, lat):
    """Positions in ``sel`` (flat lattice indices) of each cluster of windows: windows within two
    nodes of each other share a cluster, so a scattered few are deformed over small regions and a
    ring round the intruder over one."""
    from scipy import ndimage

    on = np.zeros(lat.ny * lat.nx, dtype=bool)
    on[sel] = True
    grown = ndimage.binary_dilation(on.reshape(lat.ny, lat.nx), structure=np.ones((3, 3), dtype=bool))
    lab, _ = ndimage.label(grown, structure=np.ones((3, 3), dtype=bool))
    ids = lab.ravel()[sel]
    order = np.argsort(ids, kind="stable")
    return np.split(order, np.flatnonzero(np.diff(ids[order])) + 1)


@njit(cache=True)
def _bin2(x):
    """2 x 2 block means of an image region (even sides), float32."""
    h, w = x.shape
    out = np.empty((h // 2, w // 2), dtype=np.float32)
    for i in range(h // 2):
        for j in range(w // 2):
            out[i, j] = 0.25 * (x[2 * i, 2 * j] + x[2 * i, 2 * j + 1] + x[2 * i + 1, 2 * j] + x[2 * i + 1, 2 * j + 1])
    return out


def _correlate_set(ia, ib, a, b, mask, use_mask, lat, w, sel, rflat, cflat, where, mode, kk,
                   pu, pv, plat, method, debias, fft, binned=False):
    """Correlate the windows ``sel`` (flat lattice indices, ascending) of one pass.

    ``where`` is ``(reg, r_start, c_start, da, db, good)`` from _region_buffers for the windows
    to be cut out of one region (deformed once), or None to resample each window on its own.
    ``binned``: without a predictor, correlate the region's 2 x 2 block means (windows w / 2).
    ``ia, ib`` are the images or their spline coefficients for resampling kind ``kk``; ``a, b``
    the images; ``mask`` the mask, or a 1 x 1 placeholder when ``use_mask`` is False. Returns
    (pr, pc, energy, ddr, ddc, p1, p2) per window: the predictor applied at its centre, the
    windows' energy, the peak offset (image px) and the first and second peaks; then the FFT
    size used (px)."""
    n = sel.size
    pr = np.zeros(n)  # the predictor applied at each centre (zero without one)
    pc = np.zeros(n)
    rsel = rflat[sel]
    csel = cflat[sel]
    # where the windows come from: (region of a, region of b, good samples or None when
    # all are good), or None to resample each window on its own
    src = None
    scale = 1  # image pixels per correlated pixel
    if where is not None:
        reg, r_start, c_start, da, db, good = where
        if mode == 1:
            _lattice_at(pu, pv, plat.r0, plat.c0, plat.sr, plat.sc, rsel, csel, pr, pc)
        direct = _whole_pixel_region(reg, a.shape) if mode == 0 else None
        if direct is not None:
            # no predictor and whole-pixel windows inside the image: cut them straight out
            i0, j0 = direct
            cut = (slice(i0, i0 + reg[2]), slice(j0, j0 + reg[3]))
            g = (~mask[cut]).astype(np.float32) if use_mask and mask[cut].any() else None
            src = (a[cut], b[cut], g)
            if binned and w % 4 == 0 and int(round(lat.sr)) % 2 == 0 and int(round(lat.sc)) % 2 == 0:
                # the first correlation only seeds the predictor: on 2 x 2 binned images it costs a
                # quarter of the FFTs, and the later passes (and iterations) refine at full resolution
                g2 = None if g is None else (_bin2(g) == 1.0).astype(np.float32)  # a block with a masked pixel is masked
                src = (_bin2(src[0]), _bin2(src[1]), g2)
                scale = 2
        elif mode != 2:
            # deform the region once, then cut the (overlapping) windows out of it
            if kk == 1 and mode == 1 and _is_whole(reg[0]) and _is_whole(reg[1]):
                _deform_dense3(ia, ib, mask, use_mask, reg[0], reg[1], reg[2], reg[3],
                               pu, pv, plat.r0, plat.c0, plat.sr, plat.sc, da, db, good)
            elif kk == 3 and mode == 1 and _is_whole(reg[0]) and _is_whole(reg[1]):
                _deform_dense5(ia, ib, mask, use_mask, reg[0], reg[1], reg[2], reg[3],
                               pu, pv, plat.r0, plat.c0, plat.sr, plat.sc, da, db, good)
            else:
                _deform_dense(ia, ib, mask, use_mask, reg[0], reg[1], reg[2], reg[3],
                              pu, pv, plat.r0, plat.c0, plat.sr, plat.sc, mode == 1, kk, da, db, good)
            src = (da, db, None if good.min() > 0.0 else good)
    energy = np.empty(n)
    ddr = np.empty(n)
    ddc = np.empty(n)
    p1 = np.empty(n)
    p2 = np.empty(n)
    if scale == 2:  # the windows, their starts and steps in binned pixels
        w, r_start, c_start = w // 2, r_start // 2, c_start // 2
    # windows in batches that stay in cache through extraction, FFTs and peak search;
    # runs of clean windows over whole lattice rows go to the FFT as strided views of the region
    chunk = _batch_size(w)
    if src is None:
        batches = [(np.arange(s0, min(s0 + chunk, n)), None) for s0 in range(0, n, chunk)]
    else:
        clean = np.ones(n, dtype=np.bool_)
        if src[2] is not None:
            cnt = _bad_columns(src[2])
            _windows_clean(cnt, r_start, c_start, w, clean)
        batches = _batches(sel, lat.nx, clean, chunk)
        views = [np.lib.stride_tricks.sliding_window_view(x, (w, w)) for x in src[:2]]
        sr, sc = int(round(lat.sr)) // scale, int(round(lat.sc)) // scale
    wa_buf = np.empty((min(n, chunk), w, w), dtype=np.float32)
    wb_buf = np.empty_like(wa_buf)
    for idx, view in batches:
        m = idx.size
        wa = wa_buf[:m]
        wb = wb_buf[:m]
        if src is None:  # idx is a range here: pr, pc are written through slices
            q = slice(idx[0], idx[-1] + 1)
            _sample_windows(ia, ib, mask, use_mask, rsel[q], csel[q], w, pu, pv, plat.r0,
                            plat.c0, plat.sr, plat.sc, mode, kk, wa, wb, pr[q], pc[q])
        elif view is not None:
            r, c = r_start[idx[0]], c_start[idx[0]]
            cut = (slice(r, r + (view[0] - 1) * sr + 1, sr), slice(c, c + (view[1] - 1) * sc + 1, sc))
            wa, wb = views[0][cut], views[1][cut]
        elif src[2] is None:
            _extract_windows_all_good(src[0], src[1], r_start[idx], c_start[idx], w, wa, wb)
        else:
            _extract_windows(src[0], src[1], src[2], cnt, r_start[idx], c_start[idx], w, wa, wb)
        e = np.empty(m)
        planes = correlate_windows(wa, wb, fft=fft, energy=e)
        out = np.empty((4, m))
        _find_peaks_kernel(planes, method, out[0], out[1], out[2], out[3], debias)
        energy[idx] = e
        ddr[idx], ddc[idx], p1[idx], p2[idx] = out
    if scale != 1:
        ddr *= scale
        ddc *= scale
    return pr, pc, energy, ddr, ddc, p1, p2, w


def _batches(active, nx, clean, chunk):
    """Batches (idx, view) of the active windows (flat lattice indices, row-major; idx indexes
    ``active``). Consecutive lattice rows whose windows are all active and clean over one common
    run of columns (the windows at the image edge, whose samples fall outside, are not) give
    that run as view = (rows, cols), starting at window idx[0]: read in place as a strided view, at
    most ``chunk`` windows. The other windows go in chunks of at most ``chunk`` with view = None
    (copied)."""
    if active.size == 0:
        return []
    row = active // nx
    starts = np.concatenate(([0], np.flatnonzero(np.diff(row)) + 1))
    ends = np.append(starts[1:], active.size)
    runs = []  # per lattice row: (first, stop) columns of its clean run, or None
    for s0, s1 in zip(starts, ends):
        c = np.flatnonzero(clean[s0:s1])
        ok = s1 - s0 == nx and c.size > 0 and c[-1] - c[0] + 1 == c.size
        runs.append((int(c[0]), int(c[-1]) + 1) if ok else None)
    out = []
    rest = []
    k = 0
    while k < len(runs):
        if runs[k] is None:
            rest.append(np.arange(starts[k], ends[k]))
            k += 1
            continue
        a, b = runs[k]
        m = k + 1
        while (m < len(runs) and runs[m] == runs[k] and row[starts[m]] == row[starts[m - 1]] + 1
               and (m - k + 1) * (b - a) <= chunk):
            m += 1
        idx = np.concatenate([np.arange(starts[q] + a, starts[q] + b) for q in range(k, m)])
        out.append((idx, (m - k, b - a)))
        for q in range(k, m):
            rest += [np.arange(starts[q], starts[q] + a), np.arange(starts[q] + b, ends[q])]
        k = m
    rest = np.concatenate(rest) if rest else np.zeros(0, dtype=np.int64)
    out += [(rest[s:s + chunk], None) for s in range(0, rest.size, chunk)]
    return out


def _box_filter_complete(du, dv, good):
    """3x3 mean of the predictor at the nodes whose eight neighbours are all measured (``good``);
    the others (edges, next to the mask or a rejected vector) keep their value.

    Fed back unfiltered, the predictor's noise at the grid's shortest wavelengths grows with every
    deformation (Schrijer & Scarano 2008, Exp. Fluids 45). The symmetric 3x3 mean keeps linear
    fields, and has no second-order bias on a harmonic one (potential flow round the intruder);
    one-sided neighbourhoods, where a mean would pull the steep flow at the intruder's edge, are left
    alone."""
    ny, nx = du.shape
    if ny < 3 or nx < 3:
        return du, dv
    g = good & np.isfinite(du) & np.isfinite(dv)
    gu = np.where(g, du, 0.0)
    gv = np.where(g, dv, 0.0)
    full = np.ones((ny - 2, nx - 2), dtype=bool)
    su = np.zeros((ny - 2, nx - 2))
    sv = np.zeros((ny - 2, nx - 2))
    for i in range(3):
        for j in range(3):
            full &= g[i:i + ny - 2, j:j + nx - 2]
            su += gu[i:i + ny - 2, j:j + nx - 2]
            sv += gv[i:i + ny - 2, j:j + nx - 2]
    du = du.copy()
    dv = dv.copy()
    inner = (slice(1, ny - 1), slice(1, nx - 1))
    du[inner] = np.where(full, su / 9.0, du[inner])
    dv[inner] = np.where(full, sv / 9.0, dv[inner])
    return du, dv


PREDICTOR_REFINE = 4  # predictor lattice subdivisions: bilinear error h^2 u''/8 falls 16 x


def _refined_predictor(fu, fv, lat):
    """The predictor on a lattice PREDICTOR_REFINE times finer, from the bicubic interpolating
    spline of the coarse one (same first and last nodes), for ``predictor_field="bicubic"``.
    The deformation interpolates the predictor bilinearly; on the coarse lattice (16 px in the
    32 px pass) that costs h^2 u''/8 in curved flow, which the final pass does not all win back."""
    if lat.ny < 4 or lat.nx < 4:
        return fu, fv, lat
    from scipy.interpolate import RectBivariateSpline

    k = PREDICTOR_REFINE
    y = np.arange(lat.ny, dtype=float)
    x = np.arange(lat.nx, dtype=float)
    yf = np.arange((lat.ny - 1) * k + 1) / k
    xf = np.arange((lat.nx - 1) * k + 1) / k
    fine = [RectBivariateSpline(y, x, f, kx=3, ky=3, s=0)(yf, xf) for f in (fu, fv)]
    return fine[0], fine[1], _Lattice(lat.r0, lat.c0, lat.sr / k, lat.sc / k, yf.size, xf.size)


def _image_std(a, b, mask):
    """Reference texture (image intensity units): the smaller of the two frames' std over the
    unmasked pixels, on a 4x subsample (plenty for a scale)."""
    sa = a[::4, ::4]
    sb = b[::4, ::4]
    if mask is not None:
        keep = ~mask[::4, ::4]
        if keep.any():
            sa = sa[keep]
            sb = sb[keep]
    return float(min(np.std(sa, dtype=np.float64), np.std(sb, dtype=np.float64)))


def _good_neighbours(good):
    """Number of True among the 8 neighbours of each node (off-lattice counts as False)."""
    g = np.pad(good.astype(np.int16), 1)
    n = np.zeros(good.shape, dtype=np.int16)
    ny, nx = good.shape
    for di in (0, 1, 2):
        for dj in (0, 1, 2):
            if di != 1 or dj != 1:
                n += g[di:di + ny, dj:dj + nx]
    return n


def _finish(du, dv, ratio, rejected, weak, skip, blank, settings, correlated, height, residual):
    flag = np.full(du.shape, FLAG_OK, dtype=np.int8)
    judged = residual[np.isfinite(residual)]
    incoherence = float(np.median(judged)) if judged.size else float("nan")
    if settings.max_incoherence > 0.0 and incoherence > settings.max_incoherence:
        # most vectors disagree with their neighbours: the pair measures noise (a texture that
        # changes between the frames, e.g. photoelastic fringes). No local test sees it, since
        # good and bad vectors then have the same peaks: the whole pair is flagged
        log.warning("neighbouring vectors disagree by %.2f px (median) > max_incoherence=%.2f px: every vector "
                    "of this pair flagged OUTSIDE (does the texture change between the frames?)",
                    incoherence, settings.max_incoherence)
        rejected = rejected | ~skip
        weak = weak | ~skip
    n_rejected = int(rejected.sum())
    if settings.replace and n_rejected:
        # weak peaks come in clusters (next to the intruder, under changing fringes) where the
        # neighbours' mean is no better: those are dropped (OUTSIDE). A weak vector with at
        # least 5 of 8 good neighbours (a spot that spoils the 2 x 2 windows sharing its pixels
        # at 50 % overlap) is an isolated failure and is replaced like the others
        weak = weak & (_good_neighbours(~rejected & ~skip & np.isfinite(du)) < 5)
        # next to the mask a replacement extrapolates from one side, in the steepest gradient
        # of the flow round the intruder: dropped too
        weak = weak | (rejected & (_good_neighbours(skip & ~blank) > 0))
        du = np.where(weak, np.nan, du)
        dv = np.where(weak, np.nan, dv)
        du, dv, left = replace_invalid(du, dv, rejected & ~weak, method=settings.replacement)
        flag[rejected] = FLAG_REPLACED
        flag[left | weak] = FLAG_OUTSIDE
    else:
        du = np.where(rejected, np.nan, du)
        dv = np.where(rejected, np.nan, dv)
        flag[rejected] = FLAG_OUTSIDE
    flag[skip] = FLAG_MASKED
    flag[blank] = FLAG_OUTSIDE
    if settings.smooth:
        du, dv = smooth_field(du, dv, sigma=settings.smooth_sigma)
    hidden = (flag == FLAG_MASKED) | (flag == FLAG_OUTSIDE)
    du = np.where(hidden, np.nan, du)
    dv = np.where(hidden, np.nan, dv)
    ratio = np.where(skip, np.nan, ratio)
    return PairResult(dcol=du, drow=dv, flag=flag, peak_ratio=ratio, n_correlated=int(sum(m for _, m in correlated)),
                      n_rejected=n_rejected, peak_height=np.where(skip, np.nan, height),
                      n_blank=int(blank.sum()), incoherence=incoherence, correlated=tuple(correlated))
