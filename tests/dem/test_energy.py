"""The energy budget (dem.engine.Engine.energies, the trajectory's energy variables): it closes.

Kinetic (translation, rotation; grains, intruder), elastic (normal and tangential springs, the
intruder's contacts included), gravitational and dissipated energy (normal dashpots, tangential
dashpots and sliding, wall contacts), the dissipation booked contact by contact from the forces the
law applies (dem.contact.contact_force), never as the residual.  Their sum is constant to the
integrator's error: measured 1.8e-4 of the impact energy over this file's small impact, 5.2e-4
over the whole test_small impact (frictional), 1.8e-3 over test_small_frictionless; -2e-4 of the
collision energy per binary collision at the default step (second order: -1.4e-5 at a quarter).
"""

import math

import numpy as np
import pytest

from dem.binary import Bodies
from dem.contact import pair_tables
from dem.engine import Engine
from dem.prepare import prepare
from dem.run import run_impact
from dem.scene import load_scene
from dem.trajectory import ENERGY, open_trajectory

B = Bodies()
D, M = B.d_mean, B.mass(B.d_mean)


def total(eng):
    return sum(eng.energies().values())


def test_impact_budget_closes_through_the_trajectory(tmp_path):
    """A small seeded bed (test_small's grains and contact law) struck by its intruder at 1 m/s, run
    to rest and read back from the netCDF: |E(t) - E(0)| < 1 % of the impact energy at every frame."""
    sc = load_scene("test_small").replace(bed={"width": 0.06, "depth": 0.035}, intruder={"radius": 0.006},
                                          preparation={"vibration_time": 0.02, "max_settle_time": 0.5},
                                          run={"duration": 0.1})
    pk = prepare(sc, cache_dir=tmp_path)
    ds = open_trajectory(run_impact(sc, tmp_path / "traj.nc", packing=pk), load=True)
    for name, (unit, long_name) in ENERGY.items():
        assert ds[name].attrs["units"] == unit == "J" and ds[name].attrs["long_name"] == long_name
    e = {name: ds[name].values for name in ENERGY}
    budget = sum(e.values())
    impact = 0.5 * sc.intruder_mass * sc.intruder.v0 ** 2
    assert np.max(np.abs(budget - budget[0])) < 0.01 * impact
    assert e["energy_kinetic_intruder"][0] == pytest.approx(impact, rel=1e-6)
    assert e["energy_kinetic_intruder"][-1] < 0.05 * impact  # the bed stopped it ...
    dissipated = [e[f"energy_dissipated_{part}"] for part in ("normal", "tangential", "wall")]
    for d in dissipated:  # ... each part of the law dissipating
        assert d[0] == 0.0 and d[-1] > 0.05 * impact
    # a frame may book a little back (measured 4.6e-4 of the impact, wall contacts): a dashpot that
    # sees the half-step velocity of a contact oscillating near the step's frequency gives energy back
    assert np.all(np.diff(sum(dissipated)) > -2e-3 * impact)
    assert sum(d[-1] for d in dissipated) > 0.9 * impact


def test_elastic_frictionless_box_conserves():
    """e_n = 1, mu = 0: 16 grains bouncing under gravity in a closed box of wall particles, 20,000
    steps: nothing dissipated, the budget constant to 1e-5 of the kinetic energy."""
    rng = np.random.default_rng(3)
    idx = np.arange(16)
    pos = np.column_stack([idx % 4, idx // 4]) * 1.6 * D + 1.2 * D
    xs = np.arange(0, 9) * D
    walls = np.vstack([np.column_stack([xs, np.zeros(9)]), np.column_stack([xs, np.full(9, 8 * D)]),
                       np.column_stack([np.zeros(7), xs[1:8]]), np.column_stack([np.full(7, 8 * D), xs[1:8]])])
    n_w = walls.shape[0]
    en, mu = pair_tables(e_n=1.0, mu=0.0, wall_e_n=1.0, wall_mu=0.0)
    rad = np.r_[rng.choice([B.d_small, B.d_large], 16) / 2, np.full(n_w, D / 2)]
    eng = Engine(np.vstack([pos, walls]), np.r_[rng.normal(scale=0.3, size=(16, 2)), np.zeros((n_w, 2))], rad,
                 B.areal_density * np.pi * rad ** 2, np.r_[np.zeros(16, int), np.ones(n_w, int)], k=B.k(False),
                 dt=B.dt(False), e_n=en, mu=mu, d_mean=D, friction=False, gravity=(0.0, 9.81))
    e0, k0 = total(eng), eng.kinetic_energy()
    for _ in range(20):
        eng.step(1000)
        assert abs(total(eng) - e0) < 1e-5 * k0
    assert np.all(eng.ediss == 0.0)


@pytest.mark.parametrize("pair", ["grain-grain", "grain-wall", "grain-intruder"])
@pytest.mark.parametrize("mu", [0.0, 0.5])
def test_oblique_spinning_collision_closes(pair, mu):
    """Oblique collision of a spinning grain (e_n = 0.5): the budget closes to 5e-4 of the energy, and
    the dissipation is booked in its own part: wall contacts under 'wall', others normal/tangential."""
    en, mut = pair_tables(e_n=0.5, mu=mu, wall_e_n=0.5, wall_mu=mu)
    dt = B.dt(False)
    v = [math.cos(0.4), math.sin(0.4)]
    intruder = None
    if pair == "grain-intruder":
        pos, vel, kind = [[0.0, 0.0]], [v], [0]
        intruder = dict(x=D / 2 + 2 * D + 2 * dt, z=0.0, radius=2 * D, mass=10 * M)
    else:
        pos, vel, kind = [[0.0, 0.0], [D + 2 * dt, 0.0]], [v, [0.0, 0.0]], [0, 1 if pair == "grain-wall" else 0]
    n = len(kind)
    eng = Engine(pos, vel, [D / 2] * n, [M] * n, kind, k=B.k(False), dt=dt, e_n=en, mu=mut, d_mean=D,
                 friction=True, gravity=(0.0, 0.0), intruder=intruder, omega=[200.0] * n)
    e0, k0 = total(eng), eng.kinetic_energy()
    eng.step(1000)
    assert abs(total(eng) - e0) < 5e-4 * k0
    d = eng.energies()
    assert d["elastic_normal"] == 0.0  # the contact is over
    if pair == "grain-wall":
        assert d["dissipated_wall"] > 0.1 * k0 and d["dissipated_normal"] == d["dissipated_tangential"] == 0.0
    else:
        assert d["dissipated_normal"] > 0.1 * k0 and d["dissipated_wall"] == 0.0
        assert (d["dissipated_tangential"] > 0.01 * k0) == (mu > 0)


def test_booking_off_changes_nothing_but_the_booking():
    """energy=False compiles the stepper without the booking: the same trajectory bit for bit, and
    the dissipated energy NaN."""
    en, mu = pair_tables(e_n=0.5, mu=0.5, wall_e_n=0.1, wall_mu=0.5)
    out = []
    for energy in (True, False):
        eng = Engine([[0.0, 0.0], [D + 1e-6, 0.2 * D]], [[1.0, 0.0], [0.0, 0.0]], [D / 2] * 2, [M] * 2, [0, 0],
                     k=B.k(False), dt=B.dt(False), e_n=en, mu=mu, d_mean=D, gravity=(0.0, 0.0), energy=energy)
        eng.step(200)
        out.append((eng.ordered("pos"), eng.energies()))
    np.testing.assert_array_equal(out[0][0], out[1][0])
    assert out[0][1]["dissipated_normal"] > 0 and math.isnan(out[1][1]["dissipated_normal"])
