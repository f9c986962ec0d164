"""The DEM time stepper: velocity Verlet written as a list of phases, each a small numba kernel.

One step is: first half kick and drift (grains, intruder); the list guard (non-finite state,
half-skin displacement: rebuild); contact detection and forces of the listed pairs (grain–grain
and grain–wall from the half list, each thread into its own force buffer; the intruder's
contacts, serial, into buffer 0), every pair through the one law of
:func:`dem.contact.contact_force`, which also books the energy each contact dissipates (per thread
block, added to the run's totals when ``advance`` returns); the buffer sum and the second half
kick; the overlap guard (after the kick, so that the engine may log a large overlap and go on from
a finished step).
The neighbour lists are built outside the stepper (dem.neighbours), when it asks for a rebuild.

The phases are inlined into :func:`make_stepper`'s ``advance``, compiled once per combination of
the compile-time switches (Hertz, friction, grain friction, ogive, parallel, energy, sleep), so code a scene does
not use is folded away.  Compiled apart and shared by the variants: the law, :func:`dem.contact.contact_force`,
once per (Hertz, friction), inlined by LLVM (the comment above it says why), and the intruder's
geometry kernels (plain calls, which LLVM inlines; numba-inlined, both were copied into every
variant with :func:`intruder_forces` before one was pruned).  Walls are fixed particles, so the
boundaries are contacts like any other.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from dem.contact import KIND_INTRUDER, KIND_WALL, contact_end, contact_force, hertz_factor
from dem.sleep import WAKING, doze, wake_struck, woken_neighbours

# numba keys each kernel's cache on its own file; dem/__init__.py drops the package's cache when
# any of its sources changes, so the dem.contact kernels inlined here are never stale.

# status codes returned by the stepper
OK, REBUILD, REBUILD_INTRUDER, OVERLAP, NONFINITE = 0, 1, 2, 3, 4

# indices into the parameter vector ``prm``
(P_DT, P_K, P_KT, P_GTR, P_FLOOR, P_GX, P_GZ, P_VACC, P_VOMEGA, P_DRAG, P_INVD, P_HALFSKIN2,
 P_OVLMAX, P_IHALFSKIN, P_WAKEA, P_WAKEV2, NPRM) = range(17)
# intruder state vectors: q = (x, z, angle), u = (v_x, v_z, omega), ip = (R, 1/m, 1/I, tail, R_bound, active)
I_R, I_MINV, I_IINV, I_TAIL, I_RB, I_ACTIVE = range(6)


# ---------------------------------------------------------------------------- intruder geometry
@njit(cache=True, error_model="numpy")
def geometry_disk(px, pz, q, ip):
    """Normal (from the intruder to the point), signed distance of the point to the disk's
    surface (m) and the surface point relative to the intruder centre (m)."""
    ex = px - q[0]
    ez = pz - q[1]
    R = ip[I_R]
    r = math.sqrt(ex * ex + ez * ez)
    nx, nz = ex / r, ez / r
    return nx, nz, r - R, R * nx, R * nz


@njit(cache=True, error_model="numpy")
def geometry_ogive(px, pz, q, ip):
    """As :func:`geometry_disk` for the ogive: a nose disk of radius R and a rectangular tail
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


# ---------------------------------------------------------------------------- integration
@njit(cache=True, inline="always")
def gravity_z(prm, t):
    """Acceleration along z (m/s^2) at time t: gravity plus the box's vibration (preparation)."""
    return prm[P_GZ] + prm[P_VACC] * math.sin(prm[P_VOMEGA] * t)


@njit(cache=True)
def first_nonfinite(pos, vel, lo, hi):
    """First slot in [lo, hi) with a non-finite position or velocity, else -1."""
    for i in range(lo, hi):
        if not (math.isfinite(pos[i, 0]) and math.isfinite(pos[i, 1])
                and math.isfinite(vel[i, 0]) and math.isfinite(vel[i, 1])):
            return i
    return -1


