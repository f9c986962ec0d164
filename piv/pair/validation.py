"""Vectors of a pass judged: no peak, a low peak ratio or normalised peak, the normalised median
test (waiting for full neighbourhoods beside the mask); which rejected vectors are dropped rather
than replaced.
"""

from __future__ import annotations

import numpy as np

from piv.validate import normalized_median_test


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
