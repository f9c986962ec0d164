"""Every pair type realises the restitution of the linear law for its e_n (docs/physics.md §2).

Head-on binary collisions, gravity off: grain–grain, grain–wall (a fixed wall particle, m_eff the
grain's mass), grain–intruder (m_eff = m M / (m + M)) and intruder–wall (m_eff the intruder's).
The damping rate gamma_n = -2 ln(e_n) / tau_c is the paper's for the mean grain pair; every other
pair type gets it at its own collision time pi sqrt(m_eff / k) (dem.contact.pair_damping), so all
realise the grain pair's restitution: with the 'force' ending (the default) 0.199, 0.543 and
0.902 for e_n = 0.1, 0.5 and 0.9; with the 'overlap' ending 0.034, 0.491 and 0.89995.
"""

import math

import numpy as np
import pytest
from scipy.optimize import brentq

from dem.contact import pair_tables
from dem.engine import Engine

D, M, G, KN = 0.005, 1.0e-4, 9.81, 1.0e6  # m, kg, m/s2, nondimensional
K = KN * M * G / D
TAU = math.pi * math.sqrt(D / (2 * G * KN))  # the mean (equal-grain) pair's collision time
R, MI = 2 * D, 10 * M  # intruder radius (m) and mass (kg)
PAIRS = ("grain-grain", "grain-wall", "grain-intruder", "intruder-wall")


def realised(e_n, ending):
    """Restitution of the linear spring-dashpot with gamma_n = -2 ln(e_n) / tau, tau the undamped
    collision time of the pair (time in units of tau: the same for every m_eff)."""
    w0, b = math.pi, -math.log(e_n)
    wd = math.sqrt(w0 ** 2 - b ** 2)
    if ending == "overlap":
        return math.exp(-b * math.pi / wd)
    def x(t):  # overlap per unit approach speed
        return math.exp(-b * t) * math.sin(wd * t) / wd

    def v(t):
        return math.exp(-b * t) * (wd * math.cos(wd * t) - b * math.sin(wd * t)) / wd

    ts = brentq(lambda t: w0 ** 2 * x(t) + 2 * b * v(t), 1e-9, math.pi / wd)  # force reaches zero
    return -v(ts)


def collide(pair, e_n, v0, ending="force"):
    """Restitution measured after the contact of ``pair`` at approach speed ``v0`` (m/s) has ended:
    the body on the left moves along +x into the one on the right, at rest; returns (e, steps in contact)."""
    dt = TAU / 50
    gn, mu = pair_tables(tau_c=TAU, e_n=e_n, mu=0.0, wall_e_n=e_n, wall_mu=0.0)
    gap = 1.37 * v0 * dt  # contact begins within two steps
    intruder = None
    if pair == "grain-grain":
        pos, vel, kind = [[0.0, 0.0], [D + gap, 0.0]], [[v0, 0.0], [0.0, 0.0]], [0, 0]
    elif pair == "grain-wall":
        pos, vel, kind = [[0.0, 0.0], [D + gap, 0.0]], [[v0, 0.0], [0.0, 0.0]], [0, 1]
    elif pair == "grain-intruder":
        pos, vel, kind = [[0.0, 0.0]], [[v0, 0.0]], [0]
        intruder = dict(x=D / 2 + R + gap, z=0.0, radius=R, mass=MI)
    else:
        pos, vel, kind = [[0.0, 0.0]], [[0.0, 0.0]], [1]
        intruder = dict(x=-(D / 2 + R + gap), z=0.0, v_x=v0, radius=R, mass=MI)
    n = len(kind)
    eng = Engine(pos, vel, [D / 2] * n, [M] * n, kind, k=K, dt=dt, gamma_n=gn, mu=mu, d_mean=D, tau_c=TAU,
                 friction=False, gravity=(0.0, 0.0), ending=ending, intruder=intruder)

    def v_left_right():
        v = eng.ordered("vel")[:, 0]
        if pair == "grain-intruder":
            return v[0], eng.u[0]
        if pair == "intruder-wall":
            return eng.u[0], 0.0
        return v[0], v[1]

    def touching():
        return bool(np.any(eng.frc[eng.kind == 0] != 0.0) or np.any(eng.ifrc != 0.0))

    a, b = v_left_right()
    before = b - a
    steps = 0
    for _ in range(5000):
        eng.step(1)
        steps += touching()
        if steps and not touching():
            break
    else:
        raise AssertionError(f"{pair}: the contact never ended")
    a, b = v_left_right()
    return (b - a) / -before, steps


@pytest.mark.parametrize("ending", ["force", "overlap"])
@pytest.mark.parametrize("pair", PAIRS)
def test_every_pair_type_realises_the_laws_restitution(pair, ending):
    """Measured within 0.01 of the law's value at impact speeds 0.1, 1 and 3 m/s and e_n 0.1, 0.5, 0.9."""
    for e_n in (0.1, 0.5, 0.9):
        e_ref = realised(e_n, ending)
        for v0 in (0.1, 1.0, 3.0):
            e, steps = collide(pair, e_n, v0, ending)
            assert steps > 25  # a resolved contact
            assert abs(e - e_ref) < 0.01, (pair, ending, e_n, v0, e, e_ref)


def test_realised_values_are_the_ones_stated():
    assert realised(0.5, "force") == pytest.approx(0.54, abs=0.005)  # docs/physics.md §2's values
    assert realised(0.5, "overlap") == pytest.approx(0.49, abs=0.005)


def test_intruder_rests_on_a_wall():
    """A free intruder dropped into the groove between two particles of a wall floor bounces and
    comes to rest there, the floor carrying its weight (before, intruder and walls did not interact)."""
    gn, mu = pair_tables(tau_c=TAU, e_n=0.5, mu=0.8, wall_e_n=0.1, wall_mu=0.9)
    xs = np.arange(-6, 7) * D  # a row of touching wall particles, top at z = -D/2
    pos = np.column_stack([xs, np.zeros(xs.size)])
    z_rest = -math.sqrt((R + D / 2) ** 2 - (D / 2) ** 2)  # touching the particles at x = 0 and D
    eng = Engine(pos, np.zeros_like(pos), np.full(xs.size, D / 2), np.full(xs.size, M), np.ones(xs.size, int),
                 k=K, dt=TAU / 50, gamma_n=gn, mu=mu, d_mean=D, tau_c=TAU, friction=True, gravity=(0.0, G),
                 intruder=dict(x=D / 2, z=z_rest - 0.2 * D, v_z=0.5, radius=R, mass=MI))
    vz = []
    for _ in range(1000):
        eng.step(50)
        vz.append(eng.u[1])
    assert min(vz) < -0.05  # it bounced
    assert abs(eng.u[1]) < 1e-4 and eng.q[1] == pytest.approx(z_rest, abs=1e-3 * D)  # rests in the groove
    assert -eng.ifrc[1] == pytest.approx(MI * G, rel=1e-3)  # the floor carries its weight
