"""The ogive intruder (nose disk of radius R + rectangular tail 2R x L behind it): contacts on the
tail's flat faces, its corners and top, checked against an independent outline (docs/physics.md §1-2)."""

import math

import numpy as np
import pytest
from scipy.optimize import brentq

from dem.contact import pair_tables
from dem.damping import damping_coefficient
from dem.engine import Engine

D, M, G, KN = 0.005, 1.0e-4, 9.81, 1.0e6  # m, kg, m/s2, nondimensional
K = KN * M * G / D
TAU = math.pi * math.sqrt(D / (2 * G * KN))
RG = D / 2  # grain radius (m)
R, L = 0.01, 0.02  # nose radius and tail length (m)
MI = 10 * M  # a light intruder: its recoil is a tenth of the grain's speed
II = 0.5 * MI * R * R
ANGLE = 0.4  # rad: a tilted intruder, so body and lab frames differ


def rot(angle, v):
    """Body-frame vectors (..., 2) to the lab frame (the engine's sense: +x towards +z); -angle back."""
    c, s = np.cos(angle), np.sin(angle)
    v = np.asarray(v, float)
    return np.stack([c * v[..., 0] - s * v[..., 1], s * v[..., 0] + c * v[..., 1]], axis=-1)


def outline(b):
    """Signed distance (m) of body-frame points (..., 2) to the ogive's outline, and the outward
    normal there: the union of the nose disk and the tail [-R, R] x [-L, 0], as min of the two."""
    b = np.asarray(b, float)
    r = np.hypot(b[..., 0], b[..., 1])
    d_disk, n_disk = r - R, b / r[..., None]
    c = np.stack([np.clip(b[..., 0], -R, R), np.clip(b[..., 1], -L, 0.0)], axis=-1)
    gap = b - c
    d_out = np.hypot(gap[..., 0], gap[..., 1])
    depth = np.minimum(np.minimum(R - np.abs(b[..., 0]), b[..., 1] + L), -b[..., 1])
    d_rect = np.where(d_out > 0, d_out, -depth)
    n_rect = gap / np.where(d_out > 0, d_out, 1.0)[..., None]
    disk = d_disk <= d_rect
    return np.where(disk, d_disk, d_rect), np.where(disk[..., None], n_disk, n_rect)


def analytic_restitution(meff, e_n):
    """Restitution and contact duration (s) of the linear law with the engine's default ending
    (force floored at zero) for the reduced mass ``meff`` (kg); as tests/dem/test_collision.py,
    with the pair's own dashpot c sqrt(k m_eff) (dem.contact.dashpot)."""
    w0 = math.sqrt(K / meff)
    b = 0.5 * damping_coefficient(e_n, "force", False) * w0
    if b == 0:
        return 1.0, math.pi / w0
    wd = math.sqrt(w0 ** 2 - b ** 2)
    def x(t):
        return math.exp(-b * t) * math.sin(wd * t) / wd

    def v(t):
        return math.exp(-b * t) * (wd * math.cos(wd * t) - b * math.sin(wd * t)) / wd

    ts = brentq(lambda t: w0 ** 2 * x(t) + 2 * b * v(t), 0.5 * math.pi / wd, math.pi / wd)
    return -v(ts), ts - x(ts) / v(ts)


def engine(b, vb, *, e_n=1.0, mu=0.0, friction=False, shape="ogive", fixed=False, gravity_b=(0.0, 0.0),
           fraction=200):
    """One grain at body position ``b`` with body velocity ``vb`` and the intruder at rest at the
    origin, tilted by ANGLE; gravity given in the body frame."""
    gn, mut = pair_tables(e_n=e_n, mu=mu, wall_e_n=0.5, wall_mu=mu)
    p, v = rot(ANGLE, b), rot(ANGLE, vb)
    intr = dict(x=0.0, z=0.0, radius=R, mass=MI, inertia=II, shape=shape, tail_length=L, angle=ANGLE,
                fixed=fixed)
    return Engine(p[None], v[None], [RG], [M], [0], k=K, dt=TAU / fraction, e_n=gn, mu=mut, d_mean=D,
                  friction=friction, gravity=tuple(rot(ANGLE, gravity_b)), intruder=intr)


