"""The DEM engine: state, Verlet neighbour lists over a cell grid, and the numba time stepper.

Integration is velocity Verlet (kick, drift, forces from the new positions and the half-step
velocities, kick).  Grains and fixed wall particles live in one set of arrays that is
re-sorted by cell at every neighbour-list rebuild (memory locality); the intruder, tens of grain
diameters across, is kept out of the cell grid and has its own list of nearby grains.
Grain–grain forces use a half list: each thread owns a contiguous block of rows and
accumulates into its own force buffer, the buffers are summed in the kick, so there are no
races.  Tangential history is stored per list entry and carried over at every rebuild.

Contact-ending rule: ``ending = "force"`` (default) floors the normal force at zero, so a
contact ends in effect when its normal force reaches zero (realised e = 0.54 for e_n = 0.5);
``"overlap"`` lets the damped force turn attractive until the overlap is zero (e = 0.49).
A contact's start and end between two steps get the impulse of the force's ramp (and dashpot jump)
from dem.contact.edge_force, with no history: sampled as is, those kinks cost ~2e-4 of the energy
over 1e5 steps and up to 1 % in restitution, depending on where between steps the contact began.
"""

from __future__ import annotations

import logging
import math

import numba
import numpy as np
from numba import njit, prange

from dem.contact import KIND_INTRUDER, hertz_factor, normal_linear, tangential

# numba's cache keys on this file's text alone: edit this line when a dem.contact kernel changes
# (last: dem.contact.edge_force)

log = logging.getLogger(__name__)

# Threading layer: numba's default (OpenMP where present).  On a free 2-core machine OpenMP
# gives 1.9x on two threads and workqueue 0.94x (benchmarks/dem_speed.py, load < 1); but
# OpenMP threads spin at the three barriers of every step, so on a machine shared with other
# busy jobs two threads ran up to 10x slower than one: there, set NUMBA_THREADING_LAYER=workqueue
# or NUMBA_NUM_THREADS=1.  The user's environment always wins.

# status codes returned by the stepper
OK, REBUILD, REBUILD_INTRUDER, OVERLAP, NONFINITE = 0, 1, 2, 3, 4

# indices into the parameter vector ``prm``
(P_DT, P_K, P_KT, P_GTR, P_FLOOR, P_GX, P_GZ, P_VACC, P_VOMEGA, P_DRAG, P_INVD, P_HALFSKIN2,
 P_OVLMAX, P_IHALFSKIN, NPRM) = range(15)
# intruder state vectors: q = (x, z, angle), u = (v_x, v_z, omega), ip = (R, 1/m, 1/I, tail, R_bound, active)
I_R, I_MINV, I_IINV, I_TAIL, I_RB, I_ACTIVE = range(6)


PARALLEL_MIN = 4000  # particles: below this the serial stepper is faster (unless threads is given)


class BlowUpError(RuntimeError):
    """The integration went unstable; the message names the time, the particle and the cause."""


# ---------------------------------------------------------------------------------- rebuild
@njit(cache=True)
def _cell_sort(pos, cell, ncx, ncz, x0, z0):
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
def _half_list(pos, rad, minv, start, ncx, ncz, cell, x0, z0, skin):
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
def _remap_history(perm, start, nbr, old_start, old_nbr, old_s):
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
def _intruder_list(pos, rad, minv, q, rbound, skin, perm, old_nbr, old_s, nold_slots):
    """Grains within rbound + r + 2 skin of the intruder centre, with their history carried over."""
    n = pos.shape[0]
    lookup = np.full(nold_slots, -1, np.int64)
    for m in range(old_nbr.size):
        lookup[old_nbr[m]] = m
    out = np.empty(n, np.int64)
    k = 0
    for i in range(n):
        if minv[i] == 0.0:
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


# ---------------------------------------------------------------------------------- stepper
@njit(cache=True, inline="always")
def _geometry_disk(px, pz, q, ip):
    """Normal (from the intruder to the point), signed distance of the point to the disk's
    surface (m) and the surface point relative to the intruder centre (m)."""
    ex = px - q[0]
    ez = pz - q[1]
    R = ip[I_R]
    r = math.sqrt(ex * ex + ez * ez)
    nx, nz = ex / r, ez / r
    return nx, nz, r - R, R * nx, R * nz


