"""Energy and momentum conservation of the integrator and the contact laws."""

import math

import numpy as np
import pytest

from dem.contact import pair_tables
from dem.engine import Engine

D, M, G, KN = 0.005, 1.0e-4, 9.81, 1.0e5
K = KN * M * G / D
TAU = math.pi * math.sqrt(D / (2 * G * KN))


def _grains(n, *, seed, spacing=1.3, speed=0.3):
    rng = np.random.default_rng(seed)
    side = int(math.ceil(math.sqrt(n)))
    idx = np.arange(n)
    pos = np.column_stack([idx % side, idx // side]) * spacing * D + rng.uniform(-0.05, 0.05, (n, 2)) * D
    rad = rng.choice([0.43 * D, 0.6 * D], size=n)
    mass = M * (2 * rad / D) ** 2
    vel = rng.normal(scale=speed, size=(n, 2))
    return pos, vel, rad, mass


def _box(width, height, d):
    """Fixed wall particles around [0, width] x [0, height] (m)."""
    xs = np.arange(-d, width + 2 * d, d)
    zs = np.arange(0, height + d, d)
    pos = np.vstack([np.column_stack([xs, np.full(xs.size, -d)]), np.column_stack([xs, np.full(xs.size, height + d)]),
                     np.column_stack([np.full(zs.size, -d), zs]), np.column_stack([np.full(zs.size, width + d), zs])])
    return pos


def _energy(eng):
    return eng.kinetic_energy() + eng.potential_energy() + eng.elastic_energy()


@pytest.mark.parametrize("fraction, seed", [(0.02, 1), (0.02, 2), (0.01, 1)])
def test_energy_drift_elastic_frictionless_box(fraction, seed):
    """e_n = 1, mu = 0: a gas of 16 grains bouncing under gravity in a closed box of wall particles
    for the simulated time of 1e5 default steps (thousands of collisions).

    Measured drift (seeds 1-4) at the default fraction 0.02: at most 7e-7 at the end, 9e-5 at any
    sample (the shadow energy of the contacts in progress); at 0.01, 5e-8 and 1.5e-5.  Without the
    onset and end correction of dem.contact.edge_force: 1.1e-4 to 2.6e-4 at the end at 0.02 (a random
    walk of the energy error of the force's kinks, sampled between steps), 2e-5 to 7e-5 at 0.01.
    """
    ng = 16
    pos, vel, rad, mass = _grains(ng, seed=seed)
    walls = _box(9 * D, 9 * D, D)
    pos = np.vstack([pos + 0.5 * D, walls])
    n_w = walls.shape[0]
    gn, mu = pair_tables(e_n=1.0, mu=0.0, wall_e_n=1.0, wall_mu=0.0)
    m_small = M * 0.86 ** 2
    dt = fraction * math.pi * math.sqrt(0.5 * m_small / K)  # fraction of the stiffest contact's time
    eng = Engine(pos, np.vstack([vel, np.zeros((n_w, 2))]), np.concatenate([rad, np.full(n_w, D / 2)]),
                 np.concatenate([mass, np.ones(n_w)]), np.r_[np.zeros(ng, int), np.ones(n_w, int)],
                 k=K, dt=dt, e_n=gn, mu=mu, d_mean=D, friction=False, gravity=(0.0, G))
    floor = mass.sum() * G * 9 * D  # potential energy measured from the box bottom (z = 9 d)
    e0 = _energy(eng) + floor
    nsteps = int(round(1e5 * 0.02 / fraction))
    samples = []
    for _ in range(50):
        eng.step(nsteps // 50)
        samples.append(_energy(eng) + floor)
    assert eng.nrebuild > 10  # the grains moved: neighbour lists were rebuilt many times
    assert eng.kinetic_energy() > 0.1 * e0  # still a gas, nothing was lost
    assert abs(samples[-1] - e0) / e0 < 1e-5
    assert np.max(np.abs(np.array(samples) - e0)) / e0 < 1e-4  # the goal, at every sample


def _momenta(eng):
    m = eng.mass
    p = np.sum(m[:, None] * eng.vel, axis=0)
    spin = np.sum(eng.w / eng.iinv)
    L = np.sum(m * (eng.pos[:, 0] * eng.vel[:, 1] - eng.pos[:, 1] * eng.vel[:, 0])) + spin
    return p, L


@pytest.mark.parametrize("friction", [False, True])
@pytest.mark.parametrize("hertz", [False, True])
def test_momentum_conserved_in_free_collisions(friction, hertz):
    pos, vel, rad, mass = _grains(25, seed=2, spacing=1.3, speed=1.0)
    rng = np.random.default_rng(3)
    gn, mu = pair_tables(e_n=0.5, mu=0.8 if friction else 0.0, wall_e_n=0.1, wall_mu=0.9)
    eng = Engine(pos, vel, rad, mass, np.zeros(25, int), k=K, dt=TAU / 50, e_n=gn, mu=mu, d_mean=D,
                 friction=friction, hertz=hertz, gravity=(0.0, 0.0),
                 omega=rng.normal(scale=100.0, size=25) if friction else None)
    p0, L0 = _momenta(eng)
    e0 = eng.kinetic_energy()
    eng.step(3000)
    p1, L1 = _momenta(eng)
    scale_p = np.sum(mass * np.linalg.norm(vel, axis=1))
    assert eng.kinetic_energy() < 0.9 * e0  # there were many dissipative collisions
    np.testing.assert_allclose(p1, p0, rtol=0, atol=1e-13 * scale_p)
    scale_L = scale_p * 5 * 1.05 * D
    assert abs(L1 - L0) < 1e-12 * scale_L
