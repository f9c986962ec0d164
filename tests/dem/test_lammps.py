"""The LAMMPS engine (dem/lammps.py) against the scene's laws and granflow's engine: restitution per
pair type, the same tiny impact in both engines, packings through LAMMPS data files and back."""

import math

import numpy as np
import pytest

import dem.lammps as lm
from dem.damping import damping_coefficient
from dem.prepare import prepare
from dem.scene import load_scene
from dem.trajectory import ENERGY

REASON = lm.lammps_available()
needs_lammps = pytest.mark.skipif(REASON is not None, reason=f"LAMMPS not usable here: {REASON}")


def test_dashpots_are_granflows_for_every_pair(caplog):
    """Linear: eta = c sqrt(k m_eff) with dem.damping's c for each pair's own m_eff; Hertz: the
    coeff_restitution e' that gives the same c (e_n itself for the overlap ending); beyond its reach
    (the walls' 0.1 with the force ending) the strongest, warned with the restitution it realises."""
    sc = load_scene("test_small")
    types = lm.AtomTypes((0.00215, 0.003), (1e-5, 2e-5), 1e-3)
    for ending in ("force", "overlap"):
        lines = lm.pair_coeffs(sc.replace(contact={"ending": ending}), types)
        for line in lines:
            a, b, eta = int(line.split()[1]), int(line.split()[2]), float(line.split()[5])
            e = sc.walls.e_n if types.wall in (a, b) else sc.contact.e_n
            assert eta == pytest.approx(damping_coefficient(e, ending, False) * math.sqrt(sc.k * types.m_eff(a, b)),
                                        rel=1e-12), line
    hertz = sc.replace(contact={"model": "hertz", "ending": "overlap"})
    e_prime = sorted({round(float(line.split()[5]), 6) for line in lm.pair_coeffs(hertz, types)})
    assert e_prime == [sc.walls.e_n, sc.contact.e_n]
    lm.hertz_damping.cache_clear()  # (it warns once per process)
    with caplog.at_level("WARNING"):
        lines = lm.pair_coeffs(hertz.replace(contact={"ending": "force"}), types)
    e_wall = {float(line.split()[5]) for line in lines if str(types.wall) in line.split()[1:3]}
    assert e_wall == {lm.E_PRIME_MIN} and "makes these contacts e = 0.136, not 0.1" in caplog.text


@needs_lammps
@pytest.mark.parametrize("model", ["linear", "hertz"])
@pytest.mark.parametrize("ending", ["force", "overlap"])
@pytest.mark.parametrize("pair,sizes", [("grain-grain", None), ("grain-grain", [0.0043, 0.0043]),
                                        ("grain-wall", [0.0043]), ("grain-wall", [0.006]),
                                        ("grain-intruder", [0.006]), ("intruder-wall", None)])
def test_lammps_realises_each_pairs_restitution(pair, sizes, ending, model):
    """Head-on, gravity off, at the scene's time step: e_n of the grains (0.5) or walls (0.1) within
    0.01, as granflow (dem.damping); Hertz walls with the force ending the 0.136 LAMMPS' strongest
    coeff_restitution dashpot gives (dem.lammps.hertz_damping)."""
    sc = load_scene("test_small").replace(contact={"ending": ending, "model": model})
    want = sc.walls.e_n if "wall" in pair else sc.contact.e_n
    if model == "hertz" and ending == "force" and "wall" in pair:
        want = 0.136
    for v in (0.1, 1.0, 3.0):
        assert lm.binary_restitution(sc, pair, v, sizes=sizes) == pytest.approx(want, abs=0.01), v


@pytest.fixture(scope="module")
def bed(tmp_path_factory):
    """test_small's bed, settled without the vibration (2 s instead of 20: the engines only need the same bed)."""
    sc = load_scene("test_small").replace(preparation={"vibration_time": 0.0, "settle_speed": 0.02,
                                                       "max_settle_time": 0.5})
    return sc, prepare(sc, cache_dir=tmp_path_factory.mktemp("packings"))


def test_packing_round_trip_through_a_data_file_is_exact(bed, tmp_path):
    sc, pk = bed
    back = lm.read_data(lm.write_data(tmp_path / "bed.data", pk))
    for name in ("pos", "radius", "mass", "kind", "vel", "omega"):
        np.testing.assert_array_equal(getattr(back, name), getattr(pk, name), err_msg=name)
    assert back.attrs == {k: (v.item() if isinstance(v, np.generic) else v) for k, v in pk.attrs.items()}


