"""Window lattices: the caller's final nodes, the coarser lattice of every earlier pass, the pixel
region a set of windows spans, clusters of windows, and the batches they are correlated in.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from piv.settings import PIVSettings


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
