"""Sleeping grains (dem.sleep, docs/physics.md §2 "Sleeping grains"): a frozen pack carries its load,
an awake neighbour wakes what it strikes, an impact goes as without sleeping (within the spread of
perturbed runs), the state survives a checkpoint, the energy budget still closes, bad keys are named."""

import numpy as np
import pytest

from dem.build import engine_for
from dem.engine import Engine
from dem.prepare import prepare
from dem.run import frame_steps, place_intruder
from dem.scene import G, SceneError, load_scene
from dem.sleep import AWAKE

ON = {"sleep": "on"}


@pytest.fixture(scope="module")
def pack():
    """test_small's bed (153 grains) relaxed with drag to a pack at rest (max speed ~2 mm/s): (scene, packing,
    positions, steps per frame)."""
    sc = load_scene("test_small")
    pk = prepare(sc)
    _, nper = frame_steps(sc)
    eng = engine_for(sc, pk.pos, pk.vel, pk.radius, pk.kind, omega=pk.omega, drag=100.0)
    eng.step(100 * nper)
    return sc, pk, eng.ordered("pos"), nper


def _engine(sc, pk, pos, nper, run=None, extra=None, threads=None):
    """An engine of the relaxed pack at rest (``extra``: one more grain, (x, z, v_z, radius))."""
    sc = sc.replace(run=run or {})
    vel, rad, kind = np.zeros_like(pos), pk.radius, pk.kind
    if extra is not None:
        x, z, vz, r = extra
        pos, rad, kind = np.vstack([pos, [x, z]]), np.append(rad, r), np.append(kind, 0)
        vel = np.vstack([vel, [0.0, vz]])
    return engine_for(sc, pos, vel, rad, kind, sleep_every=nper, threads=threads)


def _total(eng):
    return sum(eng.energies().values())


def test_pack_at_rest_sleeps_in_place_and_carries_its_weight(pack):
    """Every grain of a pack at rest falls asleep; from then on nothing moves, the recorded contact forces
    stay as they were (the frozen contacts are still springs), every grain's net force is below the wake
    threshold, half its weight (the pack carries its weight through its contacts), and the forces are those of the
    same pack without sleeping (which creeps on: within 3 % in sum)."""
    sc, pk, pos, nper = pack
    eng = _engine(sc, pk, pos, nper, ON)
    ref = _engine(sc, pk, pos, nper)
    for e in (eng, ref):
        for _ in range(20):
            e.step(nper, record=True)
    g = eng.ordered("kind") == 0
    assert eng.nfrozen == g.sum()
    p10, f10, e10 = eng.ordered("pos"), eng.ordered("fmag"), _total(eng)
    for _ in range(10):
        eng.step(nper, record=True)
    assert eng.nfrozen == g.sum() and np.array_equal(eng.ordered("pos"), p10)
    np.testing.assert_allclose(eng.ordered("fmag"), f10, rtol=1e-12)
    assert _total(eng) == pytest.approx(e10, rel=1e-12, abs=1e-15)
    mg = G * eng.mass[eng.kind == 0]
    assert np.all(np.hypot(*eng.fnet[eng.kind == 0, :2].T) < sc.run.sleep_force * mg)
    assert f10[g].sum() > 10 * mg.sum()  # loaded contacts, not grains barely touching
    assert f10[g].sum() == pytest.approx(ref.ordered("fmag")[g].sum(), rel=0.03)


