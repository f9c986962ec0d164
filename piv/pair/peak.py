"""Correlation-peak location: integer peak, sub-pixel refinement (:class:`Subpixel`) and the peak
ratio. Planes are *circular* correlations as returned by an inverse FFT: the zero displacement
is at index (0, 0) and index ``k`` stands for the displacement ``k`` if ``k < w/2`` else
``k - w``. Neighbours of a peak wrap around, so no peak is ever "on the edge".
"""

from __future__ import annotations

import enum

import numpy as np
from numba import njit

__all__ = ["find_peaks", "Subpixel"]


class Subpixel(enum.IntEnum):
    """Sub-pixel estimator codes of the kernels (``method``); the lower-case names are find_peaks'
    ``method`` and PIVSettings.subpixel's."""

    GAUSS3 = 0  # 3-point Gaussian (the parabola where a neighbour is too small for the log)
    PARABOLIC = 1  # 3-point parabola
    CENTROID = 2  # 3x3 centroid of the positive part


_BY_NAME = {m.name.lower(): m for m in Subpixel}
# Second peak: the highest local maximum outside this (2r+1)^2 neighbourhood of the first peak (px).
_EXCLUDE_RADIUS = 2


@njit(cache=True, inline="always")
def _offset3(cm, c0, cp, method):
    """Sub-pixel offset (px) of the peak of three samples at -1, 0, +1."""
    if method == Subpixel.GAUSS3:
        # Gaussian fit needs positive samples; clamp to a small fraction of the peak.
        tiny = 1e-6 * c0
        lm = np.log(max(cm, tiny))
        l0 = np.log(c0)
        lp = np.log(max(cp, tiny))
        den = 2.0 * lm - 4.0 * l0 + 2.0 * lp
        if den < 0.0:
            return (lm - lp) / den
    if method == Subpixel.GAUSS3 or method == Subpixel.PARABOLIC:  # the Gaussian falls back to this
        den = 2.0 * cm - 4.0 * c0 + 2.0 * cp
        if den < 0.0:
            return (cm - cp) / den
        return 0.0
    # centroid of the positive part of the three samples
    wm = max(cm, 0.0)
    wp = max(cp, 0.0)
    s = wm + c0 + wp
    return (wp - wm) / s if s > 0.0 else 0.0


@njit(cache=True, fastmath=True)
def _row_max(planes, k, i, j0, j1, sec):
    for j in range(j0, j1):
        sec = max(sec, planes[k, i, j])
    return sec


@njit(cache=True, fastmath=True)
def _row_max3(planes, k, hm):
    """hm[i, j] = the largest of samples (i, j - 1), (i, j), (i, j + 1) of plane k (wrapping round):
    the first half of a separable 3 x 3 maximum filter."""
    h, w = planes.shape[1], planes.shape[2]
    for i in range(h):
        hm[i, 0] = max(planes[k, i, w - 1], planes[k, i, 0], planes[k, i, 1])
        for j in range(1, w - 1):
            hm[i, j] = max(planes[k, i, j - 1], planes[k, i, j], planes[k, i, j + 1])
        hm[i, w - 1] = max(planes[k, i, w - 2], planes[k, i, w - 1], planes[k, i, 0])


@njit(cache=True)
def _second_peak(planes, k, rmax, bi, bj, r, hm):
    """Height of the highest local maximum (a sample at least each of its 8 neighbours, wrapping
    round) outside the (2r+1)^2 neighbourhood of the first peak.

    A local maximum, not the highest sample: a broad first peak (large-scale texture, blur, the
    smooth grey levels of real photoelastic frames) spills its shoulder past any fixed
    neighbourhood, and the shoulder's height would make a clean peak look ambiguous.  The test
    reads the separable 3 x 3 maximum (``hm``, :func:`_row_max3`) instead of each candidate's 8
    neighbours: scanning with a rising bound tests most samples of a noisy plane, and that was
    4 x the cost of the whole peak search.  Only rows whose maximum can beat the best so far are
    scanned.
    """
    h, w = planes.shape[1], planes.shape[2]
    _row_max3(planes, k, hm)
    sec = -np.inf
    for i in range(h):
        if not rmax[i] > sec:
            continue
        di = abs(i - bi)
        near_row = min(di, h - di) <= r
        im = i - 1 if i > 0 else h - 1
        ip = i + 1 if i < h - 1 else 0
        for j in range(w):
            v = planes[k, i, j]
            if not v > sec:
                continue
            if near_row:
                dj = abs(j - bj)
                if min(dj, w - dj) <= r:
                    continue
            if v >= hm[i, j] and v >= hm[im, j] and v >= hm[ip, j]:
                sec = v
    return sec