def record(eng, nsteps, every=1):
    """Grain position, velocity and contact force, and intruder q, u after every ``every`` steps."""
    out = {k: [] for k in ("pos", "vel", "frc", "q", "u", "w")}
    for _ in range(nsteps // every):
        eng.step(every)
        for name, a in (("pos", eng.pos[0]), ("vel", eng.vel[0]), ("frc", eng.frc[0]), ("q", eng.q),
                        ("u", eng.u), ("w", eng.w[0])):
            out[name].append(np.array(a, copy=True))
    return {k: np.array(v) for k, v in out.items()}


def body(rec):
    """The recorded grain centre in the intruder's body frame."""
    return rot(-rec["q"][:, 2], rec["pos"] - rec["q"][:, :2])


FACES = {  # grain start (body frame, just off the face) and the face's outward normal
    "right": ((R + RG + 0.01 * D, -0.5 * L), (1.0, 0.0)),
    "left": ((-(R + RG + 0.01 * D), -0.3 * L), (-1.0, 0.0)),
    "top": ((0.4 * R, -(L + RG + 0.01 * D)), (0.0, -1.0)),
}


@pytest.mark.parametrize("e_n", [1.0, 0.5])
@pytest.mark.parametrize("face", sorted(FACES))
def test_tail_face_reflects_the_normal_velocity(face, e_n):
    """mu = 0: the normal relative velocity reverses with the restitution of the contact-ending
    rule, the tangential velocity is untouched, the force is along the face's normal, and the
    momentum of grain + free intruder is conserved to round-off."""
    b0, nb = FACES[face]
    nb = np.array(nb)
    tb = np.array([-nb[1], nb[0]])
    eng = engine(b0, -1.0 * nb + 0.3 * tb, e_n=e_n)
    n, t = rot(ANGLE, nb), rot(ANGLE, tb)
    p0 = M * eng.vel[0] + MI * eng.u[:2]
    vn0 = (eng.vel[0] - eng.u[:2]) @ n
    rec = record(eng, 700)
    touching = np.abs(rec["frc"]).sum(axis=1) > 0
    assert 100 < touching.sum() < 600 and not touching[-1]  # one resolved contact, now over
    meff = M * MI / (M + MI)
    e_ref, _ = analytic_restitution(meff, e_n)
    assert -((rec["vel"][-1] - rec["u"][-1, :2]) @ n) / vn0 == pytest.approx(e_ref, rel=0.01)
    assert abs(rec["vel"][-1] @ t - 0.3) < 1e-12  # no tangential force on the grain
    f = rec["frc"][touching]
    fm = np.linalg.norm(f, axis=1)
    assert np.all(f @ n > 0)  # pushes the grain out of the face
    np.testing.assert_allclose(f @ t, 0.0, atol=1e-12 * fm.max())  # along the face normal
    # and the same normal as the independent outline at the grain's centre
    sd, nrm = outline(body(rec)[touching])
    np.testing.assert_allclose(nrm, np.broadcast_to(nb, nrm.shape), atol=1e-12)
    assert np.all(sd < RG)
    p = M * rec["vel"] + MI * rec["u"][:, :2]
    np.testing.assert_allclose(p, np.broadcast_to(p0, p.shape), rtol=0, atol=1e-14 * M)
    # without friction the engine gives the intruder no rotation: its angle stays fixed
    assert np.all(rec["q"][:, 2] == ANGLE) and np.all(rec["u"][:, 2] == 0.0)


def _contact_times(gap, times):
    """Contact start and end (s) from the gap (m, positive apart), interpolated between steps."""
    i0 = np.flatnonzero(gap <= 0)[0]
    i1 = np.flatnonzero(gap <= 0)[-1]
    t0 = times[i0 - 1] + (times[i0] - times[i0 - 1]) * gap[i0 - 1] / (gap[i0 - 1] - gap[i0])
    t1 = times[i1] + (times[i1 + 1] - times[i1]) * (-gap[i1]) / (gap[i1 + 1] - gap[i1])
    return t0, t1


@pytest.mark.parametrize("phi", [0.0, 1.0])
@pytest.mark.parametrize("e_n", [1.0, 0.5])
def test_nose_hit_is_a_disk_collision(e_n, phi):
    """A grain hitting the nose (along the axis, phi = 0, or 1 rad off it) bounces as off the disk
    intruder of the same radius: same restitution and collision time, both the analytic ones."""
    nb = np.array([math.sin(phi), math.cos(phi)])  # the nose points to +z in the body frame
    res = {}
    for shape in ("disk", "ogive"):
        eng = engine((R + RG + 0.01 * D) * nb, -1.0 * nb, e_n=e_n, shape=shape)
        n = rot(ANGLE, nb)
        vn0 = (eng.vel[0] - eng.u[:2]) @ n
        rec = record(eng, 700)
        gap = np.linalg.norm(rec["pos"] - rec["q"][:, :2], axis=1) - R - RG
        times = TAU / 200 * np.arange(1, gap.size + 1)
        t0, t1 = _contact_times(gap, times)
        rel = rec["vel"][-1] - rec["u"][-1, :2]
        res[shape] = (-(rel @ n) / vn0, t1 - t0, rel @ rot(ANGLE, [-nb[1], nb[0]]))
    e_ref, t_ref = analytic_restitution(M * MI / (M + MI), e_n)
    assert res["ogive"] == pytest.approx(res["disk"], rel=1e-9, abs=1e-12)
    assert res["ogive"][0] == pytest.approx(e_ref, rel=0.01)
    assert res["ogive"][1] == pytest.approx(t_ref, rel=0.01)
    assert abs(res["ogive"][2]) < 1e-12  # central: no tangential velocity gained


def _angular_momentum(rec, point, spin_inertia):
    """About the fixed ``point``: orbital of grain and intruder, plus both spins."""
    eg, ei = rec["pos"] - point, rec["q"][:, :2] - point
    lg = M * (eg[:, 0] * rec["vel"][:, 1] - eg[:, 1] * rec["vel"][:, 0])
    li = MI * (ei[:, 0] * rec["u"][:, 1] - ei[:, 1] * rec["u"][:, 0])
    return lg + li + II * rec["u"][:, 2] + spin_inertia * rec["w"]


@pytest.mark.parametrize("mu", [0.0, 0.5])
@pytest.mark.parametrize("shape, where", [("ogive", "tail"), ("ogive", "nose"), ("disk", "nose")])
def test_off_centre_hit_conserves_angular_momentum(shape, where, mu):
    """The frictional engine lets the intruder rotate (the frictionless one does not: see the test
    above): a hit on the tail, off its centre, spins it; angular momentum about a fixed point and
    linear momentum are conserved to round-off, with friction too (grain and intruder spins)."""
    nb = np.array([1.0, 0.0]) if where == "tail" else np.array([math.sin(0.6), math.cos(0.6)])
    b0 = (R + RG + 0.01 * D) * nb + ([0.0, -0.8 * L] if where == "tail" else 0.0)
    tb = np.array([-nb[1], nb[0]])
    eng = engine(b0, -1.0 * nb + 0.5 * tb, mu=mu, friction=True, shape=shape)
    spin_inertia = 1.0 / eng.iinv[0]
    point = np.array([0.03, -0.05])
    rec0 = {k: np.array(v) for k, v in (("pos", eng.pos[:1]), ("vel", eng.vel[:1]), ("q", eng.q[None]),
                                        ("u", eng.u[None]), ("w", eng.w[:1]))}  # copies: the engine steps in place
    l0 = _angular_momentum(rec0, point, spin_inertia)[0]
    e0 = eng.kinetic_energy()
    rec = record(eng, 700)
    assert np.abs(rec["frc"]).sum(axis=1)[-1] == 0 and np.abs(rec["frc"]).sum() > 0  # a contact, now over
    scale = M * 1.0 * np.linalg.norm(rec0["pos"][0] - point)
    np.testing.assert_allclose(_angular_momentum(rec, point, spin_inertia), l0, rtol=0, atol=1e-12 * scale)
    p = M * rec["vel"] + MI * rec["u"][:, :2]
    np.testing.assert_allclose(p, np.broadcast_to(M * rec0["vel"][0], p.shape), rtol=0, atol=1e-14 * M)
    if where == "tail":
        # the push on the face (at body z = -0.8 L) spins the intruder: I omega = lever x impulse
        impulse = MI * rec["u"][-1, :2]
        lever = rot(ANGLE, [R, -0.8 * L])
        expected = (lever[0] * impulse[1] - lever[1] * impulse[0]) / II
        assert abs(rec["u"][-1, 2]) > 1.0  # rad/s: it does turn
        assert rec["u"][-1, 2] == pytest.approx(expected, rel=0.03 if mu else 0.01)
    if mu == 0:
        assert eng.kinetic_energy() == pytest.approx(e0, rel=2e-3)  # e_n = 1 and no friction: elastic


# sliding along the outline under a gravity that presses the grain onto it (fixed intruder, mu = 0)
GS = 100.0  # m/s2: weak enough (v^2 / r_grain = 400 m/s2) that the grain flies off a corner
SLIDES = {  # start (body frame, grain centre, before the overlap), velocity (1 m/s), gravity, travel (m)
    "side past the tail's top corner": ((R + RG, -L + RG), (0.0, -1.0), (-GS, 0.0), 3 * RG),
    "side past the nose junction": ((R + RG, -0.2 * L), (0.0, 1.0), (-GS, 0.0), 0.2 * L + 0.8 * R),
    "top past its corner": ((0.2 * R, -L - RG), (1.0, 0.0), (0.0, GS), 0.8 * R + 2 * RG),
}


@pytest.mark.parametrize("case", sorted(SLIDES))
def test_sliding_past_an_edge(case):
    """The grain slides off the face without getting stuck; the force always points out of the
    outline along its normal at the grain (the corner's normal is the direction from the corner);
    the overlap never exceeds the resting one; energy is conserved (e_n = 1)."""
    b0, vb, gb, travel = SLIDES[case]
    g = np.array(gb)
    x_rest = M * np.linalg.norm(g) / K  # overlap (m) that carries the grain's weight
    b0 = np.array(b0) + x_rest * g / np.linalg.norm(g)
    eng = engine(b0, vb, fixed=True, gravity_b=gb, fraction=50)
    assert outline(b0)[0] == pytest.approx(RG - x_rest, rel=1e-9)
    vb = np.array(vb)

    def energy(rec):
        sd, _ = outline(body(rec))
        x = np.clip(RG - sd, 0.0, None)
        return (0.5 * M * np.sum(rec["vel"] ** 2, axis=1) - M * rec["pos"] @ rot(ANGLE, g)
                + 0.5 * K * x ** 2)

    e0 = energy({"pos": eng.pos[:1], "vel": eng.vel[:1], "q": eng.q[None]})
    rec = record(eng, 20000, every=10)
    bb = body(rec)
    sd, nrm = outline(bb)
    ended = np.flatnonzero(((bb - b0) @ vb >= travel) & (sd > RG))
    assert ended.size, "the grain got stuck on the outline"
    # nothing holds it back along its way: it is clear of the outline in travel / speed
    assert (ended[0] + 1) * 10 * eng.dt <= travel / 1.0 + 10 * eng.dt
    assert np.all(rec["vel"] @ rot(ANGLE, vb) >= 1.0 - 1e-9)
    f = rec["frc"]
    touching = np.linalg.norm(f, axis=1) > 0
    assert touching[0] and not touching[-1]
    np.testing.assert_array_equal(touching, sd < RG)  # force exactly while the outlines overlap
    fl = rot(ANGLE, nrm[touching])
    fm = np.linalg.norm(f[touching], axis=1)
    assert np.all(np.sum(f[touching] * fl, axis=1) > 0)  # out of the intruder
    np.testing.assert_allclose(f[touching, 0] * fl[:, 1] - f[touching, 1] * fl[:, 0], 0.0,
                               atol=1e-9 * fm.max())  # along the outline's normal
    assert np.max(RG - sd) < 1.01 * x_rest
    np.testing.assert_allclose(energy(rec), e0[0], rtol=1e-6)


def test_small_ogive_scene_runs_with_no_grain_inside(tmp_path):
    """The test_small_ogive impact (as dem.run sets it up) until the tail is in the bed: no blow-up
    (overlap bound, non-finite state, energy growth), the tail's flat sides carried contacts, and
    no grain centre ever lay inside the intruder's outline (checked every 8 steps)."""
    from dem.build import engine_for
    from dem.prepare import prepare
    from dem.run import frame_steps, place_intruder
    from dem.scene import load_scene

    sc = load_scene("test_small_ogive")
    assert sc.tail_length == L and sc.intruder.radius == R
    pk = prepare(sc, cache_dir=tmp_path)
    eng = engine_for(sc, pk.pos, pk.vel, pk.radius, pk.kind, intruder=place_intruder(sc, pk.pos, pk.radius, pk.kind),
                     omega=pk.omega)
    eng.dt = eng.prm[0] = frame_steps(sc)[0]

    def energy():
        return eng.kinetic_energy() + eng.potential_energy() + eng.elastic_energy()

    e0, ke0 = energy(), eng.kinetic_energy()
    min_clearance, on_tail = np.inf, 0
    while eng.time < 0.07:  # s: the nose is fully in the bed after ~0.03 s, the tail half in at the end
        eng.step(8)  # raises BlowUpError on an overlap beyond the bound or a non-finite state
        q, g = eng.q, eng.kind == 0  # (a rebuild re-sorts the particle arrays)
        rad = eng.rad[g]
        b = rot(-q[2], eng.pos[g] - q[:2])
        sd, _ = outline(b)
        min_clearance = min(min_clearance, float(np.min(sd / rad)))
        on_tail += int(np.sum((sd < rad) & (b[:, 1] < 0) & (np.abs(b[:, 0]) >= R)))  # touching a flat side
        assert energy() < e0 + 0.02 * ke0  # the bed only dissipates
    assert min_clearance > 0.8  # centres outside, overlaps under a fifth of a radius
    assert on_tail > 50  # grain-samples (222 measured)
    assert eng.q[1] > 0.015  # m: the nose centre 1.5 R below the free surface
