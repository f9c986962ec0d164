"""Sub-pixel disk centres from all the light at a disk's edge: a least-squares fit of the edge's image model.

The edge-ring fit of :mod:`piv.grains.detect` finds each ray's steepest step on a frame capped at the disk
bodies' floor; where a bright fringe meets the rim the step is shaped differently (the blurred rim dip is
filled, the cap flattens the inside), and its peak moves by a few tenths of a px.  Those shifts do not
average out over a disk (the fringes sit at its contacts), so they, not the noise, set that fit's centre
error (0.11-0.25 px rms on noise-free renders against 0.13-0.30 px at 2 % noise).

Here the frame's own intensities are modelled near the edge (docs/physics.md §7, "Grain tracking"; the
image formation of docs/physics.md §8).  In the plane, before the camera's blur, a pixel whose centre lies
``u`` px outside the edge (negative inside) shows

    B (1 - cov(u) - cov(v)) + a rho(u) cov(u) + a' rho(v) cov(v),

``cov`` the pixel's area on the disk (a 1 px ramp), ``rho`` the dark rim (depth ``rim_depth`` at the edge,
back to 1 over ``rim_width`` px), ``B`` the gap's level, ``a`` the disk's light just inside its rim
(the fringe pattern, unknown: free in every sector of ``arc`` px of rim), ``v`` the distance to the
nearest neighbour's edge and ``a'`` that neighbour's light in the sector (a disk touching another has no
gap behind its edge). The camera's blur (a Gaussian of ``blur`` px) is applied to those profiles in ``u``
(tabulated once). One Gauss-Newton fit per disk over the pixels within ``band`` px of its edge: ``B``, the
radius and the centre shared, the sectors' light eliminated (Schur complement); the first iteration fits the
light with the geometry held; every sector is weighted by ``min(1, median / its residual variance)`` (a sector
whose fringes the model cannot follow weighs little). The disks are fitted in turn, each seeing its neighbours
where their own fits put them, over ``passes`` sweeps. Each disk's band is gathered once per fit, its pixels in
runs by sector with the neighbour's edge profiles beside them (fixed while the disk is fitted), so that the
iterations sum in registers.

Measured (``benchmarks/grains_detect.py``): on the body channel of the PeGS look (``PEGS_RGB[0]``) at 2 %
noise, 8 bit, the centre error halves (0.17 / 0.11 / 0.08 -> 0.08 / 0.05 / 0.04 px at 12 / 20 / 30 px mean
diameter); on dark-field renders, whose disk bodies stand 0.04 of full scale above the gaps and whose
light at the rim is nearly all fringe, it is no better than the edge-ring fit (a radial slope of the
light in each sector as well was worse at 2 % noise: the free slope trades against the edge).
"""

from __future__ import annotations

import numpy as np
from numba import njit
from scipy.spatial import cKDTree

__all__ = ["fit_edges", "edge_tables"]

_STEP = 1.0 / 32.0        # px: the tables' spacing in u
_UMAX = 8.0               # px: the tables' reach either side of the edge
_TABLES: dict = {}


def edge_tables(blur: float, rim_depth: float, rim_width: float) -> np.ndarray:
    """The blurred edge profiles of the model, rows ``C, Ka`` and their u-derivatives, on ``u = -_UMAX .. _UMAX``
    step ``_STEP`` (px): ``C = G * cov``, ``Ka = G * (rho cov)``."""
    key = (round(float(blur), 4), round(float(rim_depth), 4), round(float(rim_width), 4))
    if key not in _TABLES:
        fine = 8
        h = _STEP / fine
        pad = 4.0 * max(blur, 0.1) + 1.0
        uf = np.arange(-_UMAX - pad, _UMAX + pad + 0.5 * h, h)
        cov = np.clip(0.5 - uf, 0.0, 1.0)
        tt = np.maximum(-uf / rim_width, 0.0)
        rho = np.where(tt < 1.0, 1.0 - rim_depth * (1.0 - tt) ** 2, 1.0)
        prof = [cov, rho * cov]
        if blur > 0:
            k = np.arange(-np.ceil(4 * blur / h), np.ceil(4 * blur / h) + 1) * h
            g = np.exp(-0.5 * (k / blur) ** 2)
            g /= g.sum()
            prof = [np.convolve(p, g, mode="same") for p in prof]
        u = np.arange(-_UMAX, _UMAX + 0.5 * _STEP, _STEP)
        rows = [np.interp(u, uf, p) for p in prof]
        rows += [np.gradient(p, _STEP) for p in rows]
        _TABLES[key] = np.ascontiguousarray(np.array(rows))
    return _TABLES[key]


