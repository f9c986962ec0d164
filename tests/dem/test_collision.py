"""Binary collisions against the analytic damped oscillator (docs/physics.md §2)."""

import math

import numpy as np
import pytest
from scipy.optimize import brentq

from dem.contact import pair_tables
from dem.damping import damping_coefficient
from dem.engine import Engine

D, M, G, KN = 0.005, 1.0e-4, 9.81, 1.0e6  # m, kg, m/s2, nondimensional
K = KN * M * G / D
TAU = math.pi * math.sqrt(D / (2 * G * KN))  # the paper's tau_c: the mean pair's collision time


def analytic(e_n, ending):
    """Restitution and contact duration (s) of the linear law for two equal grains."""
    w0 = math.pi / TAU
    b = 0.5 * damping_coefficient(e_n, ending, False) * w0  # dem.contact.dashpot
    wd = math.sqrt(w0 ** 2 - b ** 2)
    if ending == "overlap":
        return math.exp(-b * math.pi / wd), math.pi / wd
    def x(t):  # overlap per unit approach speed
        return math.exp(-b * t) * math.sin(wd * t) / wd

    def v(t):
        return math.exp(-b * t) * (wd * math.cos(wd * t) - b * math.sin(wd * t)) / wd

    ts = brentq(lambda t: w0 ** 2 * x(t) + 2 * b * v(t), 0.5 * math.pi / wd, math.pi / wd)
    e = -v(ts)
    return e, ts + x(ts) / e  # after the force vanishes the grains separate at constant speed


def collide(*, e_n=0.5, ending="force", fraction=50, phase=0.0, v0=1.0, hertz=False, k=K):
    """Head-on collision of two equal grains; returns (restitution, contact duration in s)."""
    dt = TAU / fraction
    gn, mu = pair_tables(e_n=e_n, mu=0.0, wall_e_n=0.1, wall_mu=0.9)
    pos = np.array([[0.0, 0.0], [D + phase * v0 * dt, 0.0]])
    eng = Engine(pos, [[v0 / 2, 0], [-v0 / 2, 0]], [D / 2, D / 2], [M, M], [0, 0], k=k, dt=dt, e_n=gn,
                 mu=mu, d_mean=D, hertz=hertz, friction=False, gravity=(0.0, 0.0), ending=ending)
    gaps = [D - (eng.ordered("pos")[1, 0] - eng.ordered("pos")[0, 0])]
    times = [0.0]
    while True:
        eng.step(1)
        p = eng.ordered("pos")
        gaps.append(D - (p[1, 0] - p[0, 0]))
        times.append(eng.time)
        if gaps[-2] > 0 >= gaps[-1]:
            break
        if len(gaps) > 100 * fraction / (0.5 if hertz else 1):
            raise AssertionError("collision never ended")
    gaps, times = np.array(gaps), np.array(times)
    # contact start and end interpolated between steps
    i0 = np.flatnonzero(gaps > 0)[0]
    t0 = times[i0 - 1] + (times[i0] - times[i0 - 1]) * (-gaps[i0 - 1]) / (gaps[i0] - gaps[i0 - 1])
    t1 = times[-2] + (times[-1] - times[-2]) * gaps[-2] / (gaps[-2] - gaps[-1])
    v = eng.ordered("vel")
    return (v[1, 0] - v[0, 0]) / v0, t1 - t0


PHASES = (0.0, 0.25, 0.5, 0.75)  # where between two steps the contact begins


@pytest.mark.parametrize("ending", ["force", "overlap"])
def test_restitution_matches_the_contact_ending_rule(ending):
    """Measured error, force / overlap ending: -0.36 % / -0.51 % at the default step (1/50), -0.09 %
    / -0.13 % at 1/200, the same wherever the contact begins (spread 0.004 % / 0.02 %).  Without the
    onset and end correction of dem.contact.edge_force the spread was 2.1 % / 2.9 % (worst 1.1 % /
    2.1 %).  What is left is first order and phase-free: the dashpot sees the half-step velocity."""
    e_ref, _ = analytic(0.5, ending)
    assert e_ref == pytest.approx(0.5, abs=1e-9)  # the dashpot realises e_n (docs/physics.md §2)
    err = {f: np.array([collide(ending=ending, fraction=f, phase=ph)[0] / e_ref - 1 for ph in PHASES])
           for f in (50, 200)}
    # default step: within 1 % wherever the contact begins
    assert np.max(np.abs(err[50])) < 0.01
    assert np.ptp(err[50]) < 0.001
    # converges as the step shrinks (first order)
    assert np.max(np.abs(err[200])) < 0.3 * np.max(np.abs(err[50]))
    assert np.max(np.abs(err[200])) < 0.002


@pytest.mark.parametrize("ending", ["force", "overlap"])
def test_collision_time_matches_analytic(ending):
    _, t_ref = analytic(0.5, ending)
    errs = {f: max(abs(collide(ending=ending, fraction=f, phase=ph)[1] / t_ref - 1) for ph in PHASES)
            for f in (50, 200)}
    assert errs[50] < 0.01
    assert errs[200] < errs[50]


def test_elastic_collision_time_is_tau_c():
    """|e - 1| measured at most 7e-7 over the phases at the default step (1.6e-5 before the onset
    and end correction: the force's kinks, sampled between steps)."""
    for ph in PHASES:
        e, t = collide(e_n=1.0, fraction=50, phase=ph)
        assert e == pytest.approx(1.0, abs=3e-6)
        assert t == pytest.approx(TAU, rel=1e-3)


def test_hertz_collision_time_scales_as_v_to_minus_one_fifth():
    speeds = np.geomspace(0.01, 1.0, 5)  # two decades
    k_h = K * 10.0  # overlaps stay below 2 % of d at 1 m/s
    times = [collide(e_n=1.0, hertz=True, v0=v, fraction=400, k=k_h)[1] for v in speeds]
    slope = np.polyfit(np.log(speeds), np.log(times), 1)[0]
    assert slope == pytest.approx(-0.2, abs=0.005)
    # and the prefactor of the Hertz law F = k_h sqrt(d_eff/d) x^1.5 / d^0.5 (nondimensional form)
    keff = k_h * math.sqrt(0.5 * D) / D  # N / m^1.5 for a mean pair: k sqrt(d_i d_j/(d_i+d_j)/d) sqrt(x/d)
    meff = M / 2
    t_hertz = 2.9432 * (1.25 * meff / keff) ** 0.4 * speeds ** -0.2  # 2.9432 x_max / v0
    np.testing.assert_allclose(times, t_hertz, rtol=0.01)
