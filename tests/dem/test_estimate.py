"""Before a DEM run: grains, memory and time estimated; a unit slip (a 9 m bed) refused unless forced."""

import logging

import numpy as np
import pytest
import xarray as xr

from compare.field import FlowFieldError
from dem.build import grain_count
from dem.coarse_grain import coarse_grain
from dem.estimate import LIMITS, EstimateError, check_estimate, estimate
from dem.scene import SceneError, list_scenes, load_scene
from dem.trajectory import make_trajectory, open_trajectory, write_trajectory
from synthetic_data.workflows.cli import main


def test_shipped_scenes_pass_and_the_count_is_the_builders():
    for name in list_scenes():
        est = check_estimate(load_scene(name))
        assert est.hours < LIMITS["hours"] and est.grains < LIMITS["grains"], name
    demo = load_scene("demo")
    assert round(estimate(demo).grains) == grain_count(demo)
    paper = estimate(load_scene("paper_R635_linear"))
    assert 3.0e4 < paper.grains < 3.2e4 and 1 < paper.hours < 12 and paper.memory_bytes < 1e9  # 0.90 m x 0.90 m
    assert estimate(demo, prepare=False).prepare_steps == 0 and estimate(demo, run=False).disk_bytes == 0


def test_a_9_m_bed_is_refused_with_the_numbers_and_the_slip(caplog):
    big = load_scene("demo").replace(bed={"width": 9.0, "depth": 7.0})
    with caplog.at_level(logging.INFO, logger="dem.estimate"), pytest.raises(EstimateError) as info:
        check_estimate(big)
    msg = str(info.value)
    assert "\n" not in msg and "2.41 million grains > 200 thousand" in msg and "of memory > 4 GB" in msg
    assert "A 9 m x 7 m bed: did you mean 0.9 x 0.7 m" in msg and "--force" in msg
    assert any("2.41 million grains" in r.getMessage() for r in caplog.records if r.levelno == logging.INFO)
    with caplog.at_level(logging.WARNING, logger="dem.estimate"):
        assert check_estimate(big, force=True).grains > 2e6
    assert "running anyway" in caplog.text
    tiny = load_scene("demo").replace(bed={"diameters": [0.00043, 0.0006]})
    with pytest.raises(EstimateError, match=r"Grains of 0.43 mm"):
        check_estimate(tiny)
    with pytest.raises(SceneError, match=r"mean grain mass \(kg\) comes out as 0.0"):  # not an overflow later
        load_scene("demo").replace(bed={"diameters": [1e-200, 1e-200]})
    huge = estimate(load_scene("demo").replace(bed={"diameters": [1e-30, 1e-30]}))
    assert huge.grains > 1e50 and huge.seconds > 1e50  # floats: no OverflowError


def test_cli_refuses_before_any_work(tmp_path, capsys):
    scene = tmp_path / "big.toml"
    scene.write_text("[bed]\nwidth = 9.0\ndepth = 7.0\n")
    out = tmp_path / "t.nc"
    for argv in (["dem", "run", str(scene), "-o", str(out)], ["dem", "prepare", str(scene)]):
        assert main(argv + ["--cache-dir", str(tmp_path / "cache"), "-q"]) == 2
        err = capsys.readouterr().err.strip()
        assert err.startswith("granflow dem: error: ") and "did you mean 0.9 x 0.7 m" in err and "\n" not in err
    assert not out.exists() and not (tmp_path / "t.nc.parts").exists() and not (tmp_path / "cache").exists()
    assert main(["demo", "--scene", str(scene), "-o", str(tmp_path / "d"), "-q"]) == 2
    assert "granflow dem run SCENE --force" in capsys.readouterr().err and not (tmp_path / "d").exists()


def _traj(nt):
    n = 4
    rng = np.random.default_rng(0)
    return make_trajectory(np.arange(nt) * 1e-3, radius=np.full(n, 0.0025), mass=np.full(n, 1e-4),
                           kind=np.zeros(n, int), x=rng.random((nt, n)) * 0.1, z=rng.random((nt, n)) * 0.1,
                           v_x=np.zeros((nt, n)), v_z=np.ones((nt, n)),
                           attrs={"intruder_radius": 0.01, "rho_bar": 3.0, "thickness": 0.003,
                                  "bed_x_min": 0.0, "bed_x_max": 0.1, "bed_depth": 0.1})


def test_zero_frames_and_a_huge_grid_are_one_line_errors(tmp_path, capsys):
    with pytest.raises(FlowFieldError, match="trajectory has no frames"):
        _traj(0)
    good = _traj(2)
    path = tmp_path / "t0.nc"
    empty = good.isel(time=slice(0, 0))
    empty.to_netcdf(path)  # as a crashed writer might leave it (write_trajectory refuses it too)
    with pytest.raises(FlowFieldError, match=r"t0.nc: trajectory has no frames"):
        open_trajectory(path)
    for argv in (["coarse-grain", str(path), "-o", str(tmp_path / "c.nc")],
                 ["render", str(path), "-o", str(tmp_path / "v")]):
        assert main(argv + ["-q"]) == 2
        assert "trajectory has no frames" in capsys.readouterr().err
    with pytest.raises(FlowFieldError, match=r"coarse-grain grid: 100001 x 120001 = 1.2e\+10 nodes of spacing 1e-06 m "
                                             r"over 2 frame\(s\).*TB.*give --dx in metres"):
        coarse_grain(good, dx=1e-6)
    assert coarse_grain(good, dx=0.01).sizes["time"] == 2
    write_trajectory(good, tmp_path / "t.nc")
    assert isinstance(xr.open_dataset(tmp_path / "t.nc"), xr.Dataset)
