"""Disk detection in one frame: the sub-pixel centre, radius and size class of every photoelastic disk.

Chosen by measurement (``benchmarks/grains_detect.py``; docs/physics.md §7, "Grain tracking"):

1. **The silhouettes.**  In either polariscope field a disk's body shows at least its unpolarised light, above
   the gaps round it, and every fringe is brighter: capped at that floor (:func:`floor_level`, estimated from
   the disks themselves), the frame keeps the disks' silhouettes and loses the fringes, which would otherwise
   pull the edge (strong fringe gradients next to a faint rim).
2. **Candidates: a matched filter on the disk edge.**  On a silhouette's edge the gradient points inward.  Per
   size class of radius R the gradient of the capped, lightly smoothed frame is correlated with a ring of
   radius ``R - edge_inset`` whose weight is the inward unit normal (a Gaussian ring profile, ``ring_sigma``
   px): the mean inward gradient on the circle, a Hough transform with polarity, computed for all classes by
   one FFT of the gradients (2 x 2 binned for radii of 11 px and more).  Local maxima above ``threshold`` of
   the frame's strongest response and ``noise_threshold`` times the filter's response to the frame's noise
   are candidates; a candidate within the smallest radius of a stronger one is dropped.
3. **Sub-pixel centre: fitting the edge ring.**  Along rays from the candidate centre (one per 2 px of
   circumference) the inward gradient is sampled across the expected edge (1 px steps); its peak (parabola
   through the three highest samples) is one edge point.  ``t_k = a + dx cos(phi_k) + dz sin(phi_k)`` is
   fitted to the edge offsets by weighted least squares, rays weaker than half the median edge (a contact, a
   neighbour's overlap) or beyond 3 robust standard deviations (a fringe at the rim, the intruder) dropped,
   and the centre moved; two rounds.  The radius is ``R - edge_inset + a`` plus the inset; ``support`` is the
   fraction of rays that kept an edge; the size class is the one nearest the fitted radius.
4. **The fits compete**: strongest first (response times support), a fit overlapping a kept one by more than
   ``overlap`` of the smaller radius is dropped, and a fit whose inside is not lit (its mean a third of the way
   from the gaps' level to the floor) is a gap, not a disk.
5. **The edge-model fit** (``profile``, :mod:`piv.grains.profile_fit`): the frame's own intensities near each
   edge fitted by a model of the edge's image with the disk's light free in every sector; a disk whose fit fails
   keeps step 3's centre.

Step 3's centre error is not noise but the fringes shaping each ray's step (0.11-0.25 px rms on noise-free
renders, 0.13-0.30 px at 2 % noise); step 5 halves it in a body channel, where it reaches its own noise bound,
and leaves it in the dark field (``benchmarks/results/grains.md``).

:func:`detect_near` runs steps 3-5 from predicted centres, without the full-frame search (:mod:`piv.grains.follow`).

Image coordinates: columns ``col`` (x) and rows ``row`` (z, downward), pixel centres at integers
(docs/design.md, "Geometry").
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import cv2
import numpy as np
from numba import njit

__all__ = ["Detections", "detect_disks", "detect_near", "edge_model", "floor_level", "ring_filter",
           "refine_centres"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Detections:
    """The disks found in one frame (px).

    Attributes
    ----------
    col, row : float arrays (n,)
        Sub-pixel centres (px), column (x) and row (z, downward).
    radius : float array (n,)
        Fitted edge radius (px).
    size_class : int8 array (n,)
        Index into the detector's ``radii_px`` (0 the smallest).
    score : float array (n,)
        Edge filter response at the candidate, as a fraction of the frame's strongest (1).
    support : float array (n,)
        Fraction of edge rays that kept an edge point in the fit (1).
    """

    col: np.ndarray
    row: np.ndarray
    radius: np.ndarray
    size_class: np.ndarray
    score: np.ndarray
    support: np.ndarray

    def __len__(self) -> int:
        return int(np.size(self.col))

    @classmethod
    def empty(cls) -> Detections:
        z = np.zeros(0)
        return cls(z, z, z, np.zeros(0, np.int8), z, z)


def _check_radii(radii_px) -> np.ndarray:
    r = np.atleast_1d(np.asarray(radii_px, float))
    if r.ndim != 1 or r.size == 0 or not np.all(np.isfinite(r)) or r.min() < 3 or r.max() > 500:
        raise ValueError(f"radii_px={radii_px!r}: give the disk radius of each size class in px, 3 to 500 "
                         "(e.g. (8.6, 12.0) for a bidisperse pack).")
    if r.size > 1 and not np.all(np.diff(r) > 0):
        raise ValueError(f"radii_px={radii_px!r} must increase strictly (one radius per size class).")
    return r


def _gradients(img: np.ndarray, sigma: float):
    f = img.astype(np.float32, copy=False)
    if sigma > 0:
        f = cv2.GaussianBlur(f, (0, 0), sigma, borderType=cv2.BORDER_REFLECT)
    gx = cv2.Sobel(f, cv2.CV_32F, 1, 0, ksize=3, scale=0.125, borderType=cv2.BORDER_REFLECT)
    gz = cv2.Sobel(f, cv2.CV_32F, 0, 1, ksize=3, scale=0.125, borderType=cv2.BORDER_REFLECT)
    return gx, gz


def _ring_kernels(radius: float, ring_sigma: float):
    """The inward-normal ring of one size class, as the column and row kernels of a correlation."""
    h = int(np.ceil(radius + 3.0 * ring_sigma)) + 1
    zz, xx = np.mgrid[-h:h + 1, -h:h + 1].astype(np.float64)
    d = np.hypot(xx, zz)
    w = np.exp(-0.5 * ((d - radius) / ring_sigma) ** 2)
    w /= w.sum()
    with np.errstate(invalid="ignore", divide="ignore"):
        kx = np.where(d > 0, -w * xx / d, 0.0)       # inward normal: gradient of a bright disk points to its centre
        kz = np.where(d > 0, -w * zz / d, 0.0)
    return kx.astype(np.float32), kz.astype(np.float32)


def ring_filter(gx, gz, radius: float, *, ring_sigma: float = 1.0) -> np.ndarray:
    """Mean inward gradient (intensity per px) on the circle of ``radius`` (px) about every pixel."""
    kx, kz = _ring_kernels(radius, ring_sigma)
    a = cv2.filter2D(gx, cv2.CV_32F, kx, borderType=cv2.BORDER_CONSTANT)
    a += cv2.filter2D(gz, cv2.CV_32F, kz, borderType=cv2.BORDER_CONSTANT)
    return a


def _candidate_map(gx, gz, radii, *, ring_sigma, edge_inset, unit):
    """Best edge-filter response over the size classes at every pixel, and the class giving it."""
    if unit:
        # the gradient's direction, not its size: a strong fringe near the rim would otherwise outvote the faint
        # edge of the silhouette (the floor ``eps`` keeps the directions of noise small)
        mag = np.hypot(gx, gz)
        eps = np.float32(max(float(np.median(mag)), 1e-12))
        gx, gz = gx / (mag + eps), gz / (mag + eps)
    best = np.full(gx.shape, -np.inf, np.float32)
    cls = np.zeros(gx.shape, np.int8)
    for k, a in enumerate(_ring_maps(gx, gz, [max(r - edge_inset, 2.0) for r in radii], ring_sigma)):
        up = a > best
        best[up] = a[up]
        cls[up] = k
    return best, cls


_KERNEL_FFT: dict = {}


def _ring_maps(gx, gz, radii, ring_sigma):
    """:func:`ring_filter` for several radii at once, by FFT (the frame's two transforms shared; the kernels'
    cached per frame size): the same correlation with zero padding, in a fraction of the time."""
    from scipy import fft

    nr, nc = gx.shape
    h = max(_ring_kernels(r, ring_sigma)[0].shape[0] // 2 for r in radii)
    shape = (fft.next_fast_len(nr + 2 * h, real=True), fft.next_fast_len(nc + 2 * h, real=True))
    fx = fft.rfft2(gx, s=shape, workers=1)
    fz = fft.rfft2(gz, s=shape, workers=1)
    for r in radii:
        key = (shape, round(float(r), 4), float(ring_sigma))
        if key not in _KERNEL_FFT:
            if len(_KERNEL_FFT) > 16:
                _KERNEL_FFT.clear()
            kx, kz = _ring_kernels(r, ring_sigma)
            k = kx.shape[0] // 2
            # correlation = convolution with the flipped kernel, centred by rolling its centre to index 0
            px = np.zeros(shape, np.float32)
            pz = np.zeros(shape, np.float32)
            idx = np.arange(-k, k + 1)
            px[np.ix_(idx % shape[0], idx % shape[1])] = kx[::-1, ::-1]
            pz[np.ix_(idx % shape[0], idx % shape[1])] = kz[::-1, ::-1]
            _KERNEL_FFT[key] = (fft.rfft2(px, workers=1), fft.rfft2(pz, workers=1))
        kxf, kzf = _KERNEL_FFT[key]
        yield fft.irfft2(fx * kxf + fz * kzf, s=shape, workers=1)[:nr, :nc].astype(np.float32, copy=False)


def floor_level(image, radii_px, *, mask=None, sigma: float = 0.7, ring_sigma: float = 1.0, edge_inset: float = 1.0,
                quantile: float = 0.25) -> float:
    """The dimmest light of a disk body (the frame's units): in a polariscope, dark or bright field, a disk
    shows at least its unpolarised share, above the gaps, and every fringe is brighter.

    Found from the disks themselves: candidates of the direction-only edge filter (strong fringes do not
    outvote faint edges), the least smoothed intensity inside each (rings at 0.3, 0.5 and 0.7 of the radius:
    its dark fringes or its unloaded body, not the rim), and the ``quantile`` of that over the candidates
    (lightly loaded disks and dark fringes reach the floor; a strongly lit disk does not).
    """
    img = np.asarray(image, np.float32)
    radii = _check_radii(radii_px)
    gx, gz = _gradients(img, sigma)
    best, cls = _candidate_map(gx, gz, radii, ring_sigma=ring_sigma, edge_inset=edge_inset, unit=True)
    if mask is not None:
        best[np.asarray(mask, bool)] = -np.inf
    rows, cols = _local_maxima(best, max(1, int(0.5 * radii[0])), 0.25)
    if rows.size == 0:
        raise ValueError("no disk edge found to set the disk bodies' floor level: check radii_px (px) against "
                         "the frame, or give level= (the dimmest light of a disk body, in the frame's units).")
    smooth = cv2.GaussianBlur(img, (0, 0), sigma)
    vals = _interior(smooth, cols, rows, radii[cls[rows, cols]])
    return float(np.quantile(vals.min(axis=1), quantile))


def noise_sigma(image) -> float:
    """Robust rms noise of a frame (its units): the MAD of differences of horizontal neighbours over sqrt 2,
    which the disks' edges and fringes barely enter."""
    f = np.asarray(image, np.float32)[::8]               # every 8th row: the same figure at an 8th of the cost
    d = (f[:, 1:] - f[:, :-1]).ravel()
    return float(1.4826 * np.median(np.abs(d - np.median(d))) / np.sqrt(2.0))


_NOISE_GAIN: dict = {}


def _noise_gain(radius: float, sigma: float, ring_sigma: float, binning: int = 1) -> float:
    """rms response of smoothing, gradient, binning and ring filter to unit white noise (measured once)."""
    key = (round(float(radius), 3), float(sigma), float(ring_sigma), int(binning))
    if key not in _NOISE_GAIN:
        noise = np.random.default_rng(0).standard_normal((192 * binning, 192 * binning)).astype(np.float32)
        gx, gz = _gradients(noise, sigma)
        if binning == 2:
            gx, gz = _bin2(gx), _bin2(gz)
        a = ring_filter(gx, gz, radius, ring_sigma=ring_sigma)
        m = int(radius + 3 * ring_sigma) + 4
        _NOISE_GAIN[key] = float(a[m:-m, m:-m].std())
    return _NOISE_GAIN[key]


def _bin2(a: np.ndarray) -> np.ndarray:
    """Means of 2 x 2 blocks (a trailing odd row or column is dropped)."""
    nr, nc = a.shape[0] // 2 * 2, a.shape[1] // 2 * 2
    return a[:nr, :nc].reshape(nr // 2, 2, nc // 2, 2).mean(axis=(1, 3), dtype=np.float32)


def _interior(smooth, cols, rows, radii, frac=(0.3, 0.5, 0.7), n_angles: int = 16) -> np.ndarray:
    """Samples of ``smooth`` inside disks (rings at ``frac`` of each radius), one row per disk."""
    phi = np.linspace(0.0, 2.0 * np.pi, n_angles, endpoint=False)
    rr = np.asarray(radii, float)[:, None, None] * np.asarray(frac)[None, :, None]
    n = np.size(cols)
    xs = (np.asarray(cols, float)[:, None, None] + rr * np.cos(phi)).reshape(n, -1).astype(np.float32)
    zs = (np.asarray(rows, float)[:, None, None] + rr * np.sin(phi)).reshape(n, -1).astype(np.float32)
    return cv2.remap(smooth, xs, zs, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)


def _local_maxima(a: np.ndarray, size: int, floor: float):
    big = cv2.dilate(a, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * size + 1, 2 * size + 1)))
    rows, cols = np.nonzero((a >= big) & (a > floor))
    return rows, cols


