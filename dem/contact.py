"""Contact laws: small numba kernels the engine composes at set-up (docs/physics.md §2).

Each kernel computes one piece of one contact in SI units; :func:`dem.stepper.make_stepper`
inlines the pieces the scene needs into its hot loop, so a linear scene never takes a square
root for the Hertz factor and a frictionless scene never touches tangential history.

Sign conventions (internal): ``n`` points from grain j to grain i, ``t = (-n_z, n_x)``; an angular
velocity is positive from +x towards +z (clockwise as the picture is viewed; the trajectory
writer flips it to the counterclockwise convention of dem/trajectory.py).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

KIND_GRAIN, KIND_WALL, KIND_INTRUDER = 0, 1, 2


@njit(cache=True, inline="always")
def edge_factors(f, hertz):
    """Factors on the sampled spring and dashpot forces of a contact that began a fraction ``f``
    (0 < f < 1) of a step before the sample (or ends ``f`` after it, by time reversal).

    Velocity Verlet kicks the sample over the half steps either side of it, so a force that is zero
    before the contact is under-sampled by its kink: these factors give the kick the exact impulse
    of the ramp (v s)^p from the contact's start to the next half step, ``(f + 1/2)^(p+1) / ((p+1) f^p)``,
    for the spring (p = 1, Hertz 3/2) and the dashpot (p = 0, Hertz 1/4: the Tsuji form).
    """
    c = f + 0.5
    if hertz:
        r = math.sqrt(c / f)
        return c * r * r * r / 2.5, c * math.sqrt(r) / 1.25
    return c * c / (2.0 * f), c


@njit(cache=True, inline="always")
def edge_force(x, v_n, fn, k, gamma_m, fn_floor, dt, inv_m, hertz):
    """The force ``fn`` = k x - gamma_m v_n of :func:`normal_linear` with the impulse of a contact
    start within the last step or end within the next one (:func:`edge_factors`); else ``fn``.
    Returns (force, its spring part) (N): the rest is dissipative.

    Needs no history: the last drift moved the pair by v_n dt, so x < -v_n dt means no contact one
    step ago; the next sample is predicted with this force alone (its kick changes v_n by a few %).
    """
    if x + v_n * dt * (1.0 + 1e-6) < 0.0:  # (1 + 1e-6): a contact begun exactly at a sample
        a, b = edge_factors(-x / (v_n * dt), hertz)
        return a * k * x - b * gamma_m * v_n, a * k * x
    v1 = v_n + fn * inv_m * dt
    x1 = x - v1 * dt
    if fn_floor == 0.0 and gamma_m > 0.0:
        # 'force' ending with damping: fn falls through zero at x > 0, a linear ramp
        f1 = k * x1 - gamma_m * v1
        if f1 < 0.0 < fn:
            c = fn / (fn - f1) + 0.5
            return 0.5 * (fn - f1) * c * c, k * x
    elif x1 < 0.0:
        a, b = edge_factors(x / (x - x1), hertz)
        return a * k * x - b * gamma_m * v_n, a * k * x
    return fn, k * x


@njit(cache=True, inline="always")
def normal_linear(x, v_n, k, gamma_m, fn_floor, dt, inv_m, hertz):
    """Linear spring-dashpot ``k x - gamma_n m_eff v_n`` (N), floored at ``fn_floor`` (0 or -inf),
    with a contact start or end between two samples integrated exactly (:func:`edge_force`).

    ``x`` overlap (m), ``v_n`` normal relative velocity (m/s, negative approaching), ``k`` (N/m),
    ``gamma_m`` = gamma_n m_eff (kg/s), ``dt`` (s), ``inv_m`` = 1 / m_eff (1/kg); for ``hertz``
    k carries the Hertz factor at ``x`` and gamma_m its square root (:func:`dashpot`).
    Returns (force, its spring part) (N): the rest (dashpot, floor) is dissipative.
    """
    fn = k * x - gamma_m * v_n
    fs = k * x
    # one cheap, rarely true test for start and end candidates (1.5: room for this force's kick);
    # branching on the sign of v_n instead (random in a bed at rest) made a step 1.5x slower
    s = 1.5 * dt * abs(v_n)
    if x < s or fn < k * s:
        fn, fs = edge_force(x, v_n, fn, k, gamma_m, fn_floor, dt, inv_m, hertz)
    return max(fn, fn_floor), fs


@njit(cache=True, inline="always")
def hertz_factor(r_i, r_j, x, inv_d):
    """The paper's nondimensional Hertz factor sqrt(d_i d_j / (d_i + d_j)) sqrt(x), lengths in units of d.

    Radii and overlap in m, ``inv_d`` = 1 / mean diameter (1/m).  Dimensionless.
    """
    return math.sqrt(2.0 * r_i * r_j / (r_i + r_j) * x) * inv_d


@njit(cache=True, inline="always")
def tangential(s, v_t, dt, k_t, gamma_m_t, cap):
    """Cundall–Strack spring on the accumulated tangential displacement, Coulomb-capped.

    ``s`` tangential displacement (m) before the step, ``v_t`` tangential slip velocity (m/s),
    ``dt`` (s), ``k_t`` (N/m), ``gamma_m_t`` = gamma_t m_eff (kg/s), ``cap`` = mu |F_n| (N).
    Returns (force along t (N), updated s (m)).  When sliding, ``s`` is reset to the value whose
    spring plus damping equals the cap (the LAMMPS gran/*/history rule), so the contact sticks
    again as soon as the slip reverses.
    """
    s = s + v_t * dt
    ft = -k_t * s - gamma_m_t * v_t
    if abs(ft) > cap:
        ft = cap if ft > 0 else -cap
        s = -(ft + gamma_m_t * v_t) / k_t
    return ft, s


@njit(cache=True, inline="always")
def dashpot(c, k, im):
    """gamma_m = c sqrt(k m_eff) (kg/s): the dashpot of a pair of effective mass 1 / ``im`` (kg) whose
    spring has stiffness ``k`` (N/m; with Hertz the factor at the current overlap) and coefficient
    ``c`` (dimensionless, dem.damping.damping_coefficient): the same restitution for every m_eff."""
    return c * math.sqrt(k / im)


# Inlined by LLVM (forceinline), not by numba: compiled once per value of (hertz, friction), which
# LLVM folds, and shared by the grain and intruder phases of every stepper variant (numba-inlined,
# the whole law was copied and typed, both branches of each switch, into every phase of every
# variant: twice the stepper's JIT).  The stepper's error model, as when it was inlined.
@njit(cache=True, forceinline=True, error_model="numpy")
def contact_force(nx, nz, x, dvx, dvz, w_rel, s, hf, c, im, mu, law, hertz, friction, fdn0, fdt0):
    """The force on i of one contact of any pair type (N, along x and z), its tangential part
    (N, along t), the updated tangential displacement ``s`` (m), the contact's dissipative forces
    (N, on i along n and t: the next call's ``fdn0``, ``fdt0``) and the energy it dissipated (J;
    normal, tangential) since the last call.

    ``n = (nx, nz)`` the unit normal from j to i, ``x`` the overlap (m), ``(dvx, dvz)`` the velocity
    of i relative to j at the contact (m/s), ``w_rel`` the slip the rotations add (a_i w_i + a_j w_j,
    m/s), ``s`` the tangential displacement before the step, ``hf`` the Hertz factor (used when
    ``hertz``), ``c`` the pair's damping coefficient (dem.damping) and ``im`` = 1 / m_eff (1/kg),
    ``mu`` its friction coefficient, ``law`` = (k, k_t, gamma_t / gamma_n, normal-force floor, dt).
    Every pair type has its own m_eff and takes the same law, so each realises its own e_n exactly.

    Dissipation is the work of the dissipative forces (dashpots, the force floor) as velocity
    Verlet applies them: a force sampled at step k kicks the half-step velocities either side of
    it, so its work is F_k (v_(k-1/2) + v_(k+1/2)) dt / 2, half booked now with the last force's
    second half (``fdn0``, ``fdt0``: along this step's n and t, which turn by ~1e-3 rad a step; as
    vectors the closure was the same to 3 digits); plus the Coulomb slip, the spring energy the reset of ``s`` removes
    (exact for the discrete update), less, for Hertz, the energy the tangential stiffness's
    change with the overlap puts into the spring at fixed ``s``.
    """
    k, kt, gtr, floor, dt = law
    if hertz:  # the Hertz factor on both springs; the dashpots follow as sqrt(k): Tsuji's x^(1/4)
        k, kt = k * hf, kt * hf
    gm = dashpot(c, k, im)  # gamma_n m_eff
    gmt = gtr * gm  # gamma_t m_eff
    vn = dvx * nx + dvz * nz
    fn, fs = normal_linear(x, vn, k, gm, floor, dt, im, hertz)
    fdn = fn - fs
    dn = -0.5 * dt * (fdn0 + fdn) * vn
    fx = fn * nx
    fz = fn * nz
    ft = 0.0
    fdt = 0.0
    dtan = 0.0
    if friction:
        vt = -dvx * nz + dvz * nx - w_rel
        s0 = s
        ft, s = tangential(s, vt, dt, kt, gmt, mu * abs(fn))
        fdt = -gmt * vt
        kt0 = kt * math.sqrt(max(x + vn * dt, 0.0) / x) if hertz else kt  # one step ago
        dtan = (-0.5 * dt * (fdt0 + fdt) * vt + 0.5 * (s0 + vt * dt - s) * (kt * s + kt0 * s0)
                - 0.5 * (kt - kt0) * s0 * s)
        fx -= ft * nz
        fz += ft * nx
    return fx, fz, ft, s, fdn, fdt, dn, dtan


@njit(cache=True, forceinline=True, error_model="numpy")
def contact_end(nx, nz, x, dvx, dvz, w_rel, s, r_i, r_j, inv_d, law, hertz, friction, fdn0, fdt0):
    """Energy (J; normal, tangential) a contact that ended within the last step still dissipates:
    the second half of its last dissipative forces' work (:func:`contact_force`) and the tangential
    spring's, whose displacement the end resets to zero: a slip from s + v_t dt to 0, booked as
    :func:`contact_force` books a slip.  Arguments as :func:`contact_force` (``x`` <= 0 now; the
    last drift moved the pair by v_n dt, which gives the Hertz factor one step ago from radii
    ``r_i``, ``r_j`` (m) and ``inv_d`` = 1 / mean diameter (1/m))."""
    kt, dt = law[1], law[4]
    vn = dvx * nx + dvz * nz
    dtan = 0.0
    if friction:
        if hertz:
            kt = kt * hertz_factor(r_i, r_j, max(x + vn * dt, 0.0), inv_d)
        vt = -dvx * nz + dvz * nx - w_rel
        dtan = -0.5 * dt * fdt0 * vt + 0.5 * kt * s * (s + vt * dt)
    return -0.5 * dt * fdn0 * vn, dtan


def pair_tables(*, e_n: float, mu: float, wall_e_n: float, wall_mu: float):
    """Per-pair restitution e_n and friction mu, indexed by the kinds of the pair.

    Kinds: 0 grain, 1 fixed wall particle, 2 intruder.  A pair involving a wall particle takes the
    wall's e_n and mu; every other pair takes the grains'.  The engine turns each e_n into the
    damping coefficient that realises it for the scene's law and ending (dem.damping).
    """
    en = np.full((3, 3), float(e_n))
    mu_t = np.full((3, 3), float(mu))
    for a in range(3):
        en[a, KIND_WALL] = en[KIND_WALL, a] = wall_e_n
        mu_t[a, KIND_WALL] = mu_t[KIND_WALL, a] = wall_mu
    return en, mu_t