@njit(cache=True, inline="always")
def kick_drift(pos, vel, w, ang, frc, trq, minv, iinv, pos0, awake, bounds, chmax, chbad, dt, gx, gz, drag, friction,
               sleep):
    """First half kick and drift of the grains (the awake ones, with ``sleep``), per thread block: the
    largest squared displacement since the last rebuild into ``chmax``, the first non-finite slot (or
    -1) into ``chbad``."""
    for c in prange(bounds.size - 1):
        dmax = 0.0
        dsum = 0.0  # finite unless a position is (one add: the search below runs only then)
        for i in range(bounds[c], bounds[c + 1]):
            if minv[i] == 0.0 or (sleep and awake[i] <= 0):
                continue
            vel[i, 0] += 0.5 * dt * (frc[i, 0] * minv[i] + gx - drag * vel[i, 0])
            vel[i, 1] += 0.5 * dt * (frc[i, 1] * minv[i] + gz - drag * vel[i, 1])
            pos[i, 0] += dt * vel[i, 0]
            pos[i, 1] += dt * vel[i, 1]
            if friction:
                w[i] += 0.5 * dt * (trq[i] * iinv[i] - drag * w[i])
                ang[i] += dt * w[i]
            ex = pos[i, 0] - pos0[i, 0]
            ez = pos[i, 1] - pos0[i, 1]
            d2 = ex * ex + ez * ez
            dmax = max(dmax, d2)
            dsum += d2
        chmax[c] = dmax
        chbad[c] = -1 if math.isfinite(dsum) else first_nonfinite(pos, vel, bounds[c], bounds[c + 1])


@njit(cache=True, inline="always")
def kick_drift_intruder(q, u, ifrc, ip, dt, gx, gz):
    """First half kick and drift of the free intruder."""
    u[0] += 0.5 * dt * (ifrc[0] * ip[I_MINV] + gx)
    u[1] += 0.5 * dt * (ifrc[1] * ip[I_MINV] + gz)
    u[2] += 0.5 * dt * ifrc[2] * ip[I_IINV]
    q[0] += dt * u[0]
    q[1] += dt * u[1]
    q[2] += dt * u[2]


@njit(cache=True, inline="always")
def sum_and_kick(vel, w, frc, trq, fmag, minv, iinv, buf, awake, fnet, dt, gx, gz, drag, wake_acc, kick, rec,
                 friction, sleep):
    """Sum the thread buffers into the forces (zeroing them) and, with ``kick``, the second half kick;
    with ``sleep``, frozen grains move ``fnet`` on and wake or stay (dem.sleep.doze), unkicked.
    Returns the number of grains woken."""
    nch = buf.shape[0]
    nwoke = 0
    for i in prange(vel.shape[0]):
        fx = 0.0
        fz = 0.0
        tq = 0.0
        fm = 0.0
        for c in range(nch):
            fx += buf[c, i, 0]
            fz += buf[c, i, 1]
            buf[c, i, 0] = 0.0
            buf[c, i, 1] = 0.0
            if friction:
                tq += buf[c, i, 2]
                buf[c, i, 2] = 0.0
            if rec:
                fm += buf[c, i, 3]
                buf[c, i, 3] = 0.0
        frozen = False
        if sleep and awake[i] <= 0 and minv[i] != 0.0:
            woke, fx, fz, tq = doze(i, fx, fz, tq, frc, trq, fnet, awake, minv, gx, gz, wake_acc)
            frozen = not woke
            if woke:
                nwoke += 1
        frc[i, 0] = fx
        frc[i, 1] = fz
        if rec:
            fmag[i] = fm
        if friction:
            trq[i] = tq
        if minv[i] == 0.0 or not kick or frozen:
            continue
        vel[i, 0] += 0.5 * dt * (fx * minv[i] + gx - drag * vel[i, 0])
        vel[i, 1] += 0.5 * dt * (fz * minv[i] + gz - drag * vel[i, 1])
        if friction:
            w[i] += 0.5 * dt * (tq * iinv[i] - drag * w[i])
    return nwoke


