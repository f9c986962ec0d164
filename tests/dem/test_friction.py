"""Friction: sliding to rolling, and rolling down an incline (a flat floor: a huge fixed disk)."""

import math

import pytest

from dem.contact import pair_tables
from dem.engine import Engine

D, M, G, KN = 0.005, 1.0e-4, 9.81, 1.0e5
K = KN * M * G / D
TAU = math.pi * math.sqrt(D / (2 * G * KN))
R_FLOOR = 100.0  # m: flat over the few centimetres a disk travels


def _disk_on_floor(*, v0=0.0, theta=0.0, mu=0.8):
    """One disk resting on a flat frictional floor, gravity tilted by theta (an incline)."""
    gn, mu_t = pair_tables(e_n=0.5, mu=mu, wall_e_n=0.1, wall_mu=0.9)
    r = D / 2
    sink = M * G * math.cos(theta) / K  # static overlap
    eng = Engine([[0.0, -r + sink]], [[v0, 0.0]], [r], [M], [0], k=K, dt=TAU / 50, e_n=gn, mu=mu_t,
                 d_mean=D, friction=True, gravity=(G * math.sin(theta), G * math.cos(theta)))
    eng.set_intruder(x=0.0, z=R_FLOOR, radius=R_FLOOR, mass=1.0, fixed=True)
    return eng


def test_sliding_disk_ends_rolling_at_two_thirds():
    v0 = 0.5
    eng = _disk_on_floor(v0=v0)
    t_roll = v0 / (3 * 0.8 * G)  # sliding phase of a solid disk with mu = 0.8
    eng.step(int(5 * t_roll / eng.dt))
    v, w = eng.vel[0, 0], eng.w[0]
    a = D / 2  # lever arm (the overlap is ~1e-5 d)
    assert v == pytest.approx(2 * v0 / 3, rel=0.01)
    assert w * a == pytest.approx(v, rel=0.01)  # rolling without slip (internal sense: +x towards +z)


@pytest.mark.parametrize("theta_deg", [10.0, 25.0])
def test_disk_rolls_down_incline_at_two_thirds_g_sin_theta(theta_deg):
    theta = math.radians(theta_deg)
    assert math.tan(theta) < 3 * 0.8  # below the friction angle of a rolling disk
    eng = _disk_on_floor(theta=theta)
    eng.step(int(0.005 / eng.dt))  # transient of the contact springs
    t1, v1 = eng.time, eng.vel[0, 0]
    eng.step(int(0.05 / eng.dt))
    acc = (eng.vel[0, 0] - v1) / (eng.time - t1)
    assert acc == pytest.approx(2.0 / 3.0 * G * math.sin(theta), rel=0.01)


def test_disk_slides_above_the_friction_angle():
    theta = math.radians(75.0)  # tan > 3 mu with mu = 0.8: slips while rolling
    eng = _disk_on_floor(theta=theta)
    eng.step(int(0.005 / eng.dt))
    t1, v1 = eng.time, eng.vel[0, 0]
    eng.step(int(0.02 / eng.dt))
    acc = (eng.vel[0, 0] - v1) / (eng.time - t1)
    assert acc == pytest.approx(G * (math.sin(theta) - 0.8 * math.cos(theta)), rel=0.01)


def test_frictionless_grains_in_frictional_walls_keep_their_trajectory_without_grain_history():
    """Grains and intruder at mu = 0, walls at 0.9 (the shipped *_frictionless scenes): the tangential
    law only on wall contacts gives the trajectory of the law on every pair (a zero cap there) to
    1e-12, through an impact on the shipped demo bed, grain-wall rotations included."""
    import numpy as np

    from dem.build import engine_for
    from dem.prepare import prepare
    from dem.run import frame_steps, place_intruder
    from dem.scene import load_scene

    sc = load_scene("demo")
    pk = prepare(sc, cache_dir="/nonexistent")  # the shipped packing
    sc = sc.replace(contact={"mu": 0.0})
    dt, _ = frame_steps(sc)
    out = []
    for grain_friction in (True, False):  # before (history on every pair), now
        eng = engine_for(sc, pk.pos, pk.vel, pk.radius, pk.kind, omega=pk.omega, threads=1,
                         intruder=place_intruder(sc, pk.pos, pk.radius, pk.kind), grain_friction=grain_friction)
        eng.dt = eng.prm[0] = dt
        eng.step(5000)  # 10.8 ms: the intruder is a grain diameter into the bed
        assert eng.grain_friction is grain_friction and eng.friction
        out.append((eng.ordered("pos"), eng.ordered("vel"), eng.ordered("w"), eng.q.copy(), eng.u.copy(),
                    eng.inbr.size))
    assert out[0][5] > 5 and out[0][4][1] < 0.99 * sc.intruder.v0  # grains against the intruder
    assert np.abs(out[0][2]).max() > 0  # grains turned by the walls
    for a, b in zip(out[0][:5], out[1][:5]):
        np.testing.assert_allclose(b, a, rtol=0, atol=1e-12)