def test_struck_grain_wakes_and_the_pack_pushes_back(pack):
    """A grain dropped at 0.5 m/s onto the frozen pack: the grains it strikes wake, it does not sink into
    the pack, and it bounces as on the pack without sleeping (height within 0.1 d after 40 ms)."""
    sc, pk, pos, nper = pack
    g = pk.kind == 0
    top = pos[g, 1] - pk.radius[g]
    x0 = float(pos[g][np.argmin(np.abs(pos[g, 0]))][0])
    drop = (x0, float(top.min()) - 0.006, 0.5, 0.0025)
    runs = {}
    for key, run in (("on", ON), ("off", None)):
        eng = _engine(sc, pk, pos, nper, run, extra=drop)
        zs, woke = [], []
        for _ in range(100):
            eng.step(nper)
            zs.append(eng.ordered("pos")[-1, 1])
            woke.append((eng.ordered("awake")[:-1][g] > 0).sum())
        runs[key] = np.array(zs), np.array(woke), eng
    zs, woke, eng = runs["on"]
    assert woke[5] < 0.2 * g.sum()  # the pack fell asleep before the drop landed ...
    assert woke.max() > woke[5] + 3  # ... and woke where it was struck
    struck = np.argsort(np.hypot(pos[g, 0] - x0, pos[g, 1] - top.min()))[:1]
    assert np.abs(eng.ordered("pos")[:-1][g][struck] - pos[g][struck]).max() > 1e-7  # it moved: it was woken
    assert zs.max() < top.min() + 0.2 * sc.d_mean  # never sank into the pack
    np.testing.assert_allclose(zs, runs["off"][0], atol=0.1 * sc.d_mean)


def _impact(sc, pk, nper, frames, run=None, sigma=0.0, seed=0):
    sc = sc.replace(run=run or {})
    vel = pk.vel.copy()
    if sigma:
        g = pk.kind == 0
        vel[g] += np.random.default_rng(seed).normal(scale=sigma, size=(g.sum(), 2))
    eng = engine_for(sc, pk.pos, vel, pk.radius, pk.kind, intruder=place_intruder(sc, pk.pos, pk.radius, pk.kind),
                     omega=pk.omega, sleep_every=nper)
    eng.dt = eng.prm[0] = frame_steps(sc)[0]
    eng.step(0, record=True)
    e0, z, frozen = _total(eng), [], 0
    for _ in range(frames):
        eng.step(nper, record=True)
        z.append(eng.q[1] + sc.intruder.radius)
        frozen = max(frozen, eng.nfrozen)
    return np.array(z), frozen, _total(eng) - e0


def test_impact_depth_within_the_spread_of_perturbed_runs():
    """test_small struck at 1 m/s with grains sleeping beyond 1.5 intruder radii: the depth at 10, 20 and
    40 ms differs from the run without sleeping by at most 3 s.d. of 3 runs whose grain velocities were
    perturbed by 1 mm/s (half the sleep speed: what freezing a grain changes) plus 0.05 mm; the bed is
    chaotic from ~10 ms on (docs/physics.md §2, "Time-step convergence"), so one run cannot be closer."""
    sc = load_scene("test_small")
    pk = prepare(sc)
    _, nper = frame_steps(sc)
    frames = [22, 46, 92]  # after 10, 20, 40 ms
    z_off, _, _ = _impact(sc, pk, nper, 93)
    z_on, frozen, de = _impact(sc, pk, nper, 93, {**ON, "sleep_reach": 1.5})
    spread = np.std([_impact(sc, pk, nper, 93, sigma=1e-3, seed=s)[0] for s in (1, 2, 3)], axis=0, ddof=1)
    assert frozen > 10  # it slept
    diff = np.abs(z_on - z_off)[frames]
    assert np.all(diff <= 3 * spread[frames] + 5e-5), (diff, spread[frames])
    impact = 0.5 * sc.intruder_mass * sc.intruder.v0 ** 2
    assert abs(de) < 2e-3 * impact  # the budget closes with the frozen grains' energy booked