@njit(cache=True, inline="always")
def kick_intruder(u, ifrc, ip, dt, gx, gz):
    """Second half kick of the free intruder."""
    u[0] += 0.5 * dt * (ifrc[0] * ip[I_MINV] + gx)
    u[1] += 0.5 * dt * (ifrc[1] * ip[I_MINV] + gz)
    u[2] += 0.5 * dt * ifrc[2] * ip[I_IINV]


# ---------------------------------------------------------------------------- guards
@njit(cache=True, inline="always")
def list_guard(chmax, chbad, q, q0, u, ip, prm, moving):
    """After the drift: (NONFINITE, slot or -1 for the intruder), (REBUILD, 0) when a grain moved
    half a skin since the rebuild, (REBUILD_INTRUDER, 0) when the intruder did, else (OK, 0)."""
    for c in range(chbad.size):
        if chbad[c] >= 0:
            return NONFINITE, chbad[c]
    if moving and not (math.isfinite(q[0] + q[1] + q[2]) and math.isfinite(u[0] + u[1] + u[2])):
        return NONFINITE, -1
    for c in range(chmax.size):  # (all finite here; numpy's array max would cost 0.5 s of JIT)
        if chmax[c] > prm[P_HALFSKIN2]:
            return REBUILD, 0
    if moving:
        ex, ez = q[0] - q0[0], q[1] - q0[1]
        if math.sqrt(ex * ex + ez * ez) + abs(q[2] - q0[2]) * ip[I_RB] > prm[P_IHALFSKIN]:
            return REBUILD_INTRUDER, 0
    return OK, 0


@njit(cache=True, inline="always")
def overlap_guard(chmax, ovl_max):
    """First thread block whose largest overlap (of the pair's smaller diameter) is beyond the
    bound, else -1.  Its contact is ``chwho`` of the block: the half-list entry m, or -(m + 1) for
    entry m of the intruder's list (dem.stability decodes it and decides: warn, or stop)."""
    for c in range(chmax.size):
        if not (chmax[c] <= ovl_max):
            return c
    return -1


# ---------------------------------------------------------------------------- contacts
@njit(cache=True, inline="always")
def contact_law(prm):
    """(k, k_t, gamma_t / gamma_n, normal-force floor, dt): the law's constants for contact_force."""
    k = prm[P_K]
    return k, prm[P_KT] * k, prm[P_GTR], prm[P_FLOOR], prm[P_DT]


