"""Image interpolation for window deformation (:class:`Interp`): cubic (Keys) convolution,
bilinear, and the cubic and quintic B-splines (prefilter to coefficients once per pair, then
evaluate 4 x 4 or 6 x 6 stencils; Unser 1999) with the one set of weights each. Samples off the
image are (0, False); taps beyond the border are clamped.
"""

from __future__ import annotations

import enum

import numpy as np
from numba import njit


class Interp(enum.IntEnum):
    """Image interpolation codes of the kernels (``kind``); the lower-case names are
    PIVSettings.interpolation's. The B-splines read coefficient images (:func:`_spline_coefficients`)."""

    CUBIC = 0  # Keys cubic convolution (a = -0.5)
    BSPLINE = 1  # cubic B-spline
    LINEAR = 2  # bilinear
    BSPLINE5 = 3  # quintic B-spline


@njit(cache=True, inline="always")
def _weights(t, kind):
    """4 taps at -1, 0, 1, 2 for fraction t in [0, 1): kind Interp.CUBIC Keys cubic (a = -0.5), Interp.BSPLINE
    cubic B-spline.

    Interp.BSPLINE serves only the clamped border samples of :func:`_sample_img`. Its weights are the
    B-spline's in the direct form (each divided by 6, w2 from its own polynomial); they differ
    from :func:`_cubic_weights` (the interior's, w2 = 1 - the others) in the last bit for about
    a third of the fractions, so they are kept as written: the results stay bit-identical."""
    if kind == Interp.CUBIC:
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
def _cubic_weights(t):
    """Cubic B-spline weights of the taps at -1 .. 2 for a fraction t in [0, 1) (they sum to 1): the
    weights of every interior cubic sample (:func:`_spline_fast`, the vectorised runs of
    piv.pair.deformation)."""
    s = 1.0 - t
    w0 = s * s * s * (1.0 / 6.0)
    w3 = t * t * t * (1.0 / 6.0)
    w1 = (4.0 - 6.0 * t * t + 3.0 * t * t * t) * (1.0 / 6.0)
    w2 = 1.0 - w0 - w1 - w3
    return w0, w1, w2, w3


@njit(cache=True, inline="always")
def _sample_img(img, r, c, kind):
    """Sample ``img`` at (r, c) px; kind Interp.CUBIC (Keys), BSPLINE (img prefiltered) or LINEAR.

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
    if kind == Interp.LINEAR:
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
def _row4(img, ii, j, c0, c1, c2, c3):
    return c0 * img[ii, j - 1] + c1 * img[ii, j] + c2 * img[ii, j + 1] + c3 * img[ii, j + 2]


@njit(cache=True, inline="always")
def _spline_fast(img, r, c):
    """Cubic B-spline value of coefficient image ``img`` at (r, c), 4x4 stencil inside the image."""
    i = int(r)
    j = int(c)
    r0, r1, r2, r3 = _cubic_weights(r - i)
    c0, c1, c2, c3 = _cubic_weights(c - j)
    return (r0 * _row4(img, i - 1, j, c0, c1, c2, c3) + r1 * _row4(img, i, j, c0, c1, c2, c3)
            + r2 * _row4(img, i + 1, j, c0, c1, c2, c3) + r3 * _row4(img, i + 2, j, c0, c1, c2, c3))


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
def _row6(img, ii, j, c0, c1, c2, c3, c4, c5):
    return (c0 * img[ii, j - 2] + c1 * img[ii, j - 1] + c2 * img[ii, j] + c3 * img[ii, j + 1]
            + c4 * img[ii, j + 2] + c5 * img[ii, j + 3])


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
    if kind == Interp.BSPLINE and r >= 1.0 and c >= 1.0 and r < h - 3 and c < w - 3:
        return _spline_fast(img, r, c), True
    if kind == Interp.BSPLINE5:
        if r < 0.0 or c < 0.0 or r > h - 1 or c > w - 1:
            return 0.0, False
        if r >= 2.0 and c >= 2.0 and r < h - 4 and c < w - 4:
            return _spline5_fast(img, r, c), True
        return _spline5_clamped(img, r, c), True
    return _sample_img(img, r, c, kind)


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
