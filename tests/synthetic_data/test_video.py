"""Video folders, trajectory rendering, the built-in scene and the `granflow render` command."""

import json

import cv2
import numpy as np
import pytest
import xarray as xr

from dem.trajectory import make_trajectory, write_trajectory
from piv.sidecar import read_sidecar
from synthetic_data.camera import Camera
from synthetic_data.render import render_frame
from synthetic_data.video import render_trajectory, write_video_folder

CAM = Camera(width_px=80, height_px=64, m_per_px=1e-3, origin_px=(40.0, 10.0), fps=1000.0)


def _tiny_traj(nt=3, vx=0.5):
    rng = np.random.default_rng(0)
    n = 12
    x0 = rng.uniform(-0.035, 0.035, n)
    z0 = rng.uniform(0.005, 0.05, n)
    t = np.arange(nt) / CAM.fps
    x = x0[None] + vx * t[:, None]
    z = z0[None] + 0.0 * t[:, None]
    kind = np.zeros(n, np.int8)
    kind[0] = 1
    return make_trajectory(
        t, radius=np.full(n, 3e-3), mass=np.full(n, 1e-4), kind=kind,
        intruder={"intruder_x": np.zeros(nt), "intruder_z": -0.004 + 2.0 * t, "intruder_v_x": np.zeros(nt),
                  "intruder_v_z": np.full(nt, 2.0), "intruder_angle": np.zeros(nt)},
        attrs={"intruder_radius": 0.008, "rho_bar": 1.0, "thickness": 3e-3},
        x=x, z=z, v_x=np.full((nt, n), vx), v_z=np.zeros((nt, n)), force=np.full((nt, n), 3.0))


@pytest.mark.parametrize("bits, fmt", [(16, "tif"), (12, "png"), (8, "tif")])
def test_video_folder_round_trip(tmp_path, bits, fmt):
    frames = [render_frame([0.0, 0.01], [0.02, 0.03], 4e-3, camera=CAM, seed=k, bit_depth=bits) for k in range(3)]
    out = write_video_folder(tmp_path / "v", frames, camera=CAM, intruder_radius=0.0635, bit_depth=bits, fmt=fmt)
    meta = json.loads((out / "granflow.json").read_text())
    assert meta == {"fps": 1000.0, "m_per_px": 1e-3, "origin_px": [40.0, 10.0], "intruder_radius_m": 0.0635,
                    "bit_depth": bits, "n_frames": 3, "frame_pattern": f"frame_{{:05d}}.{fmt}",
                    "generator": "granflow synthetic_data"}
    assert read_sidecar(out) == meta
    for k, f in enumerate(frames):
        back = cv2.imread(str(out / meta["frame_pattern"].format(k)), cv2.IMREAD_UNCHANGED)
        assert back.dtype == f.dtype
        np.testing.assert_array_equal(back, f)
    assert not list(out.glob(".*"))          # no temporaries left behind
    assert Camera.from_sidecar(meta, shape=frames[0].shape) == CAM


def test_video_folder_rejects_bad_frames(tmp_path):
    good = render_frame([], [], [], camera=CAM, bit_depth=16)
    with pytest.raises(ValueError, match="frame 1 has shape"):
        write_video_folder(tmp_path / "a", [good, good[:10]], camera=CAM)
    with pytest.raises(ValueError, match="uint16"):
        write_video_folder(tmp_path / "b", [good.astype(np.float32)], camera=CAM)
    with pytest.raises(ValueError, match="bit_depth"):
        write_video_folder(tmp_path / "c", [good], camera=CAM, bit_depth=10)
    with pytest.raises(ValueError, match="above 4095"):
        write_video_folder(tmp_path / "d", [np.full(CAM.shape, 5000, np.uint16)], camera=CAM, bit_depth=12)
    assert not (tmp_path / "a" / "granflow.json").exists()     # incomplete folders get no sidecar