@njit(cache=True)
def _suppress(cols, rows, radii, order, overlap):
    """Greedy non-maximum suppression: keep candidates (strongest first) whose disks do not overlap a kept one
    by more than ``overlap`` of the smaller radius.  Kept disks are binned in cells of the largest exclusion
    distance, so each candidate is checked against the kept ones of its 3 x 3 cells only."""
    n = cols.size
    keep = np.zeros(n, np.bool_)
    if n == 0:
        return keep
    cell = max(2.0 * radii.max(), 1e-9)
    c0 = cols.min()
    r0 = rows.min()
    ncx = int((cols.max() - c0) / cell) + 1
    ncz = int((rows.max() - r0) / cell) + 1
    head = np.full(ncx * ncz, -1, np.int64)
    nxt = np.full(n, -1, np.int64)
    for a in range(n):
        i = order[a]
        cx = int((cols[i] - c0) / cell)
        cz = int((rows[i] - r0) / cell)
        ok = True
        for qz in range(max(cz - 1, 0), min(cz + 2, ncz)):
            for qx in range(max(cx - 1, 0), min(cx + 2, ncx)):
                j = head[qz * ncx + qx]
                while j >= 0:
                    dc = cols[i] - cols[j]
                    dr = rows[i] - rows[j]
                    lim = radii[i] + radii[j] - overlap * min(radii[i], radii[j])
                    if dc * dc + dr * dr < lim * lim:
                        ok = False
                        break
                    j = nxt[j]
                if not ok:
                    break
            if not ok:
                break
        if ok:
            keep[i] = True
            q = cz * ncx + cx
            nxt[i] = head[q]
            head[q] = i
    return keep


