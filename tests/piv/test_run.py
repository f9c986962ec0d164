"""The PIV batch: a valid FlowField in SI units, resume after an interruption, workers, ROI, --try, CLI."""

import json

import cv2
import numpy as np
import pytest

from compare.field import Flag, validate
from compare.netcdf import open_flowfield
from piv.frames import FolderSource, open_frames
from piv.run import piv_grid, run_piv, try_pair
from piv.settings import PIVSettings
from synthetic_data.camera import Camera
from synthetic_data.flows import Uniform
from synthetic_data.pairs import sequence

SETTINGS = PIVSettings(windows=(32, 16), iterations=(1, 2))
FPS, MPP, ORIGIN = 1000.0, 1e-4, (40.0, 8.0)
SHIFT = (1.25, -0.5)  # px/frame


@pytest.fixture(scope="module")
def particles(tmp_path_factory):
    folder = tmp_path_factory.mktemp("particles")
    frames, _ = sequence(Uniform(*SHIFT), 9, (96, 112), seed=4, kind="particles", bit_depth=16)
    for k, f in enumerate(frames):
        cv2.imwrite(str(folder / f"frame_{k:05d}.tif"), f)
    (folder / "granflow.json").write_text(json.dumps({"fps": FPS, "m_per_px": MPP, "origin_px": list(ORIGIN)}))
    return folder


def _same(a, b):
    for v in ("u_x", "u_z", "u_x_err", "u_z_err", "flag", "time", "time_bnds"):
        np.testing.assert_array_equal(a[v].values, b[v].values)


def test_flowfield_in_si_on_the_calibrated_grid(particles, tmp_path):
    out = run_piv(particles, tmp_path / "uniform.nc", settings=SETTINGS)
    ds = open_flowfield(out)  # validates
    validate(ds)
    assert ds.attrs["source"] == "piv" and ds.sizes["time"] == 8
    # grid: final step 16 * 0.5 = 8 px, a node on the origin, nodes inside the image
    assert ds.attrs["grid_spacing"] == pytest.approx(8 * MPP)
    assert np.isclose(ds["x"].values, 0.0, atol=1e-12).any() and np.isclose(ds["z"].values, 0.0, atol=1e-12).any()
    cols = ds["x"].values / MPP + ORIGIN[0]
    rows = ds["z"].values / MPP + ORIGIN[1]
    assert cols.min() >= 0 and cols.max() <= 111 and rows.min() >= 0 and rows.max() <= 95
    # px/frame -> m/s with x = column, z = row
    ok = ds["flag"].values == Flag.OK
    assert ok.mean() > 0.6
    tol = 0.03 * MPP * FPS  # 0.03 px/frame
    assert np.median(ds["u_x"].values[ok]) == pytest.approx(SHIFT[0] * MPP * FPS, abs=tol)
    assert np.median(ds["u_z"].values[ok]) == pytest.approx(SHIFT[1] * MPP * FPS, abs=tol)
    # per-vector uncertainty in m/s like u_x: finite where measured, NaN where not, of the error's size
    for c, true in (("u_x", SHIFT[0]), ("u_z", SHIFT[1])):
        err = ds[c + "_err"]
        assert err.attrs["units"] == "m s-1" and ds[c].attrs["ancillary_variables"] == c + "_err"
        measured = ds["flag"].values <= Flag.REPLACED
        assert np.isfinite(err.values[measured]).all() and np.isnan(err.values[~measured]).all()
        rms_err = np.sqrt(np.mean((ds[c].values[ok] - true * MPP * FPS) ** 2))
        assert 0.3 < rms_err / np.sqrt(np.mean(err.values[ok] ** 2)) < 2.0
    # windows leaving the image are outside (NaN); the first node column is at col 0
    assert np.all(ds["flag"].values[:, :, 0] == Flag.OUTSIDE) and np.isnan(ds["u_x"].values[:, :, 0]).all()
    # time at pair midpoints with the two frame times as bounds
    np.testing.assert_allclose(ds["time"].values, (np.arange(8) + 0.5) / FPS)
    np.testing.assert_allclose(ds["time_bnds"].values, np.stack([np.arange(8), np.arange(1, 9)], 1) / FPS)
    for key in ("input", "fps", "m_per_px", "origin_px", "config_hash", "granflow_version"):
        assert key in ds.attrs
    assert ds.attrs["fps"] == FPS and list(ds.attrs["origin_px"]) == list(ORIGIN)
    assert "intruder_x" not in ds  # no radius given: nothing tracked