@njit(cache=True, inline="always")
def _geometry_ogive(px, pz, q, ip):
    """As :func:`_geometry_disk` for the ogive: a nose disk of radius R and a rectangular tail
    of width 2R and length L behind it (towards -z in the body frame)."""
    ex = px - q[0]
    ez = pz - q[1]
    R = ip[I_R]
    c, s = math.cos(q[2]), math.sin(q[2])
    bx = c * ex + s * ez  # body frame: tail towards -z
    bz = -s * ex + c * ez
    if bz < 0.0:
        L = ip[I_TAIL]
        qx = min(max(bx, -R), R)
        qz = min(max(bz, -L), 0.0)
        dxb, dzb = bx - qx, bz - qz
        dist = math.sqrt(dxb * dxb + dzb * dzb)
        if dist > 0.0:
            nbx, nbz = dxb / dist, dzb / dist
        else:  # inside the tail: leave through the nearest face
            dl, dr, dt = bx + R, R - bx, bz + L
            if dl <= dr and dl <= dt:
                nbx, nbz, dist, qx = -1.0, 0.0, -dl, -R
            elif dr <= dt:
                nbx, nbz, dist, qx = 1.0, 0.0, -dr, R
            else:
                nbx, nbz, dist, qz = 0.0, -1.0, -dt, -L
        nx = c * nbx - s * nbz
        nz = s * nbx + c * nbz
        return nx, nz, dist, c * qx - s * qz, s * qx + c * qz
    r = math.sqrt(ex * ex + ez * ez)
    nx, nz = ex / r, ez / r
    return nx, nz, r - R, R * nx, R * nz


_STEPPERS = {}