@njit(cache=True, inline="always")
def _solve3(s00, s01, s02, s11, s12, s22, b0, b1, b2, sol):
    """Solve the symmetric 3 x 3 normal equations by Cramer's rule; False if singular."""
    c00 = s11 * s22 - s12 * s12
    c01 = s02 * s12 - s01 * s22
    c02 = s01 * s12 - s02 * s11
    det = s00 * c00 + s01 * c01 + s02 * c02
    if not abs(det) > 1e-12 * s00 ** 3:
        return False
    c11 = s00 * s22 - s02 * s02
    c12 = s01 * s02 - s00 * s12
    c22 = s00 * s11 - s01 * s01
    sol[0] = (c00 * b0 + c01 * b1 + c02 * b2) / det
    sol[1] = (c01 * b0 + c11 * b1 + c12 * b2) / det
    sol[2] = (c02 * b0 + c12 * b1 + c22 * b2) / det
    return True


@njit(cache=True)
def _refine(gx, gz, blocked, cols, rows, radii, half_width, n_rounds, weak, step, ray_density, out):
    """Edge-ring fit of every disk (see the module docstring); ``out[k] = col, row, radius, support``."""
    nr, nc = blocked.shape
    ns = int(2.0 * half_width / step) + 1
    mmax = 16
    for k in range(radii.size):
        mmax = max(mmax, int(ray_density * 2.0 * np.pi * radii[k]) + 1)
    t = np.empty(mmax)
    w = np.empty(mmax)
    ca = np.empty(mmax)
    sa = np.empty(mmax)
    good = np.zeros(mmax, np.bool_)
    buf = np.empty(mmax)
    sol = np.zeros(3)
    for k in range(cols.size):
        c = cols[k]
        r = rows[k]
        rad = radii[k]
        m = max(16, int(ray_density * 2.0 * np.pi * rad))
        for q in range(m):
            phi = 2.0 * np.pi * (q + 0.5) / m
            ca[q] = np.cos(phi)
            sa[q] = np.sin(phi)
        a = 0.0
        n_good = 0
        for _ in range(n_rounds):
            # each ray: the peak of the inward gradient across the expected edge (parabola through 3 samples)
            for q in range(m):
                best = -1e30
                ib = -1
                prev2 = 0.0
                prev1 = 0.0
                vb0 = 0.0
                vb1 = 0.0
                vb2 = 0.0
                ok = True
                for s in range(ns):
                    d = rad + a - half_width + s * step
                    x = c + d * ca[q]
                    z = r + d * sa[q]
                    j = int(np.floor(x))
                    i = int(np.floor(z))
                    if i < 0 or j < 0 or i >= nr - 1 or j >= nc - 1:
                        ok = False
                        break
                    fx = x - j
                    fz = z - i
                    if blocked[i + (fz >= 0.5), j + (fx >= 0.5)]:
                        ok = False
                        break
                    w00 = (1 - fz) * (1 - fx)
                    w01 = (1 - fz) * fx
                    w10 = fz * (1 - fx)
                    w11 = fz * fx
                    vx = w00 * gx[i, j] + w01 * gx[i, j + 1] + w10 * gx[i + 1, j] + w11 * gx[i + 1, j + 1]
                    vz = w00 * gz[i, j] + w01 * gz[i, j + 1] + w10 * gz[i + 1, j] + w11 * gz[i + 1, j + 1]
                    v = -(vx * ca[q] + vz * sa[q])
                    if s >= 2 and prev1 > best and prev1 >= prev2 and prev1 >= v:
                        best = prev1
                        ib = s - 1
                        vb0 = prev2
                        vb1 = prev1
                        vb2 = v
                    prev2 = prev1
                    prev1 = v
                good[q] = ok and ib > 0 and best > 0
                if good[q]:
                    den = vb0 - 2.0 * vb1 + vb2
                    off = 0.5 * (vb0 - vb2) / den if den < 0 else 0.0
                    t[q] = -half_width + (ib + off) * step     # edge offset from the current radius rad + a
                    w[q] = best
            # a ray through a contact (no gap behind the edge) or a neighbour's overlap shows a weak or displaced
            # edge: rays weaker than ``weak`` of the disk's median edge are left out
            p = 0
            for q in range(m):
                if good[q]:
                    buf[p] = w[q]
                    p += 1
            if p >= 8:
                wlim = weak * np.median(buf[:p])
                for q in range(m):
                    if good[q] and w[q] < wlim:
                        good[q] = False
            # weighted least squares t = a' + dx cos + dz sin, twice: all rays, then without the outliers
            for it in range(2):
                s00 = s01 = s02 = s11 = s12 = s22 = b0 = b1 = b2 = 0.0
                n_good = 0
                for q in range(m):
                    if good[q]:
                        wq = w[q]
                        s00 += wq
                        s01 += wq * ca[q]
                        s02 += wq * sa[q]
                        s11 += wq * ca[q] * ca[q]
                        s12 += wq * ca[q] * sa[q]
                        s22 += wq * sa[q] * sa[q]
                        b0 += wq * t[q]
                        b1 += wq * t[q] * ca[q]
                        b2 += wq * t[q] * sa[q]
                        n_good += 1
                if n_good < 8 or not _solve3(s00, s01, s02, s11, s12, s22, b0, b1, b2, sol):
                    n_good = 0
                    break
                if it == 0:
                    p = 0
                    for q in range(m):
                        if good[q]:
                            buf[p] = abs(t[q] - sol[0] - sol[1] * ca[q] - sol[2] * sa[q])
                            p += 1
                    lim = max(3.0 * 1.4826 * np.median(buf[:p]), 0.3)
                    for q in range(m):
                        if good[q] and abs(t[q] - sol[0] - sol[1] * ca[q] - sol[2] * sa[q]) > lim:
                            good[q] = False
            if n_good < 8:
                break
            c += sol[1]
            r += sol[2]
            a += sol[0]
        out[k, 0] = c
        out[k, 1] = r
        out[k, 2] = rad + a
        out[k, 3] = n_good / m


