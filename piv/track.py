"""Intruder tracking: the centre of a disk of known radius in every frame, v(t), impact and rest.

Detection is a Hough transform for one radius: the coherence of the image gradient with
the circle ``|p - c| = R`` (edges running along it, of either polarity, since the
intruder is darker than the grains but brighter than the gaps) summed on the circle peaks
at the intruder's centre, and works when only an arc is visible (the intruder entering
the top of the frame).  A global search (the transform as two FFT filters of the frame)
seeds the first frame and any frame where the prediction is lost; a constant-velocity
prediction from the two previous centres seeds the others.  The sub-pixel centre
maximises the same circle sum on the lightly smoothed gradient (bilinear sampling,
Nelder-Mead).  ``v(t)`` is the Savitzky-Golay derivative of
the centre (scipy.signal.savgol_filter), in px per frame; ``piv.run`` converts to SI.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import cv2
import numpy as np
from scipy.optimize import minimize
from scipy.signal import savgol_filter

from piv.frames import FrameError

__all__ = ["Track", "track_intruder", "locate_disk", "disk_edge_score", "edge_support", "detect_disk",
           "smooth_velocity", "impact_and_rest"]

log = logging.getLogger(__name__)


@dataclass
class Track:
    """Per-frame intruder track in image units (PIV-internal; ``piv.run`` converts to SI).

    Attributes
    ----------
    col, row : arrays (n_frames,)
        Centre (px); NaN where the intruder was not found.
    v_col, v_row : arrays (n_frames,)
        Velocity (px/frame), ``v_row > 0`` downward; NaN outside the tracked span.
    score : array (n_frames,)
        Edge support of each detection (fraction of the circle, see :func:`edge_support`).
    radius_px : float
        Intruder radius (px).
    impact_frame, rest_frame : int or None
        First frame whose lowest point reaches the free surface; first frame from which the
        intruder stays at rest (None if never found / never at rest).
    bad_frames : list of int
        Frames that could not be read.
    found : bool array (n_frames,)
        Frames where the intruder was detected; short gaps between detections (unreadable
        frames, missed detections, at most ``max_gap`` frames) are filled by linear
        interpolation in ``col``/``row``.
    """

    col: np.ndarray
    row: np.ndarray
    v_col: np.ndarray
    v_row: np.ndarray
    score: np.ndarray
    radius_px: float
    impact_frame: int | None
    rest_frame: int | None
    bad_frames: list = field(default_factory=list)
    found: np.ndarray | None = None

    @property
    def n_frames(self) -> int:
        return int(self.col.size)

    def pair_range(self, *, all_frames: bool = False) -> range:
        """First frames ``k`` of the pairs (k, k+1) worth processing.

        From the pair ending at impact to the pair ending at rest, unless ``all_frames``.
        """
        n = self.n_frames
        if all_frames:
            return range(0, n - 1)
        if self.impact_frame is None:
            return range(0, 0)
        start = max(self.impact_frame - 1, 0)
        stop = n - 1 if self.rest_frame is None else min(self.rest_frame, n - 1)
        return range(start, max(stop, start))


# ----------------------------------------------------------------------- kernels
def _gradients(img: np.ndarray, *, sigma: float) -> tuple[np.ndarray, np.ndarray]:
    f = img.astype(np.float32, copy=False)
    if sigma > 0:
        f = cv2.GaussianBlur(f, (0, 0), sigma)
    gx = cv2.Sobel(f, cv2.CV_32F, 1, 0, ksize=3, scale=0.125)
    gz = cv2.Sobel(f, cv2.CV_32F, 0, 1, ksize=3, scale=0.125)
    return gx, gz


def _ring_angles(radius_px: float) -> np.ndarray:
    n = max(64, int(np.ceil(2 * np.pi * radius_px * 2)))  # ~2 samples per px of circumference
    return np.linspace(0.0, 2 * np.pi, n, endpoint=False)


def _ring_coherence(gx, gz, centre, radius_px: float, angles=None):
    """Edge coherence (intensity per px) at the circle samples inside the image, and their fraction (1)."""
    if angles is None:
        angles = _ring_angles(radius_px)
    ca, sa = np.cos(angles), np.sin(angles)
    xs = (centre[0] + radius_px * ca).astype(np.float32)
    ys = (centre[1] + radius_px * sa).astype(np.float32)
    h, w = gx.shape
    inside = (xs >= 0) & (xs <= w - 1) & (ys >= 0) & (ys <= h - 1)
    if not inside.any():
        return np.zeros(0), 0.0
    mx, my = xs[inside][None, :], ys[inside][None, :]
    sx = cv2.remap(gx, mx, my, cv2.INTER_LINEAR)[0].astype(np.float64)
    sz = cv2.remap(gz, mx, my, cv2.INTER_LINEAR)[0].astype(np.float64)
    c2 = ca[inside] ** 2 - sa[inside] ** 2
    s2 = 2.0 * ca[inside] * sa[inside]
    coh = ((sx * sx - sz * sz) * c2 + 2.0 * sx * sz * s2) / (np.hypot(sx, sz) + 1e-12)
    return coh, float(inside.mean())


def disk_edge_score(gx, gz, centre, radius_px: float, *, angles=None) -> tuple[float, float]:
    """Edge coherence on the circle about ``centre`` and the fraction of the circle inside the image.

    The coherence of a gradient ``g`` at a circle point of outward normal ``n`` is
    ``|g| cos 2(angle(g) - angle(n))``: ``+|g|`` for an edge along the circle (either
    polarity: the intruder may be darker than the grains and brighter than the gaps around
    them), ``-|g|`` across it, 0 on average for unrelated texture.

    Parameters
    ----------
    gx, gz : 2D float32 arrays
        Image gradient along columns and rows (intensity per px).
    centre : (float, float)
        Candidate centre (column, row) in px.
    radius_px : float
        Circle radius (px).
    angles : array, optional
        Sample angles (rad); default ~2 per px of circumference.

    Returns
    -------
    (score, visible) : mean coherence over the visible samples (intensity per px) and the
    visible fraction (1).
    """
    coh, visible = _ring_coherence(gx, gz, centre, radius_px, angles)
    if not coh.size:
        return 0.0, 0.0
    return float(coh.mean()), visible


def _ring(radius: float, r: int) -> np.ndarray:
    yy, xx = np.mgrid[-r:r + 1, -r:r + 1].astype(np.float32)
    return np.clip(1.0 - np.abs(np.hypot(xx, yy) - radius), 0.0, None)  # 1-px-wide anti-aliased ring


def _ring_kernels(radius: float, inner: float):
    r = int(np.ceil(radius)) + 1
    yy, xx = np.mgrid[-r:r + 1, -r:r + 1].astype(np.float32)
    ring = _ring(radius, r)
    phi = np.arctan2(yy, xx)
    kc = (ring * np.cos(2 * phi)).astype(np.float32)
    ks = (ring * np.sin(2 * phi)).astype(np.float32)
    kin = _ring(inner, r)
    return kc / ring.sum(), ks / ring.sum(), (ring / ring.sum()).astype(np.float32), \
        (kin / kin.sum()).astype(np.float32)


def _inner_radius(radius_px: float) -> float:
    # the intruder is one uniform body: a ring a few px inside its edge sees little gradient,
    # unlike a circle drawn through the grain texture (the false matches of a packing)
    return max(radius_px - 4.0, 0.75 * radius_px)


def detect_disk(image, radius_px: float, *, reduce: int = 1, sigma: float = 1.0, min_visible: float = 0.2):
    """Global search for a disk of known radius: a Hough transform of edge coherence.

    The transform at ``c`` is the mean edge coherence on the circle of radius R about ``c``
    minus the mean gradient magnitude on a circle a few px inside it (a uniform body scores
    high, a circle through grain texture does not), both over the part of the circle inside
    the frame.

    Parameters
    ----------
    image : 2D array
        One frame.
    radius_px : float
        Disk radius (px) at full resolution.
    reduce : int
        Downsampling factor of the search (>= 1; 1, full resolution, is the robust default),
        lowered so the reduced radius stays >= 6 px.
    sigma : float
        Gaussian smoothing before the gradient (px, of the reduced image).
    min_visible : float
        Smallest fraction of the circle inside the frame for a centre to count (1).

    Returns
    -------
    (col, row, strength) : seed centre (px, full resolution, may lie outside the frame by up
    to one radius) and the transform there (intensity per px); strength 0 if nothing.
    """
    img = np.asarray(image, np.float32)
    if img.ndim != 2:
        raise ValueError(f"image must be 2D, got shape {img.shape}.")
    if not radius_px > 2:
        raise ValueError(f"radius_px={radius_px!r} must be > 2 px; give the intruder radius in metres with "
                         "the calibration so that it spans several pixels.")
    s = max(1, int(reduce))
    while s > 1 and radius_px / s < 6:
        s //= 2
    small = cv2.resize(img, (img.shape[1] // s, img.shape[0] // s), interpolation=cv2.INTER_AREA) if s > 1 else img
    gx, gz = _gradients(small, sigma=sigma)
    mag = np.sqrt(gx * gx + gz * gz) + np.float32(1e-12)
    tc = (gx * gx - gz * gz) / mag
    ts = 2.0 * gx * gz / mag
    rr = radius_px / s
    pad = int(np.ceil(rr))

    def padded(x):
        return cv2.copyMakeBorder(x, pad, pad, pad, pad, cv2.BORDER_CONSTANT, value=0)

    kc, ks, kr, kin = _ring_kernels(rr, _inner_radius(radius_px) / s)

    def filt(x, k):
        return cv2.filter2D(padded(x), cv2.CV_32F, k, borderType=cv2.BORDER_CONSTANT)

    ones = np.ones_like(tc)
    vis = filt(ones, kr)
    vis_in = filt(ones, kin)
    with np.errstate(invalid="ignore", divide="ignore"):
        acc = (filt(tc, kc) + filt(ts, ks)) / vis - filt(mag, kin) / np.maximum(vis_in, 1e-6)
    acc[~(vis >= min_visible)] = -np.inf
    _, vmax, _, loc = cv2.minMaxLoc(np.nan_to_num(acc, nan=-np.inf, neginf=-1e30))
    if not vmax > 0:
        return np.nan, np.nan, 0.0
    # pixel (i, j) of the reduced image covers full-res pixels s*i .. s*i + s - 1
    col = (loc[0] - pad) * s + (s - 1) / 2.0
    row = (loc[1] - pad) * s + (s - 1) / 2.0
    return float(col), float(row), float(vmax)


def locate_disk(image, radius_px: float, *, seed, sigma: float = 0.5, search_px: float = 3.0,
                gradients=None) -> tuple[float, float, float]:
    """Sub-pixel centre of a disk of known radius near ``seed``.

    Parameters
    ----------
    image : 2D array
        One frame.
    radius_px : float
        Disk radius (px).
    seed : (float, float)
        Starting centre (column, row) in px, within ``search_px`` of the truth.
    sigma : float
        Gaussian smoothing before the gradient (px).
    search_px : float
        Half-size of the integer grid searched around the seed before the sub-pixel step (px).
    gradients : (gx, gz), optional
        Precomputed gradients of ``image`` (to reuse them).

    Returns
    -------
    (col, row, support) : centre (px) and the fraction of the visible circle along which an
    edge runs (:func:`edge_support`, dimensionless 0..1).
    """
    gx, gz = gradients if gradients is not None else _gradients(np.asarray(image), sigma=sigma)
    angles = _ring_angles(radius_px)

    def neg(c):
        s, vis = disk_edge_score(gx, gz, c, radius_px, angles=angles)
        return -s * vis  # weight by the visible fraction: no reward for leaving the frame

    best, best_v = np.asarray(seed, float), np.inf
    steps = np.arange(-search_px, search_px + 0.5, 1.0)
    for dr in steps:
        for dc in steps:
            c = (seed[0] + dc, seed[1] + dr)
            v = neg(c)
            if v < best_v:
                best, best_v = np.asarray(c, float), v
    c = _polish(neg, best, best_v)
    # Second round on clean rays only: where a grain edge lies within ~3 px outside the
    # intruder (a narrow gap), the two opposite edges blur together and pull the circle
    # inward; rays whose exterior (or interior) is not uniform over that distance are dropped.
    clean = _clean_rays(np.asarray(image, np.float32), c, radius_px, angles)
    if clean.sum() >= max(16, 0.15 * angles.size):
        sub = angles[clean]

        def neg_clean(q):
            s, vis = disk_edge_score(gx, gz, q, radius_px, angles=sub)
            return -s * vis

        c = _polish(neg_clean, c, neg_clean(c))
    return float(c[0]), float(c[1]), edge_support(gx, gz, c, radius_px, angles=angles)


def edge_support(gx, gz, centre, radius_px: float, *, angles=None, level: float = 0.5) -> float:
    """Fraction of the visible circle along which an edge runs (dimensionless, 0..1).

    A sample supports the circle when its edge coherence exceeds ``level`` times the frame's
    mean gradient magnitude.  The intruder scores 0.65-1 on rendered impacts (in air, in the
    bed, cut by the frame edge); the best circle through a bed without intruder 0.1-0.25.
    """
    coh, _ = _ring_coherence(gx, gz, centre, radius_px, angles)
    if not coh.size:
        return 0.0
    typical = float(np.mean(np.hypot(gx, gz))) + 1e-12
    return float(np.mean(coh > level * typical))


def _polish(fun, start, start_value):
    res = minimize(fun, start, method="Nelder-Mead",
                   options={"xatol": 2e-3, "fatol": 1e-12,
                            "initial_simplex": start + np.array([[0, 0], [0.5, 0], [0, 0.5]])})
    return res.x if res.fun <= start_value else np.asarray(start, float)


def _clean_rays(image, centre, radius_px: float, angles, *, tol: float = 0.25) -> np.ndarray:
    """Rays whose profile is one clean step: uniform 1.5-3 px inside and 1.5-3 px outside the edge."""
    ca, sa = np.cos(angles), np.sin(angles)
    h, w = image.shape

    def at(dr):
        xs = (centre[0] + (radius_px + dr) * ca).astype(np.float32)[None, :]
        ys = (centre[1] + (radius_px + dr) * sa).astype(np.float32)[None, :]
        ok = (xs >= 0) & (xs <= w - 1) & (ys >= 0) & (ys <= h - 1)
        return cv2.remap(image, xs, ys, cv2.INTER_LINEAR)[0], ok[0]

    (i3, o1), (i15, o2), (e15, o3), (e3, o4) = at(-3.0), at(-1.5), at(1.5), at(3.0)
    step = np.abs(0.5 * (i3 + i15) - 0.5 * (e15 + e3))
    flat = (np.abs(e15 - e3) < tol * step) & (np.abs(i15 - i3) < tol * step)
    return flat & (step > 0) & o1 & o2 & o3 & o4


def smooth_velocity(pos, *, window: int = 11, polyorder: int = 3) -> np.ndarray:
    """Savitzky-Golay derivative of a per-frame position (px -> px/frame), NaN-aware.

    Runs of finite values shorter than the window get a plain central difference; gaps stay NaN.
    """
    pos = np.asarray(pos, float)
    if window % 2 == 0 or window <= polyorder:
        raise ValueError(f"window={window} must be odd and larger than polyorder={polyorder} (frames).")
    out = np.full_like(pos, np.nan)
    finite = np.isfinite(pos)
    edges = np.flatnonzero(np.diff(np.r_[0, finite.astype(int), 0]))
    for a, b in zip(edges[::2], edges[1::2]):
        seg = pos[a:b]
        if seg.size >= window:
            out[a:b] = savgol_filter(seg, window, polyorder, deriv=1, delta=1.0, mode="interp")
        elif seg.size >= 2:
            out[a:b] = np.gradient(seg)
    return out


def impact_and_rest(col, row, *, radius_px: float, surface_row: float, rest_px: float = 0.25,
                    rest_frames: int = 5):
    """Impact frame (lowest point of the disk reaches the free surface) and rest frame.

    Parameters
    ----------
    col, row : arrays (n_frames,)
        Centre (px), NaN where not found.
    radius_px : float
        Disk radius (px).
    surface_row : float
        Row of the free surface z = 0 (px), the origin's row.
    rest_px : float
        At rest from the first frame after which every centre stays within this distance
        of the final position (px; *chosen* 0.25 px, ~8x the tracking noise on rendered frames).
        Positions, not the smoothed v(t), so the filter's half-window does not delay it.
    rest_frames : int
        ...and at least this many frames follow (fewer: not known to be at rest, None).
    """
    col = np.asarray(col, float)
    row = np.asarray(row, float)
    below = np.flatnonzero(np.isfinite(row) & (row + radius_px >= surface_row))
    if below.size == 0:
        return None, None
    impact = int(below[0])
    found = np.flatnonzero(np.isfinite(row))
    tail = found[-rest_frames:]
    if tail.size < rest_frames:
        return impact, None
    final = np.array([np.median(col[tail]), np.median(row[tail])])
    dist = np.hypot(col - final[0], row - final[1])
    moving = np.flatnonzero(~(dist <= rest_px) & np.isfinite(dist))
    rest = int(moving[-1]) + 1 if moving.size else impact
    rest = max(rest, impact)
    if rest > row.size - rest_frames:
        return impact, None
    return impact, rest


# ----------------------------------------------------------------------- driver
def track_intruder(source, *, radius_px: float, surface_row: float | None = None, sigma: float = 0.5,
                   min_score: float = 0.4, sg_window: int = 21, sg_polyorder: int = 3,
                   rest_px: float = 0.25, max_gap: int = 5, frames=None, progress: bool = False) -> Track:
    """Track a disk of known radius through a frame source.

    Parameters
    ----------
    source : FrameSource or sequence of 2D arrays
        The frames.
    radius_px : float
        Intruder radius (px).
    surface_row : float, optional
        Row of the free surface z = 0 (px); default the origin's row from the source's
        sidecar (``meta["origin_px"][1]``).
    sigma : float
        Gradient smoothing (px).
    min_score : float
        Smallest edge support accepted as a detection (fraction of the circle, see
        :func:`edge_support`; *chosen* 0.4 between the 0.1-0.25 of no intruder and the
        0.65-1 of the intruder on rendered frames).
    sg_window, sg_polyorder : int
        Savitzky-Golay window (frames, odd) and polynomial order of the velocity.  *Chosen*
        default 21 frames (9 ms at 2333 Hz), cubic: on rendered impacts it keeps v(t) within
        1 % of the truth (benchmarks/results/piv_tracking.md; 11 frames did not), while the
        impact's deceleration changes over tens of ms.
    rest_px : float
        See :func:`impact_and_rest` (px).
    max_gap : int
        Longest run of missing frames bridged by interpolation (frames).
    frames : iterable of int, optional
        Frames to track (default all); others are NaN.
    progress : bool
        Show a tqdm bar.
    """
    from tqdm import tqdm

    if not radius_px > 2:
        raise ValueError(f"radius_px={radius_px!r}: the intruder must span more than 2 px; check "
                         "--intruder-radius (m) and --m-per-px.")
    if surface_row is None:
        origin = getattr(source, "meta", {}).get("origin_px")
        if origin is None:
            raise ValueError("surface_row (px) is needed to find the impact: pass surface_row=, or give the "
                             "source a granflow.json sidecar with origin_px.")
        surface_row = float(origin[1])
    n = len(source)
    col = np.full(n, np.nan)
    row = np.full(n, np.nan)
    score = np.zeros(n)
    bad = []
    todo = range(n) if frames is None else sorted(int(k) for k in frames)
    prev = []  # last found centres (k, col, row) for the prediction
    for k in tqdm(todo, desc="tracking", unit="frame", disable=not progress, leave=False):
        try:
            img = np.asarray(source[k], np.float32)
        except FrameError as exc:
            log.warning("tracking: %s", exc)
            bad.append(k)
            continue
        grads = _gradients(img, sigma=sigma)
        seeds = []
        if len(prev) >= 2 and prev[-1][0] == k - 1 and prev[-2][0] == k - 2:
            seeds.append((2 * prev[-1][1] - prev[-2][1], 2 * prev[-1][2] - prev[-2][2]))
        elif prev and prev[-1][0] >= k - 2:
            seeds.append((prev[-1][1], prev[-1][2]))
        found = False
        for attempt in range(2):
            if attempt == 1 or not seeds:
                c0, r0, strength = detect_disk(img, radius_px)
                if not strength > 0:
                    break
                seed = (c0, r0)
                search = 3.0
            else:
                seed = seeds[0]
                search = 1.0  # the constant-velocity prediction is within a fraction of a px
            c, r, s = locate_disk(img, radius_px, seed=seed, sigma=sigma, search_px=search,
                                  gradients=grads)
            if s >= min_score:
                found = True
                break
        if not found:
            continue
        col[k], row[k], score[k] = c, r, s
        prev.append((k, c, r))
        prev = prev[-2:]
    # bridge short gaps (unreadable frames, missed detections) inside the tracked span so
    # v(t) stays continuous and the intruder stays masked; longer gaps stay NaN
    found = np.isfinite(row)
    idx = np.flatnonzero(found)
    if idx.size >= 2:
        gap = ~found & (np.arange(n) > idx[0]) & (np.arange(n) < idx[-1])
        short = gap.copy()
        edges = np.flatnonzero(np.diff(np.r_[0, gap.astype(int), 0]))
        for a, b in zip(edges[::2], edges[1::2]):
            short[a:b] = (b - a) <= max_gap
        col[short] = np.interp(np.flatnonzero(short), idx, col[idx])
        row[short] = np.interp(np.flatnonzero(short), idx, row[idx])
    v_col = smooth_velocity(col, window=sg_window, polyorder=sg_polyorder)
    v_row = smooth_velocity(row, window=sg_window, polyorder=sg_polyorder)
    impact, rest = impact_and_rest(col, row, radius_px=radius_px, surface_row=surface_row, rest_px=rest_px)
    if not np.isfinite(row).any():
        log.warning("the intruder (radius %.1f px) was found in no frame", radius_px)
    return Track(col=col, row=row, v_col=v_col, v_row=v_row, score=score, radius_px=float(radius_px),
                 impact_frame=impact, rest_frame=rest, bad_frames=bad, found=found)