@njit(cache=True, inline="always")
def grain_forces(pos, vel, w, rad, minv, kind, start, nbr, hist, dfp, bounds, buf, awake, chmax, chwho, dacc,
                 law, inv_d, c_tab, mu_tab, rec, book, hertz, friction, gfric, energy, sleep):
    """Contacts of the half list (grain–grain, grain–wall), each thread block into its own buffer;
    the largest overlap per block (of the pair's smaller diameter) and its list entry into chmax,
    chwho; with ``energy`` (compile-time) and ``book`` the energy dissipated (J; normal, tangential,
    wall contacts) added to dacc[block]; with ``sleep``, pairs of two frozen bodies skipped (their
    history kept: neither moves).  With ``friction`` but not ``gfric`` (compile-time: grains frictionless,
    walls not) only the pairs with a wall particle take the tangential law.  ``awake`` is only read here
    (dem.sleep says why)."""
    for c in prange(bounds.size - 1):
        bmax = 0.0
        who = 0
        dsn = 0.0
        dst = 0.0
        dsw = 0.0
        for i in range(bounds[c], bounds[c + 1]):
            xi, zi, ri = pos[i, 0], pos[i, 1], rad[i]
            fxi = 0.0
            fzi = 0.0
            tqi = 0.0
            fmi = 0.0
            for m in range(start[i], start[i + 1]):
                j = nbr[m]
                if sleep and awake[i] <= 0 and awake[j] <= 0:
                    continue
                ex = xi - pos[j, 0]
                ez = zi - pos[j, 1]
                rs = ri + rad[j]
                d2 = ex * ex + ez * ez
                if d2 >= rs * rs:
                    if energy and (dfp[m, 0] != 0.0 or (friction and (dfp[m, 1] != 0.0 or hist[m] != 0.0))):  # ended
                        dist = math.sqrt(d2)
                        x = rs - dist
                        dn, dtan = contact_end(ex / dist, ez / dist, x, vel[i, 0] - vel[j, 0],
                                               vel[i, 1] - vel[j, 1], (ri - 0.5 * x) * w[i] + (rad[j] - 0.5 * x) * w[j],
                                               hist[m] if friction else 0.0, ri, rad[j], inv_d, law, hertz, friction,
                                               dfp[m, 0], dfp[m, 1])
                        if book:
                            if kind[i] == KIND_WALL or kind[j] == KIND_WALL:
                                dsw += dn + dtan
                            else:
                                dsn += dn
                                dst += dtan
                        dfp[m, 0] = 0.0
                        dfp[m, 1] = 0.0
                    if friction:
                        hist[m] = 0.0
                    continue
                dist = math.sqrt(d2)
                x = rs - dist
                dmin = 2.0 * min(ri, rad[j])
                if x > bmax * dmin:
                    bmax = x / dmin
                    who = m
                im = minv[i] + minv[j]
                ki, kj = kind[i], kind[j]
                cd = c_tab[ki, kj]
                hf = hertz_factor(ri, rad[j], x, inv_d) if hertz else 1.0
                ai = ri - 0.5 * x
                aj = rad[j] - 0.5 * x
                if friction and (gfric or ki == KIND_WALL or kj == KIND_WALL):
                    fx, fz, ft, s, fdn, fdt, dn, dtan = contact_force(
                        ex / dist, ez / dist, x, vel[i, 0] - vel[j, 0], vel[i, 1] - vel[j, 1], ai * w[i] + aj * w[j],
                        hist[m], hf, cd, im, mu_tab[ki, kj], law, hertz, True,
                        dfp[m, 0] if energy else 0.0, dfp[m, 1] if energy else 0.0)
                    hist[m] = s
                    tqi -= ai * ft
                    buf[c, j, 2] -= aj * ft
                else:  # no tangential law (frictionless scene, or a frictionless pair: its history stays 0)
                    fx, fz, ft, s, fdn, fdt, dn, dtan = contact_force(
                        ex / dist, ez / dist, x, vel[i, 0] - vel[j, 0], vel[i, 1] - vel[j, 1], 0.0, 0.0, hf, cd, im,
                        0.0, law, hertz, False, dfp[m, 0] if energy else 0.0, 0.0)
                if energy:
                    dfp[m, 0] = fdn
                    dfp[m, 1] = fdt
                if energy and book:
                    if ki == KIND_WALL or kj == KIND_WALL:
                        dsw += dn + dtan
                    else:
                        dsn += dn
                        dst += dtan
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
        dacc[c, 0] += dsn
        dacc[c, 1] += dst
        dacc[c, 2] += dsw