def test_cli_overrides_the_sidecar(particles, tmp_path):
    from synthetic_data.workflows.cli import main

    out = tmp_path / "cli.nc"
    rc = main(["piv", str(particles), "-o", str(out), "--windows", "32,16", "--fps", "2000", "--quiet"])
    assert rc == 0
    ds = open_flowfield(out)
    assert ds.attrs["fps"] == 2000.0
    ok = ds["flag"].values == Flag.OK
    assert np.median(ds["u_x"].values[ok]) == pytest.approx(SHIFT[0] * MPP * 2000.0, abs=0.03 * MPP * 2000.0)
    assert main(["piv", str(tmp_path / "nowhere"), "-o", str(out), "--quiet"]) == 2


class _Crash(FolderSource):
    """A source that dies when frame ``stop`` is read (an interruption mid-run)."""

    stop = 6

    def _read(self, k):
        if k == self.stop:
            raise KeyboardInterrupt
        return super()._read(k)


def test_resume_after_interruption_matches_an_uninterrupted_run(particles, tmp_path):
    full = open_flowfield(run_piv(particles, tmp_path / "full.nc", settings=SETTINGS))
    out = tmp_path / "part.nc"
    src = _Crash(particles, meta=open_frames(particles).meta)
    with pytest.raises(KeyboardInterrupt):
        run_piv(src, out, settings=SETTINGS, chunk_pairs=2)
    assert not out.exists()  # the output appears only when complete; the finished pairs wait beside it
    part = open_flowfield(tmp_path / "part.nc.parts" / "pairs.nc")
    assert part.sizes["time"] == 5  # pairs 0..4 were finished before frame 6 was needed
    run_piv(particles, out, settings=SETTINGS, chunk_pairs=2, resume=True)
    _same(open_flowfield(out), full)
    # resuming again does nothing; another configuration is refused
    run_piv(particles, out, settings=SETTINGS, resume=True)
    _same(open_flowfield(out), full)
    with pytest.raises(ValueError, match="another configuration"):
        run_piv(particles, out, settings=PIVSettings(windows=(32, 16), iterations=(1, 1)), resume=True)


def test_two_workers_give_the_same_field(particles, tmp_path):
    one = open_flowfield(run_piv(particles, tmp_path / "w1.nc", settings=SETTINGS, workers=1))
    two = open_flowfield(run_piv(particles, tmp_path / "w2.nc", settings=SETTINGS, workers=2, chunk_pairs=3))
    _same(one, two)


def test_piv_grid_nodes_on_window_step():
    g = piv_grid((100, 130), settings=PIVSettings(windows=(64, 32), iterations=(1, 1)), m_per_px=2e-4,
                 origin_px=(65.5, 10.0))
    cols, rows = g.node_pixels(m_per_px=2e-4, origin_px=(65.5, 10.0))
    assert g.dx == pytest.approx(16 * 2e-4)
    assert cols.min() >= 0 and cols.max() <= 129 and cols.min() < 16 and cols.max() > 129 - 16
    np.testing.assert_allclose((cols[0] - 65.5) / 16, np.round((cols[0] - 65.5) / 16))


# ------------------------------------------------------------------ with an intruder
CAM = Camera(width_px=192, height_px=160, m_per_px=4e-4, origin_px=(96.0, 30.0), fps=2333.0)
RADIUS = 0.006  # m, 15 px


@pytest.fixture(scope="module")
def impact(tmp_path_factory):
    from synthetic_data.scenes import demo_trajectory
    from synthetic_data.video import render_trajectory

    folder = tmp_path_factory.mktemp("impact")
    traj = demo_trajectory(10, seed=1, camera=CAM, v0=3.0, intruder_radius=RADIUS, deceleration=50.0)
    render_trajectory(traj, CAM, folder, seed=2)
    return folder, traj