@pytest.mark.parametrize("name", ["test_small_hertz", "test_small_frictionless", "test_small_ogive"])
def test_every_law_and_shape_sleeps_and_keeps_its_budget(name):
    """Hertz, frictionless and the ogive intruder with sleeping (reach 1.5, 5 mm/s): grains sleep (few in the
    frictionless bed, which keeps moving), the intruder goes as deep as without to 20 % by 20 ms, and the
    energy budget closes (1 % of the impact energy)."""
    sc = load_scene(name)
    pk = prepare(sc)
    _, nper = frame_steps(sc)
    z_off, _, _ = _impact(sc, pk, nper, 47)
    z_on, frozen, de = _impact(sc, pk, nper, 47, {**ON, "sleep_reach": 1.5, "sleep_speed": 0.005})
    assert frozen >= 2
    assert z_on[-1] == pytest.approx(z_off[-1], rel=0.2)
    assert abs(de) < 0.01 * 0.5 * sc.intruder_mass * sc.intruder.v0 ** 2


def test_checkpoint_round_trip_keeps_the_sleep_state(pack):
    """state_dict / load_state mid-run, some grains frozen and some awake: the restored engine goes on bit
    for bit, sleep state included; and two threads give the one thread's run to round-off."""
    sc, pk, pos, nper = pack
    g = pk.kind == 0
    x0 = float(pos[g][np.argmin(np.abs(pos[g, 0]))][0])
    drop = (x0, float((pos[g, 1] - pk.radius[g]).min()) - 0.006, 0.5, 0.0025)
    a = _engine(sc, pk, pos, nper, ON, extra=drop)
    for _ in range(30):
        a.step(nper, record=True)
    assert 0 < a.nfrozen < g.sum() and (a.awake == AWAKE).any()
    st = a.state_dict()
    b = _engine(sc, pk, pos, nper, ON, extra=drop)
    b.load_state(st)
    for e in (a, b):
        for _ in range(5):
            e.step(nper, record=True)
    for name in ("pos", "vel", "awake", "fnet", "calm", "fmag", "ediss"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    two = _engine(sc, pk, pos, nper, ON, extra=drop, threads=2)
    one = _engine(sc, pk, pos, nper, ON, extra=drop, threads=1)
    for e in (one, two):
        for _ in range(10):
            e.step(nper)
    assert 0 < one.nfrozen
    assert two.bounds.size == 3
    np.testing.assert_allclose(one.ordered("pos"), two.ordered("pos"), rtol=0, atol=1e-9 * sc.d_mean)


@pytest.mark.parametrize("key, value, says", [
    ("sleep", "yes", "[run] sleep must be one of 'off', 'on'"),
    ("sleep_speed", -0.001, "[run] sleep_speed must be a number in m/s"),
    ("sleep_frames", 0, "[run] sleep_frames must be a whole number"),
    ("sleep_frames", 2.5, "[run] sleep_frames must be a whole number"),
    ("sleep_force", 0.0, "[run] sleep_force must be a number"),
    ("sleep_reach", 0.5, "[run] sleep_reach must be a number"),
    ("wake_speed", 0.001, "[run] wake_speed = 0.001 m/s must exceed sleep_speed"),
])
def test_bad_sleep_keys_are_named(key, value, says):
    with pytest.raises(SceneError) as err:
        load_scene("test_small").replace(run={key: value})
    assert says in str(err.value) and "\n" not in str(err.value)


def test_bad_engine_sleep_switches_are_named():
    kw = dict(k=1.0, dt=1e-4, e_n=np.full((3, 3), 0.5), mu=np.full((3, 3), 0.5), d_mean=0.005)
    good = dict(speed=0.002, force=0.5, frames=3, every=10, reach=3.0, wake_speed=0.02)
    args = (np.zeros((1, 2)), np.zeros((1, 2)), [0.0025], [1e-4], [0])
    for bad, says in (({**good, "frames": 0}, "sleep frames = 0"), ({"speed": 1.0}, "exactly the keys"),
                      ({**good, "wake_speed": 0.001}, "wake_speed = 0.001 m/s must exceed")):
        with pytest.raises(ValueError, match=says):
            Engine(*args, sleep=bad, **kw)