@njit(cache=True, fastmath=True, inline="always")
def _look(tab, row, u):
    x = (u + _UMAX) * (1.0 / _STEP)
    i = int(x)
    if i < 0:
        return tab[row, 0]
    if i >= tab.shape[1] - 1:
        return tab[row, tab.shape[1] - 1]
    f = x - i
    return tab[row, i] * (1.0 - f) + tab[row, i + 1] * f


@njit(cache=True, fastmath=True, inline="always")
def _turn(dx, dz):
    """The angle of (dx, dz) in turns, 0..1, to within 2e-3 (a polynomial arctangent: the sector index only)."""
    ax = abs(dx)
    az = abs(dz)
    mx = max(ax, az)
    if mx == 0.0:
        return 0.0
    t = min(ax, az) / mx
    t2 = t * t
    a = t * (0.1591549 + t2 * (-0.0528301 + t2 * (0.0277226 - 0.0106815 * t2)))    # atan(t) / 2 pi
    if az > ax:
        a = 0.25 - a
    if dx < 0.0:
        a = 0.5 - a
    if dz < 0.0:
        a = 1.0 - a
    return a


@njit(cache=True, inline="always")
def _solve_spd(a, g, n, out):
    """Solve the n x n symmetric positive system ``a x = g`` by Cholesky (in place in ``a``); False if not
    positive.  ``a`` holds the lower triangle on return; ``out`` the solution."""
    for j in range(n):
        s = a[j, j]
        for k in range(j):
            s -= a[j, k] * a[j, k]
        if not s > 0.0:
            return False
        a[j, j] = np.sqrt(s)
        for i in range(j + 1, n):
            s = a[i, j]
            for k in range(j):
                s -= a[i, k] * a[j, k]
            a[i, j] = s / a[j, j]
    for i in range(n):
        s = g[i]
        for k in range(i):
            s -= a[i, k] * out[k]
        out[i] = s / a[i, i]
    for i in range(n - 1, -1, -1):
        s = out[i]
        for k in range(i + 1, n):
            s -= a[k, i] * out[k]
        out[i] = s / a[i, i]
    return True


@njit(cache=True, fastmath=True)
def _gather(img, blocked, k, c, r, r_in, r_out, m, cols, rows, radii, nb_start, nb_idx, tab, nb_cut, pix, tmp,
            head, near):
    """The pixels of the annulus ``r_in .. r_out`` (px) about ``(c, r)`` that disk ``k``'s fit may use (not blocked,
    not deeper than ``nb_cut`` inside a neighbour), in ``pix`` rows ``col, row, intensity, C(v), Ka(v)`` (the
    nearest neighbour's blurred edge profiles, fixed while this disk is fitted), ordered by the ``m`` sectors
    about ``(c, r)`` (so the fit sums a sector's pixels in a run).  Returns their number."""
    nr, nc = img.shape
    n = 0
    i0 = max(int(np.ceil(r - r_out)), 0)
    i1 = min(int(np.floor(r + r_out)), nr - 1)
    for i in range(i0, i1 + 1):
        dz = i - r
        h_out = np.sqrt(max(r_out * r_out - dz * dz, 0.0))
        h_in = np.sqrt(max(r_in * r_in - dz * dz, 0.0))
        ja = max(int(np.ceil(c - h_out)), 0)
        jb = min(int(np.floor(c + h_out)), nc - 1)
        jc = int(np.ceil(c - h_in)) if h_in > 0 else jb + 1       # columns jc..jd are inside the band
        jd = int(np.floor(c + h_in)) if h_in > 0 else jb
        nn = 0                                   # the neighbours whose reach (radius + 4 px) this row crosses
        for e in range(nb_start[k], nb_start[k + 1]):
            o = nb_idx[e]
            if abs(i - rows[o]) < radii[o] + 4.0:
                near[nn] = o
                nn += 1
        for j in range(ja, jb + 1):
            if jc < j < jd or blocked[i, j]:
                continue
            v = 1e9                              # the nearest neighbour's edge (px outside it; negative inside)
            for e in range(nn):
                o = near[e]
                q2 = (j - cols[o]) ** 2 + (i - rows[o]) ** 2
                if q2 < (radii[o] + 4.0) ** 2:          # farther, the neighbour's edge is out of the blur
                    v = min(v, np.sqrt(q2) - radii[o])
            if v < nb_cut:
                continue
            tmp[n, 0] = j
            tmp[n, 1] = i
            tmp[n, 2] = img[i, j]
            tmp[n, 3] = 0.0
            tmp[n, 4] = 0.0
            if v < _UMAX:
                tmp[n, 3] = _look(tab, 0, v)
                tmp[n, 4] = _look(tab, 1, v)
            tmp[n, 5] = min(int(_turn(j - c, i - r) * m), m - 1)
            n += 1
    # counting sort by sector
    head[:m + 1] = 0
    for q in range(n):
        head[int(tmp[q, 5]) + 1] += 1
    for s in range(m):
        head[s + 1] += head[s]
    for q in range(n):
        s = int(tmp[q, 5])
        for e in range(5):
            pix[head[s], e] = tmp[q, e]
        head[s] += 1
    return n


