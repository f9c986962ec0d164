"""The dashpot coefficient that realises a stated restitution exactly (docs/physics.md §2), solved at set-up.

Every contact's normal dashpot is ``gamma_m = c sqrt(k_eff m_eff)`` (kg/s): ``k_eff`` the spring's
stiffness at the contact (k for the linear law; ``F_spring / x = k h`` for Hertz, the Tsuji form
``c sqrt(m_eff K) x^(1/4)``), ``m_eff`` the pair's own effective mass.  In units of the pair's own
collision the equation of motion is then the same for every pair (linear: ``s'' + c s' + s = 0``;
Hertz: ``s'' + c s^(1/4) s' + s^(3/2) = 0``), so one dimensionless ``c`` per (e_n, law, ending) gives
every pair type and every impact speed exactly e_n.  Ending ``"force"``: the normal force is never
attractive and the contact ends when it reaches zero (Schwager & Pöschel 2007); ``"overlap"``: the
damped force may pull until the overlap is zero.
"""

from __future__ import annotations

import math
from functools import cache

import numpy as np
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

ENDINGS = ("force", "overlap")


def linear_restitution(c: float, ending: str) -> float:
    """Restitution of the linear spring-dashpot ``s'' + c s' + s = 0`` (c = 2 zeta), exact.

    'force' ending: the force s + c s' vanishes at omega t = atan2(2 zeta omega, 2 zeta^2 - 1) (with
    sinh/cosh past critical damping) where s' = -exp(-zeta t), so e = exp(-zeta t).
    """
    zeta = 0.5 * c
    if zeta == 0.0:
        return 1.0
    if ending == "overlap":
        return math.exp(-math.pi * zeta / math.sqrt(1 - zeta ** 2)) if zeta < 1.0 else 0.0
    if zeta < 1.0:
        w = math.sqrt(1.0 - zeta ** 2)
        t = math.atan2(2.0 * zeta * w, 2.0 * zeta ** 2 - 1.0) / w
    elif zeta == 1.0:
        t = 2.0
    else:
        lam = math.sqrt(zeta ** 2 - 1.0)
        t = math.atanh(2.0 * zeta * lam / (2.0 * zeta ** 2 - 1.0)) / lam
    return math.exp(-zeta * t)


def hertz_restitution(c: float, ending: str) -> float:
    """Restitution of the nondimensional Hertz collision ``s'' = -s^(3/2) - c s^(1/4) s'``, s(0) = 0,
    s'(0) = 1, integrated (scipy solve_ivp, DOP853, rtol 1e-10: e to 1e-9) to its end."""
    if c == 0.0:
        return 1.0

    def rhs(_, y):
        s = max(y[0], 0.0)
        return [y[1], -s ** 1.5 - c * s ** 0.25 * y[1]]

    if ending == "force":
        def end(_, y):  # the force over s^(1/4); positive from the start (c > 0)
            return max(y[0], 0.0) ** 1.25 + c * y[1]
    else:
        def end(_, y):
            return y[0]
    end.terminal, end.direction = True, -1
    sol = solve_ivp(rhs, (0.0, 1e3), [0.0, 1.0], method="DOP853", events=end, rtol=1e-10, atol=1e-12)
    if not sol.t_events[0].size:
        return 0.0  # overdamped: the overlap never returns to zero
    return float(-sol.y_events[0][0][1])


