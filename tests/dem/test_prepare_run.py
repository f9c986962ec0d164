"""Preparation (packing, cache) and the impact run (trajectory, resume, blow-up) on small scenes."""

import dataclasses

import numpy as np
import pytest
import xarray as xr

import dem.prepare as prep
from dem.engine import BlowUpError
from dem.run import run_impact, salvage_parts
from dem.scene import load_scene
from dem.trajectory import open_trajectory


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return tmp_path_factory.mktemp("packings")


@pytest.fixture(scope="module")
def small(cache):
    sc = load_scene("test_small")
    return sc, prep.prepare(sc, cache_dir=cache)


def test_settled_packing_is_random_close(small):
    sc, pk = small
    assert pk.attrs["cache_hit"] == 0
    # over the bed 1.5 d clear of walls, surface and floor: the attribute's window (4 d clear) is
    # only ~2 d tall in this 0.05 m bed, and a third of the seeds fell outside the band there
    m = 1.5 * sc.d_mean
    phi = prep.packing_fraction(pk.pos, pk.radius, pk.kind, x_min=-0.5 * sc.bed.width + m,
                                x_max=0.5 * sc.bed.width - m, z_min=m, z_max=pk.attrs["bed_depth"] - m)
    assert 0.78 < phi < 0.86  # 2D random packing of bidisperse disks (~0.80-0.84; a small bed is noisy)
    g = pk.kind == 0
    # inside the walls (a grain may sit up to ~0.15 d deep in the dimple between two wall particles)
    assert np.all(np.abs(pk.pos[g, 0]) + pk.radius[g] < 0.5 * sc.bed.width + 0.2 * sc.d_mean)
    assert pk.attrs["bed_depth"] == pytest.approx(sc.bed.depth, rel=0.15)
    top = pk.pos[g, 1] - pk.radius[g]
    assert abs(top[np.abs(pk.pos[g, 0]) < 0.02].min()) < 1.5 * sc.d_mean  # z = 0 at the free surface
    speed2 = np.sort(np.sum(pk.vel[g] ** 2, axis=1))  # settled: rattlers aside (prep.RATTLER_SHARE)
    assert np.sqrt(np.mean(speed2[:g.sum() - int(prep.RATTLER_SHARE * g.sum())])) < sc.preparation.settle_speed
    rho = pk.mass.sum() / (sc.bed.width * pk.attrs["bed_depth"])
    assert pk.attrs["rho_bar"] == pytest.approx(rho)


def test_second_prepare_uses_the_cache(small, cache, monkeypatch):
    sc, pk = small
    monkeypatch.setattr(prep, "build_packing", lambda *a, **k: pytest.fail("prepared again"))
    again = prep.prepare(sc, cache_dir=cache)
    assert again.attrs["cache_hit"] == 1
    np.testing.assert_array_equal(again.pos, pk.pos)
    # a different preparation (seed) is a different hash, so it is not taken from the cache
    assert prep.packing_hash(sc.replace(preparation={"seed": 4})) != prep.packing_hash(sc)
    assert prep.cached_packing_path(sc.replace(preparation={"seed": 4}), cache_dir=cache) is None


def test_scenes_of_one_bed_share_one_packing(small, cache, monkeypatch):
    """The packing depends on bed, contact, walls and preparation only: another intruder, another run
    length or frame rate, another scene name reuse it; another contact law or seed does not."""
    sc, pk = small
    monkeypatch.setattr(prep, "build_packing", lambda *a, **k: pytest.fail("prepared again"))
    other = sc.replace(intruder={"radius": 0.5 * sc.intruder.radius, "v0": 1.0, "density": 7000.0,
                                 "thickness": 0.002}, run={"duration": 0.05, "output_fps": 1000.0})
    other = dataclasses.replace(other, name="another_scene")
    assert prep.packing_hash(other) == prep.packing_hash(sc)
    again = prep.prepare(other, cache_dir=cache)
    assert again.attrs["cache_hit"] == 1
    np.testing.assert_array_equal(again.pos, pk.pos)
    for change in ({"contact": {"mu": 0.0}}, {"contact": {"model": "hertz"}}, {"preparation": {"seed": 9}},
                   {"bed": {"depth": 0.06}}):
        assert prep.packing_hash(sc.replace(**change)) != prep.packing_hash(sc), change
    assert prep.packing_file(sc, cache).name == f"packing-{prep.packing_hash(sc)}.nc"


