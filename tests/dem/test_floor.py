"""Impacts that reach the floor: a grain pinched between a heavy intruder and the floor is a large
but stable overlap (the run goes on, warned once), while an unstable time step still stops the run
naming the contact and a fix that works (dem.stability)."""

import logging
import math
import re

import numpy as np
import pytest

from dem.contact import pair_tables
from dem.engine import BlowUpError, Engine
from dem.run import scene_fix
from dem.scene import load_scene
from dem.stability import collision_time

D, MG, K = 0.005, 1.0e-4, 2.0e4  # grain diameter (m), mass of a D grain (kg), stiffness (N/m)
R, MI = 5 * D, 300 * MG  # intruder radius (m) and mass (kg): 300 grains, as test_small's intruder (317)
TAU_S = collision_time(0.5 * MG * 0.86 ** 2, K)  # the two small grains (d = 0.86 D), the stiffest (s)


def _engine(pos, rad, kind, *, dt_fraction=0.02, gravity=(0.0, 9.81), v0=1.0, z0):
    """A frictionless system (grains and walls mu = 0) with the intruder at (0, z0) moving down at v0."""
    en, mu = pair_tables(e_n=0.5, mu=0.0, wall_e_n=0.1, wall_mu=0.0)
    rad = np.asarray(rad, float)
    return Engine(pos, np.zeros((len(rad), 2)), rad, MG * (2 * rad / D) ** 2, kind, k=K, dt=dt_fraction * TAU_S,
                  e_n=en, mu=mu, d_mean=D, friction=False, gravity=gravity,
                  intruder=dict(x=0.0, z=z0, v_z=v0, radius=R, mass=MI))


def _thin_layer(**kw):
    """Two loose rows of bidisperse grains (seeded) on a floor of touching wall particles at z = 0."""
    rng = np.random.default_rng(16)
    xw = np.arange(-14, 15) * D
    floor = np.column_stack([xw, np.zeros_like(xw)])
    xg = np.arange(-6, 7) * 1.1 * D
    grains = np.vstack([np.column_stack([xg, np.full_like(xg, -z)]) for z in (1.0 * D, 2.05 * D)])
    grains[:, 0] += rng.uniform(-0.04, 0.04, len(grains)) * D
    rad = np.concatenate([np.full(len(floor), D / 2), rng.choice([0.43 * D, 0.5 * D], len(grains))])
    kind = np.concatenate([np.ones(len(floor), int), np.zeros(len(grains), int)])
    return _engine(np.vstack([floor, grains]), rad, kind, z0=-2.6 * D - R - 0.5 * D, **kw)


def _run(eng, t_end, every=20):
    """Step to ``t_end`` (s); the intruder's (z, v_z) every ``every`` steps and the energy at the end."""
    track = []
    while eng.time < t_end:
        eng.step(every)
        track.append((eng.q[1], eng.u[1]))
    return np.array(track)


def test_grain_pinched_under_the_intruder_is_a_large_stable_overlap(caplog):
    """Head-on column, gravity off: intruder (300 grains' mass) -> grain -> wall particle.  The two
    contacts in series are a spring k/2 against the intruder's mass, so each contact peaks at
    x = v sqrt(M / 2k) = 0.17 d (undamped; m / M = 1/300): beyond the old 0.1 d guard, which
    stopped such runs as blow-ups, and resolved by ~50 steps per collision of the grain."""
    floor = [[-D, 0.0], [0.0, 0.0], [D, 0.0]]
    eng = _engine(floor + [[0.0, -D]], [D / 2] * 4, [1, 1, 1, 0], gravity=(0.0, 0.0), z0=-D - D / 2 - R - 0.1 * D)
    e0 = eng.kinetic_energy()
    peak, vmin = 0.0, 1.0
    with caplog.at_level(logging.WARNING, logger="dem.stability"):
        while eng.time < 0.02:
            eng.step(10)
            peak = max(peak, R + D / 2 - math.hypot(*(eng.pos[eng.pid == 3][0] - eng.q[:2])))
            vmin = min(vmin, eng.u[1])
    x_series = 1.0 * math.sqrt(MI / (2 * K))
    assert 0.85 < peak / x_series < 1.0  # damping takes a little off the undamped peak
    assert peak / D > 0.15 and eng.max_overlap[0] > 0.1
    assert re.search(r"grain-intruder contact \(grain 3 and the intruder.*overlapping 0\.1\d* of the smaller "
                     r"diameter.*large but resolved \(\d+ steps per collision", caplog.text)
    assert caplog.text.count("large but resolved") == 1  # warned once
    assert -1.0 < vmin < -0.5  # it rebounds (weakly damped: the dashpots are set for the grain's mass)
    assert eng.kinetic_energy() + eng.elastic_energy() < e0  # energy only dissipated


def test_frictionless_intruder_through_a_thin_layer_reaches_the_floor_and_rebounds():
    """Frictionless grains squeeze aside under a 1 m/s intruder that meets the floor through them: the
    run completes (no blow-up), the floor holds it (overlaps under half a wall diameter), it
    rebounds or comes to rest, and the energy fell."""
    eng = _thin_layer()
    e0 = eng.kinetic_energy() + eng.potential_energy() + eng.elastic_energy()
    track = _run(eng, 0.04)
    floor_top = -D / 2
    assert np.max(track[:, 0]) + R > floor_top - D  # it reached the floor (through at most a grain)
    assert np.max(track[:, 0]) + R < floor_top + 0.5 * D  # and did not pass through it
    assert track[-1, 1] < 0.05  # rebounding, or at rest
    assert eng.kinetic_energy() + eng.potential_energy() + eng.elastic_energy() < e0


def test_unstable_time_step_stops_naming_the_contact_and_the_fix_works():
    """dt = 0.7 of the stiffest collision time (beyond one pair's bound 2/pi): the engine stops
    naming the contact type, the pair and the time step to use; with that step the run completes."""
    eng = _thin_layer(dt_fraction=0.7)
    with pytest.raises(BlowUpError) as err:
        _run(eng, 0.04)
    msg = str(err.value)
    assert err.value.cause == "time step" and err.value.fix == {"dt_fraction": 0.1}
    assert re.search(r"(grain-grain|grain-wall|grain-intruder|intruder-wall) contact \((grain \d+|the intruder) "
                     r"and (grain \d+|wall \d+|the intruder)", msg), msg
    dt = float(re.search(r"lower dt_fraction to 0\.1 \(time step (\S+) s\)", msg).group(1))
    assert dt == pytest.approx(0.1 * TAU_S, rel=1e-2)
    again = _thin_layer(dt_fraction=dt / TAU_S)
    track = _run(again, 0.04)
    assert track[-1, 1] < 0.05


def test_blow_up_fix_in_the_scene_keys():
    """The engine's fix (a dt_fraction, or a stiffness factor s) as the key the scene sets:
    k_n and force_1pct scale with s, v_f with sqrt(s) (k ~ v_f^2)."""
    sc = load_scene("test_small")
    assert scene_fix(sc, {"dt_fraction": 0.1}).startswith("set [run] dt_fraction = 0.1 (now 0.02")
    assert scene_fix(sc, {"stiffness_factor": 4.0}).startswith("set [contact] v_f = 60 (now 30")
    assert scene_fix(sc.replace(contact={"v_f": None, "k_n": 1e4}), {"stiffness_factor": 4.0}).startswith(
        "set [contact] k_n = 4e+04")
    assert scene_fix(sc, {}) == ""