@cache
def damping_coefficient(e_n: float, ending: str, hertz: bool) -> float:
    """The dimensionless ``c`` of ``gamma_m = c sqrt(k_eff m_eff)`` whose collision realises ``e_n``.

    Linear, 'overlap' ending: the closed form 2 zeta, zeta = -ln e / sqrt(pi^2 + ln^2 e); the other
    cases by brentq on :func:`linear_restitution` / :func:`hertz_restitution` (to 1e-10 in c).  The
    Hertz search starts within 2 % of sqrt(5)/2 times the linear c, which it was found to equal to
    1e-9 for both endings (LAMMPS' coeff_restitution for Hertz is that factor on the overlap form).
    """
    if ending not in ENDINGS:
        raise ValueError(f"ending={ending!r}; use 'force' or 'overlap'.")
    if not 0.0 < e_n <= 1.0:
        raise ValueError(f"e_n={e_n!r} must be in (0, 1].")
    if e_n == 1.0:
        return 0.0
    if not hertz and ending == "overlap":
        ln = math.log(e_n)
        return -2.0 * ln / math.sqrt(math.pi ** 2 + ln ** 2)
    lo, hi = 0.0, 1.0
    if hertz:
        guess = 0.5 * math.sqrt(5.0) * damping_coefficient(e_n, ending, False)
        lo, hi = 0.98 * guess, 1.02 * guess
        if hertz_restitution(lo, ending) < e_n:
            lo = 0.0
    law = hertz_restitution if hertz else linear_restitution
    while law(hi, ending) > e_n:
        lo, hi = hi, 2.0 * hi
        if hi > 1e6:
            raise ValueError(f"e_n={e_n!r} is below what the {ending!r} ending can realise.")
    return float(brentq(lambda c: law(c, ending) - e_n, lo, hi, xtol=1e-10))


def damping_table(e_tab, ending: str, hertz: bool) -> np.ndarray:
    """:func:`damping_coefficient` of every entry of a table of restitutions (the pair kinds' e_n)."""
    e_tab = np.asarray(e_tab, float)
    return np.vectorize(lambda e: damping_coefficient(float(e), ending, hertz))(e_tab).reshape(e_tab.shape)


# ------------------------------------------------------------------------------------- LAMMPS
def _tsuji_poly(e):
    """Tsuji et al. 1992's fit alpha(e) as LAMMPS `damping tsuji` evaluates it (Marshall 2009 eq. 53)."""
    return 1.2728 - 4.2783 * e + 11.087 * e ** 2 - 22.348 * e ** 3 + 27.467 * e ** 4 - 18.022 * e ** 5 + 4.8218 * e ** 6


def lammps_restitution(e_n: float, ending: str, hertz: bool, damping: str = "coeff_restitution",
                       sqrt2: bool = True) -> float:
    """The restitution e' to give LAMMPS `pair granular ... damping DAMPING e'` so that its dashpot
    ``damp sqrt(m_eff F_ne / delta)`` equals this law's ``c sqrt(k_eff m_eff)`` for ``e_n``.

    ``damping`` "coeff_restitution" (hooke: damp = 2 zeta of the overlap ending; hertz: sqrt(5)
    ln e' / sqrt(pi^2 + ln^2 e')) or "tsuji" (damp = alpha(e'), times sqrt(2) in LAMMPS versions
    whose GranSubModDampingTsuji::init multiplies by MY_SQRT2: ``sqrt2``).  The 'force' ending is
    LAMMPS' `limit_damping`.  NaN where LAMMPS' formula cannot reach ``c`` (an overdamped contact:
    e.g. e_n = 0.1 with the 'force' ending, c = 2.49, is beyond coeff_restitution's 2 of the linear law).
    """
    c = damping_coefficient(e_n, ending, hertz)
    if c == 0.0:
        return 1.0
    if damping == "tsuji":
        target = c / math.sqrt(2.0) if sqrt2 else c
        if target > _tsuji_poly(0.0):
            return math.nan
        return float(brentq(lambda e: _tsuji_poly(e) - target, 0.0, 1.0, xtol=1e-12))
    if damping != "coeff_restitution":
        raise ValueError(f"damping={damping!r}; use 'coeff_restitution' or 'tsuji'.")
    a = c / (math.sqrt(5.0) if hertz else 2.0)  # -ln e' / sqrt(pi^2 + ln^2 e'), < 1
    if a >= 1.0:
        return math.nan
    return math.exp(-math.pi * a / math.sqrt(1.0 - a * a))
