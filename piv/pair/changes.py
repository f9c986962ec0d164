"""Where the texture itself changed between the two frames: the pixels a second correlation leaves out.

Photoelastic fringes follow the contact forces, so between two frames they change while the disks only
move; a window's correlation peak then follows the fringes as much as the disks (a fringe pattern
round a contact whose force grows by a fraction e spreads like a zoom by e about the contact).
:func:`changed_pixels` registers the two frames with a first correlation's field (each resampled half
way, as the deforming passes do), smooths their difference and marks the pixels where it exceeds
``threshold`` robust standard deviations (median absolute deviation of the whole difference) plus
what the registration error alone would leave on a steep edge (the local gradient times
``REGISTRATION_PX``, and where the field curves -- round an intruder, where a window cannot follow it --
times ``CURVATURE_FACTOR`` times its second difference over two nodes): a fringe that changed, not a disk
edge the first field put a little off.  correlate_pair then correlates again without those pixels
(docs/physics.md §7).
"""

from __future__ import annotations

import numpy as np

__all__ = ["changed_pixels", "changed_share", "SMOOTH_PX", "REGISTRATION_PX", "CURVATURE_FACTOR"]

SMOOTH_PX = 1.0  # Gaussian sigma (px) on the registered difference: sensor noise averaged over ~3 x 3 px
REGISTRATION_PX = 0.15  # registration error (px) tolerated on edges: the first field's error on changing fringes
# registration error (px) per px of the field's second difference over two nodes (above 3 robust sd of it),
# and HOLE_PX next to a node without a first vector (the intruder's mask, dropped vectors: the field there
# is an extrapolation, so nothing is marked). Without them the pixels next to a moving intruder, where the
# first field lags, were marked and the error there fed back: 16 px disks round a cylinder, forces
# unchanged, 0.071 px RMS with the default -> 0.157; with them 0.081 (30 % force change: 0.185 -> 0.172
# without, 0.137 with them); a factor of 4 gave 0.077 / 0.133 there but (before correlation_average)
# lost 0.03 px on 30 px disks under 30 % force change (photoelastic_pair seeds 2000-2002, not those of
# benchmarks/piv_photoelastic.py's tables)
CURVATURE_FACTOR = 2.0
HOLE_PX = 1.0


def _lag(du, dv, step=2, floor=3.0):
    """How far (px) the first field may lag the flow at every node: CURVATURE_FACTOR times the largest
    |second difference| over ``step`` nodes / step^2 of either component along either axis, less
    ``floor`` robust standard deviations of it (the vectors' noise); HOLE_PX where the stencil meets a
    node without a vector (NaN: masked or dropped)."""
    out = np.zeros(du.shape)
    for f in (du, dv):
        for ax in (0, 1):
            if f.shape[ax] <= 2 * step:
                continue
            c = np.abs(np.roll(f, step, ax) - 2 * f + np.roll(f, -step, ax)) / step ** 2
            edge = [slice(None)] * 2
            edge[ax] = np.r_[0:step, -step:0]
            c[tuple(edge)] = 0.0  # np.roll wrapped round there
            known = np.isfinite(c)
            if known.any():
                c[known] = np.maximum(c[known] - floor * 1.4826 * np.median(c[known]), 0.0)
            out = np.fmax(out, np.where(known, CURVATURE_FACTOR * c, HOLE_PX))
    return out


def _pixel_fields(dcol, drow, cols, rows, shape):
    """The node field (NaN filled from neighbours, then the median) and its lag (_lag), bilinearly at
    every pixel (px)."""
    import cv2

    from piv.validate import replace_invalid

    bad = ~(np.isfinite(dcol) & np.isfinite(drow))
    if bad.all():
        return None
    du, dv = np.asarray(dcol, float), np.asarray(drow, float)
    if bad.any():
        du, dv, _ = replace_invalid(du, dv, bad)
        du = np.where(np.isfinite(du), du, np.nanmedian(du))
        dv = np.where(np.isfinite(dv), dv, np.nanmedian(dv))
    yy, xx = np.mgrid[0:shape[0], 0:shape[1]].astype(np.float32)
    sc = cols[0, 1] - cols[0, 0] if cols.shape[1] > 1 else 1.0
    sr = rows[1, 0] - rows[0, 0] if rows.shape[0] > 1 else 1.0
    mr, mc = (yy - np.float32(rows[0, 0])) / np.float32(sr), (xx - np.float32(cols[0, 0])) / np.float32(sc)
    lag = _lag(np.where(bad, np.nan, du), np.where(bad, np.nan, dv))
    # bilinear between the nodes, the edge nodes' values beyond them
    return xx, yy, *(cv2.remap(np.ascontiguousarray(f, dtype=np.float32), mc, mr, cv2.INTER_LINEAR,
                               borderMode=cv2.BORDER_REPLICATE) for f in (du, dv, lag))