@njit(cache=True)
def _find_peaks_kernel(planes, method, drow, dcol, peak, second, debias, with_second=True):
    """One pass of row maxima per plane gives the peak (first flat index of the maximum, as
    np.argmax) and the rows worth scanning for the second peak (:func:`_second_peak`; NaN when
    ``with_second`` is False, for planes whose peak ratio nobody reads). ``debias`` divides the
    three samples of the fit by their overlap weights (see :func:`find_peaks`)."""
    n, h, w = planes.shape
    r = _EXCLUDE_RADIUS
    rmax = np.empty(h, dtype=planes.dtype)
    hm = np.empty((h, w), dtype=planes.dtype)
    for k in range(n):
        for i in range(h):
            rmax[i] = _row_max(planes, k, i, 1, w, planes[k, i, 0])
        bi = 0
        for i in range(1, h):
            if rmax[i] > rmax[bi]:
                bi = i
        best = rmax[bi]
        bj = 0
        while bj < w - 1 and planes[k, bi, bj] != best:
            bj += 1
        sec = _second_peak(planes, k, rmax, bi, bj, r, hm) if with_second else np.nan
        peak[k] = best
        second[k] = sec
        if not best > 0.0:
            drow[k] = np.nan
            dcol[k] = np.nan
            continue
        im = (bi - 1) % h
        ip = (bi + 1) % h
        jm = (bj - 1) % w
        jp = (bj + 1) % w
        if method == Subpixel.CENTROID:
            # 3x3 centroid of the positive part
            s = 0.0
            sr = 0.0
            sc = 0.0
            for a in range(-1, 2):
                for b in range(-1, 2):
                    v = planes[k, (bi + a) % h, (bj + b) % w]
                    if v > 0.0:
                        s += v
                        sr += a * v
                        sc += b * v
            orow = sr / s
            ocol = sc / s
        ri = bi if bi < h // 2 else bi - h
        rj = bj if bj < w // 2 else bj - w
        if method != Subpixel.CENTROID:
            cm, c0, cp = planes[k, im, bj], best, planes[k, ip, bj]
            dm, d0, dp = planes[k, bi, jm], best, planes[k, bi, jp]
            if debias:
                # a circular correlation at shift s overlaps (w - |s|) / w of the window along
                # each axis (the rest wraps round): the triangle that pulls peaks towards 0
                cm, c0, cp = cm / (h - abs(ri - 1)), c0 / (h - abs(ri)), cp / (h - abs(ri + 1))
                dm, d0, dp = dm / (w - abs(rj - 1)), d0 / (w - abs(rj)), dp / (w - abs(rj + 1))
            orow = _offset3(cm, c0, cp, method)
            ocol = _offset3(dm, d0, dp, method)
        drow[k] = ri + orow
        dcol[k] = rj + ocol


def find_peaks(planes, *, method: str = "gauss3", debias: bool = False):
    """Locate the correlation peak of each plane to sub-pixel precision.

    Parameters
    ----------
    planes : array (n, h, w) or (h, w)
        Circular correlation planes (zero displacement at index (0, 0)); any real units.
    method : {"gauss3", "parabolic", "centroid"}
        3-point Gaussian (default), 3-point parabola, or 3x3 centroid. The Gaussian falls
        back to the parabola where a neighbour is not positive enough for a log fit.
    debias : bool
        Divide the fitted samples by the overlap of the circular correlation at their shift,
        ``(w - |s|) / w`` per axis, before the 3-point fit: without it a peak at s is pulled
        towards zero by ~1 / (1 + 2 sigma^2 / w) (sigma the peak's width, px), a bias of a few %
        of the displacement on 20 px disks in 16 px windows. (Centroid: ignored.)

    Returns
    -------
    drow, dcol : arrays (n,)
        Peak position (px) as a displacement; NaN where the plane has no positive peak.
    peak, second : arrays (n,)
        Height of the highest value and of the highest local maximum outside the 5x5
        neighbourhood of the first peak (plane units; -inf if there is none); their ratio is the
        peak ratio.
    """
    if method not in _BY_NAME:
        raise ValueError(f"method={method!r}: choose one of {tuple(_BY_NAME)}.")
    planes = np.asarray(planes)
    squeeze = planes.ndim == 2
    if squeeze:
        planes = planes[None]
    if planes.ndim != 3 or planes.shape[1] < 3 or planes.shape[2] < 3:
        raise ValueError(f"planes must have shape (n, h, w) with h, w >= 3, got {planes.shape}.")
    if planes.dtype not in (np.float32, np.float64):
        planes = planes.astype(np.float64)
    planes = np.ascontiguousarray(planes)
    n = planes.shape[0]
    drow = np.empty(n)
    dcol = np.empty(n)
    peak = np.empty(n)
    second = np.empty(n)
    _find_peaks_kernel(planes, int(_BY_NAME[method]), drow, dcol, peak, second, bool(debias))
    # the kernel's max reductions assume finite planes: a NaN anywhere gives no peak
    nan = np.isnan(planes).any(axis=(1, 2))
    if nan.any():
        drow[nan] = dcol[nan] = peak[nan] = second[nan] = np.nan
    if squeeze:
        return drow[0], dcol[0], peak[0], second[0]
    return drow, dcol, peak, second