def refine_centres(gx, gz, cols, rows, radii, *, blocked=None, half_width: float = 3.0, rounds: int = 2,
                   weak: float = 0.5, step: float = 1.0, ray_density: float = 0.5):
    """Sub-pixel centres by the edge-ring fit; returns ``(col, row, radius, support)`` arrays (px, px, px, 1)."""
    cols = np.ascontiguousarray(cols, np.float64)
    n = cols.size
    if blocked is None:
        blocked = np.zeros(gx.shape, np.bool_)
    out = np.zeros((n, 4))
    if n:
        _refine(gx, gz, np.ascontiguousarray(blocked, np.bool_), cols, np.ascontiguousarray(rows, np.float64),
                np.ascontiguousarray(radii, np.float64), float(half_width), int(rounds), float(weak), float(step),
                float(ray_density), out)
    return out[:, 0], out[:, 1], out[:, 2], out[:, 3]


def detect_disks(image, radii_px, *, mask=None, sigma: float = 0.7, ring_sigma: float = 1.0,
                 level: float | None = None, threshold: float = 0.15, noise_threshold: float = 2.0,
                 edge_inset: float = 1.0, overlap: float = 0.35,
                 min_support: float = 0.4, max_shift: float = 2.0, half_width: float = 2.5,
                 refine: bool = True, fit: dict | None = None, pre_radius: float = 0.5,
                 profile: bool = True, profile_fit: dict | None = None) -> Detections:
    """Every disk of one frame: centre, radius, size class.

    Parameters
    ----------
    image : 2D array
        One grey frame (any dtype; one channel of a colour frame, see ``piv.frames.CHANNELS``).
    radii_px : sequence of float
        Nominal radius of each size class (px), increasing: two for a bidisperse pack.
    mask : 2D bool array, optional
        True where nothing is measured (static mask, the intruder): no centre there, no edge ray through it.
    sigma : float
        Gaussian smoothing before the gradient (px).
    ring_sigma : float
        Width of the ring profile of the edge filter (px).
    level : float, optional
        The dimmest light of a disk body (the frame's units), where the frame is capped before the edges are
        sought; default :func:`floor_level` of this frame (pass one level for a whole video, it is a property
        of the polariscope and the light).
    threshold : float
        Least edge response of a candidate, as a fraction of the frame's strongest (1) ...
    noise_threshold : float
        ... and in units of the filter's response to the frame's noise (1; :func:`noise_sigma`).
    edge_inset : float
        Where the edge lies inside the nominal radius (px): blur and the disk's dark rim put the steepest
        intensity step about 1 px inside it (measured on renders, ``benchmarks/grains_detect.py``).
    overlap : float
        Two disks may overlap by this fraction of the smaller radius before the weaker one is dropped (1):
        touching disks in a pack overlap by well under a px; two detections of one disk by about a radius.
    min_support : float
        Least fraction of edge rays that must keep an edge in the fit (1): a disk mostly hidden by the
        intruder, the mask or the frame's edge is not reported.
    max_shift : float
        The fit may move a candidate this far (px), or 8 % of its radius if more, and change its radius as
        much; farther, it locked on another edge and is dropped.
    half_width : float
        The edge fit looks for each ray's edge this far (px) either side of the expected one.
    fit : dict, optional
        Options of :func:`refine_centres` (``rounds``, ``step``, ``ray_density``, ``weak``).
    pre_radius : float
        Candidates closer than twice this fraction of the smallest radius to a stronger one are not fitted (1).
    refine : bool
        Fit the edge ring (sub-pixel); False keeps the filter's integer maxima.
    profile : bool
        Then fit each disk's edge model to the frame's own intensities (:func:`piv.grains.profile_fit.fit_edges`,
        the fringes' light included); a disk whose model fit fails, keeps too few sectors (``min_support``) or
        moves more than ``max_shift`` keeps its edge-ring fit.
    profile_fit : dict, optional
        Options of :func:`piv.grains.profile_fit.fit_edges` (``blur``, ``rim_depth``, ``rim_width``, ``arc``, ...).

    Returns
    -------
    Detections
    """
    img = np.asarray(image)
    if img.ndim != 2:
        raise ValueError(f"image has shape {img.shape}: give one grey frame (rows, columns); pick a channel of a "
                         "colour frame with --channel.")
    radii = _check_radii(radii_px)
    for name, v in (("sigma", sigma), ("ring_sigma", ring_sigma), ("threshold", threshold)):
        if not (np.isfinite(v) and v > 0):
            raise ValueError(f"{name}={v!r} must be a positive number.")
    blocked = None
    if mask is not None:
        blocked = np.asarray(mask, bool)
        if blocked.shape != img.shape:
            raise ValueError(f"mask has shape {blocked.shape}, the frame {img.shape}: give a mask of the frame's size.")
    if level is None:
        level = floor_level(img, radii, mask=blocked, sigma=sigma, ring_sigma=ring_sigma, edge_inset=edge_inset)
    if not np.isfinite(level):
        raise ValueError(f"level={level!r} must be a finite intensity (the frame's units).")
    # capped at the dimmest light of a disk body, the frame keeps only the silhouettes: every fringe is brighter
    gx, gz = _gradients(np.minimum(img.astype(np.float32), np.float32(level)), sigma)
    # disks of 11 px radius and more are sought on 2 x 2 binned gradients (a quarter of the filter's cost; the fit
    # gives the sub-pixel centre anyway); smaller ones at full resolution
    b = 2 if radii[0] - edge_inset >= 10.0 else 1
    rs = ring_sigma if b == 1 else max(0.5 * ring_sigma, 0.7)
    bx, bz = (gx, gz) if b == 1 else (_bin2(gx), _bin2(gz))
    best, cls = _candidate_map(bx, bz, radii / b, ring_sigma=rs, edge_inset=edge_inset / b, unit=False)
    # in units of the largest edge response (the step from the gaps to the cap), and at least ``noise_threshold``
    # times the filter's response to the frame's noise (a sparse region has gaps whose noise crosses the cap)
    top = max(float(best.max()), 1e-12)
    gain = max(_noise_gain((r - edge_inset) / b, sigma, rs, b) for r in radii)
    floor = max(threshold * top, noise_threshold * noise_sigma(img) * gain)
    best /= np.float32(top)
    if blocked is not None:
        best[(blocked if b == 1 else _bin2(blocked.astype(np.float32)) > 0)] = -np.inf
    rows, cols = _local_maxima(best, max(1, int(0.5 * radii[0] / b)), floor / top)
    if rows.size == 0:
        return Detections.empty()
    score = best[rows, cols].astype(float)
    sc = cls[rows, cols]
    rows, cols = b * rows + 0.5 * (b - 1), b * cols + 0.5 * (b - 1)      # binned pixel (i, j) is centred at 2i + 0.5
    rad = radii[sc]
    if not refine:
        keep = _suppress(cols.astype(float), rows.astype(float), rad, np.argsort(-score, kind="stable"),
                         float(overlap))
        return Detections(cols[keep].astype(float), rows[keep].astype(float), rad[keep], sc[keep].astype(np.int8),
                          score[keep], np.ones(int(keep.sum())))
    # a candidate within the smallest radius (2 pre_radius of it) of a stronger one is the same disk: fitted once
    near = _suppress(cols.astype(float), rows.astype(float), np.full(cols.size, pre_radius * radii[0]),
                     np.argsort(-score, kind="stable"), 0.0)
    cols, rows, score, sc, rad = cols[near], rows[near], score[near], sc[near], rad[near]
    # every candidate is fitted, then the fits compete: two candidates on one disk converge on it, and a ring
    # of the wrong size class locked on a fringe fits a weaker, partial edge
    return _fit_candidates(img, gx, gz, cols, rows, rad, score, radii, blocked=blocked, level=level, sigma=sigma,
                           edge_inset=edge_inset, half_width=half_width, fit=fit, max_shift=max_shift,
                           min_support=min_support, overlap=overlap, profile=profile, profile_fit=profile_fit)[0]