@njit(cache=True, fastmath=True)
def _fit(img, blocked, cols, rows, radii, nb_start, nb_idx, tab, arc, band_in, band_out, n_iter, nb_cut, tol, out):
    """The fit of every disk in turn (module docstring); ``out[k] = col, row, radius, support,
    sigma_col, sigma_row``.  Iterations stop early once a Gauss-Newton step moves the edge less than ``tol`` px.

    Gauss-Newton on ``B, R, col, row`` with each sector's ``a, a'`` eliminated (Schur complement): every pixel
    of the band adds to its sector's 2 x 2 block ``hss``, the coupling ``hsg`` and the 4 x 4 ``hgg``.  The band's
    pixels are gathered once per disk, ``slack`` px wider, and again only if the fit moves farther; the sums run
    in registers along each sector's run of pixels."""
    nd = cols.size
    mmax = 12
    rmax = 0.0
    for k in range(nd):
        mmax = max(mmax, int(2.0 * np.pi * (radii[k] + 3.0) / arc) + 1)
        rmax = max(rmax, radii[k])
    slack = 0.5
    # room for the band's pixels of the largest disk, grown by 3 px (beyond, its fit fails)
    ro = rmax + 3.0 + band_out + slack + 1.0
    ri = max(rmax + 3.0 - band_in - slack - 1.0, 0.0)
    npx = int(np.pi * (ro * ro - ri * ri) + 8.0 * ro) + 64
    pix = np.empty((npx, 5))
    tmp = np.empty((npx, 6))
    head = np.zeros(mmax + 1, np.int64)
    most = 1
    for k in range(nd):
        most = max(most, nb_start[k + 1] - nb_start[k])
    near = np.empty(most, np.int64)
    sp = np.zeros((mmax, 2))             # a, a'
    hss = np.zeros((mmax, 3))            # the 2 x 2 blocks: 00, 01, 11
    hsg = np.zeros((mmax, 2, 4))
    rs = np.zeros((mmax, 2))
    ssr = np.zeros(mmax)
    cnt = np.zeros(mmax, np.int64)
    wsec = np.ones(mmax)
    buf = np.zeros(mmax)
    hgg = np.zeros((4, 4))
    rg = np.zeros(4)
    rg2 = np.zeros(4)
    x4 = np.zeros(4)
    y = np.zeros(4)
    for k in range(nd):
        c = cols[k]
        r = rows[k]
        rad = radii[k]
        m = max(12, int(2.0 * np.pi * rad / arc))
        bb = 0.0
        s2_noise = 0.0
        out[k, 4] = 0.0
        out[k, 5] = 0.0
        for s in range(m):
            wsec[s] = 1.0
            sp[s, 0] = 0.0
            sp[s, 1] = 0.0
        n_used = 0
        npix = -1
        gc = gr = grad = 0.0
        for it in range(n_iter):
            ssr[:m] = 0.0
            cnt[:m] = 0
            rs[:m] = 0.0
            hss[:m] = 0.0
            hsg[:m] = 0.0
            if npix < 0 or np.sqrt((c - gc) ** 2 + (r - gr) ** 2) + abs(rad - grad) > slack:
                gc, gr, grad = c, r, rad
                npix = _gather(img, blocked, k, c, r, max(rad - band_in - slack, 0.0), rad + band_out + slack, m,
                               cols, rows, radii, nb_start, nb_idx, tab, nb_cut, pix, tmp, head, near)
            geo = it > 0                         # the first iteration fits the light, the geometry held
            h00 = h01 = h02 = h03 = h11 = h12 = h13 = h22 = h23 = h33 = 0.0
            r0 = r1 = r2 = r3 = 0.0
            cur = -1
            e_ss = e_rs0 = e_rs1 = e_h0 = e_h1 = e_h2 = 0.0
            e_g00 = e_g01 = e_g02 = e_g03 = e_g10 = e_g11 = e_g12 = e_g13 = 0.0
            e_n = 0
            a0 = a1 = w = 0.0
            for q in range(npix + 1):
                s = -1
                if q < npix:
                    dx = pix[q, 0] - c
                    dz = pix[q, 1] - r
                    d = np.sqrt(dx * dx + dz * dz)
                    u = d - rad
                    if u < -band_in or u > band_out or d < 1e-6:
                        continue
                    s = min(int(_turn(dx, dz) * m), m - 1)
                if s != cur:
                    if cur >= 0:                 # the run of sector ``cur`` ends: its sums out of the registers
                        ssr[cur] += e_ss
                        cnt[cur] += e_n
                        rs[cur, 0] += e_rs0
                        rs[cur, 1] += e_rs1
                        hss[cur, 0] += e_h0
                        hss[cur, 1] += e_h1
                        hss[cur, 2] += e_h2
                        hsg[cur, 0, 0] += e_g00
                        hsg[cur, 0, 1] += e_g01
                        hsg[cur, 0, 2] += e_g02
                        hsg[cur, 0, 3] += e_g03
                        hsg[cur, 1, 0] += e_g10
                        hsg[cur, 1, 1] += e_g11
                        hsg[cur, 1, 2] += e_g12
                        hsg[cur, 1, 3] += e_g13
                    if s < 0:
                        break
                    cur = s
                    e_ss = e_rs0 = e_rs1 = e_h0 = e_h1 = e_h2 = 0.0
                    e_g00 = e_g01 = e_g02 = e_g03 = e_g10 = e_g11 = e_g12 = e_g13 = 0.0
                    e_n = 0
                    a0 = sp[s, 0]
                    a1 = sp[s, 1]
                    w = wsec[s]
                cu = _look(tab, 0, u)
                ka = _look(tab, 1, u)
                cv = pix[q, 3]
                kv = pix[q, 4]
                gap = 1.0 - cu - cv
                res = pix[q, 2] - (bb * gap + a0 * ka + a1 * kv)
                g1 = 0.0
                g2 = 0.0
                g3 = 0.0
                if geo:
                    du = -bb * _look(tab, 2, u) + a0 * _look(tab, 3, u)      # d model / d u; u = |p - c| - R
                    g1 = -du
                    g2 = -du * dx / d
                    g3 = -du * dz / d
                wka = w * ka
                wkv = w * kv
                e_ss += res * res
                e_n += 1
                e_rs0 += wka * res
                e_rs1 += wkv * res
                e_h0 += wka * ka
                e_h1 += wka * kv
                e_h2 += wkv * kv
                e_g00 += wka * gap
                e_g01 += wka * g1
                e_g02 += wka * g2
                e_g03 += wka * g3
                e_g10 += wkv * gap
                e_g11 += wkv * g1
                e_g12 += wkv * g2
                e_g13 += wkv * g3
                wg = w * gap
                w1 = w * g1
                w2 = w * g2
                r0 += wg * res
                r1 += w1 * res
                r2 += w2 * res
                r3 += w * g3 * res
                h00 += wg * gap
                h01 += wg * g1
                h02 += wg * g2
                h03 += wg * g3
                h11 += w1 * g1
                h12 += w1 * g2
                h13 += w1 * g3
                h22 += w2 * g2
                h23 += w2 * g3
                h33 += w * g3 * g3
            hgg[0, 0] = h00
            hgg[0, 1] = h01
            hgg[0, 2] = h02
            hgg[0, 3] = h03
            hgg[1, 1] = h11
            hgg[1, 2] = h12
            hgg[1, 3] = h13
            hgg[2, 2] = h22
            hgg[2, 3] = h23
            hgg[3, 3] = h33
            rg[0] = r0
            rg[1] = r1
            rg[2] = r2
            rg[3] = r3
            for p in range(4):
                for q in range(p):
                    hgg[p, q] = hgg[q, p]
            # eliminate the sectors: S = Hgg - sum Hgs Hss^-1 Hsg, r' = rg - sum Hgs Hss^-1 rs
            for s in range(m):
                if cnt[s] == 0:
                    continue
                ridge = 1e-6 * (hss[s, 0] + hss[s, 2]) + 1e-12
                h00 = hss[s, 0] + ridge
                h01 = hss[s, 1]
                h11 = hss[s, 2] + ridge
                det = h00 * h11 - h01 * h01
                if not det > 0.0:
                    cnt[s] = 0
                    continue
                i00 = h11 / det
                i01 = -h01 / det
                i11 = h00 / det
                hss[s, 0] = i00                  # now the inverse
                hss[s, 1] = i01
                hss[s, 2] = i11
                for p in range(4):
                    t0 = hsg[s, 0, p] * i00 + hsg[s, 1, p] * i01
                    t1 = hsg[s, 0, p] * i01 + hsg[s, 1, p] * i11
                    for q in range(4):
                        hgg[p, q] -= t0 * hsg[s, 0, q] + t1 * hsg[s, 1, q]
                    rg[p] -= t0 * rs[s, 0] + t1 * rs[s, 1]
            if it == 0:
                for p in range(1, 4):
                    for q in range(4):
                        hgg[p, q] = 0.0
                        hgg[q, p] = 0.0
                    hgg[p, p] = 1.0
                    rg[p] = 0.0
            trg = hgg[0, 0] + hgg[1, 1] + hgg[2, 2] + hgg[3, 3]
            for p in range(4):
                hgg[p, p] += 1e-9 * trg + 1e-12
                rg2[p] = rg[p]
            if not _solve_spd(hgg, rg2, 4, x4):
                n_used = 0
                break
            # (S^-1)_pp = |L^-1 e_p|^2 for the centre's two coordinates (units of the noise variance)
            for p in (2, 3):
                y[:] = 0.0
                for i2 in range(p, 4):
                    t = 1.0 if i2 == p else 0.0
                    for e in range(p, i2):
                        t -= hgg[i2, e] * y[e]
                    y[i2] = t / hgg[i2, i2]
                out[k, 2 + p] = (y * y).sum()
            step = max(abs(x4[1]), abs(x4[2]), abs(x4[3]))
            if step > 1.0:                      # a damped step: the model is linearised about the last fit
                for p in range(1, 4):
                    x4[p] /= step
            bb += x4[0]
            rad += x4[1]
            c += x4[2]
            r += x4[3]
            for s in range(m):
                if cnt[s] == 0:
                    continue
                b0 = rs[s, 0]
                b1 = rs[s, 1]
                for e in range(4):
                    b0 -= hsg[s, 0, e] * x4[e]
                    b1 -= hsg[s, 1, e] * x4[e]
                sp[s, 0] += hss[s, 0] * b0 + hss[s, 1] * b1
                sp[s, 1] += hss[s, 1] * b0 + hss[s, 2] * b1
            # sector weights: a sector fitting worse than the median (fringes the model cannot follow, a
            # neighbour's overlap) weighs less, in proportion
            p = 0
            for s in range(m):
                if cnt[s] >= 6:
                    buf[p] = ssr[s] / (cnt[s] - 2)
                    p += 1
            if p < 8:
                n_used = 0
                break
            med = np.median(buf[:p])
            n_used = 0
            if it > 0:
                s2_noise = med
            for s in range(m):
                if cnt[s] >= 6:
                    wsec[s] = min(1.0, med / max(ssr[s] / (cnt[s] - 2), 1e-30))
                    n_used += wsec[s] > 0.25
                else:
                    wsec[s] = 0.0
            if abs(rad - radii[k]) > 3.0 or abs(c - cols[k]) > 3.0 or abs(r - rows[k]) > 3.0:
                n_used = 0
                break
            if it > 0 and step < tol:
                break
        out[k, 0] = c
        out[k, 1] = r
        out[k, 2] = rad
        out[k, 3] = n_used / m
        # the centre's standard uncertainty: the noise variance the sectors' residuals say, through S^-1
        out[k, 4] = np.sqrt(out[k, 4] * s2_noise) if n_used > 0 else np.nan
        out[k, 5] = np.sqrt(out[k, 5] * s2_noise) if n_used > 0 else np.nan
        if n_used > 0:               # the neighbours of the disks fitted after this one see it where it is
            cols[k] = c
            rows[k] = r
            radii[k] = rad