def test_render_trajectory_writes_frames_truth_and_resumes(tmp_path):
    traj = _tiny_traj()
    path = write_trajectory(traj, tmp_path / "traj.nc")
    out = render_trajectory(path, CAM, tmp_path / "v", seed=2)
    meta = read_sidecar(out)
    assert meta["n_frames"] == 3 and meta["truth"] == "truth.nc" and meta["intruder_radius_m"] == 0.008
    truth = xr.open_dataset(out / "truth.nc")
    np.testing.assert_allclose(truth["intruder_z"].values, traj["intruder_z"].values)
    np.testing.assert_allclose(truth["x"].values, traj["x"].values, rtol=1e-6)
    f0 = cv2.imread(str(out / "frame_00000.tif"), cv2.IMREAD_UNCHANGED)
    # identical to rendering the state directly (the wall particle, kind 1, is drawn too)
    direct = render_frame(traj["x"].values[0], traj["z"].values[0], traj["radius"].values, camera=CAM,
                          angle=traj["angle"].values[0], load=0.5 * traj["force"].values[0], seed=2 * 1_000_003,
                          intruder={"x": 0.0, "z": -0.004, "radius": 0.008})
    np.testing.assert_array_equal(f0, direct)
    # resume keeps what is there
    (out / "frame_00002.tif").unlink()
    stamp = (out / "frame_00000.tif").stat().st_mtime_ns
    render_trajectory(path, CAM, out, seed=2, resume=True)
    assert (out / "frame_00002.tif").exists() and (out / "frame_00000.tif").stat().st_mtime_ns == stamp
    with pytest.raises(ValueError, match="Camera\\(fps=1000"):
        render_trajectory(traj, Camera(width_px=80, height_px=64, fps=2333.0), tmp_path / "w")


def test_motion_blur_smears_along_the_velocity(tmp_path):
    traj = _tiny_traj(2, vx=4.0)
    sharp = render_trajectory(traj, CAM, tmp_path / "s", noise=False)
    blur = render_trajectory(traj, CAM, tmp_path / "b", noise=False, exposure=1e-3, blur_samples=4)
    a = cv2.imread(str(sharp / "frame_00000.tif"), cv2.IMREAD_UNCHANGED).astype(float)
    b = cv2.imread(str(blur / "frame_00000.tif"), cv2.IMREAD_UNCHANGED).astype(float)
    # grains move 4 mm (4 px) right during the exposure: horizontal gradients soften, vertical ones do not
    def gx(im):
        return np.abs(np.diff(im, axis=1)).sum()

    def gz(im):
        return np.abs(np.diff(im, axis=0)).sum()

    assert gx(b) / gx(a) < gz(b) / gz(a) - 0.1 and gx(b) < 0.9 * gx(a)
    # and it is the exposure-averaged render of the states moving with their velocities
    x, z = traj["x"].values[0], traj["z"].values[0]
    want = render_frame(x, z, traj["radius"].values, camera=CAM, angle=traj["angle"].values[0],
                        load=0.5 * traj["force"].values[0], noise=False, blur_samples=4,
                        intruder={"x": 0.0, "z": -0.004, "radius": 0.008},
                        end_state={"x": x + 4e-3, "z": z, "intruder": {"x": 0.0, "z": -0.002, "radius": 0.008}})
    np.testing.assert_array_equal(b, want)


def test_demo_scene_through_the_cli(tmp_path):
    from synthetic_data.workflows.cli import main

    assert main(["render", "demo-scene", "-o", str(tmp_path / "demo"), "--frames", "2", "--quiet",
                 "--bit-depth", "12"]) == 0
    meta = read_sidecar(tmp_path / "demo")
    assert meta["n_frames"] == 2 and meta["bit_depth"] == 12 and meta["fps"] == 2333.0
    f = cv2.imread(str(tmp_path / "demo" / "frame_00001.tif"), cv2.IMREAD_UNCHANGED)
    assert f.shape == (1024, 1024) and f.dtype == np.uint16 and 1000 < f.max() <= 4095
    truth = xr.open_dataset(tmp_path / "demo" / "truth.nc")
    # the intruder enters at 4 m/s: one frame later it is 4 / 2333 m deeper
    dz = float(truth["intruder_z"][1] - truth["intruder_z"][0])
    assert dz == pytest.approx(4.0 / 2333.0, rel=0.02)
    assert main(["render", "no-such-scene", "-o", str(tmp_path / "x"), "--quiet"]) == 2


def test_cli_renders_a_trajectory_file_at_its_own_frame_rate(tmp_path):
    from synthetic_data.workflows.cli import main

    path = write_trajectory(_tiny_traj(2), tmp_path / "traj.nc")
    assert main(["render", str(path), "-o", str(tmp_path / "v"), "--quiet", "--format", "png"]) == 0
    meta = read_sidecar(tmp_path / "v")
    # fps from the trajectory's frame spacing (1 ms), the default synthetic camera otherwise
    assert meta["fps"] == pytest.approx(1000.0) and meta["m_per_px"] == 4e-4 and meta["n_frames"] == 2
    assert (tmp_path / "v" / "frame_00001.png").exists()
    assert main(["render", str(tmp_path / "missing.nc"), "-o", str(tmp_path / "w"), "--quiet"]) == 2
