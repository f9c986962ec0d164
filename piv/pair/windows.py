"""Correlation of one set of windows of a pass: where their samples come from (cut straight out of
the images, binned, a region deformed once, or each window resampled), then in cache-sized batches
extraction, FFT and sub-pixel peak.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from piv.pair.deformation import PredictorMode, _bin2, _deform_dense, _deform_dense3, _deform_dense5, _sample_windows
from piv.pair.fft import (
    _bad_columns,
    _batch_size,
    _extract_windows,
    _extract_windows_all_good,
    _windows_clean,
    correlate_windows,
)
from piv.pair.interpolation import Interp
from piv.pair.lattice import _batches, _is_whole, _whole_pixel_region
from piv.pair.peak import _find_peaks_kernel
from piv.pair.predictor import _lattice_at


@njit(cache=True, fastmath=True)
def _average_planes(planes, sel, nx, ny, weights, solo, out):
    """out[k] = the sum of the correlation planes of window k and of its correlated 3 x 3 lattice
    neighbours (``sel``: flat lattice indices of the planes, ascending), weighted by
    ``weights[|di|, |dj|]`` (Meinhart et al. 2000; Hart 2000): every plane of a pass refers to
    its own predictor, so after deformation their peaks are the residuals, which the sum
    averages with the information of the neighbours' pixels. Windows marked ``solo`` (partly masked:
    beside the intruder, in the steepest gradient, their residuals differ from their neighbours') keep
    their own plane and are left out of their neighbours' sums."""
    n, h, w = planes.shape
    hw = h * w
    p = planes.reshape(n, hw)  # flat planes (contiguous): the sums vectorise (2.4 x faster than by rows)
    o = out.reshape(n, hw)
    where = np.full(nx * ny, -1, dtype=np.int64)
    for k in range(n):
        if not solo[k]:
            where[sel[k]] = k
    for k in range(n):
        i0, j0 = sel[k] // nx, sel[k] % nx
        if solo[k]:
            o[k, :] = p[k, :]
            continue
        o[k, :] = 0.0
        for di in range(-1, 2):
            for dj in range(-1, 2):
                i, j = i0 + di, j0 + dj
                if i < 0 or i >= ny or j < 0 or j >= nx or where[i * nx + j] < 0:
                    continue
                m = where[i * nx + j]
                g = np.float32(weights[abs(di), abs(dj)])
                for t in range(hw):
                    o[k, t] += g * p[m, t]


def _overlap_normalise(planes, good):
    """Divide each masked window's correlation plane by its good samples' circular overlap at every
    shift, relative to the overlap at zero shift (Padfield 2012): both windows of a pair are zeroed on
    the same samples (a mask, the pixels whose texture changed), so without it the zero shift keeps
    every good sample and any other shift fewer, which pulls the peak towards the predictor (towards
    no displacement in the first pass) in proportion to the masked share. ``good``: (m, w, w) float32,
    1 on good samples. Shifts where fewer than half the zero shift's samples overlap are zeroed, not
    amplified: divided up to 4x there, a window at the image's edge (its off-image part masked) put its
    peak 14 px off on a plain 512^2 disk pair."""
    import scipy.fft as sfft

    w = good.shape[-1]
    f = sfft.rfft2(good, axes=(-2, -1), workers=1)
    g = sfft.irfft2(f.real * f.real + f.imag * f.imag, s=(w, w), axes=(-2, -1), workers=1)
    g0 = g[:, :1, :1]
    with np.errstate(invalid="ignore", divide="ignore"):
        gain = np.where(g >= 0.5 * g0, g0 / np.maximum(g, 0.5 * g0), 0.0)
        planes *= np.where(g0 > 0.5, gain, 1.0)  # g0 < 1: no good sample


@njit(cache=True, fastmath=True)
def _mirror_masked(wa, wb, good, ks):
    """Windows ks of wa, wb also without the point reflections of their bad samples about the window
    centre (good: their (n, w, w) good samples, 1.0 / 0.0), means of what is left subtracted: the
    samples left are centred on the window's node, so across a linear gradient (the flow beside the
    intruder) the window measures the flow at its node, not at the centroid of its unmasked part."""
    w = wa.shape[1]
    for q in range(ks.shape[0]):
        k = ks[q]
        sa = 0.0
        sb = 0.0
        ng = 0
        for i in range(w):
            for j in range(w):
                g = good[q, i, j] > 0.0 and good[q, w - 1 - i, w - 1 - j] > 0.0
                good[q, i, j] = 1.0 if g else 0.0
        for i in range(w):
            for j in range(w):
                if good[q, i, j] > 0.0:
                    sa += wa[k, i, j]
                    sb += wb[k, i, j]
                    ng += 1
        ma = sa / ng if ng else 0.0
        mb = sb / ng if ng else 0.0
        for i in range(w):
            for j in range(w):
                if good[q, i, j] > 0.0:
                    wa[k, i, j] -= ma
                    wb[k, i, j] -= mb
                else:
                    wa[k, i, j] = 0.0
                    wb[k, i, j] = 0.0


