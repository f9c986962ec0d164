"""Which windows are correlated: each window's masked (or off-image) fraction, and its texture (the
intensity std over its box, from block summed-area tables) against the image's.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def _masked_fraction(bad_cum, rows, cols, w, out):
    """Fraction of each window's w x w box (rounded to whole pixels) that is masked or off-image."""
    H = bad_cum.shape[0] - 1
    W = bad_cum.shape[1] - 1
    h = 0.5 * (w - 1)
    for k in range(rows.shape[0]):
        i0 = int(np.floor(rows[k] - h + 0.5))
        j0 = int(np.floor(cols[k] - h + 0.5))
        i1 = i0 + w
        j1 = j0 + w
        ci0 = min(max(i0, 0), H)
        ci1 = min(max(i1, 0), H)
        cj0 = min(max(j0, 0), W)
        cj1 = min(max(j1, 0), W)
        inside = (ci1 - ci0) * (cj1 - cj0)
        masked = bad_cum[ci1, cj1] - bad_cum[ci0, cj1] - bad_cum[ci1, cj0] + bad_cum[ci0, cj0]
        out[k] = (w * w - inside + masked) / (w * w)


@njit(cache=True)
def _mask_counts(mask):
    """Summed-area table (H+1, W+1) of the masked pixels (numpy's two cumsums cost 8x more)."""
    H, W = mask.shape
    out = np.zeros((H + 1, W + 1), dtype=np.int64)
    col = np.zeros(W, dtype=np.int64)
    for i in range(H):
        for j in range(W):
            col[j] += mask[i, j]
        r = 0
        for j in range(W):
            r += col[j]
            out[i + 1, j + 1] = r
    return out


@njit(cache=True)
def _block_moments(a, b, gr, gc):
    """Summed-area tables (4, H/gr + 1, W/gc + 1) of a, a^2, b, b^2 summed over blocks of gr x gc
    pixels (float64; gr, gc divide H, W)."""
    H, W = a.shape
    nr, nc = H // gr, W // gc
    out = np.zeros((4, nr + 1, nc + 1))
    for i in range(H):
        bi = i // gr + 1
        for bj in range(nc):
            s0 = 0.0
            s1 = 0.0
            s2 = 0.0
            s3 = 0.0
            for j in range(bj * gc, (bj + 1) * gc):
                x = np.float64(a[i, j])
                y = np.float64(b[i, j])
                s0 += x
                s1 += x * x
                s2 += y
                s3 += y * y
            out[0, bi, bj + 1] += s0
            out[1, bi, bj + 1] += s1
            out[2, bi, bj + 1] += s2
            out[3, bi, bj + 1] += s3
    for q in range(4):
        for i in range(1, nr + 1):
            for j in range(1, nc + 1):
                out[q, i, j] += out[q, i - 1, j] + out[q, i, j - 1] - out[q, i - 1, j - 1]
    return out


def _box_edges(centres, w, size):
    """Whole-pixel box edges (clipped to [0, size]) of the windows of w px at these centres (px)."""
    start = np.floor(np.asarray(centres) - 0.5 * (w - 1) + 0.5).astype(np.int64)
    return np.clip(np.concatenate((start, start + w)), 0, size)


def _texture_tables(a, b, lats, windows):
    """(sat, gr, gc): the :func:`_block_moments` of both frames on blocks of gr x gc px, g the
    greatest common divisor of the image size and of every window box edge of every pass. Every
    box is then a union of whole blocks, and the tables shrink by gr gc (8 x 8 on the default
    lattices: 0.5 MB instead of 33 MB to write for a 1024^2 pair)."""
    H, W = a.shape
    er = [_box_edges(lt.r0 + lt.sr * np.arange(lt.ny), w, H) for lt, w in zip(lats, windows)]
    ec = [_box_edges(lt.c0 + lt.sc * np.arange(lt.nx), w, W) for lt, w in zip(lats, windows)]
    gr = int(np.gcd.reduce(np.concatenate(er + [[H]])))
    gc = int(np.gcd.reduce(np.concatenate(ec + [[W]])))
    return _block_moments(a, b, gr, gc), gr, gc


@njit(cache=True)
def _window_std(sat, gr, gc, rows, cols, w, out):
    """Smaller of the two frames' intensity std over each window's whole-pixel box (clipped to
    the image), from the block tables of :func:`_texture_tables`."""
    H = (sat.shape[1] - 1) * gr
    W = (sat.shape[2] - 1) * gc
    h = 0.5 * (w - 1)
    for k in range(rows.shape[0]):
        r0 = int(np.floor(rows[k] - h + 0.5))
        c0 = int(np.floor(cols[k] - h + 0.5))
        i0 = min(max(r0, 0), H)
        j0 = min(max(c0, 0), W)
        i1 = min(max(r0 + w, 0), H)
        j1 = min(max(c0 + w, 0), W)
        n = (i1 - i0) * (j1 - j0)
        if n == 0:
            out[k] = 0.0
            continue
        i0 //= gr
        i1 //= gr
        j0 //= gc
        j1 //= gc
        s = np.empty(4)
        for q in range(4):
            s[q] = sat[q, i1, j1] - sat[q, i0, j1] - sat[q, i1, j0] + sat[q, i0, j0]
        va = max(s[1] / n - (s[0] / n) ** 2, 0.0)
        vb = max(s[3] / n - (s[2] / n) ** 2, 0.0)
        out[k] = np.sqrt(min(va, vb))


def _image_std(a, b, mask):
    """Reference texture (image intensity units): the smaller of the two frames' std over the
    unmasked pixels of the bed, on a 4x subsample (plenty for a scale). The bed is
    piv.masks.container_mask of frame a (on the subsample, 2 px smoothing = 8 px of the frame): the
    dark surroundings of a pack (the air above it) differ from the grains in their mean, which
    inflates the whole image's std: on the real photoelastic photograph without a mask 28 counts
    against 18 over the pack, and a quarter of the pack's 16 px windows (faint blemishes in the disk
    bodies, which correlate to 0.06 px) fell under 0.1 of it. A bed under a tenth of the frame, or
    none (uniform frames), leaves every unmasked pixel in."""
    from piv.masks import MaskError, container_mask

    sa = a[::4, ::4]
    sb = b[::4, ::4]
    keep = np.ones(sa.shape, dtype=bool) if mask is None else ~mask[::4, ::4]
    try:
        bed = keep & ~container_mask([sa], scale_px=2.0)
    except MaskError:
        bed = keep
    if bed.sum() >= 0.1 * sa.size:
        keep = bed
    if keep.any():
        sa = sa[keep]
        sb = sb[keep]
    return float(min(np.std(sa, dtype=np.float64), np.std(sb, dtype=np.float64)))