def fit_edges(image, cols, rows, radii, *, blocked=None, blur: float = 0.75, rim_depth: float = 0.35,
              rim_width: float = 1.2, arc: float = 3.0, band: float = 2.5, iterations: int = 3, nb_cut: float = -2.5,
              passes: int = 2, tol: float = 0.0, uncertainty: bool = False):
    """Centres and radii of disks by the edge-model fit (module docstring), from first estimates.

    Parameters
    ----------
    image : 2D array
        The frame (its units; not capped).
    cols, rows, radii : arrays (n,)
        First estimates of the centres and edge radii (px), within about a px; each disk's neighbours are
        the other disks of this list.
    blocked : 2D bool array, optional
        Pixels left out (mask, intruder).
    blur : float
        Gaussian blur of the edge (px): the optics' PSF with the pixel's own extent (sqrt(0.7^2 + 1/12) for the
        renders' 0.7 px PSF).
    rim_depth, rim_width : float
        The dark rim at a disk's edge: fractional darkening at the edge (1) and its width (px).
    arc : float
        Sector length along the rim (px): each sector has its own light and gap level.
    band : float
        Pixels within this distance of the edge (px) enter the fit.
    iterations : int
        Gauss-Newton iterations (the first fits the light only) ...
    tol : float
        ... fewer once a step moves the centre and the radius less than ``tol`` px (0: all of them).  From a good
        start (a followed disk's prediction) one step often gets there.
    nb_cut : float
        Pixels deeper than this inside a neighbour (px, negative) are left out.
    passes : int
        Sweeps over the disks (each fit sees its neighbours' latest fits).
    uncertainty : bool
        Also return each centre's standard uncertainty (px; col and row): the noise variance estimated from
        the sectors' residuals (their median) through the inverse of the fit's normal matrix, the sectors'
        light eliminated -- the model's own Cramer-Rao bound at the frame's noise.

    Returns
    -------
    (col, row, radius, support) arrays (px, px, px, 1): support is the fraction of sectors kept; with
    ``uncertainty``, a fifth: (n, 2) standard uncertainties of col and row (px, NaN where the fit failed).
    """
    img = np.asarray(image)
    if img.dtype not in (np.uint8, np.uint16, np.float32):    # those are read as they are: no float copy of the frame
        img = img.astype(np.float64)
    img = np.ascontiguousarray(img)
    rows = np.ascontiguousarray(rows, np.float64)
    radii = np.ascontiguousarray(radii, np.float64)
    n = cols.size
    out = np.zeros((n, 6))
    if n == 0:
        return (out[:, 0], out[:, 1], out[:, 2], out[:, 3]) + ((out[:, 4:],) if uncertainty else ())
    if blocked is None:
        blocked = np.zeros(img.shape, np.bool_)
    pairs = cKDTree(np.column_stack([cols, rows])).query_pairs(2.0 * radii.max() + band + 2.0, output_type="ndarray")
    if pairs.size:
        d = np.hypot(cols[pairs[:, 0]] - cols[pairs[:, 1]], rows[pairs[:, 0]] - rows[pairs[:, 1]])
        pairs = pairs[d < radii[pairs[:, 0]] + radii[pairs[:, 1]] + band + 2.0]
        both = np.concatenate([pairs, pairs[:, ::-1]])
        both = both[np.lexsort((both[:, 1], both[:, 0]))]
        start = np.searchsorted(both[:, 0], np.arange(n + 1)).astype(np.int64)
        idx = np.ascontiguousarray(both[:, 1], np.int64)
    else:
        start, idx = np.zeros(n + 1, np.int64), np.zeros(0, np.int64)
    cols, rows, radii = cols.copy(), rows.copy(), radii.copy()
    for _ in range(passes):
        _fit(img, np.ascontiguousarray(blocked, np.bool_), cols, rows, radii, start, idx,
             edge_tables(blur, rim_depth, rim_width), float(arc), float(band), float(band), int(iterations),
             float(nb_cut), float(tol), out)
    return (out[:, 0], out[:, 1], out[:, 2], out[:, 3]) + ((out[:, 4:].copy(),) if uncertainty else ())
