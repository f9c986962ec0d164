"""Neighbour lists: particles sorted by cell, the half Verlet list of grain and wall pairs, and the
intruder's list of nearby grains, with the tangential history carried over at every rebuild.

The cell grid (cells of 2 r_max + skin) only serves the rebuild; the stepper reads the lists.
A pair is listed when its surfaces are closer than the skin; the lists stay valid until a
particle has moved half a skin since the rebuild (the stepper checks, dem.stepper).
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange


@njit(cache=True)
def cell_sort(pos, cell, ncx, ncz, x0, z0):
    """Permutation that sorts the particles by cell (row by row in z), and each cell's first slot."""
    n = pos.shape[0]
    cid = np.empty(n, np.int64)
    for i in range(n):
        cx = min(max(int((pos[i, 0] - x0) / cell), 0), ncx - 1)
        cz = min(max(int((pos[i, 1] - z0) / cell), 0), ncz - 1)
        cid[i] = cz * ncx + cx
    start = np.zeros(ncx * ncz + 1, np.int64)
    for i in range(n):
        start[cid[i] + 1] += 1
    for c in range(ncx * ncz):
        start[c + 1] += start[c]
    fill = start[:-1].copy()
    perm = np.empty(n, np.int64)
    for i in range(n):
        perm[fill[cid[i]]] = i
        fill[cid[i]] += 1
    return perm, start


@njit(cache=True)
def half_list(pos, rad, minv, start, ncx, ncz, cell, x0, z0, skin):
    """Half Verlet list (j > i) of pairs closer than r_i + r_j + skin; wall–wall pairs skipped."""
    n = pos.shape[0]
    count = np.zeros(n + 1, np.int64)
    for sweep in range(2):
        if sweep == 1:
            for i in range(n):
                count[i + 1] += count[i]
            nbr = np.empty(count[n], np.int64)
        for i in prange(n):
            xi, zi, ri = pos[i, 0], pos[i, 1], rad[i]
            cx = min(max(int((xi - x0) / cell), 0), ncx - 1)
            cz = min(max(int((zi - z0) / cell), 0), ncz - 1)
            k = count[i] if sweep == 1 else 0
            for dz in range(-1, 2):
                qz = cz + dz
                if qz < 0 or qz >= ncz:
                    continue
                for dx in range(-1, 2):
                    qx = cx + dx
                    if qx < 0 or qx >= ncx:
                        continue
                    c = qz * ncx + qx
                    for j in range(max(start[c], i + 1), start[c + 1]):
                        if minv[i] == 0.0 and minv[j] == 0.0:
                            continue
                        ex = xi - pos[j, 0]
                        ez = zi - pos[j, 1]
                        rc = ri + rad[j] + skin
                        if ex * ex + ez * ez < rc * rc:
                            if sweep == 1:
                                nbr[k] = j
                            k += 1
            if sweep == 0:
                count[i + 1] = k
    return count, nbr


@njit(cache=True)
def remap_history(perm, start, nbr, old_start, old_nbr, old_s):
    """History of each new pair copied from the old list (old slots ``perm[new slot]``)."""
    n = start.size - 1
    s = np.zeros(nbr.size)
    if old_s.size == 0:
        return s
    for a in range(n):
        pa = perm[a]
        for k in range(start[a], start[a + 1]):
            pb = perm[nbr[k]]
            lo, hi = (pa, pb) if pa < pb else (pb, pa)
            for m in range(old_start[lo], old_start[lo + 1]):
                if old_nbr[m] == hi:
                    s[k] = old_s[m]
                    break
    return s


@njit(cache=True)
def intruder_list(pos, rad, minv, q, rbound, skin, perm, old_nbr, old_s, nold_slots, walls):
    """Grains (and with ``walls`` the fixed wall particles: a free intruder's) within rbound + r + 2 skin
    of the intruder centre, with their history carried over."""
    n = pos.shape[0]
    lookup = np.full(nold_slots, -1, np.int64)
    for m in range(old_nbr.size):
        lookup[old_nbr[m]] = m
    out = np.empty(n, np.int64)
    k = 0
    for i in range(n):
        if minv[i] == 0.0 and not walls:
            continue
        ex = pos[i, 0] - q[0]
        ez = pos[i, 1] - q[1]
        rc = rbound + rad[i] + 2.0 * skin
        if ex * ex + ez * ez < rc * rc:
            out[k] = i
            k += 1
    nbr = out[:k].copy()
    s = np.zeros(k)
    if old_s.size > 0:
        for m in range(k):
            old = lookup[perm[nbr[m]]]
            if old >= 0:
                s[m] = old_s[old]
    return nbr, s