def _changed(ra, rb, threshold, lag=None, valid=None):
    """Where the registered frames ``ra``, ``rb`` differ by more than ``threshold`` robust standard
    deviations of their smoothed difference plus what a registration error of REGISTRATION_PX (and
    ``lag``, px at every pixel) leaves on the local gradient (uint8, 1 = changed). The robust sd is
    taken over the ``valid`` pixels (bool, None = all): a mask's pixels (zero in both high-passed
    frames) would shrink it to nothing and mark the sensor noise everywhere else."""
    import cv2

    diff = cv2.GaussianBlur(rb - ra, (0, 0), SMOOTH_PX)
    sub = diff[::2, ::2]  # a scale: a quarter of the pixels is plenty
    if valid is not None:
        sub = sub[valid[::2, ::2]]
        if sub.size == 0:
            return np.zeros(diff.shape, dtype=np.uint8)
    s = 1.4826 * np.median(np.abs(sub - np.median(sub)))
    mid = cv2.GaussianBlur(0.5 * (ra + rb), (0, 0), SMOOTH_PX)
    gc = 0.5 * (np.roll(mid, -1, 1) - np.roll(mid, 1, 1))
    gr = 0.5 * (np.roll(mid, -1, 0) - np.roll(mid, 1, 0))
    reg2 = REGISTRATION_PX ** 2 if lag is None else REGISTRATION_PX ** 2 + lag * lag  # px^2
    bar = threshold * np.sqrt(s * s + reg2 * (gc * gc + gr * gr))
    return (np.abs(diff) > bar).astype(np.uint8)


def changed_share(ra, rb, good=None, *, threshold=2.0, strip=32, every=4):
    """Share (1) of the samples of two registered frames (the final pass's deformed region, ``good``
    > 0 where both samples are usable) that :func:`changed_pixels`' test marks as changed: the
    statistic that tells a texture that changed between the frames from sensor noise. Gaussian noise
    alone marks at most its tail beyond ``threshold`` robust sd (2: 4.6 %; less where the registration
    allowance raises the bar on edges). Measured on one ``strip``-row band in ``every`` (a share needs
    no more; the bands' first and last 3 rows, which the smoothing joins, are left out)."""
    H = ra.shape[0]
    starts = np.arange(0, H - strip + 1, strip * every)
    if ra.size < 64 or starts.size == 0:
        starts = np.array([0])
        strip = H
    rows = (starts[:, None] + np.arange(strip)[None, :]).ravel()
    ch = _changed(ra[rows], rb[rows], threshold, valid=None if good is None else good[rows] > 0)
    inner = np.zeros(strip, dtype=bool)
    inner[3:strip - 3] = True
    use = np.tile(inner, starts.size)[:, None] & np.ones(ra.shape[1], dtype=bool)
    use[:, :1] = use[:, -1:] = False  # np.roll wraps round the region's edge
    if good is not None:
        use &= good[rows] > 0
    return float(ch[use].mean()) if use.any() else float("nan")


def changed_pixels(a, b, dcol, drow, cols, rows, *, threshold, mask=None):
    """Pixels (bool, image coordinates of frame a) whose intensity changed between the frames.

    Parameters
    ----------
    a, b : float32 arrays (H, W)
        The frames as correlated (after any high-pass; intensity units).
    dcol, drow : arrays (nz, nx)
        A first measurement of the displacement (px per pair) at the nodes ``cols, rows`` (px), NaN
        where missing.
    threshold : float
        Bar on the smoothed registered difference, in robust standard deviations of it (1).
    mask : bool array (H, W), optional
        Pixels to ignore (True): left out of the robust standard deviation, never marked.

    Returns
    -------
    bool array (H, W), or None when the field has no vector. A pixel x is marked when the material
    point that frame a shows at x changed, i.e. the mid-pair point q = x + u/2: the correlation's
    deformation samples frame a at q - u/2, where it finds the mark.
    """
    import cv2

    f = _pixel_fields(dcol, drow, cols, rows, a.shape)
    if f is None:
        return None
    xx, yy, u, v, lag = f
    ra = cv2.remap(a, xx - 0.5 * u, yy - 0.5 * v, cv2.INTER_CUBIC, borderMode=cv2.BORDER_REFLECT)
    rb = cv2.remap(b, xx + 0.5 * u, yy + 0.5 * v, cv2.INTER_CUBIC, borderMode=cv2.BORDER_REFLECT)
    valid = None
    if mask is not None:  # a pixel is valid when neither registered sample is masked
        m = mask.astype(np.uint8)
        valid = ~((cv2.remap(m, xx - 0.5 * u, yy - 0.5 * v, cv2.INTER_NEAREST, borderMode=cv2.BORDER_REPLICATE)
                   | cv2.remap(m, xx + 0.5 * u, yy + 0.5 * v, cv2.INTER_NEAREST, borderMode=cv2.BORDER_REPLICATE))
                  > 0)
    changed = _changed(ra, rb, threshold, lag, valid)
    if valid is not None:
        changed[~valid] = 0
    # to frame a's coordinates: x shows the mid-pair point x + u/2
    return cv2.remap(changed, xx + 0.5 * u, yy + 0.5 * v, cv2.INTER_NEAREST, borderMode=cv2.BORDER_REPLICATE) > 0
