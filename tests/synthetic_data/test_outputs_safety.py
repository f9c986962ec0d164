"""`render`, `demo`, `compare`, `coarse-grain` and `dem match` outputs: never an input, never the wrong kind,
never a finished folder lost to a failing run, never resumed from another run's work."""

import numpy as np
import pytest

from compare.netcdf import current_umask
from compare.outputs import OutputError, ResumeError
from dem.trajectory import make_trajectory, write_trajectory
from synthetic_data.camera import Camera
from synthetic_data.video import RENDER_RECORD, render_trajectory
from synthetic_data.workflows.cli import main

CAM = Camera(width_px=80, height_px=64, m_per_px=1e-3, origin_px=(40.0, 10.0), fps=1000.0)


def _traj(nt=4, vx=0.5):
    rng = np.random.default_rng(0)
    n = 12
    x0, z0 = rng.uniform(-0.035, 0.035, n), rng.uniform(0.005, 0.05, n)
    t = np.arange(nt) / CAM.fps
    x = x0[None] + vx * t[:, None]
    z = z0[None] + 0.0 * t[:, None]
    return make_trajectory(
        t, radius=np.full(n, 3e-3), mass=np.full(n, 1e-4), kind=np.zeros(n, np.int8),
        intruder={"intruder_x": np.zeros(nt), "intruder_z": -0.004 + 2.0 * t, "intruder_v_x": np.zeros(nt),
                  "intruder_v_z": np.full(nt, 2.0), "intruder_angle": np.zeros(nt)},
        attrs={"intruder_radius": 0.008, "rho_bar": 1.0, "thickness": 3e-3},
        x=x, z=z, v_x=np.full((nt, n), vx), v_z=np.zeros((nt, n)), force=np.full((nt, n), 3.0))


def _contents(folder):
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir()) if p.is_file()}


