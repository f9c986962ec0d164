"""Relaxation of a bed to mechanical equilibrium on the engine's own stepper: damped, or FIRE (docs/physics.md §2).

FIRE (Bitzek et al. 2006, with the restart rules of Guénolé et al. 2020) is damped molecular dynamics
that only ever goes downhill: after every velocity-Verlet step the velocities are turned towards the
forces, ``v <- (1 - α) v + α |v| F / |F|``, and the step grows while the power ``P = F·v + τ ω``
stays positive; when it turns negative (the bed has overshot a valley) every velocity is zeroed,
the step halved and the mixing restarted.  A bed whose stiffness was just raised at fixed overlaps
relaxes in a few sound crossings this way, where a drag light enough to let it settle takes
thousands of collision times.  No drag, no vibration: the contacts' own dashpots stay on.  With gravity
and a free surface the global power turns negative every few tens of steps (grains rolling on the
surface, rattlers), so FIRE restarts often; the preparation uses :func:`damped_relax`, a drag matched
to the bed's slowest mode, and keeps FIRE as the variant to compare (benchmarks/dem_prepare_stiff.py).
"""

from __future__ import annotations

import logging
import math

import numpy as np
from numba import njit

from dem.stepper import P_DRAG, P_DT, P_GX, P_GZ, P_VACC

log = logging.getLogger(__name__)

# Guénolé et al. (2020), table 1; the step bounds are fractions of the engine's step
N_DELAY, F_INC, F_DEC, ALPHA0, F_ALPHA = 20, 1.1, 0.5, 0.25, 0.99


@njit(cache=True)
def fire_mix(vel, w, frc, trq, minv, iinv, gx, gz, alpha, friction):
    """The power P = Σ F·v + τ ω (W) of the net forces (contacts and gravity) on the grains; with
    P > 0 the FIRE mixing of translations and rotations (each against its own norms), with P <= 0
    every velocity zeroed.  Returns P."""
    p = 0.0
    v2 = 0.0
    f2 = 0.0
    w2 = 0.0
    t2 = 0.0
    for i in range(vel.shape[0]):
        if minv[i] == 0.0:
            continue
        fx = frc[i, 0] + gx / minv[i]
        fz = frc[i, 1] + gz / minv[i]
        p += fx * vel[i, 0] + fz * vel[i, 1]
        v2 += vel[i, 0] * vel[i, 0] + vel[i, 1] * vel[i, 1]
        f2 += fx * fx + fz * fz
        if friction:
            p += trq[i] * w[i]
            w2 += w[i] * w[i]
            t2 += trq[i] * trq[i]
    if p <= 0.0:
        for i in range(vel.shape[0]):
            vel[i, 0] = 0.0
            vel[i, 1] = 0.0
            w[i] = 0.0
        return p
    cv = alpha * math.sqrt(v2 / f2) if f2 > 0.0 else 0.0
    cw = alpha * math.sqrt(w2 / t2) if t2 > 0.0 else 0.0
    for i in range(vel.shape[0]):
        if minv[i] == 0.0:
            continue
        vel[i, 0] = (1.0 - alpha) * vel[i, 0] + cv * (frc[i, 0] + gx / minv[i])
        vel[i, 1] = (1.0 - alpha) * vel[i, 1] + cv * (frc[i, 1] + gz / minv[i])
        if friction:
            w[i] = (1.0 - alpha) * w[i] + cw * trq[i]
    return p


FORCE_QUANTILE = 0.95  # the net force statistic: most grains, not the few rolling on the surface or caged loose


def residual(eng, *, share: float) -> tuple[float, float]:
    """(the 95th percentile of the grains' net force over their weight, their RMS speed in m/s without the
    ``share`` fastest).  Rattlers (a grain caged loose between others) and the few grains rolling on the
    free surface, drag-limited, keep an unbalanced force: a percentile of the bulk, not a maximum."""
    g = eng.kind == 0
    m = eng.mass[g]
    f = np.hypot(eng.frc[g, 0] + m * eng.prm[P_GX], eng.frc[g, 1] + m * eng.prm[P_GZ]) / (
        m * math.hypot(eng.prm[P_GX], eng.prm[P_GZ]))
    v2 = eng.vel[g, 0] ** 2 + eng.vel[g, 1] ** 2
    keep = v2.size - int(share * v2.size)
    if keep < v2.size:
        v2 = np.partition(v2, keep - 1)[:keep]
    return float(np.quantile(f, FORCE_QUANTILE)), float(np.sqrt(np.mean(v2)))


