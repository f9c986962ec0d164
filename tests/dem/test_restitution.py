"""Every pair type realises the scene's e_n (docs/physics.md §2; issue 16's acceptance).

Head-on binary collisions (dem.binary): grain–grain of each size combination of the shipped
scenes' bidisperse bed (4.3 / 6.0 mm), grain–wall, grain–intruder and intruder–wall, at 0.1, 1 and
3 m/s, e_n 0.1, 0.5 and 0.9, both contact endings, linear and Hertz laws, at the default step
(1/50 of the stiffest contact's collision time).  Each contact is damped with
gamma_m = c sqrt(k_eff m_eff) for its own m_eff (dem.damping), so all realise e_n; what is left is
the step's first-order error (the dashpot sees the half-step velocity), largest for the most
damped, shortest contact: -0.0067 for two small grains at e_n = 0.1, 'overlap' ending.
"""

import math

import numpy as np
import pytest

from dem.binary import PAIRS, Bodies, collide
from dem.contact import pair_tables
from dem.damping import damping_coefficient, hertz_restitution, linear_restitution
from dem.engine import Engine


@pytest.mark.parametrize("hertz", [False, True], ids=["linear", "hertz"])
@pytest.mark.parametrize("ending", ["force", "overlap"])
@pytest.mark.parametrize("pair", PAIRS)
def test_every_pair_type_realises_e_n(pair, ending, hertz):
    for e_n in (0.1, 0.5, 0.9):
        for v0 in (0.1, 1.0, 3.0):
            e, steps = collide(pair, e_n, v0, ending=ending, hertz=hertz)
            assert steps > 25  # a resolved contact
            assert abs(e - e_n) < 0.01, (pair, ending, hertz, e_n, v0, e)


@pytest.mark.parametrize("hertz", [False, True])
@pytest.mark.parametrize("ending", ["force", "overlap"])
def test_damping_coefficient_inverts_the_collision(ending, hertz):
    law = hertz_restitution if hertz else linear_restitution
    for e_n in (0.05, 0.3, 0.7, 0.99):
        assert law(damping_coefficient(e_n, ending, hertz), ending) == pytest.approx(e_n, abs=1e-9)
    assert damping_coefficient(1.0, ending, hertz) == 0.0


def test_linear_coefficients_in_closed_form():
    """'overlap': 2 zeta, zeta = -ln e / sqrt(pi^2 + ln^2 e); 'force' at critical damping (zeta = 1)
    the force vanishes at t = 2 / w0 with e = exp(-2), and the analytic solution agrees with a
    numerical integration of x'' + c x' + x = 0 to the force's zero."""
    ln = math.log(0.5)
    assert damping_coefficient(0.5, "overlap", False) == pytest.approx(-2 * ln / math.hypot(math.pi, ln), rel=1e-12)
    assert damping_coefficient(math.exp(-2.0), "force", False) == pytest.approx(2.0, rel=1e-9)
    from scipy.integrate import solve_ivp

    for c in (0.5, 1.5, 2.5):
        def ev(t, y, c=c):
            return y[0] + c * y[1]
        ev.terminal, ev.direction = True, -1
        sol = solve_ivp(lambda t, y, c=c: [y[1], -y[0] - c * y[1]], (0, 50), [0, 1], events=ev, rtol=1e-12,
                        atol=1e-14)
        assert linear_restitution(c, "force") == pytest.approx(-sol.y_events[0][0][1], rel=1e-8)


def test_intruder_rests_on_a_wall():
    """A free intruder dropped into the groove between two particles of a wall floor bounces and
    comes to rest there, the floor carrying its weight (before, intruder and walls did not interact)."""
    b = Bodies()
    D, M, G = b.d_mean, b.mass(b.d_mean), 9.81
    R, MI = 2 * D, 10 * M
    en, mu = pair_tables(e_n=0.5, mu=0.8, wall_e_n=0.1, wall_mu=0.9)
    xs = np.arange(-6, 7) * D  # a row of touching wall particles, top at z = -D/2
    pos = np.column_stack([xs, np.zeros(xs.size)])
    z_rest = -math.sqrt((R + D / 2) ** 2 - (D / 2) ** 2)  # touching the particles at x = 0 and D
    eng = Engine(pos, np.zeros_like(pos), np.full(xs.size, D / 2), np.full(xs.size, M), np.ones(xs.size, int),
                 k=b.k(False), dt=b.dt(False), e_n=en, mu=mu, d_mean=D, friction=True, gravity=(0.0, G),
                 intruder=dict(x=D / 2, z=z_rest - 0.2 * D, v_z=0.5, radius=R, mass=MI))
    vz = []
    for _ in range(1000):
        eng.step(50)
        vz.append(eng.u[1])
    assert min(vz) < -0.02  # it bounced (e_n = 0.1 of the walls)
    assert abs(eng.u[1]) < 1e-4 and eng.q[1] == pytest.approx(z_rest, abs=1e-3 * D)  # rests in the groove
    assert -eng.ifrc[1] == pytest.approx(MI * G, rel=1e-3)  # the floor carries its weight