@njit(cache=True, inline="always")
def _ring_mean(gx, gz, c, r, rad, ca, sa, m):
    """The mean inward gradient on the circle of radius ``rad`` about ``(c, r)`` (``m`` samples); -1e30 when half
    of it lies outside the frame."""
    nr, nc = gx.shape
    acc = 0.0
    n = 0
    for q in range(m):
        x = c + rad * ca[q]
        z = r + rad * sa[q]
        j = int(np.floor(x))
        i = int(np.floor(z))
        if i < 0 or j < 0 or i >= nr - 1 or j >= nc - 1:
            continue
        fx = x - j
        fz = z - i
        vx = ((1 - fz) * ((1 - fx) * gx[i, j] + fx * gx[i, j + 1])
              + fz * ((1 - fx) * gx[i + 1, j] + fx * gx[i + 1, j + 1]))
        vz = ((1 - fz) * ((1 - fx) * gz[i, j] + fx * gz[i, j + 1])
              + fz * ((1 - fx) * gz[i + 1, j] + fx * gz[i + 1, j + 1]))
        acc -= vx * ca[q] + vz * sa[q]
        n += 1
    return acc / n if n > m // 2 else -1e30


@njit(cache=True)
def _local_peak(gx, gz, cols, rows, radii, reach, out):
    """For each disk, the offset within +-``reach`` px (1 px steps) of the largest mean inward gradient on its circle
    of radius ``radii`` (the edge filter of step 2, evaluated only there): ``out[k] = col, row, response``.  The
    whole square is searched: climbing from the prediction to the best of each 3 x 3 instead (a third of the cost)
    stopped on lesser peaks of decelerating grains on the impact video (1208 tracks against 1078, 14014 links
    against 14229, benchmarks/results/grains.md)."""
    mmax = 16
    for k in range(cols.size):
        mmax = max(mmax, int(np.pi * radii[k]) + 1)
    ca = np.empty(mmax)
    sa = np.empty(mmax)
    for k in range(cols.size):
        m = max(16, int(np.pi * radii[k]))          # a sample every 2 px of the circle
        for q in range(m):
            phi = 2.0 * np.pi * (q + 0.5) / m
            ca[q] = np.cos(phi)
            sa[q] = np.sin(phi)
        best = -1e30
        bc = cols[k]
        br = rows[k]
        for oz in range(-reach, reach + 1):
            for ox in range(-reach, reach + 1):
                v = _ring_mean(gx, gz, cols[k] + ox, rows[k] + oz, radii[k], ca, sa, m)
                if v > best:
                    best = v
                    bc = cols[k] + ox
                    br = rows[k] + oz
        out[k, 0] = bc
        out[k, 1] = br
        out[k, 2] = best