def test_shipped_demo_packing_matches_its_scene():
    sc = load_scene("demo")
    path = prep.cached_packing_path(sc, cache_dir="/nonexistent")
    assert path is not None and path.parent == prep.PACKING_DIR


def test_impact_run_writes_a_valid_trajectory(small, cache, tmp_path):
    sc, pk = small
    out = run_impact(sc, tmp_path / "traj.nc", cache_dir=cache)
    ds = open_trajectory(out, load=True)
    assert not (tmp_path / "traj.nc.parts").exists()
    assert ds.attrs["rho_bar"] == pytest.approx(pk.attrs["rho_bar"])
    assert np.allclose(np.diff(ds["time"].values), 1 / 2333.0, rtol=1e-9)  # the output frame rate
    v = ds["intruder_v_z"].values
    assert v[0] == pytest.approx(sc.intruder.v0, rel=1e-6)
    assert v[-1] < 0.2 * sc.intruder.v0  # the bed stopped it
    depth = ds.attrs["penetration_depth_m"]
    assert 0.2 * sc.intruder.radius < depth < sc.bed.depth
    assert depth == pytest.approx(ds["intruder_z"].values[-1] + sc.intruder.radius)
    f = ds["force"].values
    assert np.all(f >= 0) and f[-1].max() > 0  # contact forces recorded (fringes for the renderer)
    assert np.max(np.abs(ds["intruder_force_z"].values)) > sc.intruder_mass * 9.81  # it was decelerated
    walls = ds["kind"].values == 1
    assert np.all(ds["v_x"].values[:, walls] == 0)


def test_resume_continues_bit_for_bit(small, cache, tmp_path):
    sc, _ = small
    sc = sc.replace(run={"stop": "duration", "duration": 0.012, "frames_per_chunk": 5})
    full = open_trajectory(run_impact(sc, tmp_path / "full.nc", cache_dir=cache), load=True)
    parts = run_impact(sc, tmp_path / "cut.nc", cache_dir=cache, max_frames=12)  # "interrupted"
    assert parts.exists() and not (tmp_path / "cut.nc").exists()
    cut = open_trajectory(run_impact(sc, tmp_path / "cut.nc", cache_dir=cache, resume=True), load=True)
    assert cut.sizes["time"] == full.sizes["time"]
    for name in ("x", "z", "omega", "force", "intruder_z"):
        np.testing.assert_array_equal(cut[name].values, full[name].values)


def test_blow_up_keeps_the_last_good_state(small, cache, tmp_path):
    sc, _ = small
    fast = sc.replace(intruder={"v0": 40.0}, run={"frames_per_chunk": 2})  # v0 > v_f = 30 m/s
    with pytest.raises(BlowUpError, match=r"blow-up at t = .*grain-intruder contact \(grain \d+ and the intruder.*"
                                          r"set \[contact\] v_f = .*checkpoint\.npz"):
        run_impact(fast, tmp_path / "boom.nc", cache_dir=cache)
    assert (tmp_path / "boom.nc.parts" / "checkpoint.npz").exists()
    assert not (tmp_path / "boom.nc").exists()
    with pytest.raises(FileNotFoundError, match="before its first chunk"):
        salvage_parts(tmp_path / "boom.nc", stop="blow-up", wall=1.0)  # no frame to keep


def test_frames_before_a_blow_up_can_be_salvaged(small, cache, tmp_path):
    """An engine stop (here v0 = 20 m/s on v_f = 30 m/s grains: a grain pair overlaps half a
    diameter after 2 ms) keeps its saved frames as a trajectory, its depth the last saved frame's."""
    sc, _ = small
    fast = sc.replace(intruder={"v0": 20.0}, run={"frames_per_chunk": 1})
    with pytest.raises(BlowUpError):
        run_impact(fast, tmp_path / "boom.nc", cache_dir=cache)
    parts = sorted((tmp_path / "boom.nc.parts").glob("part_*.nc"))
    assert len(parts) >= 2
    n_frames = 0
    for part in parts:
        with xr.open_dataset(part) as piece:
            n_frames += piece.sizes["time"]
            z_last = float(piece["intruder_z"].values[-1])
    out = salvage_parts(tmp_path / "boom.nc", stop="blow-up", wall=1.0)
    assert not (tmp_path / "boom.nc.parts").exists()
    ds = open_trajectory(out, load=True)
    assert ds.sizes["time"] == n_frames and np.all(np.diff(ds["time"].values) > 0)
    assert ds.attrs["penetration_depth_m"] == pytest.approx(z_last + sc.intruder.radius)
    assert ds.attrs["stop_reason"] == "engine stop: blow-up"