def test_intruder_tracked_masked_and_roi_skips_windows(impact, tmp_path):
    folder, traj = impact
    settings = PIVSettings(windows=(32, 16), iterations=(1, 1))
    full = open_flowfield(run_piv(folder, tmp_path / "full.nc", settings=settings, intruder_radius=RADIUS,
                                  chunk_pairs=4))
    roi = open_flowfield(run_piv(folder, tmp_path / "roi.nc", settings=settings, intruder_radius=RADIUS,
                                 roi="intruder"))
    assert full.attrs["intruder_radius"] == RADIUS
    np.testing.assert_allclose(full["frame_intruder_z"].values, traj["intruder_z"].values, atol=0.1 * CAM.m_per_px)
    mid_z = 0.5 * (traj["intruder_z"].values[:-1] + traj["intruder_z"].values[1:])
    np.testing.assert_allclose(full["intruder_z"].values, mid_z, atol=0.1 * CAM.m_per_px)
    assert full.sizes["frame_time"] == 10 and full.sizes["time"] == 9  # impact at frame 0, never at rest
    # the intruder disk is masked: the node nearest its centre, in every pair
    for t in range(full.sizes["time"]):
        i = int(np.argmin(np.abs(full["z"].values - full["intruder_z"].values[t])))
        j = int(np.argmin(np.abs(full["x"].values - full["intruder_x"].values[t])))
        assert full["flag"].values[t, i, j] == Flag.MASKED
    # ROI: outside the paper's box nothing is measured; inside it agrees with the full run
    X, Z = np.meshgrid(full["x"].values, full["z"].values)
    for t in range(roi.sizes["time"]):
        dx = (X - roi["intruder_x"].values[t]) / RADIUS
        dz = (Z - roi["intruder_z"].values[t]) / RADIUS
        box = (np.abs(dx) <= 3) & (dz >= -1.5) & (dz <= 4)
        assert np.all(roi["flag"].values[t][~box] == Flag.OUTSIDE)
        both = box & (roi["flag"].values[t] == Flag.OK) & (full["flag"].values[t] == Flag.OK)
        assert both.sum() > 20
        diff = np.abs(roi["u_z"].values[t][both] - full["u_z"].values[t][both])
        assert np.median(diff) < 0.02 * 3.0  # m/s, against a 3 m/s impact


def test_try_pair_writes_diagnostics(impact, tmp_path):
    folder, _ = impact
    summary = try_pair(folder, 2, tmp_path / "try", settings=PIVSettings(windows=(32, 16), iterations=(1, 1)),
                       intruder_radius=RADIUS)
    assert summary["pair"] == 2 and summary["ok"] > 0 and summary["masked"] > 0
    for name in ("vectors.png", "planes.png", "peaks.png"):
        img = cv2.imread(str(tmp_path / "try" / name))
        assert img is not None and img.shape[0] > 100
    with pytest.raises(ValueError, match="pair index must be in 0..8"):
        try_pair(folder, 9, tmp_path / "try", settings=PIVSettings(windows=(32, 16), iterations=(1, 1)))


def test_static_polygon_mask_in_metres(particles, tmp_path):
    from piv.masks import load_static_mask

    # the right part of the frame, x >= 3 mm (column 40 + 30 = 70 onward), given in metres
    poly = [[0.003, -0.01], [0.02, -0.01], [0.02, 0.02], [0.003, 0.02]]
    path = tmp_path / "mask.json"
    path.write_text(json.dumps(poly))
    m = load_static_mask(path, shape=(96, 112), m_per_px=MPP, origin_px=ORIGIN)
    assert m[:, 71:].all() and not m[:, :69].any()
    ds = open_flowfield(run_piv(particles, tmp_path / "masked.nc", settings=SETTINGS, mask=path))
    cols = ds["x"].values / MPP + ORIGIN[0]
    flag = ds["flag"].values
    assert np.all(flag[:, 1:-1, (cols >= 80) & (cols <= 96)] == Flag.MASKED)  # 16 px windows wholly masked
    assert np.all(flag[:, :, cols > 103] == Flag.OUTSIDE)  # the window leaves the image: outside wins
    assert (flag[:, 1:-1, (cols >= 16) & (cols <= 56)] == Flag.OK).mean() > 0.8
    assert np.isnan(ds["u_x"].values[flag == Flag.MASKED]).all()


