"""The predictor: the previous correlation's validated field, filtered, interpolated (bilinearly, or
on a finer lattice from a bicubic spline) at window centres and pixels of the next one, and the test
of which windows to correlate again when it changes.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from piv.pair.lattice import _Lattice


@njit(cache=True, inline="always")
def _clamp_index(g, n):
    """Lattice cell and weight for fractional index g; up to one cell of linear extrapolation
    beyond the edge nodes (so edge windows see the local gradient), clamped further out."""
    if n < 2:
        return 0, 0.0
    if g < -1.0:
        g = -1.0
    if g > n:
        g = float(n)
    k = int(np.floor(g))
    if k < 0:
        k = 0
    if k > n - 2:
        k = n - 2
    return k, g - k


@njit(cache=True, inline="always")
def _bilinear_grid(f, x, y):
    """Bilinear interpolation of a lattice field at fractional index (y, x)."""
    ny, nx = f.shape
    i, fy = _clamp_index(y, ny)
    j, fx = _clamp_index(x, nx)
    i1 = min(i + 1, ny - 1)
    j1 = min(j + 1, nx - 1)
    top = f[i, j] + fx * (f[i, j1] - f[i, j])
    bot = f[i1, j] + fx * (f[i1, j1] - f[i1, j])
    return top + fy * (bot - top)


@njit(cache=True)
def _lattice_weights(q0, n, p0, ps, np_):
    """Bilinear index and weight along one axis for positions q0 + i (px) on a lattice p0 + ps k."""
    idx = np.empty(n, dtype=np.int64)
    wt = np.empty(n)
    for i in range(n):
        k, f = _clamp_index((q0 + i - p0) / ps, np_)
        idx[i] = k
        wt[i] = f
    return idx, wt


@njit(cache=True)
def _row_half_predictor(pu, pv, y0, y1, wy, ix, fx, hr, hc):
    """Half the predictor (drow in hr, dcol in hc, px) along one region row: the lattice rows
    y0, y1 are blended once (weight wy), then each pixel interpolates between lattice columns
    ix[j], ix[j] + 1 (weight fx[j]). Bilinear, as per pixel, at a fraction of the work."""
    px = pu.shape[1]
    rv = np.empty(px)
    ru = np.empty(px)
    for x in range(px):
        rv[x] = pv[y0, x] + wy * (pv[y1, x] - pv[y0, x])
        ru[x] = pu[y0, x] + wy * (pu[y1, x] - pu[y0, x])
    for j in range(ix.shape[0]):
        x0 = ix[j]
        x1 = min(x0 + 1, px - 1)
        hr[j] = 0.5 * (rv[x0] + fx[j] * (rv[x1] - rv[x0]))
        hc[j] = 0.5 * (ru[x0] + fx[j] * (ru[x1] - ru[x0]))


@njit(cache=True)
def _lattice_at(pu, pv, pr0, pc0, psr, psc, rows, cols, out_r, out_c):
    """Predictor (drow, dcol) interpolated bilinearly at the given centres (px)."""
    for k in range(rows.shape[0]):
        gr = (rows[k] - pr0) / psr
        gc = (cols[k] - pc0) / psc
        out_r[k] = _bilinear_grid(pv, gc, gr)
        out_c[k] = _bilinear_grid(pu, gc, gr)


@njit(cache=True)
def _curved(dr, dc, threshold, out):
    """out[i, j]: the change (dr, dc) (NaN = no window) curves by more than threshold along a line of
    three nodes through (i, j), or, where an in-lattice neighbour is missing, differs from one."""
    ny, nx = dr.shape
    for i in range(ny):
        for j in range(nx):
            out[i, j] = False
            if np.isnan(dr[i, j]):
                continue
            curv = 0.0
            step = 0.0
            hole = False
            for q in range(4):
                di = (0, 1, 1, 1)[q]
                dj = (1, 0, 1, -1)[q]
                sr = 0.0  # sum of the two sides' differences from the centre: the second difference
                sc = 0.0
                ok = 0
                for a, b in ((i + di, j + dj), (i - di, j - dj)):
                    if 0 <= a < ny and 0 <= b < nx:
                        if np.isnan(dr[a, b]):
                            hole = True
                        else:
                            er = dr[a, b] - dr[i, j]
                            ec = dc[a, b] - dc[i, j]
                            step = max(step, np.hypot(er, ec))
                            sr += er
                            sc += ec
                            ok += 1
                if ok == 2:
                    curv = max(curv, np.hypot(sr, sc))
            out[i, j] = curv > threshold or (hole and step > threshold)


def _windows_to_refine(pu, pv, plat, lat, rows, cols, active, applied, threshold):
    """Which ``active`` windows (bool array) to correlate again, from the predictor's change since
    they were last correlated, at their centre and their 8 neighbours' (with 50 % overlap, on the
    window's edge). A change that is uniform or linear across a window does not move the
    correlation's answer at its centre (the peak measures the mean shift over the window), so the
    test is on its curvature: the second difference along a line of three windows above
    ``threshold`` px. Where a neighbour is missing (beside the mask) the curvature is unknown and
    the largest difference from a neighbour is used instead; off the lattice's edge there is only
    the curvature along the edge."""
    r = np.empty(active.size)
    c = np.empty(active.size)
    _lattice_at(pu, pv, plat.r0, plat.c0, plat.sr, plat.sc, rows, cols, r, c)
    dr = np.full(lat.ny * lat.nx, np.nan)
    dc = np.full(lat.ny * lat.nx, np.nan)
    dr[active] = r - applied[0]
    dc[active] = c - applied[1]
    out = np.empty((lat.ny, lat.nx), dtype=np.bool_)
    _curved(dr.reshape(lat.ny, lat.nx), dc.reshape(lat.ny, lat.nx), float(threshold), out)
    return out.ravel()[active]


def _box_filter_complete(du, dv, good):
    """3x3 mean of the predictor at the nodes whose eight neighbours are all measured (``good``);
    the others (edges, next to the mask or a rejected vector) keep their value.

    Fed back unfiltered, the predictor's noise at the grid's shortest wavelengths grows with every
    deformation (Schrijer & Scarano 2008, Exp. Fluids 45). The symmetric 3x3 mean keeps linear
    fields, and has no second-order bias on a harmonic one (potential flow round the intruder);
    one-sided neighbourhoods, where a mean would pull the steep flow at the intruder's edge, are left
    alone."""
    ny, nx = du.shape
    if ny < 3 or nx < 3:
        return du, dv
    g = good & np.isfinite(du) & np.isfinite(dv)
    gu = np.where(g, du, 0.0)
    gv = np.where(g, dv, 0.0)
    full = np.ones((ny - 2, nx - 2), dtype=bool)
    su = np.zeros((ny - 2, nx - 2))
    sv = np.zeros((ny - 2, nx - 2))
    for i in range(3):
        for j in range(3):
            full &= g[i:i + ny - 2, j:j + nx - 2]
            su += gu[i:i + ny - 2, j:j + nx - 2]
            sv += gv[i:i + ny - 2, j:j + nx - 2]
    du = du.copy()
    dv = dv.copy()
    inner = (slice(1, ny - 1), slice(1, nx - 1))
    du[inner] = np.where(full, su / 9.0, du[inner])
    dv[inner] = np.where(full, sv / 9.0, dv[inner])
    return du, dv


PREDICTOR_REFINE = 4  # predictor lattice subdivisions: bilinear error h^2 u''/8 falls 16 x


def _refined_predictor(fu, fv, lat):
    """The predictor on a lattice PREDICTOR_REFINE times finer, from the bicubic interpolating
    spline of the coarse one (same first and last nodes), for ``predictor_field="bicubic"``.
    The deformation interpolates the predictor bilinearly; on the coarse lattice (16 px in the
    32 px pass) that costs h^2 u''/8 in curved flow, which the final pass does not all win back."""
    if lat.ny < 4 or lat.nx < 4:
        return fu, fv, lat
    from scipy.interpolate import RectBivariateSpline

    k = PREDICTOR_REFINE
    y = np.arange(lat.ny, dtype=float)
    x = np.arange(lat.nx, dtype=float)
    yf = np.arange((lat.ny - 1) * k + 1) / k
    xf = np.arange((lat.nx - 1) * k + 1) / k
    fine = [RectBivariateSpline(y, x, f, kx=3, ky=3, s=0)(yf, xf) for f in (fu, fv)]
    return fine[0], fine[1], _Lattice(lat.r0, lat.c0, lat.sr / k, lat.sc / k, yf.size, xf.size)