def detect_near(image, cols, rows, size_class, radii_px, *, level: float, mask=None, sigma: float = 0.7,
                edge_inset: float = 1.0, overlap: float = 0.35, min_support: float = 0.4, max_shift: float = 2.0,
                half_width: float = 2.5, fit: dict | None = None, profile: bool = True,
                profile_fit: dict | None = None, search: int = 0):
    """The disks of a frame sought where they are expected: no full-frame search, the edge-ring fit started at
    each predicted centre (``cols, rows`` px, class ``size_class``), then the checks, the competition and the
    edge-model fit of :func:`detect_disks` (its parameters; ``level`` the disk bodies' floor, required).

    With ``search`` (px), each prediction first moves to the best whole-px offset within +-``search`` of the edge
    filter (step 2 evaluated there only): a disk that accelerated is found again.
    A fit more than ``max_shift`` (px; or 8 % of its radius) from where it started finds no disk: it is dropped,
    as is one whose disk a stronger fit claims.

    Returns
    -------
    (Detections, index) : the disks found and, for each, the index of the prediction it came from.
    """
    img = np.asarray(image)
    radii = _check_radii(radii_px)
    cols = np.asarray(cols, float)
    sc = np.asarray(size_class, np.int64)
    if img.ndim != 2 or cols.shape != np.shape(rows) or sc.shape != cols.shape:
        raise ValueError("detect_near needs one grey frame and one predicted col, row and size class per disk.")
    if sc.size and (sc.min() < 0 or sc.max() >= radii.size):
        raise ValueError(f"size_class must index radii_px (0..{radii.size - 1}).")
    blocked = None if mask is None else np.asarray(mask, bool)
    if cols.size == 0:
        return Detections.empty(), np.zeros(0, np.int64)
    gx, gz = _gradients(np.minimum(img.astype(np.float32), np.float32(level)), sigma)
    rows = np.asarray(rows, float)
    if search > 0:
        pk = np.zeros((cols.size, 3))
        _local_peak(gx, gz, np.ascontiguousarray(cols), np.ascontiguousarray(rows),
                    np.ascontiguousarray(radii[sc] - edge_inset), int(search), pk)
        cols, rows = pk[:, 0], pk[:, 1]
    return _fit_candidates(img, gx, gz, cols, rows, radii[sc], np.ones(cols.size), radii,
                           blocked=blocked, level=level, sigma=sigma, edge_inset=edge_inset, half_width=half_width,
                           fit=fit, max_shift=max_shift, min_support=min_support, overlap=overlap, profile=profile,
                           profile_fit=profile_fit)


