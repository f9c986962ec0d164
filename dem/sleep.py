"""Sleeping grains: grains far from the intruder and at rest are frozen until a contact wakes them
(docs/physics.md §2, "Sleeping grains").

A frozen grain is a fixed obstacle.  Its contacts with awake grains (and the intruder) are computed
every step, so it keeps carrying its load; a contact between two frozen bodies (grains or wall
particles) is skipped with its tangential history kept, since neither body moves.  A frozen grain
carries ``fnet`` (N, N m): its net force (contacts and gravity) and torque when it fell asleep, moved
on every step by the change of its computed contacts (the skipped ones cannot change).  It wakes
when |fnet| exceeds ``wake_acc`` times its mass (a fraction of its weight), when a listed awake
neighbour moves faster than the wake speed, or when the intruder comes near; woken, it starts from
rest under ``fnet``, so its skipped contacts are in its first kick.

States per slot (``awake``): AWAKE; WOKEN (woke at the last step: its frozen neighbours re-base
``fnet``, since their computed contacts just gained this one); ASLEEP; DROWSY (frozen at the last
check: re-based at the next step).  Wall particles are ASLEEP for good.  The per-step pieces are
inlined into the stepper (dem.stepper); the check of every output frame (who falls asleep, who
wakes near the intruder) runs between stepper calls (:func:`sleep_check`).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from dem.contact import contact_force, hertz_factor

AWAKE, WOKEN, ASLEEP, DROWSY = 1, 2, 0, -1  # awake > 0, frozen <= 0
WAKE, REBASE = 1, 2  # per-thread flags the force phases raise on a frozen grain (bits of ``wbuf``)


@njit(cache=True, inline="always")
def frozen_pair(c, i, j, awake, vel, wbuf, wake_v2):
    """True when both bodies of a listed pair are frozen (skip it).  With one frozen, flag it in
    thread block c's ``wbuf``: REBASE if the other woke at the last step, WAKE if the other moves
    faster than sqrt(wake_v2) (m/s)."""
    si, sj = awake[i], awake[j]
    if si <= 0 and sj <= 0:
        return True
    if si <= 0 or sj <= 0:
        a, b = (i, j) if si > 0 else (j, i)  # a awake, b frozen
        if awake[a] == WOKEN:
            wbuf[c, b] |= REBASE
        elif vel[a, 0] * vel[a, 0] + vel[a, 1] * vel[a, 1] > wake_v2:
            wbuf[c, b] |= WAKE
    return False


@njit(cache=True, inline="always")
def doze(i, fx, fz, tq, flags, frc, trq, fnet, awake, minv, gx, gz, wake_acc):
    """A frozen grain i after this step's contacts (fx, fz, tq: its computed ones, N and N m):
    ``fnet`` moved on by their change since the last step (unless re-based), then woken if asked or
    if |fnet| > wake_acc / minv.  Returns (woke, the contact force and torque to store: the full
    ones, fnet less gravity, when it woke)."""
    if awake[i] == DROWSY or flags & REBASE:
        awake[i] = ASLEEP
    else:
        fnet[i, 0] += fx - frc[i, 0]
        fnet[i, 1] += fz - frc[i, 1]
        fnet[i, 2] += tq - trq[i]
    if flags & WAKE or (fnet[i, 0] * fnet[i, 0] + fnet[i, 1] * fnet[i, 1]) * minv[i] * minv[i] > wake_acc * wake_acc:
        awake[i] = WOKEN
        return True, fnet[i, 0] - gx / minv[i], fnet[i, 1] - gz / minv[i], fnet[i, 2]
    return False, fx, fz, tq


@njit(cache=True)
def sleep_check(pos, vel, w, rad, minv, iinv, frc, trq, start, nbr, dfp, awake, fnet, calm, q, reach, gx, gz,
                v_sleep, a_sleep, n_calm, friction, ediss):
    """One check (every output frame).  A grain falls asleep after ``n_calm`` checks in a row at which
    it and every listed neighbour were slower than ``v_sleep`` (m/s; rotation as w r), its net force
    was below ``a_sleep`` times its mass and it was farther than ``reach`` (m; 0: no intruder) from
    the intruder's centre ``q``; its kinetic energy is booked as dissipated (``ediss[0]``, J) and the
    dissipative forces of its frozen pairs dropped (their second half would act on no one).  A
    frozen grain nearer than ``reach`` wakes.  Returns (grains frozen, fell asleep, woke)."""
    n = pos.shape[0]
    speed = np.zeros(n)
    for i in range(n):
        if awake[i] > 0:
            s2 = vel[i, 0] * vel[i, 0] + vel[i, 1] * vel[i, 1]
            if friction:
                s2 = max(s2, w[i] * w[i] * rad[i] * rad[i])
            speed[i] = math.sqrt(s2)
    hood = speed.copy()  # the largest speed of each grain and its listed neighbours
    for i in range(n):
        for m in range(start[i], start[i + 1]):
            j = nbr[m]
            hood[i] = max(hood[i], speed[j])
            hood[j] = max(hood[j], speed[i])
    frozen = fell = woke = 0
    for i in range(n):
        if minv[i] == 0.0:
            continue
        ex, ez = pos[i, 0] - q[0], pos[i, 1] - q[1]
        near = ex * ex + ez * ez < reach * reach
        mi = 1.0 / minv[i]
        if awake[i] <= 0:
            if near:
                awake[i] = WOKEN
                frc[i, 0], frc[i, 1], trq[i] = fnet[i, 0] - gx * mi, fnet[i, 1] - gz * mi, fnet[i, 2]
                woke += 1
            else:
                frozen += 1
            continue
        fx, fz = frc[i, 0] + gx * mi, frc[i, 1] + gz * mi
        if near or hood[i] >= v_sleep or (fx * fx + fz * fz) * minv[i] * minv[i] >= a_sleep * a_sleep:
            calm[i] = 0
            continue
        calm[i] += 1
        if calm[i] < n_calm:
            continue
        ediss[0] += 0.5 * mi * (vel[i, 0] * vel[i, 0] + vel[i, 1] * vel[i, 1])
        if friction:
            ediss[0] += 0.5 * w[i] * w[i] / iinv[i]
        fnet[i, 0], fnet[i, 1], fnet[i, 2] = fx, fz, trq[i]
        vel[i, 0] = vel[i, 1] = w[i] = 0.0
        awake[i] = DROWSY
        fell += 1
        frozen += 1
    if fell:
        for i in range(n):  # their computed contacts lost the new sleepers': re-base at the next step
            if awake[i] == ASLEEP and minv[i] != 0.0:
                awake[i] = DROWSY
        if dfp.shape[0] == nbr.size:
            for i in range(n):
                for m in range(start[i], start[i + 1]):
                    if awake[i] <= 0 and awake[nbr[m]] <= 0:
                        dfp[m, 0] = dfp[m, 1] = 0.0
    return frozen, fell, woke


@njit(cache=True)
def frozen_force_magnitudes(pos, rad, minv, kind, start, nbr, hist, awake, fmag, c_tab, mu_tab, law, inv_d, hertz,
                            friction):
    """Add to ``fmag`` (N) the force magnitudes of the skipped contacts between frozen bodies (the one
    law at zero relative velocity), so that a recorded frame's forces include the load a frozen
    pack carries."""
    for i in range(pos.shape[0]):
        for m in range(start[i], start[i + 1]):
            j = nbr[m]
            if awake[i] > 0 or awake[j] > 0:
                continue
            ex, ez = pos[i, 0] - pos[j, 0], pos[i, 1] - pos[j, 1]
            rs = rad[i] + rad[j]
            d2 = ex * ex + ez * ez
            if d2 >= rs * rs:
                continue
            dist = math.sqrt(d2)
            x = rs - dist
            ki, kj = kind[i], kind[j]
            hf = hertz_factor(rad[i], rad[j], x, inv_d) if hertz else 1.0
            f = contact_force(ex / dist, ez / dist, x, 0.0, 0.0, 0.0, hist[m] if friction else 0.0, hf, c_tab[ki, kj],
                              minv[i] + minv[j], mu_tab[ki, kj], law, hertz, friction, 0.0, 0.0)
            fm = math.sqrt(f[0] * f[0] + f[1] * f[1])
            fmag[i] += fm
            fmag[j] += fm


def work_weights(start, nbr, awake):
    """Per row of the half list, the work of a step with sleeping grains: its computed pairs plus
    one for an awake grain (numpy; for the thread blocks' balance)."""
    up = awake > 0
    row = np.repeat(np.arange(start.size - 1), np.diff(start))
    live = up[row] | up[nbr]
    return np.bincount(row, weights=live, minlength=start.size - 1) + up