def fire_relax(eng, *, dt_max: float, force_tol: float, speed_tol: float, max_steps: int, share: float = 0.002,
               check: int = 50) -> dict:
    """Relax ``eng`` in place by FIRE until the grains' RMS net force is below ``force_tol`` of their
    weight and their RMS speed below ``speed_tol`` (m/s), both without the ``share`` of rattlers, or
    ``max_steps`` steps.  ``dt_max`` (s) bounds the growing step (the engine's step is the start and
    is restored at the end).  Drag and vibration must be off.

    Returns ``steps``, ``sim_s`` (simulated time, s), ``force`` and ``speed`` (the residuals at the
    end), ``restarts`` (how often the power turned negative) and ``converged``.
    """
    if eng.prm[P_DRAG] != 0.0 or eng.prm[P_VACC] != 0.0:
        raise ValueError("fire_relax: set the engine's drag and vibration to 0 first (prm[P_DRAG], prm[P_VACC]).")
    if not (dt_max >= eng.dt and force_tol > 0 and speed_tol > 0 and max_steps > 0):
        raise ValueError("fire_relax: dt_max (s) must be >= the engine's step; force_tol, speed_tol (m/s) and "
                         "max_steps positive.")
    dt0 = eng.dt
    dt, alpha, npos, restarts, t0 = dt0, ALPHA0, 0, 0, eng.time
    gx, gz = float(eng.prm[P_GX]), float(eng.prm[P_GZ])
    steps, force, speed = 0, math.inf, math.inf
    while steps < max_steps:
        eng.dt = eng.prm[P_DT] = dt
        eng.step(1)
        steps += 1
        p = fire_mix(eng.vel, eng.w, eng.frc, eng.trq, eng.minv, eng.iinv, gx, gz, alpha, eng.friction)
        if p > 0.0:
            npos += 1
            if npos > N_DELAY:
                dt = min(dt * F_INC, dt_max)
                alpha *= F_ALPHA
        else:
            npos, restarts = 0, restarts + 1
            dt = max(dt * F_DEC, 0.02 * dt0)
            alpha = ALPHA0
        if steps % check == 0:
            force, speed = residual(eng, share=share)
            if force < force_tol and speed < speed_tol:
                break
    eng.dt = eng.prm[P_DT] = dt0
    out = {"steps": steps, "sim_s": eng.time - t0, "force": force, "speed": speed, "restarts": restarts,
           "converged": bool(force < force_tol and speed < speed_tol)}
    if not out["converged"]:
        log.warning("fire_relax: not converged after %d steps (RMS net force %.3g of the weight, RMS speed %.3g m/s)",
                    steps, force, speed)
    return out


def damped_relax(eng, *, drag: float, force_tol: float, speed_tol: float, max_steps: int, share: float = 0.002,
                 check: int = 50) -> dict:
    """Relax ``eng`` in place by velocity Verlet with the viscous drag ``drag`` (1/s) until the grains'
    net force (:func:`residual`) is below ``force_tol`` of their weight and their RMS speed below
    ``speed_tol`` (m/s), without the ``share`` of rattlers, or ``max_steps`` steps.  A drag of about the
    bed's slowest angular frequency damps that mode (the column's fundamental) near critically and
    every faster one at half the drag; the equilibrium does not depend on it.  The engine's drag is restored at the end.
    Returns as :func:`fire_relax` (``restarts`` 0)."""
    if not (drag >= 0 and force_tol > 0 and speed_tol > 0 and max_steps > 0):
        raise ValueError("damped_relax: drag (1/s) must be >= 0; force_tol, speed_tol (m/s) and max_steps positive.")
    drag0, t0 = float(eng.prm[P_DRAG]), eng.time
    eng.prm[P_DRAG] = drag
    steps, force, speed = 0, math.inf, math.inf
    while steps < max_steps:
        n = min(check, max_steps - steps)
        eng.step(n)
        steps += n
        force, speed = residual(eng, share=share)
        if force < force_tol and speed < speed_tol:
            break
    eng.prm[P_DRAG] = drag0
    out = {"steps": steps, "sim_s": eng.time - t0, "force": force, "speed": speed, "restarts": 0,
           "converged": bool(force < force_tol and speed < speed_tol)}
    if not out["converged"]:
        log.warning("damped_relax: not converged after %d steps (RMS net force %.3g of the weight, RMS speed %.3g m/s)",
                    steps, force, speed)
    return out