@njit(cache=True, inline="always")
def intruder_forces(pos, vel, w, rad, minv, kind, buf, awake, chmax, chwho, dacc, q, u, ip, ifrc, inbr, ihist,
                    idfp, law, inv_d, c_tab, mu_tab, rec, book, hertz, friction, gfric, ogive, energy, sleep):
    """Contacts of the intruder with its listed grains and wall particles (serial: a few hundred at most), into
    buffer 0 and ``ifrc`` (force and torque on the intruder); overlaps (of the smaller diameter)
    into chmax[0] and, as -(m + 1), their list entry into chwho[0]; dissipation as
    :func:`grain_forces`, into dacc[0]; with ``sleep`` every listed frozen grain is woken."""
    ifx = 0.0
    ifz = 0.0
    itq = 0.0
    if ip[I_ACTIVE] > 0.0:  # 1: free intruder, 2: fixed obstacle (tests: a flat floor)
        for m in range(inbr.size):
            i = inbr[m]
            if sleep and awake[i] <= 0 and minv[i] != 0.0:
                awake[i] = WAKING
            if ogive:
                nx, nz, dist, lx, lz = geometry_ogive(pos[i, 0], pos[i, 1], q, ip)
            else:
                nx, nz, dist, lx, lz = geometry_disk(pos[i, 0], pos[i, 1], q, ip)
            ri = rad[i]
            x = ri - dist
            wall = kind[i] == KIND_WALL
            if x <= 0.0:
                if energy and (idfp[m, 0] != 0.0 or (friction and (idfp[m, 1] != 0.0 or ihist[m] != 0.0))):  # ended
                    cx = lx - 0.5 * x * nx
                    cz = lz - 0.5 * x * nz
                    dn, dtan = contact_end(nx, nz, x, vel[i, 0] - (u[0] - u[2] * cz), vel[i, 1] - (u[1] + u[2] * cx),
                                           (ri - 0.5 * x) * w[i], ihist[m] if friction else 0.0, ri, ip[I_R], inv_d,
                                           law, hertz, friction, idfp[m, 0], idfp[m, 1])
                    if book:
                        dacc[0, 2 if wall else 0] += dn
                        dacc[0, 2 if wall else 1] += dtan
                    idfp[m, 0] = 0.0
                    idfp[m, 1] = 0.0
                if friction:
                    ihist[m] = 0.0
                continue
            dmin = 2.0 * min(ri, ip[I_R])
            if x > chmax[0] * dmin:
                chmax[0] = x / dmin
                chwho[0] = -(m + 1)
            im = minv[i] + ip[I_MINV]  # a wall particle's is 0: m_eff is the intruder's mass
            cd = c_tab[kind[i], KIND_INTRUDER]
            hf = hertz_factor(ri, ip[I_R], x, inv_d) if hertz else 1.0
            # contact point relative to the intruder centre, half way into the overlap (inside
            # the surface, r - x/2 from the grain's centre as ai: else the torques break L)
            cx = lx - 0.5 * x * nx
            cz = lz - 0.5 * x * nz
            ai = ri - 0.5 * x
            tang = friction and (gfric or wall)
            if tang:
                fx, fz, ft, s, fdn, fdt, dn, dtan = contact_force(
                    nx, nz, x, vel[i, 0] - (u[0] - u[2] * cz), vel[i, 1] - (u[1] + u[2] * cx), ai * w[i],
                    ihist[m], hf, cd, im, mu_tab[kind[i], KIND_INTRUDER], law, hertz, True,
                    idfp[m, 0] if energy else 0.0, idfp[m, 1] if energy else 0.0)
            else:  # as in grain_forces
                fx, fz, ft, s, fdn, fdt, dn, dtan = contact_force(
                    nx, nz, x, vel[i, 0] - (u[0] - u[2] * cz), vel[i, 1] - (u[1] + u[2] * cx), 0.0, 0.0, hf, cd,
                    im, 0.0, law, hertz, False, idfp[m, 0] if energy else 0.0, 0.0)
            if energy:
                idfp[m, 0] = fdn
                idfp[m, 1] = fdt
            if energy and book:
                dacc[0, 2 if wall else 0] += dn
                dacc[0, 2 if wall else 1] += dtan
            if tang:
                ihist[m] = s
                buf[0, i, 2] -= ai * ft
            if friction:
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


