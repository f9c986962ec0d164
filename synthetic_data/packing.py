"""Random dense packings of bidisperse disks (for synthetic images and the built-in scenes).

Random positions are relaxed by removing overlaps (a few hundred sweeps of pairwise
push-apart over a cell list, periodic box) until the largest overlap is a small fraction of a
radius: disordered like a real bed, unlike a lattice, whose periodicity would fool PIV.
Units are whatever the caller uses (px or m); nothing here knows which.
"""

from __future__ import annotations

import logging

import numpy as np
from numba import njit

__all__ = ["random_packing"]

log = logging.getLogger(__name__)


@njit(cache=True)
def _relax(x, y, r, width, height, cell, sweeps, tol):
    """Push overlapping pairs apart in a periodic box; return (sweeps done, largest relative overlap)."""
    n = x.size
    ncx = max(int(width // cell), 1)
    ncy = max(int(height // cell), 1)
    cw = width / ncx
    ch = height / ncy
    head = np.empty(ncx * ncy, np.int64)
    nxt = np.empty(n, np.int64)
    mx = np.zeros(n)
    my = np.zeros(n)
    worst = 0.0
    done = 0
    for sweep in range(sweeps):
        head[:] = -1
        for i in range(n):
            x[i] = x[i] % width
            y[i] = y[i] % height
            cx = min(int(x[i] / cw), ncx - 1)
            cy = min(int(y[i] / ch), ncy - 1)
            k = cy * ncx + cx
            nxt[i] = head[k]
            head[k] = i
        mx[:] = 0.0
        my[:] = 0.0
        worst = 0.0
        for i in range(n):
            cx = min(int(x[i] / cw), ncx - 1)
            cy = min(int(y[i] / ch), ncy - 1)
            for oy in range(-1, 2):
                for ox in range(-1, 2):
                    k = ((cy + oy) % ncy) * ncx + (cx + ox) % ncx
                    j = head[k]
                    while j >= 0:
                        if j > i:
                            dx = x[j] - x[i]
                            dy = y[j] - y[i]
                            dx -= width * np.round(dx / width)
                            dy -= height * np.round(dy / height)
                            d2 = dx * dx + dy * dy
                            s = r[i] + r[j]
                            if d2 < s * s:
                                d = np.sqrt(d2) + 1e-12
                                ov = s - d
                                rel = ov / min(r[i], r[j])
                                if rel > worst:
                                    worst = rel
                                # over-relax a little so jammed clusters unlock faster
                                f = 0.55 * ov / d
                                mx[i] -= f * dx
                                my[i] -= f * dy
                                mx[j] += f * dx
                                my[j] += f * dy
                        j = nxt[j]
        for i in range(n):
            x[i] += mx[i]
            y[i] += my[i]
        done = sweep + 1
        if worst < tol:
            break
    for i in range(n):
        x[i] = x[i] % width
        y[i] = y[i] % height
    return done, worst


def random_packing(width, height, *, mean_diameter, seed, size_ratio=1.4, packing_fraction=0.8,
                   max_sweeps=3000, tol=0.01):
    """A disordered, nearly overlap-free bidisperse packing in the box [0, width) x [0, height).

    Parameters
    ----------
    width, height : float
        Box size (any length unit, e.g. px or m); the packing is periodic in the box.
    mean_diameter : float
        Mean disk diameter (same unit); half the disks are small, half large.
    seed : int
        Seed of the local random generator.
    size_ratio : float
        Large-to-small diameter ratio (1); 1.4 matches the 6.0 / 4.3 mm disks of docs/physics.md.
    packing_fraction : float
        Target area fraction (1), below jamming (about 0.84 for bidisperse disks).
    max_sweeps : int
        Relaxation sweeps at most.
    tol : float
        Stop when the largest overlap is below ``tol`` times the smaller radius (1).

    Returns
    -------
    x, y, radius : arrays (n,)
        Centres and radii (same unit), in random order.
    """
    for name, v in (("width", width), ("height", height), ("mean_diameter", mean_diameter)):
        if not (np.isfinite(v) and v > 0):
            raise ValueError(f"random_packing {name}={v!r} must be a positive finite length.")
    if not 0 < packing_fraction < 0.84:
        raise ValueError(f"packing_fraction={packing_fraction!r} must be in (0, 0.84): above that disks jam.")
    if not size_ratio >= 1:
        raise ValueError(f"size_ratio={size_ratio!r} (large / small diameter) must be >= 1.")
    rng = np.random.default_rng(seed)
    d_small = 2.0 * mean_diameter / (1.0 + size_ratio)
    d_large = size_ratio * d_small
    mean_area = 0.125 * np.pi * (d_small ** 2 + d_large ** 2)
    n = max(int(round(packing_fraction * width * height / mean_area)), 1)
    radius = np.where(np.arange(n) % 2 == 0, 0.5 * d_small, 0.5 * d_large)
    rng.shuffle(radius)
    x = rng.uniform(0, width, n)
    y = rng.uniform(0, height, n)
    cell = max(d_large, 1e-12)
    sweeps, worst = _relax(x, y, radius, float(width), float(height), float(cell), int(max_sweeps), float(tol))
    if worst >= tol:
        log.warning("random_packing: largest overlap %.3g of a radius after %d sweeps (asked < %.3g)",
                    worst, sweeps, tol)
    log.debug("random_packing: %d disks, %d sweeps, largest overlap %.3g", n, sweeps, worst)
    return x, y, radius