def make_stepper(*, hertz: bool, friction: bool, ogive: bool, parallel: bool = True):
    """Compose the contact laws into one compiled stepper (cached per combination).

    ``hertz`` multiplies the linear law by the Hertz factor, ``friction`` adds the tangential
    spring, its history and the rotations, ``ogive`` gives the intruder its rectangular tail.
    The flags are compile-time constants: code for what the scene does not use is not compiled.
    ``parallel=False`` compiles a serial stepper: small systems (tests, a few hundred grains) lose
    more to waking threads every step than they gain, above all on a busy machine.
    """
    key = (bool(hertz), bool(friction), bool(ogive), bool(parallel))
    if key in _STEPPERS:
        return _STEPPERS[key]
    HERTZ, FRICTION, OGIVE, PARALLEL = key

    @njit(cache=True, parallel=PARALLEL, error_model="numpy")
    def advance(pos, vel, w, ang, rad, minv, iinv, kind, frc, trq, fmag, pos0,
                start, nbr, hist, bounds, buf,
                q, u, ip, ifrc, q0, inbr, ihist,
                prm, gn_tab, mu_tab, t0, nsteps, mode, record):
        n = pos.shape[0]
        nch = bounds.size - 1
        if PARALLEL:  # (keeps PARALLEL in the closure, so the two variants cache apart)
            nch = bounds.size - 1
        dt = prm[P_DT]
        k = prm[P_K]
        kt = prm[P_KT] * k
        gtr = prm[P_GTR]
        floor = prm[P_FLOOR]
        inv_d = prm[P_INVD]
        ovl_max = prm[P_OVLMAX]
        gx = prm[P_GX]
        drag = prm[P_DRAG]
        active = ip[I_ACTIVE] > 0.0  # 1: free intruder, 2: fixed obstacle (tests: a flat floor)
        moving = ip[I_ACTIVE] == 1.0
        chmax = np.zeros(nch)
        chwho = np.zeros(nch, np.int64)
        for step in range(nsteps):
            t = t0 + step * dt
            gz = prm[P_GZ] + prm[P_VACC] * math.sin(prm[P_VOMEGA] * t)
            if not (mode != 0 and step == 0):
                # ---- first half kick and drift; the largest displacement decides a rebuild
                for c in prange(nch):
                    dmax = 0.0
                    for i in range(bounds[c], bounds[c + 1]):
                        if minv[i] == 0.0:
                            continue
                        vel[i, 0] += 0.5 * dt * (frc[i, 0] * minv[i] + gx - drag * vel[i, 0])
                        vel[i, 1] += 0.5 * dt * (frc[i, 1] * minv[i] + gz - drag * vel[i, 1])
                        pos[i, 0] += dt * vel[i, 0]
                        pos[i, 1] += dt * vel[i, 1]
                        if FRICTION:
                            w[i] += 0.5 * dt * (trq[i] * iinv[i] - drag * w[i])
                            ang[i] += dt * w[i]
                        ex = pos[i, 0] - pos0[i, 0]
                        ez = pos[i, 1] - pos0[i, 1]
                        dmax = max(dmax, ex * ex + ez * ez)
                    chmax[c] = dmax
                if moving:
                    u[0] += 0.5 * dt * (ifrc[0] * ip[I_MINV] + gx)
                    u[1] += 0.5 * dt * (ifrc[1] * ip[I_MINV] + gz)
                    u[2] += 0.5 * dt * ifrc[2] * ip[I_IINV]
                    q[0] += dt * u[0]
                    q[1] += dt * u[1]
                    q[2] += dt * u[2]
                t = t + dt
                if chmax.max() > prm[P_HALFSKIN2]:
                    return REBUILD, step, 0, 0.0
                if moving:
                    ex, ez = q[0] - q0[0], q[1] - q0[1]
                    if math.sqrt(ex * ex + ez * ez) + abs(q[2] - q0[2]) * ip[I_RB] > prm[P_IHALFSKIN]:
                        return REBUILD_INTRUDER, step, 0, 0.0
            else:
                t = t + dt
            rec = record and step == nsteps - 1
            # ---- grain-grain and grain-wall forces, each thread into its own buffer
            for c in prange(nch):
                bmax = 0.0
                who = 0
                for i in range(bounds[c], bounds[c + 1]):
                    xi, zi, ri = pos[i, 0], pos[i, 1], rad[i]
                    vxi, vzi = vel[i, 0], vel[i, 1]
                    fxi = 0.0
                    fzi = 0.0
                    tqi = 0.0
                    fmi = 0.0
                    for m in range(start[i], start[i + 1]):
                        j = nbr[m]
                        ex = xi - pos[j, 0]
                        ez = zi - pos[j, 1]
                        rs = ri + rad[j]
                        d2 = ex * ex + ez * ez
                        if d2 >= rs * rs:
                            if FRICTION:
                                hist[m] = 0.0
                            continue
                        dist = math.sqrt(d2)
                        nx = ex / dist
                        nz = ez / dist
                        x = rs - dist
                        if x > bmax * rs:
                            bmax = x / rs
                            who = i
                        im = minv[i] + minv[j]
                        meff = 1.0 / im
                        dvx = vxi - vel[j, 0]
                        dvz = vzi - vel[j, 1]
                        vn = dvx * nx + dvz * nz
                        gm = gn_tab[kind[i], kind[j]] * meff
                        if HERTZ:
                            hf = hertz_factor(ri, rad[j], x, inv_d)
                            fn = normal_linear(x, vn, k * hf, gm * hf, floor, dt, im, True)
                        else:
                            fn = normal_linear(x, vn, k, gm, floor, dt, im, False)
                        fx = fn * nx
                        fz = fn * nz
                        if FRICTION:
                            ai = ri - 0.5 * x
                            aj = rad[j] - 0.5 * x
                            vt = -dvx * nz + dvz * nx - (ai * w[i] + aj * w[j])
                            if HERTZ:
                                ft, hist[m] = tangential(hist[m], vt, dt, kt * hf, gtr * gm * hf,
                                                         mu_tab[kind[i], kind[j]] * abs(fn))
                            else:
                                ft, hist[m] = tangential(hist[m], vt, dt, kt, gtr * gm,
                                                         mu_tab[kind[i], kind[j]] * abs(fn))
                            fx -= ft * nz
                            fz += ft * nx
                            tqi -= ai * ft
                            buf[c, j, 2] -= aj * ft
                        fxi += fx
                        fzi += fz
                        buf[c, j, 0] -= fx
                        buf[c, j, 1] -= fz
                        if rec:
                            fm = math.sqrt(fx * fx + fz * fz)
                            fmi += fm
                            buf[c, j, 3] += fm
                    buf[c, i, 0] += fxi
                    buf[c, i, 1] += fzi
                    buf[c, i, 2] += tqi
                    if rec:
                        buf[c, i, 3] += fmi
                chmax[c] = bmax
                chwho[c] = who
            # ---- the intruder (serial: a few hundred grains at most), into buffer 0
            ifx = 0.0
            ifz = 0.0
            itq = 0.0
            if active:
                for m in range(inbr.size):
                    i = inbr[m]
                    if OGIVE:
                        nx, nz, dist, lx, lz = _geometry_ogive(pos[i, 0], pos[i, 1], q, ip)
                    else:
                        nx, nz, dist, lx, lz = _geometry_disk(pos[i, 0], pos[i, 1], q, ip)
                    ri = rad[i]
                    x = ri - dist
                    if x <= 0.0:
                        if FRICTION:
                            ihist[m] = 0.0
                        continue
                    if x > chmax[0] * 2.0 * ri:
                        chmax[0] = x / (2.0 * ri)
                        chwho[0] = i
                    im = minv[i] + ip[I_MINV]
                    meff = 1.0 / im
                    # contact point relative to the intruder centre, half way into the overlap (inside
                    # the surface, r - x/2 from the grain's centre as ai: else the torques break L)
                    cx = lx - 0.5 * x * nx
                    cz = lz - 0.5 * x * nz
                    dvx = vel[i, 0] - (u[0] - u[2] * cz)
                    dvz = vel[i, 1] - (u[1] + u[2] * cx)
                    vn = dvx * nx + dvz * nz
                    gm = gn_tab[kind[i], KIND_INTRUDER] * meff
                    if HERTZ:
                        hf = hertz_factor(ri, ip[I_R], x, inv_d)
                        fn = normal_linear(x, vn, k * hf, gm * hf, floor, dt, im, True)
                    else:
                        fn = normal_linear(x, vn, k, gm, floor, dt, im, False)
                    fx = fn * nx
                    fz = fn * nz
                    if FRICTION:
                        ai = ri - 0.5 * x
                        vt = -dvx * nz + dvz * nx - ai * w[i]
                        if HERTZ:
                            ft, ihist[m] = tangential(ihist[m], vt, dt, kt * hf, gtr * gm * hf,
                                                      mu_tab[kind[i], KIND_INTRUDER] * abs(fn))
                        else:
                            ft, ihist[m] = tangential(ihist[m], vt, dt, kt, gtr * gm,
                                                      mu_tab[kind[i], KIND_INTRUDER] * abs(fn))
                        fx -= ft * nz
                        fz += ft * nx
                        buf[0, i, 2] -= ai * ft
                        itq -= cx * fz - cz * fx
                    buf[0, i, 0] += fx
                    buf[0, i, 1] += fz
                    ifx -= fx
                    ifz -= fz
                    if rec:
                        buf[0, i, 3] += math.sqrt(fx * fx + fz * fz)
            ifrc[0] = ifx
            ifrc[1] = ifz
            ifrc[2] = itq
            # ---- overlap bound: stop before the state is garbage
            for c in range(nch):
                if not (chmax[c] <= ovl_max):
                    return OVERLAP, step, chwho[c], chmax[c]
            # ---- sum the thread buffers and second half kick (mode 2: initial forces only)
            kick = not (mode == 2 and step == 0)
            for i in prange(n):
                fx = 0.0
                fz = 0.0
                tq = 0.0
                fm = 0.0
                for c in range(nch):
                    fx += buf[c, i, 0]
                    fz += buf[c, i, 1]
                    buf[c, i, 0] = 0.0
                    buf[c, i, 1] = 0.0
                    if FRICTION:
                        tq += buf[c, i, 2]
                        buf[c, i, 2] = 0.0
                    if rec:
                        fm += buf[c, i, 3]
                        buf[c, i, 3] = 0.0
                frc[i, 0] = fx
                frc[i, 1] = fz
                if rec:
                    fmag[i] = fm
                if FRICTION:
                    trq[i] = tq
                if minv[i] == 0.0 or not kick:
                    continue
                vel[i, 0] += 0.5 * dt * (fx * minv[i] + gx - drag * vel[i, 0])
                vel[i, 1] += 0.5 * dt * (fz * minv[i] + gz - drag * vel[i, 1])
                if FRICTION:
                    w[i] += 0.5 * dt * (tq * iinv[i] - drag * w[i])
            if moving and kick:
                u[0] += 0.5 * dt * (ifx * ip[I_MINV] + gx)
                u[1] += 0.5 * dt * (ifz * ip[I_MINV] + gz)
                u[2] += 0.5 * dt * itq * ip[I_IINV]
        return OK, nsteps, 0, 0.0

    _STEPPERS[key] = advance
    return advance