def test_background_removal_recovers_the_flow_under_a_static_pattern(tmp_path):
    # particles over a bright static texture (a scratched window, a fixed reflection): correlating
    # the raw frames pulls the displacement towards 0; subtracting the sequence minimum removes it
    frames, _ = sequence(Uniform(*SHIFT), 9, (96, 112), seed=4, kind="particles", bit_depth=16)
    rng = np.random.default_rng(9)
    static = cv2.GaussianBlur(rng.random((96, 112)).astype(np.float32), (0, 0), 1.0)
    static = (static - static.min()) / np.ptp(static) * 30000
    for k, f in enumerate(frames):
        img = np.clip(f.astype(np.float32) * 0.5 + static, 0, 65535).astype(np.uint16)
        cv2.imwrite(str(tmp_path / f"frame_{k:05d}.tif"), img)
    (tmp_path / "granflow.json").write_text(json.dumps({"fps": FPS, "m_per_px": MPP, "origin_px": list(ORIGIN)}))
    err = {}
    for pre in (None, "background"):
        ds = open_flowfield(run_piv(tmp_path, tmp_path / f"{pre}.nc", settings=SETTINGS, preprocess=pre))
        ok = ds["flag"].values == Flag.OK
        err[pre] = abs(np.median(ds["u_x"].values[ok]) / (MPP * FPS) - SHIFT[0])  # px/frame
    assert err["background"] < 0.03 < 0.1 < err[None]
    with pytest.raises(ValueError, match="unknown: choose from background"):
        run_piv(tmp_path, tmp_path / "x.nc", settings=SETTINGS, preprocess="sharpen")


def test_mask_kernels_geometry():
    from piv.masks import disk_mask, roi_nodes, window_outside

    m = disk_mask((200, 300), [(150.3, 90.7), (np.nan, 0.0)], 40.0, margin_px=2.0)
    assert abs(m.sum() - np.pi * 42.0 ** 2) < 0.01 * np.pi * 42.0 ** 2  # NaN centre ignored
    assert m[91, 150] and not m[91, 150 + 44]
    cols, rows = np.meshgrid(np.arange(0.0, 300.0, 10.0), np.arange(0.0, 200.0, 10.0))
    inside = roi_nodes(cols, rows, (150.0, 50.0), 10.0)  # box: cols 120..180, rows 35..90
    assert inside.sum() == 7 * 6
    assert cols[inside].min() == 120 and cols[inside].max() == 180
    assert rows[inside].min() == 40 and rows[inside].max() == 90
    out = window_outside(cols, rows, window=16, shape=(200, 300))
    assert out[:, 0].all() and out[0, :].all()  # centres on the edge: the window leaves the image
    assert not out[1:, 1:].any()  # centres >= 10 px from the edges (col 290 of 300) keep a 16 px window inside
    with pytest.raises(ValueError, match="radius_px"):
        roi_nodes(cols, rows, (1.0, 1.0), 0.0)


def test_preprocess_highpass_is_not_done_twice(tmp_path):
    # the correlation high-passes the frames itself (settings.highpass): --preprocess highpass is skipped then
    from piv.run import prepare

    frames, _ = sequence(Uniform(*SHIFT), 3, (96, 112), seed=4, kind="particles", bit_depth=16)
    for k, f in enumerate(frames):
        cv2.imwrite(str(tmp_path / f"frame_{k:05d}.tif"), f)
    (tmp_path / "granflow.json").write_text(json.dumps({"fps": FPS, "m_per_px": MPP, "origin_px": list(ORIGIN)}))
    assert prepare(tmp_path, settings=SETTINGS, preprocess="highpass,clahe").preprocess == ("clahe",)
    plain = PIVSettings(windows=(32, 16), iterations=(1, 2), highpass=0.0)
    assert prepare(tmp_path, settings=plain, preprocess="highpass").preprocess == ("highpass",)