@njit(cache=True)
def contact_energy(pos, rad, start, nbr, hist, q, ip, inbr, ihist, prm, hertz, friction, ogive):
    """Elastic energy (J) of the normal and of the tangential springs of every current contact, the
    intruder's included: (1/2) k x^2 and (1/2) k_t s^2, for Hertz 0.4 k h x^2 and (1/2) k_t h s^2."""
    k, inv_d = prm[P_K], prm[P_INVD]
    kt = prm[P_KT] * k
    en = 0.0
    et = 0.0
    for i in range(start.size - 1):
        for m in range(start[i], start[i + 1]):
            j = nbr[m]
            ex, ez = pos[i, 0] - pos[j, 0], pos[i, 1] - pos[j, 1]
            x = rad[i] + rad[j] - math.sqrt(ex * ex + ez * ez)
            if x > 0.0:
                h = hertz_factor(rad[i], rad[j], x, inv_d) if hertz else 1.0
                en += (0.4 if hertz else 0.5) * k * h * x * x
                if friction:
                    et += 0.5 * kt * h * hist[m] * hist[m]
    if ip[I_ACTIVE] > 0.0:
        for m in range(inbr.size):
            i = inbr[m]
            if ogive:
                dist = geometry_ogive(pos[i, 0], pos[i, 1], q, ip)[2]
            else:
                dist = geometry_disk(pos[i, 0], pos[i, 1], q, ip)[2]
            x = rad[i] - dist
            if x > 0.0:
                h = hertz_factor(rad[i], ip[I_R], x, inv_d) if hertz else 1.0
                en += (0.4 if hertz else 0.5) * k * h * x * x
                if friction:
                    et += 0.5 * kt * h * ihist[m] * ihist[m]
    return en, et


@njit(cache=True, inline="always")
def book_dissipation(dacc, ediss):
    """Add the blocks' dissipation of this call (J) to the run's totals ``ediss`` (normal, tangential, wall)."""
    for c in range(dacc.shape[0]):
        for a in range(3):
            ediss[a] += dacc[c, a]
            dacc[c, a] = 0.0


# ---------------------------------------------------------------------------- the stepper
_STEPPERS = {}


