"""A truth-free accuracy figure for every run: the triplet residual (docs/physics.md §7).

For three consecutive frames, the displacements of the pairs (1, 2) and (2, 3) must add up to the
displacement of the pair (1, 3):  r = d(1->2) + d(2->3) - d(1->3).  With symmetric (central)
window deformation each measures the displacement centred on its pair's mid-time, so for a smooth
flow the sum holds at one node to O(dt^3); what remains is the measurement error,
r = e12 + e23 - e13.  For independent errors of one size sigma, rms(r) = sqrt(3) sigma; the
benchmarks (benchmarks/piv_photoelastic.py) measure the actual ratio on renders with known truth.

This module is pure arithmetic on displacement fields; piv.run correlates the extra pairs.
"""

from __future__ import annotations

import numpy as np

from compare.field import Flag

__all__ = ["pick_triplets", "residual_field"]


def pick_triplets(first_frames, n: int) -> list[int]:
    """Up to ``n`` frames k, spread evenly over the run, whose pairs (k, k+1) and (k+1, k+2) were
    both processed (``first_frames``: the first frame of every processed pair)."""
    done = set(int(k) for k in first_frames)
    candidates = sorted(k for k in done if k + 1 in done)
    if n <= 0 or not candidates:
        return []
    if len(candidates) <= n:
        return candidates
    pick = np.unique(np.linspace(0, len(candidates) - 1, n).round().astype(int))
    return [candidates[i] for i in pick]


def residual_field(triplets) -> tuple[np.ndarray, int]:
    """Per-node rms of |d12 + d23 - d13| over triplets, where all three vectors are measured.

    ``triplets``: iterable of ((dcol, drow, flag) of (1, 2), of (2, 3), of (1, 3)), fields on one
    grid in one unit.  Returns (rms field, NaN where no triplet measured the node; samples used).
    """
    sum_sq = count = None
    for (c12, r12, f12), (c23, r23, f23), (c13, r13, f13) in triplets:
        ok = (f12 == Flag.OK) & (f23 == Flag.OK) & (f13 == Flag.OK)
        sq = np.where(ok, (c12 + c23 - c13) ** 2 + (r12 + r23 - r13) ** 2, 0.0)
        if sum_sq is None:
            sum_sq, count = np.zeros(sq.shape), np.zeros(sq.shape, int)
        sum_sq += sq
        count += ok
    if sum_sq is None:
        return np.empty((0, 0)), 0
    with np.errstate(invalid="ignore", divide="ignore"):
        rms = np.where(count > 0, np.sqrt(sum_sq / np.maximum(count, 1)), np.nan)
    return rms, int(count.sum())
