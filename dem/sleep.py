"""Sleeping grains: grains far from the intruder and at rest are frozen until a contact wakes them
(docs/physics.md §2, "Sleeping grains").

A frozen grain is a fixed obstacle.  Its contacts with awake grains (and the intruder) are computed
every step, so it keeps carrying its load; a contact between two frozen bodies (grains or wall
particles) is skipped with its tangential history kept, since neither body moves.  A frozen grain
carries ``fnet`` (N, N m): its net force (contacts and gravity) and torque when it fell asleep, moved
on every step by the change of its computed contacts (the skipped ones cannot change).  It wakes
within the step when |fnet| exceeds ``wake_acc`` times its mass (a fraction of its weight), the
intruder lists it or a listed awake neighbour moves faster than the wake speed, and at the check of
every output frame when the intruder is near; woken, it starts from rest under ``fnet``, so
its skipped contacts are in its first kick.  A frozen grain listed with an awake one faster than the
wake speed wakes at the next step (:func:`wake_struck`).

States per slot (``awake``): AWAKE; WOKEN (woke in this step's force sum, AWAKE at its end); ASLEEP;
DROWSY (asleep, its computed contacts changed: a neighbour fell asleep or woke; ``fnet`` re-based
at the next step); WAKING (asleep, listed by the intruder or by a fast neighbour: wakes in this
step's force sum).  Wall
particles are ASLEEP for good.  The force loop only reads the states (a store there, even one never
made, cost 50 % of a step: measured, benchmarks/results/dem_skip.md); the per-step pieces are
inlined into the stepper (dem.stepper); the check runs between stepper calls (:func:`sleep_check`).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from dem.contact import contact_force, hertz_factor

AWAKE, WOKEN, ASLEEP, DROWSY, WAKING = 1, 2, 0, -1, -2  # awake > 0, frozen <= 0


@njit(cache=True, inline="always")
def doze(i, fx, fz, tq, frc, trq, fnet, awake, minv, gx, gz, wake_acc):
    """A frozen grain i after this step's contacts (fx, fz, tq: its computed ones, N and N m):
    ``fnet`` moved on by their change since the last step (unless its computed set changed), then
    woken if WAKING or if |fnet| > wake_acc / minv.  Returns (woke, the contact force and torque to
    store: the full ones, fnet less gravity, when it woke)."""
    st = awake[i]
    if st == ASLEEP:
        fnet[i, 0] += fx - frc[i, 0]
        fnet[i, 1] += fz - frc[i, 1]
        fnet[i, 2] += tq - trq[i]
    awake[i] = ASLEEP
    if st == WAKING or (fnet[i, 0] * fnet[i, 0] + fnet[i, 1] * fnet[i, 1]) * minv[i] * minv[i] > wake_acc * wake_acc:
        awake[i] = WOKEN
        return True, fnet[i, 0] - gx / minv[i], fnet[i, 1] - gz / minv[i], fnet[i, 2]
    return False, fx, fz, tq


@njit(cache=True, inline="always")
def wake_struck(vel, minv, awake, start, nbr, rstart, rnbr, wake_v2):
    """Every frozen grain listed with an awake one faster than sqrt(wake_v2) (m/s) set WAKING: it wakes
    in this step's force sum, before the fast one reaches it.  Walks the frozen grains' neighbours
    (few while little sleeps) and writes only their own states."""
    for i in prange(awake.size):
        if awake[i] > 0 or minv[i] == 0.0:
            continue
        for m in range(start[i], start[i + 1]):
            j = nbr[m]
            if awake[j] > 0 and vel[j, 0] * vel[j, 0] + vel[j, 1] * vel[j, 1] > wake_v2:
                awake[i] = WAKING
        for m in range(rstart[i], rstart[i + 1]):
            j = rnbr[m]
            if awake[j] > 0 and vel[j, 0] * vel[j, 0] + vel[j, 1] * vel[j, 1] > wake_v2:
                awake[i] = WAKING


@njit(cache=True, inline="always")
def woken_neighbours(awake, start, nbr, rstart, rnbr):
    """After a force sum in which grains woke: each WOKEN grain AWAKE, its frozen neighbours DROWSY
    (their computed contacts gain it at the next step).  ``rstart, rnbr``: the half list transposed."""
    for i in range(awake.size):
        if awake[i] != WOKEN:
            continue
        awake[i] = AWAKE
        for m in range(start[i], start[i + 1]):
            if awake[nbr[m]] == ASLEEP:
                awake[nbr[m]] = DROWSY
        for m in range(rstart[i], rstart[i + 1]):
            if awake[rnbr[m]] == ASLEEP:
                awake[rnbr[m]] = DROWSY


@njit(cache=True)
def sleep_check(pos, vel, w, rad, minv, iinv, frc, trq, start, nbr, dfp, awake, fnet, calm, q, reach, gx, gz,
                v_sleep, v_wake, a_sleep, n_calm, friction, ediss):
    """One check (every output frame).  A grain falls asleep after ``n_calm`` checks in a row at which
    it and every listed neighbour were slower than ``v_sleep`` (m/s; rotation as w r), its net force
    was below ``a_sleep`` times its mass and it was farther than ``reach`` (m; 0: no intruder) from
    the intruder's centre ``q``; its kinetic energy is booked as dissipated (``ediss[0]``, J) and the
    dissipative forces of its frozen pairs dropped (their second half would act on no one).  A
    frozen grain nearer than ``reach``, or with a listed neighbour faster than ``v_wake``, wakes.
    Returns (grains frozen, fell asleep, woke)."""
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
            if near or hood[i] > v_wake:
                awake[i] = AWAKE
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
    if fell or woke:
        for i in range(n):  # their computed contacts changed: re-base at the next step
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


def transpose(start, nbr):
    """The half list transposed (numpy): for each slot j, the rows i < j that list it (start, entries)."""
    n = start.size - 1
    row = np.repeat(np.arange(n), np.diff(start))
    order = np.argsort(nbr, kind="stable")
    rstart = np.zeros(n + 1, np.int64)
    np.cumsum(np.bincount(nbr, minlength=n), out=rstart[1:])
    return rstart, np.ascontiguousarray(row[order], np.int64)


def work_weights(start, nbr, awake):
    """Per row of the half list, the work of a step with sleeping grains: its computed pairs plus
    one for an awake grain (numpy; for the thread blocks' balance)."""
    up = awake > 0
    row = np.repeat(np.arange(start.size - 1), np.diff(start))
    live = up[row] | up[nbr]
    return np.bincount(row, weights=live, minlength=start.size - 1) + up