# ---------------------------------------------------------------------------------- engine
class Engine:
    """A DEM system: particle arrays, neighbour lists and the compiled stepper.

    Parameters
    ----------
    pos : array (n, 2)
        Centres (m), columns x and z (z downward).
    vel : array (n, 2)
        Velocities (m/s).
    radius : array (n,)
        Radii (m).
    mass : array (n,)
        Masses (kg); ignored for fixed particles.
    kind : int array (n,)
        0 grain, 1 fixed wall particle.
    k : float
        Normal stiffness (N/m; for Hertz the prefactor of the nondimensional law).
    dt : float
        Time step (s).
    gamma_n, mu : arrays (3, 3)
        Pair damping rates (1/s) and friction coefficients by kinds (see dem.contact.pair_tables).
    d_mean : float
        Mean diameter d (m), the Hertz law's length unit.
    hertz, friction : bool
        Force model switches (compile-time).
    k_t_ratio, gamma_t_ratio : float
        k_t / k and gamma_t / gamma_n.
    ending : {"force", "overlap"}
        Contact-ending rule (module docstring).
    gravity : (float, float)
        Acceleration (m/s^2) along x and z.
    skin : float
        Verlet skin (m).
    intruder : dict, optional
        ``x, z, v_x, v_z, radius, mass, inertia, shape ("disk"|"ogive"), tail_length`` (SI).
    overlap_max : float
        Stop with :class:`BlowUpError` when an overlap exceeds this fraction of the pair's mean diameter.
    omega, angle : arrays (n,), optional
        Angular velocity (rad/s) and angle (rad), internal sense (+x towards +z).
    """

    def __init__(self, pos, vel, radius, mass, kind, *, k, dt, gamma_n, mu, d_mean, hertz=False,
                 friction=True, k_t_ratio=6 / 7, gamma_t_ratio=0.5, ending="force", gravity=(0.0, 9.81),
                 skin=None, intruder=None, overlap_max=0.1, omega=None, angle=None, drag=0.0,
                 box=None, threads=None):
        pos = np.ascontiguousarray(pos, float).reshape(-1, 2).copy()
        n = pos.shape[0]
        radius = np.asarray(radius, float).reshape(-1)
        mass = np.asarray(mass, float).reshape(-1)
        kind = np.asarray(kind, np.int64).reshape(-1)
        for name, a in (("vel", np.asarray(vel).reshape(-1, 2)), ("radius", radius), ("mass", mass), ("kind", kind)):
            if a.shape[0] != n:
                raise ValueError(f"Engine: {name} has {a.shape[0]} rows but pos has {n}; give one per particle.")
        if not np.all(radius > 0):
            raise ValueError("Engine: every radius (m) must be positive.")
        if not np.all((kind == 0) | (kind == 1)):
            raise ValueError("Engine: kind must be 0 (grain) or 1 (fixed wall particle).")
        if not (np.all(mass[kind == 0] > 0)):
            raise ValueError("Engine: every grain mass (kg) must be positive.")
        if not (dt > 0 and k > 0 and d_mean > 0):
            raise ValueError("Engine: dt (s), k (N/m) and d_mean (m) must be positive.")
        if ending not in ("force", "overlap"):
            raise ValueError(f"Engine: ending={ending!r}; use 'force' or 'overlap'.")
        self.hertz, self.friction = bool(hertz), bool(friction)
        self.vel = np.ascontiguousarray(vel, float).reshape(-1, 2).copy()
        self.pos = pos
        self.rad = radius.copy()
        self.kind = kind.copy()
        mobile = kind == 0
        self.mass = np.where(mobile, mass, np.inf)
        self.minv = np.where(mobile, 1.0 / np.where(mobile, mass, 1.0), 0.0)
        self.iinv = np.where(mobile, 8.0 / (np.where(mobile, mass, 1.0) * (2 * radius) ** 2), 0.0)  # I = m d^2 / 8
        self.w = np.zeros(n) if omega is None else np.asarray(omega, float).copy()
        self.ang = np.zeros(n) if angle is None else np.asarray(angle, float).copy()
        self.vel[~mobile] = 0.0
        self.w[~mobile] = 0.0
        self.pid = np.arange(n)  # slot -> original particle index
        self.frc = np.zeros((n, 2))
        self.trq = np.zeros(n)
        self.fmag = np.zeros(n)
        self.skin = float(skin if skin is not None else 0.3 * d_mean)
        self.dt = float(dt)
        self.time = 0.0
        self.gn_tab = np.ascontiguousarray(gamma_n, float)
        self.mu_tab = np.ascontiguousarray(mu, float)
        prm = np.zeros(NPRM)
        prm[P_DT], prm[P_K], prm[P_KT], prm[P_GTR] = dt, k, k_t_ratio, gamma_t_ratio
        prm[P_FLOOR] = 0.0 if ending == "force" else -np.inf
        prm[P_GX], prm[P_GZ] = gravity
        prm[P_DRAG] = drag
        prm[P_INVD] = 1.0 / d_mean
        prm[P_HALFSKIN2] = (0.5 * self.skin) ** 2
        prm[P_OVLMAX] = overlap_max
        prm[P_IHALFSKIN] = 0.5 * self.skin
        self.prm = prm
        self.k = float(k)
        # intruder
        self.q = np.zeros(3)
        self.u = np.zeros(3)
        self.ip = np.zeros(6)
        self.ifrc = np.zeros(3)
        self.q0 = np.zeros(3)
        self.intruder_shape = "disk"
        if intruder is not None:
            self.set_intruder(**intruder)
        self.threads = int(threads or numba.get_num_threads())
        if threads is None and n < PARALLEL_MIN:
            self.threads = 1
        self.box = box
        self._advance = self._stepper()
        self.start = np.zeros(n + 1, np.int64)
        self.nbr = np.zeros(0, np.int64)
        self.hist = np.zeros(0)
        self.inbr = np.zeros(0, np.int64)
        self.ihist = np.zeros(0)
        self.nrebuild = 0
        self._need_forces = True
        self.rebuild()

    # ---- intruder ------------------------------------------------------------------------
    def set_intruder(self, *, x, z, v_x=0.0, v_z=0.0, radius, mass, inertia=None, shape="disk",
                     tail_length=0.0, angle=0.0, omega=0.0, fixed=False):
        """Place the free intruder (SI units); ``shape`` "disk" or "ogive" (nose disk + rectangular tail).

        ``fixed=True`` makes it an immovable obstacle (contacts take the grains' e_n and mu and a
        grain's own mass as the reduced mass): a flat floor for tests when the radius is large.
        """
        if shape not in ("disk", "ogive"):
            raise ValueError(f"intruder shape={shape!r}; use 'disk' or 'ogive'.")
        if not (radius > 0 and mass > 0):
            raise ValueError("intruder radius (m) and mass (kg) must be positive.")
        if shape == "ogive" and not tail_length > 0:
            raise ValueError("an ogive intruder needs tail_length > 0 (m).")
        changed = shape != self.intruder_shape
        self.intruder_shape = shape
        if getattr(self, "_advance", None) is not None and changed:
            self._advance = self._stepper()
        inertia = inertia if inertia is not None else 0.5 * mass * radius ** 2
        self.q[:] = (x, z, angle)
        self.u[:] = (v_x, v_z, omega if self.friction else 0.0)
        rb = math.hypot(radius, tail_length) if shape == "ogive" else radius
        if fixed:
            self.ip[:] = (radius, 0.0, 0.0, tail_length, rb, 2.0)
            self.u[:] = 0.0
        else:
            self.ip[:] = (radius, 1.0 / mass, 1.0 / inertia if self.friction else 0.0, tail_length, rb, 1.0)
        self.intruder_mass = float(mass)
        self.intruder_inertia = float(inertia)
        self.ifrc[:] = 0.0
        if getattr(self, "nbr", None) is not None and hasattr(self, "start"):
            self._rebuild_intruder()
            self._need_forces = True

    def _stepper(self):
        return make_stepper(hertz=self.hertz, friction=self.friction, ogive=self.intruder_shape == "ogive",
                            parallel=self.threads > 1)

    @property
    def has_intruder(self) -> bool:
        return bool(self.ip[I_ACTIVE] > 0)

    # ---- lists ---------------------------------------------------------------------------
    def _grid(self):
        # cells span the fixed walls (or all particles without walls); grains outside are
        # clamped into the edge cells, which costs speed, never correctness
        rmax = float(self.rad.max())
        cell = 2.0 * rmax + self.skin
        if self.box is not None:
            lo, hi = np.array([self.box[0], self.box[2]]), np.array([self.box[1], self.box[3]])
        else:
            ref = self.pos[self.kind == 1] if (self.kind == 1).sum() > 2 else self.pos
            lo, hi = ref.min(axis=0) - cell, ref.max(axis=0) + cell
        ncx = max(1, min(int((hi[0] - lo[0]) / cell) + 1, 4096))
        ncz = max(1, min(int((hi[1] - lo[1]) / cell) + 1, 4096))
        return cell, ncx, ncz, float(lo[0]), float(lo[1])

    def rebuild(self):
        """Re-sort particles by cell and rebuild the neighbour lists, keeping contact history."""
        cell, ncx, ncz, x0, z0 = self._grid()
        perm, cstart = _cell_sort(self.pos, cell, ncx, ncz, x0, z0)
        for name in ("pos", "vel", "rad", "kind", "mass", "minv", "iinv", "w", "ang", "pid", "frc", "trq", "fmag"):
            setattr(self, name, np.ascontiguousarray(getattr(self, name)[perm]))
        start, nbr = _half_list(self.pos, self.rad, self.minv, cstart, ncx, ncz, cell, x0, z0, self.skin)
        if self.friction:
            self.hist = _remap_history(perm, start, nbr, self.start, self.nbr, self.hist)
        self.start, self.nbr = start, nbr
        self.pos0 = self.pos.copy()
        self._perm_last = perm
        self._balance()
        nch, n = self.bounds.size - 1, self.pos.shape[0]
        if getattr(self, "buf", None) is None or self.buf.shape[:2] != (nch, n):
            self.buf = np.zeros((nch, n, 4))
        self._rebuild_intruder(perm)
        self.nrebuild += 1

    def _rebuild_intruder(self, perm=None):
        n = self.pos.shape[0]
        if perm is None:
            perm = np.arange(n)
        if not self.has_intruder:
            self.inbr, self.ihist = np.zeros(0, np.int64), np.zeros(0)
            return
        old_slots = self.pid.size
        # the old intruder list refers to slots before this sort: map through perm
        hist = self.ihist if self.friction else np.zeros(0)
        self.inbr, self.ihist = _intruder_list(self.pos, self.rad, self.minv, self.q, float(self.ip[I_RB]),
                                               self.skin, perm, self.inbr, hist, old_slots)
        self.q0 = self.q.copy()

    # ---- stepping ------------------------------------------------------------------------
    def step(self, nsteps: int, *, record: bool = False):
        """Advance ``nsteps`` time steps.

        With ``record`` the summed contact-force magnitude of each particle at the last step is
        stored in ``fmag`` (N).  Raises :class:`BlowUpError` on an overlap beyond the bound or a
        non-finite state, naming the time and particle.
        """
        if self._need_forces:  # forces of the initial state, no time advance
            self._call(1, 2, self.time - self.dt, record and nsteps == 0)
            self._need_forces = False
        left, mode = int(nsteps), 0
        while left > 0:
            status, done = self._call(left, mode, self.time, record)
            self.time += done * self.dt
            left -= done
            if status == OK:
                break
            # the drift of the next step happened; its force half is pending after the rebuild
            self.rebuild() if status == REBUILD else self._rebuild_intruder()
            mode = 1
        if not (np.isfinite(self.pos).all() and np.isfinite(self.vel).all() and np.isfinite(self.q).all()):
            bad = np.flatnonzero(~(np.isfinite(self.pos).all(axis=1) & np.isfinite(self.vel).all(axis=1)))
            slot = int(bad[0]) if bad.size else 0
            raise BlowUpError(f"DEM blow-up at t = {self.time:.6g} s: non-finite state at particle "
                              f"{int(self.pid[slot])}; lower dt_fraction or check the scene.")

    def _call(self, nsteps, mode, t0, record):
        status, done, who, ovl = self._advance(
            self.pos, self.vel, self.w, self.ang, self.rad, self.minv, self.iinv, self.kind, self.frc,
            self.trq, self.fmag, self.pos0, self.start, self.nbr, self.hist, self.bounds, self.buf,
            self.q, self.u, self.ip, self.ifrc, self.q0, self.inbr, self.ihist,
            self.prm, self.gn_tab, self.mu_tab, t0, nsteps, mode, record)
        if status in (OVERLAP, NONFINITE):
            self.buf[:] = 0.0
            slot = int(who)
            t = self.time + (done + 1) * self.dt
            raise BlowUpError(
                f"DEM blow-up at t = {t:.6g} s: overlap of {ovl:.3g} x the pair diameter (bound "
                f"{self.prm[P_OVLMAX]:.3g}) at particle {int(self.pid[slot])} (x = {self.pos[slot, 0]:.4g} m, "
                f"z = {self.pos[slot, 1]:.4g} m): the grains are too soft for this impact (raise k_n or v_f "
                f"well above the impact speed) or the time step {self.dt:.3g} s is too large (lower dt_fraction).")
        return status, done

    # ---- checkpoints ---------------------------------------------------------------------
    _STATE = ("pos", "vel", "w", "ang", "rad", "kind", "mass", "minv", "iinv", "pid", "frc", "trq", "fmag",
              "pos0", "start", "nbr", "hist", "q", "u", "ip", "ifrc", "q0", "inbr", "ihist", "prm")

    def state_dict(self) -> dict:
        """Every array the stepper reads (copies), so a run restored by :meth:`load_state`
        continues bit for bit."""
        st = {name: np.array(getattr(self, name), copy=True) for name in self._STATE}
        st["time"] = np.array(self.time)
        st["need_forces"] = np.array(self._need_forces)
        return st

    def load_state(self, st: dict) -> None:
        """Restore a :meth:`state_dict` of an engine built from the same scene."""
        if st["pos"].shape != self.pos.shape:
            raise ValueError(f"checkpoint has {st['pos'].shape[0]} particles, this engine {self.pos.shape[0]}: "
                             "it belongs to another scene; delete it or run without --resume.")
        for name in self._STATE:
            setattr(self, name, np.ascontiguousarray(st[name]))
        self.time = float(st["time"])
        self._need_forces = bool(st["need_forces"])
        self._balance()
        self.buf = np.zeros((self.bounds.size - 1, self.pos.shape[0], 4))

    def _balance(self):
        """Thread blocks of rows with equal work (list entries + particles)."""
        n = self.pos.shape[0]
        nch = max(1, min(self.threads, n))
        target = np.linspace(0, self.start[-1] + n, nch + 1)
        cum = self.start[:-1] + np.arange(n)
        b = np.searchsorted(cum, target[1:-1])
        self.bounds = np.concatenate([[0], b, [n]]).astype(np.int64)

    # ---- observables (in the original particle order) ----------------------------------------
    def ordered(self, name):
        """A per-particle array in the original particle order."""
        arr = getattr(self, name)
        out = np.empty_like(arr)
        out[self.pid] = arr
        return out

    def kinetic_energy(self) -> float:
        """Translational plus rotational kinetic energy of grains and intruder (J)."""
        mob = self.kind == 0
        m = self.mass[mob]
        e = 0.5 * np.sum(m * np.sum(self.vel[mob] ** 2, axis=1))
        if self.friction:
            e += 0.5 * np.sum(self.w[mob] ** 2 / self.iinv[mob])
        if self.has_intruder:
            e += 0.5 * self.intruder_mass * (self.u[0] ** 2 + self.u[1] ** 2)
            if self.friction:
                e += 0.5 * self.intruder_inertia * self.u[2] ** 2
        return float(e)

    def potential_energy(self) -> float:
        """Gravitational potential energy (J) relative to the origin, gravity along +z and +x."""
        mob = self.kind == 0
        g = self.prm[[P_GX, P_GZ]]
        e = -np.sum(self.mass[mob] * (self.pos[mob] @ g))
        if self.has_intruder:
            e -= self.intruder_mass * (self.q[:2] @ g)
        return float(e)

    def elastic_energy(self) -> float:
        """Energy stored in the normal springs of the current contacts (J; linear and Hertz)."""
        i = np.repeat(np.arange(self.pos.shape[0]), np.diff(self.start))
        j = self.nbr
        d = np.linalg.norm(self.pos[i] - self.pos[j], axis=1)
        x = np.clip(self.rad[i] + self.rad[j] - d, 0, None)
        if self.hertz:
            reff = 2 * self.rad[i] * self.rad[j] / (self.rad[i] + self.rad[j])
            e = np.sum(0.4 * self.k * np.sqrt(reff) * self.prm[P_INVD] * x ** 2.5)
        else:
            e = np.sum(0.5 * self.k * x ** 2)
        return float(e)