@needs_lammps
def test_lammps_own_data_file_becomes_the_same_packing(bed, tmp_path):
    """A data file LAMMPS wrote itself (no granflow title) is put back in the lab frame."""
    sc, pk = bed
    lmp = lm.open_lammps()
    try:
        lmp.commands_string(f"units si\ndimension 2\natom_style sphere\nboundary f f p\n"
                            f"read_data {lm.write_data(tmp_path / 'bed.data', pk)}\n"
                            f"write_data {tmp_path / 'own.data'}")
    finally:
        lmp.close()
    back = lm.read_data(tmp_path / "own.data")
    np.testing.assert_allclose(back.pos, pk.pos, atol=1e-12)
    np.testing.assert_allclose(back.mass, pk.mass, rtol=1e-12)
    np.testing.assert_array_equal(back.kind, pk.kind)
    assert back.attrs["bed_depth"] == pytest.approx(pk.attrs["bed_depth"], abs=1e-12)
    assert back.attrs["rho_bar"] == pytest.approx(pk.attrs["rho_bar"], rel=1e-9)


@needs_lammps
@pytest.mark.parametrize("mu,duration", [(0.0, 0.02), (0.8, 0.008)])
def test_the_same_impact_in_both_engines(bed, tmp_path, mu, duration):
    """test_small's intruder (1 m/s) on the same bed: depth within 1 mm and speed within 3 % of granflow's
    until 20 ms frictionless; frictional only for the first 4 ms in the bed (8 ms of run), after
    which a perturbation of 1e-5 m/s of the grains' velocities changes the speed by several % in
    either engine (a 150-grain bed is chaotic; benchmarks/lammps_crosscheck.py measures the spread)."""
    from dem.run import run_impact
    from dem.trajectory import open_trajectory

    sc, pk = bed
    sc = sc.replace(contact={"mu": mu}, run={"stop": "duration", "duration": duration})
    a = open_trajectory(run_impact(sc, tmp_path / "g.nc", packing=pk), load=True)
    b = open_trajectory(lm.run_lammps(sc, tmp_path / "l.nc", packing=pk), load=True)
    np.testing.assert_allclose(b.time, a.time, rtol=1e-12)
    assert set(b.variables) == set(a.variables) - set(ENERGY)  # granflow's energy budget is its own
    assert set(a.attrs) <= set(b.attrs) and b.attrs["engine"] == "lammps"
    assert float(a.intruder_z[-1]) + sc.intruder.radius > 0.002  # its lowest point 2 mm into the bed
    np.testing.assert_allclose(b.intruder_z, a.intruder_z, atol=1e-3)
    np.testing.assert_allclose(b.intruder_v_z, a.intruder_v_z, rtol=0.03)
    np.testing.assert_allclose(b.x.isel(time=0), a.x.isel(time=0), atol=1e-6)  # float32 states


def test_an_ogive_is_refused_in_one_line(tmp_path):
    with pytest.raises(ValueError, match=r"\[intruder\] shape = 'ogive': the LAMMPS engine models a disk intruder "
                                         r"only; use shape = 'disk' or --engine granflow"):
        lm.run_lammps(load_scene("test_small_ogive"), tmp_path / "o.nc")


@needs_lammps
@pytest.mark.slow
@pytest.mark.skipif(lm._mpirun(2) is None, reason="no mpirun")
def test_two_mpi_ranks_give_the_one_rank_run(bed, tmp_path):
    """The same frames on 2 ranks (mpirun) as on 1, up to the order of the force sums."""
    from dem.trajectory import open_trajectory

    sc, pk = bed
    sc = sc.replace(run={"stop": "duration", "duration": 0.008})
    one = open_trajectory(lm.run_lammps(sc, tmp_path / "one.nc", packing=pk), load=True)
    two = open_trajectory(lm.run_lammps(sc, tmp_path / "two.nc", packing=pk, ranks=2), load=True)
    assert (one.attrs["mpi_ranks"], two.attrs["mpi_ranks"]) == (1, 2)
    np.testing.assert_allclose(two.intruder_z, one.intruder_z, atol=1e-6)
    np.testing.assert_allclose(two.z, one.z, atol=1e-5)


def test_dem_run_engine_lammps_refuses_resume_and_bad_ranks(tmp_path, capsys):
    from synthetic_data.workflows.cli import main

    assert main(["dem", "run", "test_small", "-o", str(tmp_path / "t.nc"), "--engine", "lammps", "--resume"]) == 2
    assert "--resume is for --engine granflow (LAMMPS runs are not checkpointed)" in capsys.readouterr().err
    assert main(["dem", "run", "test_small", "-o", str(tmp_path / "t.nc"), "--engine", "lammps", "--ranks", "0"]) == 2
    assert "ranks = 0: give a whole number of MPI ranks, 1 or more." in capsys.readouterr().err