@njit(cache=True)
def _put_windows(dst, idx, src):
    """dst[idx[k]] = the k-th window of src (r, c, w, w), any strides, in row-major order of (r, c):
    one pass instead of numpy's copy of a strided view then its fancy-indexed assignment."""
    nr, nc, h, w = src.shape
    k = 0
    for r in range(nr):
        for c in range(nc):
            q = idx[k]
            for i in range(h):
                for j in range(w):
                    dst[q, i, j] = src[r, c, i, j]
            k += 1


def window_sigma(job):
    """The (row, column) standard errors (px) of a set of windows' vectors by correlation statistics
    (piv.pair.uncertainty.window_uncertainty) from what :func:`_correlate_set` kept of them (``job``)."""
    from piv.pair.uncertainty import window_uncertainty

    args, kw, scale = job
    sig = window_uncertainty(*args, **kw)
    return sig[0] * scale, sig[1] * scale


def _correlate_set(ia, ib, a, b, mask, use_mask, lat, w, sel, rflat, cflat, where, mode, kk,
                   pu, pv, plat, method, debias, fft, binned=False, average=None, normalise=False,
                   mirror=False, solo=None, stats=None):
    """Correlate the windows ``sel`` (flat lattice indices, ascending) of one pass.

    ``where`` is ``(reg, r_start, c_start, da, db, good)`` from _region_buffers for the windows
    to be cut out of one region (deformed once), or None to resample each window on its own.
    ``binned``: without a predictor, correlate the region's 2 x 2 block means (windows w / 2).
    ``ia, ib`` are the images or their spline coefficients for resampling kind ``kk``; ``a, b``
    the images; ``mask`` the mask, or a 1 x 1 placeholder when ``use_mask`` is False.
    ``average``: 2 x 2 weights of the neighbours (``[|di|, |dj|]``) whose planes are summed
    with each window's for its sub-pixel peak (:func:`_average_planes`); its own plane still gives
    the peak heights and, returned last (else None), its peak offsets (ddr, ddc). Returns
    (pr, pc, energy, ddr, ddc, p1, p2) per window: the predictor applied at its centre, the
    windows' energy, the peak offset (image px) and the first and second peaks; then the FFT
    size used (px). ``stats``: a dict to receive ``"sigma"``, the (row, column) standard errors (px)
    of the windows' vectors by correlation statistics (piv.pair.uncertainty), or None; with
    ``stats["defer"]`` set it receives ``"later"``, what :func:`window_sigma` needs, instead."""
    n = sel.size
    pr = np.zeros(n)  # the predictor applied at each centre (zero without one)
    pc = np.zeros(n)
    rsel = rflat[sel]
    csel = cflat[sel]
    # where the windows come from: (region of a, region of b, good samples or None when
    # all are good), or None to resample each window on its own
    src = None
    scale = 1  # image pixels per correlated pixel
    if where is not None:
        reg, r_start, c_start, da, db, good = where
        if mode == PredictorMode.DEFORM:
            _lattice_at(pu, pv, plat.r0, plat.c0, plat.sr, plat.sc, rsel, csel, pr, pc)
        direct = _whole_pixel_region(reg, a.shape) if mode == PredictorMode.NONE else None
        if direct is not None:
            # no predictor and whole-pixel windows inside the image: cut them straight out
            i0, j0 = direct
            cut = (slice(i0, i0 + reg[2]), slice(j0, j0 + reg[3]))
            g = (~mask[cut]).astype(np.float32) if use_mask and mask[cut].any() else None
            src = (a[cut], b[cut], g)
            if binned and w % 4 == 0 and int(round(lat.sr)) % 2 == 0 and int(round(lat.sc)) % 2 == 0:
                # the first correlation only seeds the predictor: on 2 x 2 binned images it costs a
                # quarter of the FFTs, and the later passes (and iterations) refine at full resolution
                g2 = (None if g is None
                      else (_bin2(g) == 1.0).astype(np.float32))  # a block with a masked pixel is masked
                src = (_bin2(src[0]), _bin2(src[1]), g2)
                scale = 2
        elif mode != PredictorMode.OFFSET:
            # deform the region once, then cut the (overlapping) windows out of it
            if kk == Interp.BSPLINE and mode == PredictorMode.DEFORM and _is_whole(reg[0]) and _is_whole(reg[1]):
                _deform_dense3(ia, ib, mask, use_mask, reg[0], reg[1], reg[2], reg[3],
                               pu, pv, plat.r0, plat.c0, plat.sr, plat.sc, da, db, good)
            elif kk == Interp.BSPLINE5 and mode == PredictorMode.DEFORM and _is_whole(reg[0]) and _is_whole(reg[1]):
                _deform_dense5(ia, ib, mask, use_mask, reg[0], reg[1], reg[2], reg[3],
                               pu, pv, plat.r0, plat.c0, plat.sr, plat.sc, da, db, good)
            else:
                _deform_dense(ia, ib, mask, use_mask, reg[0], reg[1], reg[2], reg[3],
                              pu, pv, plat.r0, plat.c0, plat.sr, plat.sc, mode == PredictorMode.DEFORM, kk,
                              da, db, good)
            src = (da, db, None if good.min() > 0.0 else good)
    energy = np.empty(n)
    ddr = np.empty(n)
    ddc = np.empty(n)
    p1 = np.empty(n)
    p2 = np.empty(n)
    if scale == 2:  # the windows, their starts and steps in binned pixels
        w, r_start, c_start = w // 2, r_start // 2, c_start // 2
    # windows in batches that stay in cache through extraction, FFTs and peak search;
    # runs of clean windows over whole lattice rows go to the FFT as strided views of the region
    chunk = _batch_size(w)
    if src is None:
        batches = [(np.arange(s0, min(s0 + chunk, n)), None) for s0 in range(0, n, chunk)]
    else:
        clean = np.ones(n, dtype=np.bool_)
        if src[2] is not None:
            cnt = _bad_columns(src[2])
            _windows_clean(cnt, r_start, c_start, w, clean)
        batches = _batches(sel, lat.nx, clean, chunk)
        views = [np.lib.stride_tricks.sliding_window_view(x, (w, w)) for x in src[:2]]
        sr, sc = int(round(lat.sr)) // scale, int(round(lat.sc)) // scale
    kept = np.empty((n, w, w), dtype=np.float32) if average is not None or stats is not None else None
    kept_w = None if stats is None else (np.empty((n, w, w), dtype=np.float32), np.empty((n, w, w), dtype=np.float32))
    wa_buf = np.empty((min(n, chunk), w, w), dtype=np.float32)
    wb_buf = np.empty_like(wa_buf)
    for idx, view in batches:
        m = idx.size
        wa = wa_buf[:m]
        wb = wb_buf[:m]
        if src is None:  # idx is a range here: pr, pc are written through slices
            q = slice(idx[0], idx[-1] + 1)
            _sample_windows(ia, ib, mask, use_mask, rsel[q], csel[q], w, pu, pv, plat.r0,
                            plat.c0, plat.sr, plat.sc, mode, kk, wa, wb, pr[q], pc[q])
        elif view is not None:
            r, c = r_start[idx[0]], c_start[idx[0]]
            cut = (slice(r, r + (view[0] - 1) * sr + 1, sr), slice(c, c + (view[1] - 1) * sc + 1, sc))
            wa, wb = views[0][cut], views[1][cut]
        elif src[2] is None:
            _extract_windows_all_good(src[0], src[1], r_start[idx], c_start[idx], w, wa, wb)
        else:
            _extract_windows(src[0], src[1], src[2], cnt, r_start[idx], c_start[idx], w, wa, wb)
        dirty = gd = None
        if (normalise or mirror) and src is not None and src[2] is not None and view is None:
            dirty = np.flatnonzero(~clean[idx])
            if dirty.size:
                gv = np.lib.stride_tricks.sliding_window_view(src[2], (w, w))
                gd = np.ascontiguousarray(gv[r_start[idx[dirty]], c_start[idx[dirty]]])
                if mirror:
                    _mirror_masked(wa, wb, gd, dirty)
        e = np.empty(m)
        planes = correlate_windows(wa, wb, fft=fft, energy=e)
        if normalise and gd is not None:
            sub = planes[dirty]
            _overlap_normalise(sub, gd)
            planes[dirty] = sub
        out = np.empty((4, m))
        _find_peaks_kernel(planes, method, out[0], out[1], out[2], out[3], debias)
        energy[idx] = e
        ddr[idx], ddc[idx], p1[idx], p2[idx] = out
        if kept is not None:
            _put_windows(kept, idx, planes.reshape((1,) + planes.shape))
        if kept_w is not None:  # straight from the (strided) windows: a reshape would copy them first
            _put_windows(kept_w[0], idx, wa if wa.ndim == 4 else wa.reshape((1,) + wa.shape))
            _put_windows(kept_w[1], idx, wb if wb.ndim == 4 else wb.reshape((1,) + wb.shape))
    own = None
    summed = kept
    if average is not None and n:
        own = (ddr * scale, ddc * scale)
        summed = np.empty_like(kept)
        _average_planes(kept, np.ascontiguousarray(sel, dtype=np.int64), lat.nx, lat.ny,
                        np.asarray(average, dtype=np.float64),
                        np.zeros(n, dtype=np.bool_) if solo is None else np.ascontiguousarray(solo, dtype=np.bool_),
                        summed)
        out = np.empty((4, n))
        _find_peaks_kernel(summed, method, out[0], out[1], out[2], out[3], debias, False)  # offsets only
        ok = np.isfinite(out[0]) & np.isfinite(out[1])
        ddr[ok], ddc[ok] = out[0][ok], out[1][ok]
    if stats is not None:
        job = ((kept_w[0], kept_w[1], summed),
               {"sel": sel, "nx": lat.nx, "ny": lat.ny, "weights": average, "steps": (lat.sr / scale, lat.sc / scale),
                "method": method}, scale)
        if stats.get("defer"):
            stats["later"] = job
        else:
            stats["sigma"] = window_sigma(job)
    if scale != 1:
        ddr *= scale
        ddc *= scale
    return pr, pc, energy, ddr, ddc, p1, p2, w, own