@pytest.mark.parametrize("name", ["test_small_ogive", "test_small_frictionless", "test_small_hertz"])
def test_other_models_run(name, cache, tmp_path):
    sc = load_scene(name).replace(run={"stop": "duration", "duration": 0.01})
    ds = open_trajectory(run_impact(sc, tmp_path / "t.nc", cache_dir=cache), load=True)
    assert ds.attrs["intruder_shape"] == sc.intruder.shape
    assert ds["intruder_v_z"].values[-1] < sc.intruder.v0  # slowed by the bed


def _max_overlap(pk):
    """Largest overlap of a grain with a grain or wall particle, of the pair's smaller diameter."""
    from scipy.spatial import cKDTree

    pairs = cKDTree(pk.pos).query_pairs(2 * pk.radius.max(), output_type="ndarray")
    pairs = pairs[(pk.kind[pairs[:, 0]] == 0) | (pk.kind[pairs[:, 1]] == 0)]
    i, j = pairs[:, 0], pairs[:, 1]
    x = pk.radius[i] + pk.radius[j] - np.hypot(*(pk.pos[i] - pk.pos[j]).T)
    return float(np.max(x / (2 * np.minimum(pk.radius[i], pk.radius[j]))))


def test_quasistatic_stiffening_leaves_the_bed_at_rest_as_the_dynamic_one(small):
    """The settled test_small bed taken as the soft bed of grains 4 x stiffer: the quasi-static stiff end
    (dem.prepare.stiffen_quasistatic) leaves it at rest, and at rest when released without drag, with
    overlaps shrunk by the stiffening and the packing fraction of prep-6's dynamic stiff end, in a
    fraction of its steps."""
    from dem.build import engine_for
    from dem.relax import residual
    from dem.stepper import P_DRAG

    sc, pk = small
    stiff = sc.replace(contact={"v_f": 2 * sc.contact.v_f}, preparation={"k_n": sc.k_n})
    assert prep.stiffens(stiff) and not prep.stiffens(sc)
    out = {}
    box = pk.pos - [0.0, pk.attrs["bed_depth"]]  # the preparation's coordinates: the floor's face at z = 0
    for how in ("dynamic", "quasistatic"):
        eng = engine_for(stiff, box, pk.vel, pk.radius, pk.kind, k_n=sc.k_n, drag=stiff.preparation.drag,
                         omega=pk.omega, energy=False)
        clock = prep._StageClock()
        eng = (prep.stiffen_quasistatic if how == "quasistatic" else prep.stiffen_dynamic)(eng, stiff, clock)
        packed = prep.finish(eng, stiff, clock, t_settle=0.0, t_settle2=0.0)
        force, _ = residual(eng, share=prep.RATTLER_SHARE)
        eng.prm[P_DRAG] = 0.0
        eng.step(int(0.005 / eng.dt))  # released: 5 ms of free dynamics at the run's stiffness
        speed = residual(eng, share=prep.RATTLER_SHARE)[1]
        m = 1.5 * sc.d_mean
        phi = prep.packing_fraction(packed.pos, packed.radius, packed.kind, x_min=-0.5 * sc.bed.width + m,
                                    x_max=0.5 * sc.bed.width - m, z_min=m, z_max=packed.attrs["bed_depth"] - m)
        out[how] = dict(phi=phi, overlap=_max_overlap(packed), speed=speed, force=force,
                        steps=clock.attrs_extra.get("prep_stiffen_steps"))
    qs, dyn = out["quasistatic"], out["dynamic"]
    assert qs["speed"] < stiff.preparation.settle_speed  # at rest after the release (rattlers aside)
    assert qs["speed"] < dyn["speed"] and qs["force"] < 0.02 < dyn["force"]  # net force of the weight
    assert qs["overlap"] < 2e-3 and qs["overlap"] < 2 * dyn["overlap"]  # of the smaller diameter
    assert qs["phi"] == pytest.approx(dyn["phi"], rel=2e-3)
    assert qs["steps"] < 20_000
