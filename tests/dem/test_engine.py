"""Engine internals with physical consequences: neighbour lists, history across rebuilds, threads, blow-up."""

import math

import numpy as np
import pytest

from dem.contact import pair_tables
from dem.engine import BlowUpError, Engine

D, M, G, KN = 0.005, 1.0e-4, 9.81, 1.0e5
K = KN * M * G / D
TAU = math.pi * math.sqrt(D / (2 * G * KN))


def _pile(n=200, *, seed=0, friction=True, threads=None, skin=None, speed=0.2, implode=0.0):
    rng = np.random.default_rng(seed)
    side = int(math.ceil(math.sqrt(n)))
    idx = np.arange(n)
    pos = np.column_stack([idx % side, idx // side]) * 1.02 * D + rng.uniform(-0.01, 0.01, (n, 2)) * D
    rad = rng.choice([0.43 * D, 0.5 * D], size=n)
    gn, mu = pair_tables(e_n=0.5, mu=0.8 if friction else 0.0, wall_e_n=0.1, wall_mu=0.9)
    vel = rng.normal(scale=speed, size=(n, 2)) - implode * (pos - pos.mean(axis=0))  # implode: 1/s
    return Engine(pos, vel, rad, M * (2 * rad / D) ** 2, np.zeros(n, int),
                  k=K, dt=TAU / 50, e_n=gn, mu=mu, d_mean=D, friction=friction, gravity=(0.0, 0.0),
                  threads=threads, skin=skin)


def _listed(eng):
    n = eng.pos.shape[0]
    return {(min(i, int(j)), max(i, int(j))) for i in range(n) for j in eng.nbr[eng.start[i]:eng.start[i + 1]]}


def _pairs_within(eng, extra):
    n = eng.pos.shape[0]
    d = np.linalg.norm(eng.pos[:, None] - eng.pos[None], axis=2)
    close = (d < eng.rad[:, None] + eng.rad[None] + extra) & ~np.eye(n, dtype=bool)
    return {(int(min(i, j)), int(max(i, j))) for i, j in zip(*np.nonzero(close))}


def test_neighbour_list_has_every_contact():
    eng = _pile(300, seed=1, speed=1.0)
    eng.step(500)
    assert eng.nrebuild > 1
    contacts = _pairs_within(eng, 0.0)
    assert len(contacts) > 10 and contacts <= _listed(eng)  # every current contact, between rebuilds
    eng.rebuild()
    assert _pairs_within(eng, eng.skin) == _listed(eng)  # exactly the pairs within the skin


def test_history_survives_rebuilds_and_sorting():
    """The same run with a rebuild (and re-sort) forced every 10 steps: the tangential history is
    carried over, so the trajectories agree to round-off."""
    a = _pile(150, seed=2, implode=20.0)
    b = _pile(150, seed=2, implode=20.0)
    a.step(400)
    for _ in range(40):
        b.step(10)
        b.rebuild()
    assert b.nrebuild > 10 * a.nrebuild
    assert np.count_nonzero(b.hist) > 10  # frictional contacts with history exist
    np.testing.assert_allclose(a.ordered("pos"), b.ordered("pos"), rtol=0, atol=1e-9 * D)
    np.testing.assert_allclose(a.ordered("w"), b.ordered("w"), rtol=1e-6, atol=1e-6)
    # and forgetting the history changes the result: the test can fail
    c = _pile(150, seed=2, implode=20.0)
    for _ in range(40):
        c.step(10)
        c.hist[:] = 0.0
    assert np.max(np.abs(c.ordered("w") - a.ordered("w"))) > 1e-3


def test_two_threads_agree_with_one():
    """Half-list forces accumulated per thread block, then summed: no races."""
    one = _pile(400, seed=3, threads=1)
    two = _pile(400, seed=3, threads=2)
    assert two.bounds.size == 3
    one.step(300)
    two.step(300)
    np.testing.assert_allclose(one.ordered("pos"), two.ordered("pos"), rtol=0, atol=1e-10 * D)


def test_frictionless_scene_carries_no_history():
    eng = _pile(100, friction=False)
    eng.step(200)
    assert eng.hist.size == 0 and np.all(eng.w == 0)


def test_blow_up_names_time_and_particle():
    gn, mu = pair_tables(e_n=0.5, mu=0.0, wall_e_n=0.1, wall_mu=0.9)
    # a time step of half the collision time and a head-on collision at 10 m/s (v_f ~ 30 m/s)
    eng = Engine([[0, 0], [D * 1.01, 0]], [[5.0, 0], [-5.0, 0]], [D / 2, D / 2], [M, M], [0, 0], k=K,
                 dt=TAU / 2, e_n=gn, mu=mu, d_mean=D, friction=False, gravity=(0, 0))
    with pytest.raises(BlowUpError, match=r"t = .* s: grain-grain contact \(grain [01] and grain [01].*"
                                          r"lower dt_fraction to 0\.1"):
        eng.step(100)


def test_checkpoint_restores_bit_for_bit():
    a = _pile(120, seed=4)
    a.step(100)
    st = a.state_dict()
    a.step(300)
    b = _pile(120, seed=4)
    b.load_state(st)
    b.step(300)
    assert np.array_equal(a.ordered("pos"), b.ordered("pos"))
    assert np.array_equal(a.ordered("w"), b.ordered("w"))


@pytest.mark.parametrize("who", ["grain", "intruder"])
def test_non_finite_state_stops_the_stepper_at_once(who):
    """A NaN velocity stops the stepper at the drift that spreads it (NONFINITE), not at the end
    of the call: the error names the first step's time and the particle."""
    eng = _pile(50, seed=5, friction=False)
    eng.step(3)
    if who == "intruder":
        eng.set_intruder(x=0.0, z=-0.05, radius=D, mass=10 * M)
        eng.u[0] = np.nan
        where = "the intruder"
    else:
        eng.vel[eng.pid == 7] = np.nan
        where = "particle 7"
    t = eng.time + eng.dt
    with pytest.raises(BlowUpError, match=rf"t = {t:.6g} s: non-finite state at {where}"):
        eng.step(1000)