def _fit_candidates(img, gx, gz, cols, rows, rad, score, radii, *, blocked, level, sigma, edge_inset, half_width, fit,
                    max_shift, min_support, overlap, profile, profile_fit):
    """Steps 3 and 4 of the module docstring (and the edge-model fit) for candidates at ``cols, rows`` with class
    radii ``rad`` (px): the Detections and, for each, the index of the candidate it came from."""
    src = np.arange(np.size(cols))
    c, r, fit_r, support = refine_centres(gx, gz, cols, rows, rad - edge_inset, blocked=blocked,
                                          half_width=half_width, **(fit or {}))
    fit_r = fit_r + edge_inset
    reach = np.maximum(max_shift, 0.08 * rad)
    ok = (support >= min_support) & (np.hypot(c - cols, r - rows) <= reach) & (np.abs(fit_r - rad) <= reach)
    if blocked is not None:
        ii = np.clip(np.round(r).astype(int), 0, img.shape[0] - 1)
        jj = np.clip(np.round(c).astype(int), 0, img.shape[1] - 1)
        ok &= ~blocked[ii, jj]
    c, r, fit_r, support, score, src = c[ok], r[ok], fit_r[ok], support[ok], score[ok], src[ok]
    # a disk's body is at least the floor level, a gap below it: the fitted disk's mean inside must lie above
    # a third of the way from the gaps' level (the median of what is below the cap, the mask left out) to the cap.
    # It loses 3-4 % of 12 px dark-field disks (their unloaded bodies count as gaps), but the gaps' 5 % or
    # 25 % quantile instead took 9.5 % or 0.63 % false detections on the impact video (benchmarks/results/grains.md)
    smooth = cv2.GaussianBlur(img.astype(np.float32), (0, 0), sigma)
    sub = smooth[::4, ::4] if blocked is None else smooth[::4, ::4][~blocked[::4, ::4]]
    below = sub[sub < level]
    if below.size and c.size:
        gap = float(np.median(below))
        mid = gap + 0.35 * (float(level) - gap)
        body = _interior(smooth, c, r, fit_r, frac=(0.15, 0.35, 0.55)).mean(axis=1)
        lit = body >= mid
        c, r, fit_r, support, score, src = c[lit], r[lit], fit_r[lit], support[lit], score[lit], src[lit]
    sc = np.abs(fit_r[:, None] - radii[None, :]).argmin(axis=1)       # the class the fitted edge says
    keep = _suppress(c, r, radii[sc], np.argsort(-(score * support), kind="stable"), float(overlap))
    c, r, fit_r, support, score, sc, src = (c[keep], r[keep], fit_r[keep], support[keep], score[keep], sc[keep],
                                            src[keep])
    det = Detections(c, r, fit_r, sc.astype(np.int8), score, support)
    if profile and c.size:
        det = edge_model(img, det, radii, blocked=blocked, min_support=min_support, max_shift=max_shift,
                         profile_fit=profile_fit)
    return det, src


