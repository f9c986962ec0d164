"""`granflow dem match`: a scene matched to a processed experiment."""

import numpy as np
import pytest

from compare.field import FlowFieldError, Grid, make_flowfield
from compare.netcdf import write_flowfield
from dem.match import match_scene
from dem.scene import load_scene
from synthetic_data.workflows.cli import main


def _experiment(*, v0=3.2, R=0.0635, with_track=True, fps=2333.0):
    g = 9.81
    t = np.arange(60) / fps
    t_hit = 0.004
    # free fall until the lowest point reaches z = 0 at t_hit, then a steady deceleration
    z_hit = -R
    z = np.where(t < t_hit, z_hit - v0 * (t_hit - t) + 0.5 * g * (t_hit - t) ** 2,
                 z_hit + v0 * (t - t_hit) - 0.5 * 40.0 * (t - t_hit) ** 2)
    v = np.gradient(z, t)
    grid = Grid(-0.3, -0.05, 0.01, 61, 40)
    tm = 0.5 * (t[1:] + t[:-1])
    shape = (tm.size, grid.nz, grid.nx)
    kw = dict(intruder_x=np.zeros(tm.size), intruder_z=np.interp(tm, t, z), intruder_v=np.interp(tm, t, v),
              intruder_radius=R, frame_time=t, frame_intruder_x=np.zeros(t.size), frame_intruder_z=z,
              frame_intruder_v=v) if with_track else {}
    return make_flowfield(grid, tm, np.zeros(shape), np.zeros(shape), source="piv", fps=fps, m_per_px=4e-4,
                          origin_px=(512.0, 100.0), **kw)


def test_match_takes_radius_speed_and_rate_from_the_experiment():
    scene, notes = match_scene(_experiment(v0=3.2))
    assert scene.intruder.radius == pytest.approx(0.0635)
    assert scene.intruder.v0 == pytest.approx(3.2, rel=2e-3)  # free-fall fit of the pre-contact frames
    assert scene.run.output_fps == 2333.0
    assert scene.bed.width >= 0.6  # at least what the camera saw (0.6 m of grains)
    assert "free-fall fit" in notes["intruder.v0"]


def test_cli_writes_a_commented_scene_that_loads(tmp_path):
    exp = tmp_path / "exp.nc"
    write_flowfield(_experiment(v0=2.5, R=0.0318), exp)
    out = tmp_path / "matched.toml"
    assert main(["dem", "match", str(exp), "-o", str(out), "-q"]) == 0
    text = out.read_text()
    assert all("#" in line for line in text.splitlines() if "=" in line)  # every key says where it came from
    scene = load_scene(out)
    assert scene.intruder.radius == pytest.approx(0.0318)
    assert scene.intruder.v0 == pytest.approx(2.5, rel=2e-3)


def test_match_needs_a_tracked_intruder():
    with pytest.raises(FlowFieldError, match="--intruder-radius"):
        match_scene(_experiment(with_track=False))