def test_a_failing_render_over_a_finished_folder_keeps_it(tmp_path, monkeypatch):
    import synthetic_data.video as video

    out = render_trajectory(_traj(), CAM, tmp_path / "v", seed=2)
    (out / "notes.txt").write_text("mine")  # not the render's: kept through a re-render
    before = _contents(out)
    real = video.render_frame
    calls = []

    def dies_at_frame_2(*a, **k):
        calls.append(1)
        if len(calls) == 3:
            raise RuntimeError("power cut")
        return real(*a, **k)

    monkeypatch.setattr(video, "render_frame", dies_at_frame_2)
    with pytest.raises(RuntimeError):
        render_trajectory(_traj(), CAM, out, seed=3)  # another seed, no --resume
    assert _contents(out) == before and sorted(p.name for p in tmp_path.iterdir()) == ["v"]
    monkeypatch.setattr(video, "render_frame", real)
    render_trajectory(_traj(), CAM, out, seed=3)  # succeeds: replaces the render, keeps notes.txt
    after = _contents(out)
    assert after["notes.txt"] == b"mine" and after["frame_00000.tif"] != before["frame_00000.tif"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["v"] and (out / RENDER_RECORD).exists()
    assert out.stat().st_mode & 0o777 == 0o777 & ~current_umask()  # the replacement folder: not mkdtemp's 0700


def test_an_interrupted_render_resumes_only_with_the_same_inputs(tmp_path, monkeypatch):
    import synthetic_data.video as video

    path = write_trajectory(_traj(), tmp_path / "traj.nc")
    real = video.render_frame
    calls = []

    def dies_at_frame_2(*a, **k):
        calls.append(1)
        if len(calls) == 3:
            raise KeyboardInterrupt
        return real(*a, **k)

    monkeypatch.setattr(video, "render_frame", dies_at_frame_2)
    with pytest.raises(KeyboardInterrupt):
        render_trajectory(path, CAM, tmp_path / "v", seed=2)
    monkeypatch.setattr(video, "render_frame", real)
    with pytest.raises(OutputError, match=r"v holds 2 frames of an interrupted render: pass --resume .* --fresh"):
        render_trajectory(path, CAM, tmp_path / "v", seed=2)
    with pytest.raises(ResumeError, match=r"cannot resume the render in .*v: seed 2 -> 5"):
        render_trajectory(path, CAM, tmp_path / "v", seed=5, resume=True)
    render_trajectory(path, CAM, tmp_path / "v", seed=2, resume=True)
    whole = render_trajectory(path, CAM, tmp_path / "w", seed=2)
    assert _contents(tmp_path / "v") == _contents(whole)


def test_render_refuses_a_folder_it_did_not_write_and_its_own_input(tmp_path):
    path = write_trajectory(_traj(), tmp_path / "traj.nc")
    real = tmp_path / "experiment"
    real.mkdir()
    (real / "frame_00000.tif").write_bytes(b"a real camera frame")
    with pytest.raises(OutputError, match=r"experiment holds frame_00000.tif and no granflow.json of a granflow "
                                          r"render.*new or empty folder"):
        render_trajectory(path, CAM, real, seed=2)
    assert (real / "frame_00000.tif").read_bytes() == b"a real camera frame"
    with pytest.raises(OutputError, match=r"-o .*traj.nc is the trajectory .*traj.nc: the run would overwrite"):
        render_trajectory(path, CAM, path)
    truth = write_trajectory(_traj(), tmp_path / "v" / "truth.nc")
    with pytest.raises(OutputError, match=r"the render writes .*truth.nc, which is the trajectory"):
        render_trajectory(truth, CAM, tmp_path / "v")


def _one_line(capsys, cmd):
    err = capsys.readouterr().err
    assert err.startswith(f"granflow {cmd}: error: ") and err.count("\n") == 1, err
    return err


def test_cli_output_kinds_and_inputs(tmp_path, capsys):
    path = write_trajectory(_traj(), tmp_path / "traj.nc")
    (tmp_path / "adir").mkdir()
    afile = tmp_path / "afile.txt"
    afile.write_text("x")
    assert main(["render", str(path), "-o", str(afile), "--quiet"]) == 2
    assert "is an existing file" in _one_line(capsys, "render")
    assert main(["render", "demo-scene", "-o", str(tmp_path / "r"), "--fps", "0", "--quiet"]) == 2
    assert "--fps 0" in _one_line(capsys, "render") and not (tmp_path / "r").exists()
    assert main(["demo", "-o", str(afile), "--quiet"]) == 2
    assert "is an existing file, but this writes a folder" in _one_line(capsys, "demo")
    assert main(["coarse-grain", str(path), "-o", str(tmp_path / "adir"), "--quiet"]) == 2
    assert "is an existing folder, but this writes one file" in _one_line(capsys, "coarse-grain")
    assert main(["coarse-grain", str(path), "-o", str(path), "--quiet"]) == 2
    assert "is the trajectory" in _one_line(capsys, "coarse-grain")
    assert main(["dem", "match", str(path), "-o", str(tmp_path / "adir"), "--quiet"]) == 2
    assert "is an existing folder" in _one_line(capsys, "dem")
    assert main(["dem", "match", str(path), "-o", str(path), "--quiet"]) == 2
    assert "is the experiment" in _one_line(capsys, "dem")
    assert main(["dem", "run", "test_small", "-o", str(tmp_path / "adir"), "--quiet"]) == 2
    assert "is an existing folder" in _one_line(capsys, "dem")
    assert main(["compare", str(path), "-o", str(afile), "--quiet"]) == 2
    assert "is an existing file, but this writes a folder" in _one_line(capsys, "compare")
    rep = tmp_path / "rep"
    rep.mkdir()
    (rep / "fits.nc").write_bytes(path.read_bytes())
    assert main(["compare", str(rep / "fits.nc"), "-o", str(rep), "--quiet"]) == 2
    assert "the report writes" in _one_line(capsys, "compare")
    assert afile.read_text() == "x" and path.exists()


def test_demo_resume_checks_its_record(tmp_path):
    """The demo's record: an interrupted demo needs --resume or --fresh; another scene is refused."""
    import json

    from compare.outputs import write_record
    from dem.scene import load_scene
    from synthetic_data.workflows.demo import RECORD, demo_inputs, run_demo

    out = tmp_path / "d"
    out.mkdir()
    edited = load_scene("test_small").replace(contact={"e_n": 0.7})
    write_record(out / RECORD, {"inputs": demo_inputs(edited), "done": ["dem run"]})
    with pytest.raises(OutputError, match=r"holds an interrupted demo \(done: dem run\): pass --resume .*--fresh"):
        run_demo(out, scene="test_small")
    with pytest.raises(ResumeError, match=r"cannot resume the demo in .*d: scene.contact.e_n 0.7 -> 0.5. Resume"):
        run_demo(out, scene="test_small", resume=True)
    rec = json.loads((out / RECORD).read_text())
    assert rec["done"] == ["dem run"]  # a refused resume leaves the record as it was
    (out / "piv.nc").write_bytes(b"")  # a folder with outputs and no record: --resume cannot check it
    (out / RECORD).unlink()
    with pytest.raises(OutputError, match=r"no record of the demo that wrote it"):
        run_demo(out, scene="test_small", resume=True)