def edge_model(image, det: Detections, radii_px, *, blocked=None, min_support: float = 0.4, max_shift: float = 2.0,
               profile_fit: dict | None = None, start=None) -> Detections:
    """Step 5 of the module docstring on detections ``det`` of the edge-ring fit: each disk's edge model fitted to
    the frame's own intensities (:func:`piv.grains.profile_fit.fit_edges`, options ``profile_fit``), every disk of
    ``det`` the others' neighbour; a disk whose model fit fails, keeps fewer than ``min_support`` of its sectors or
    moves more than ``max_shift`` px (its radius more than that or 8 %) keeps its edge-ring fit.  ``start``: the
    ``(cols, rows)`` px to start from instead of ``det``'s centres (a followed disk's prediction)."""
    from .profile_fit import fit_edges

    radii = np.asarray(radii_px, float)
    if not len(det):
        return det
    c, r, nom = det.col, det.row, radii[det.size_class]
    # started from the class's radius: the edge-ring radius sits about a px outside the edge (the blur)
    c0, r0 = (c, r) if start is None else start
    pc, pr, pr_rad, psup = fit_edges(image, c0, r0, nom, blocked=blocked, **(profile_fit or {}))
    use = ((psup >= min_support) & (np.hypot(pc - c, pr - r) <= max_shift)
           & (np.abs(pr_rad - nom) <= np.maximum(max_shift, 0.08 * nom)))
    return Detections(np.where(use, pc, c), np.where(use, pr, r), np.where(use, pr_rad, det.radius), det.size_class,
                      det.score, np.where(use, psup, det.support))