def make_stepper(*, hertz: bool, friction: bool, ogive: bool, parallel: bool = True, energy: bool = True,
                 sleep: bool = False, grain_friction: bool = True):
    """The compiled stepper for this combination of contact laws (cached per combination).

    ``hertz`` multiplies the linear law by the Hertz factor, ``friction`` adds the tangential
    spring, its history and the rotations, ``grain_friction=False`` (with ``friction``) keeps them only
    for the contacts of wall particles (grains and intruder frictionless, walls not: the shipped
    frictionless scenes), ``ogive`` gives the intruder its rectangular tail.
    The flags are compile-time constants: code for what the scene does not use is not compiled.
    ``parallel=False`` compiles a serial stepper: small systems (tests, a few hundred grains) lose
    more to waking threads every step than they gain, above all on a busy machine.  ``energy``
    books the energy every contact dissipates (+33 % per step on the demo bed, one thread).  ``sleep``
    freezes the grains whose ``awake`` state (dem.sleep) is <= 0: not moved, their mutual contacts
    skipped, woken when listed by the intruder or with a grain faster than sqrt(``prm[P_WAKEV2]``), or
    when ``fnet`` exceeds ``prm[P_WAKEA]`` times their mass (``rstart, rnbr``, the half list
    transposed, find their neighbours).

    ``advance(...)`` runs up to ``nsteps`` steps from time ``t0`` and returns (status, steps done,
    particle slot, overlap): OK after all of them; REBUILD / REBUILD_INTRUDER after a drift that
    invalidated a list (the step's force half is pending: call again with ``mode`` 1); OVERLAP after
    a finished step with an overlap beyond ``prm[P_OVLMAX]`` (contact as in :func:`overlap_guard`,
    overlap of the smaller diameter: call again with ``mode`` 0 to go on); NONFINITE (slot, -1 for
    the intruder) on a blow-up.
    ``mode`` 2 computes the forces of the current state without advancing it.  The energy dissipated
    (J; normal, tangential, wall contacts) is added to ``ediss`` before every return; ``dfp``
    (``idfp`` for the intruder's list), (list entries, 2), hold each listed contact's last
    dissipative forces (N; along n and t).
    """
    key = (bool(hertz), bool(friction), bool(ogive), bool(parallel), bool(energy), bool(sleep),
           bool(grain_friction) or not friction)
    if key in _STEPPERS:
        return _STEPPERS[key]
    HERTZ, FRICTION, OGIVE, PARALLEL, ENERGY, SLEEP, GFRIC = key

    @njit(cache=True, parallel=PARALLEL, error_model="numpy")
    def advance(pos, vel, w, ang, rad, minv, iinv, kind, frc, trq, fmag, pos0,
                start, nbr, hist, dfp, bounds, buf, awake, fnet, rstart, rnbr,
                q, u, ip, ifrc, q0, inbr, ihist, idfp,
                prm, c_tab, mu_tab, ediss, t0, nsteps, mode, record):
        nch = bounds.size - 1
        if PARALLEL:  # (keeps PARALLEL in the closure, so the two variants cache apart)
            nch = bounds.size - 1
        dt, gx, drag, inv_d = prm[P_DT], prm[P_GX], prm[P_DRAG], prm[P_INVD]
        wake_acc, wake_v2 = prm[P_WAKEA], prm[P_WAKEV2]
        law = contact_law(prm)
        moving = ip[I_ACTIVE] == 1.0
        chmax = np.zeros(nch)
        chwho = np.zeros(nch, np.int64)
        dacc = np.zeros((nch, 3))  # energy dissipated this call per block (J): normal, tangential, wall
        for step in range(nsteps):
            gz = gravity_z(prm, t0 + step * dt)
            if not (mode != 0 and step == 0):
                kick_drift(pos, vel, w, ang, frc, trq, minv, iinv, pos0, awake, bounds, chmax, chwho, dt, gx, gz, drag,
                           FRICTION, SLEEP)
                if moving:
                    kick_drift_intruder(q, u, ifrc, ip, dt, gx, gz)
                status, who = list_guard(chmax, chwho, q, q0, u, ip, prm, moving)
                if status != OK:
                    book_dissipation(dacc, ediss)
                    return status, step, who, 0.0
            if SLEEP and wake_v2 >= 0.0:  # (< 0: no grain frozen at the last check, dem.engine)
                wake_struck(vel, minv, awake, start, nbr, rstart, rnbr, wake_v2)
            rec = record and step == nsteps - 1
            kick = not (mode == 2 and step == 0)  # (no kick before this sample either: nothing to book)
            grain_forces(pos, vel, w, rad, minv, kind, start, nbr, hist, dfp, bounds, buf, awake, chmax, chwho,
                         dacc, law, inv_d, c_tab, mu_tab, rec, kick, HERTZ, FRICTION, GFRIC, ENERGY, SLEEP)
            intruder_forces(pos, vel, w, rad, minv, kind, buf, awake, chmax, chwho, dacc, q, u, ip, ifrc, inbr,
                            ihist, idfp, law, inv_d, c_tab, mu_tab, rec, kick, HERTZ, FRICTION, GFRIC, OGIVE, ENERGY,
                            SLEEP)
            nwoke = sum_and_kick(vel, w, frc, trq, fmag, minv, iinv, buf, awake, fnet, dt, gx, gz, drag, wake_acc,
                                 kick, rec, FRICTION, SLEEP)
            if SLEEP and nwoke > 0:
                woken_neighbours(awake, start, nbr, rstart, rnbr)
            if moving and kick:
                kick_intruder(u, ifrc, ip, dt, gx, gz)
            c = overlap_guard(chmax, prm[P_OVLMAX])
            if c >= 0:
                book_dissipation(dacc, ediss)
                return OVERLAP, step + 1, chwho[c], chmax[c]
        book_dissipation(dacc, ediss)
        return OK, nsteps, 0, 0.0

    _STEPPERS[key] = advance
    return advance
