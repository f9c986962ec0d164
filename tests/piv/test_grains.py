"""Grain tracking (piv/grains): detection against the renderer's truth, linking against known motion, and the
trajectory ``granflow track`` writes read back through the shared schema and coarse-grained."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

from compare.trajectory import open_trajectory
from piv.grains.detect import detect_disks
from synthetic_data.camera import Camera
from synthetic_data.flows import Uniform
from synthetic_data.pairs import photoelastic_pair

pytest.importorskip("trackpy")


def _inside(c, r, rad, shape, margin=2.0):
    return ((c - rad > margin) & (c + rad < shape[1] - 1 - margin)
            & (r - rad > margin) & (r + rad < shape[0] - 1 - margin))


@pytest.fixture(scope="module")
def pack():
    # a dense bidisperse pack, dark field, 2 % noise, 8 bit, contact forces changing 30 % from a to b
    return photoelastic_pair(Uniform(2.3, 1.6), (256, 256), seed=11, disk_diameter_px=20.0, force_change=0.3,
                             noise=0.02, bit_depth=8)


def test_detection_finds_every_disk_of_a_dense_photoelastic_pack(pack):
    a, _, tr = pack
    radii = np.unique(np.round(tr.radius, 9))
    det = detect_disks(a, radii)
    inside = _inside(tr.cols_a, tr.rows_a, tr.radius, a.shape)
    d, j = cKDTree(np.column_stack([tr.cols_a, tr.rows_a])).query(np.column_stack([det.col, det.row]))
    hit = d < 0.5 * tr.radius[j]
    found = np.zeros(tr.radius.size, bool)
    found[j[hit]] = True
    assert found[inside].mean() >= 0.99
    assert (~hit).sum() <= 0.005 * inside.sum()
    # the size class is the truth's and the radius within a px of it
    ok = hit & inside[j]
    assert np.all(det.size_class[ok] == (tr.radius[j[ok]] > tr.radius.mean()))
    assert np.all(np.abs(det.radius[ok] - tr.radius[j[ok]]) < 1.5)
    # centre error: measured 0.15 px rms per axis at this noise in the dark field (the fringes' light at the rim
    # sets it, benchmarks/results/grains.md); unbiased
    ex, ez = det.col[ok] - tr.cols_a[j[ok]], det.row[ok] - tr.rows_a[j[ok]]
    assert np.sqrt(np.mean(ex ** 2 + ez ** 2) / 2) < 0.2
    assert abs(ex.mean()) < 0.04 and abs(ez.mean()) < 0.04


def test_detection_leaves_masked_disks_out(pack):
    a, _, tr = pack
    radii = np.unique(np.round(tr.radius, 9))
    mask = np.zeros(a.shape, bool)
    mask[:, :128] = True
    det = detect_disks(a, radii, mask=mask)
    assert len(det) > 20 and det.col.min() > 128 - 0.6 * radii[0]


def test_linking_follows_fast_disks_without_error():
    from piv.grains.detect import Detections
    from piv.grains.link import link_disks

    rng = np.random.default_rng(3)
    n, nt = 400, 40
    c0 = np.tile(np.arange(20) * 22.0, 20) + rng.uniform(-2, 2, n)
    r0 = np.repeat(np.arange(20) * 22.0, 20) + rng.uniform(-2, 2, n)
    cls = rng.integers(0, 2, n).astype(np.int8)
    # an accelerating shear: up to 6 px per frame, changing by 0.15 px per frame, with 0.15 px noise
    frames = []
    truth = []
    for k in range(nt):
        v = 6.0 * np.minimum(k / 40.0, 1.0) * (r0 / r0.max())
        c = c0 + 0.5 * v * k + rng.normal(0, 0.15, n)
        seen = rng.random(n) > 0.01                        # 1 % missed in each frame
        idx = np.flatnonzero(seen)
        frames.append((k, Detections(c[idx], r0[idx] + rng.normal(0, 0.15, idx.size), np.full(idx.size, 9.0),
                                     cls[idx], np.ones(idx.size), np.ones(idx.size))))
        truth.append(idx)
    df = link_disks(iter(frames), search_range_px=4.0, memory=2)
    df["truth"] = np.concatenate(truth)
    df = df.sort_values(["track", "frame"])
    same = df["track"].to_numpy()[1:] == df["track"].to_numpy()[:-1]
    errors = (df["truth"].to_numpy()[1:] != df["truth"].to_numpy()[:-1]) & same
    assert same.sum() > 0.97 * n * (nt - 1) and errors.sum() == 0
    assert df.groupby("track")["size_class"].nunique().max() == 1
    assert df["track"].nunique() <= 1.02 * n                # gaps of a frame are bridged by memory


def test_track_grains_writes_the_shared_trajectory_schema(tmp_path, pack):
    from dem.coarse_grain import coarse_grain
    from piv.grains.run import track_grains
    from synthetic_data.video import write_video_folder

    a, b, tr = pack
    cam = Camera(width_px=256, height_px=256, m_per_px=4e-4, origin_px=(128.0, 20.0), fps=2333.0)
    write_video_folder(tmp_path / "v", np.stack([a, b]), camera=cam, bit_depth=8, fmt="png")
    d = 2.0 * np.unique(np.round(tr.radius, 9)) * cam.m_per_px
    out = track_grains(tmp_path / "v", tmp_path / "grains.nc", diameters=d)
    traj = open_trajectory(out, load=True)
    assert traj.attrs["source"] == "tracking" and traj.sizes["time"] == 2
    np.testing.assert_allclose(np.diff(traj["time"].values), 1.0 / cam.fps)
    x, z = traj["x"].values, traj["z"].values
    both = np.isfinite(x).all(axis=0)
    assert both.mean() > 0.9                                # disks cut by the frame's edge may be seen once
    # SI through the calibration, z down: frame a's centres are the truth's
    col = x[0, both] / cam.m_per_px + cam.origin_px[0]
    row = z[0, both] / cam.m_per_px + cam.origin_px[1]
    dd, _ = cKDTree(np.column_stack([tr.cols_a, tr.rows_a])).query(np.column_stack([col, row]))
    assert np.median(dd) < 0.25
    # velocity from the two frames: the flow's 2.3, 1.6 px per frame
    inside = (col > 20) & (col < 236) & (row > 20) & (row < 236)
    np.testing.assert_allclose(np.median(traj["v_x"].values[0, both][inside]) / cam.m_per_px / cam.fps, 2.3, atol=0.05)
    np.testing.assert_allclose(np.median(traj["v_z"].values[0, both][inside]) / cam.m_per_px / cam.fps, 1.6, atol=0.05)
    assert np.isnan(traj["force"].values).all()            # what a video does not show is NaN, not 0
    # the DEM's coarse-graining reads it unchanged: u = p / rho_bar about the flow in the bed's interior
    ff = coarse_grain(traj, dx=8 * cam.m_per_px)
    ux = ff["u_x"].values[0] / cam.m_per_px / cam.fps
    mid = ux[ff.sizes["z"] // 3: 2 * ff.sizes["z"] // 3, ff.sizes["x"] // 3: 2 * ff.sizes["x"] // 3]
    assert abs(np.nanmedian(mid) - 2.3) < 0.35


def test_detection_counts_the_disks_of_a_real_photoelastic_photograph():
    # a crop of the red channel (the disk bodies) of a PeGS test photograph (Daniels, Kollmer & Puckett 2017;
    # tests/piv/data/LICENSE-PeGS): counted by hand, 6 disks lie wholly inside it, 3 of each size (radii about
    # 52 and 75 px), and 4 more are cut by its edges
    from pathlib import Path

    import cv2

    img = cv2.imread(str(Path(__file__).parent / "data" / "pegs_crop_red.png"), cv2.IMREAD_UNCHANGED)
    det = detect_disks(img, [52.0, 74.0])
    whole = ((det.col - det.radius >= 0) & (det.col + det.radius <= img.shape[1] - 1)
             & (det.row - det.radius >= 0) & (det.row + det.radius <= img.shape[0] - 1))
    assert whole.sum() == 6 and np.bincount(det.size_class[whole], minlength=2).tolist() == [3, 3]
    assert len(det) <= 10
    # the small disk at the top left, placed by eye at (58, 67) px in the crop
    i = np.argmin(np.hypot(det.col - 58, det.row - 67))
    assert np.hypot(det.col[i] - 58, det.row[i] - 67) < 3 and abs(det.radius[i] - 52) < 3


def test_granflow_track_command(tmp_path, pack):
    from synthetic_data.video import write_video_folder
    from synthetic_data.workflows.cli import main

    a, b, tr = pack
    cam = Camera(width_px=256, height_px=256, m_per_px=4e-4, origin_px=(128.0, 20.0), fps=2333.0)
    write_video_folder(tmp_path / "v", np.stack([a, b]), camera=cam, bit_depth=8, fmt="png")
    d = [f"{v:.6g}" for v in 2.0 * np.unique(np.round(tr.radius, 9)) * cam.m_per_px]
    out = tmp_path / "grains.nc"
    assert main(["track", str(tmp_path / "v"), "-o", str(out), "--diameters", *d, "--quiet"]) == 0
    traj = open_trajectory(out)
    assert traj.attrs["source"] == "tracking" and traj.attrs["channel"] == "gray" and traj.sizes["particle"] > 100
    # followed in blocks, without the edge-model fit: the same disks
    out2 = tmp_path / "grains_follow.nc"
    assert main(["track", str(tmp_path / "v"), "-o", str(out2), "--diameters", *d, "--refresh", "4", "--no-profile",
                 "--quiet"]) == 0
    t2 = open_trajectory(out2)
    assert t2.attrs["refresh"] == 4 and t2.attrs["profile"] == 0
    assert abs(t2.sizes["particle"] - traj.sizes["particle"]) <= 0.03 * traj.sizes["particle"]
    # bad input: one line naming the option and the fix
    assert main(["track", str(tmp_path / "v"), "-o", str(out), "--diameters", "0.006", "0.004", "--quiet"]) == 2


def test_edge_model_fit_centres_disks_of_a_body_channel_to_hundredths_of_a_px():
    # the red channel of the PeGS look (bodies bright, fringes faint), 2 % noise, 8 bit: the edge-model fit
    # (measured 0.053 px rms per axis at 20 px in benchmarks/results/grains.md) against the edge-ring fit alone
    from synthetic_data.photoelastic import PEGS_RGB, PhotoelasticStyle

    a, _, tr = photoelastic_pair(Uniform(0.3, 0.2), (192, 192), seed=4, disk_diameter_px=20.0, force_change=0.3,
                                 noise=0.02, bit_depth=8, style=PhotoelasticStyle(channels=(PEGS_RGB[0],)))
    radii = np.unique(np.round(tr.radius, 9))
    rms = {}
    for profile in (False, True):
        det = detect_disks(a, radii, profile=profile)
        d, j = cKDTree(np.column_stack([tr.cols_a, tr.rows_a])).query(np.column_stack([det.col, det.row]))
        ok = (d < 0.5 * tr.radius[j]) & _inside(tr.cols_a, tr.rows_a, tr.radius, a.shape)[j]
        assert ok.sum() > 60
        e2 = (det.col[ok] - tr.cols_a[j[ok]]) ** 2 + (det.row[ok] - tr.rows_a[j[ok]]) ** 2
        rms[profile] = np.sqrt(e2.mean() / 2)
        if profile:     # the model's radius is the disk's own (the edge-ring fit's sits a px outside)
            assert abs(np.median(det.radius[ok] - tr.radius[j[ok]])) < 0.15
    assert rms[True] < 0.075 and rms[True] < 0.6 * rms[False]
    # its own standard uncertainty (noise from the residuals through the normal matrix) is the error it makes
    from piv.grains.profile_fit import fit_edges

    sig = fit_edges(a, det.col, det.row, radii[det.size_class], uncertainty=True)[4]
    assert 0.7 < np.sqrt(np.nanmean(sig[ok] ** 2)) / rms[True] < 1.4


def test_following_disks_from_their_predictions_matches_full_detection():
    # a dense pack moving 3 px right and 1.5 px down per frame, forces redrawn 30 % every frame, 2 % noise, 8 bit:
    # blocks of 6 frames (full detection on 2 of them) against the full detector on every frame

    from piv.grains.detect import floor_level
    from piv.grains.follow import follow_block
    from piv.grains.link import link_blocks
    from synthetic_data.pairs import moving_pack

    nf, step, shape = 12, (3.0, 1.5), (192, 192)
    imgs = moving_pack(nf, shape=shape, step_px=step, seed=5)
    _, _, tr = photoelastic_pair(Uniform(0.0, 0.0), shape, seed=5, disk_diameter_px=20.0, noise=0.02, bit_depth=8)
    radii = np.unique(np.round(tr.radius, 9))
    level = floor_level(imgs[0], radii)
    blocks = [list(follow_block(((k, imgs[k], None) for k in range(b, min(b + 6, nf))), radii, level=level))
              for b in range(0, nf, 6)]
    df = link_blocks(iter(blocks), search_range_px=0.6 * radii[0])
    truth = np.full(len(df), -1)
    found = []
    for k in range(nf):
        sel = df["frame"].to_numpy() == k
        tc, trr = tr.cols_a + k * step[0], tr.rows_a + k * step[1]
        d, j = cKDTree(np.column_stack([tc, trr])).query(df.loc[sel, ["col", "row"]].to_numpy())
        truth[sel] = np.where(d < 0.5 * tr.radius[j], j, -1)
        inside = np.flatnonzero(_inside(tc, trr, tr.radius, shape))
        found.append(np.isin(inside, j[d < 0.5 * tr.radius[j]]).mean())
        assert np.sqrt(np.mean(d[d < 0.5 * tr.radius[j]] ** 2) / 2) < 0.3
    # disks entering during a block are found in the entry strips along the frame's edges
    assert np.mean(found) > 0.96 and min(found) > 0.9
    df = df.assign(truth=truth).sort_values(["track", "frame"])
    t, g = df["track"].to_numpy(), df["truth"].to_numpy()
    link = (t[1:] == t[:-1]) & (g[1:] >= 0) & (g[:-1] >= 0)
    assert link.sum() > 0.9 * len(df) * (nf - 1) / nf and np.all(g[1:][link] == g[:-1][link])
    # every disk seen in both blocks keeps one track across the junction
    assert df.groupby("truth")["track"].nunique().drop(-1, errors="ignore").median() == 1


def test_fast_paths_give_the_slow_paths_centres():
    # the 8-bit body channel of the PeGS look, 2 % noise, a pack moving 0.6, 0.4 px per frame with forces redrawn
    from piv.grains.detect import floor_level
    from piv.grains.follow import follow_block
    from piv.grains.profile_fit import fit_edges
    from synthetic_data.photoelastic import PEGS_RGB, PhotoelasticStyle

    style = PhotoelasticStyle(channels=(PEGS_RGB[0],), texture_seed=6)
    a, _, tr = photoelastic_pair(Uniform(0.6, 0.4), (192, 192), seed=6, disk_diameter_px=20.0, force_change=0.3,
                                 noise=0.02, bit_depth=8, style=style)
    a8 = a                                        # 8-bit counts
    assert a8.dtype == np.uint8
    radii = np.unique(np.round(tr.radius, 9))
    level = floor_level(a8, radii)
    # the edge-model fit reads an 8-bit frame as it is: the centres of its float copy
    det = detect_disks(a8, radii, level=level, profile=False)
    f8 = fit_edges(a8, det.col, det.row, radii[det.size_class])
    f64 = fit_edges(a8.astype(np.float64), det.col, det.row, radii[det.size_class])
    assert np.nanmax(np.abs(np.subtract(f8[:3], f64[:3]))) < 1e-9
    # followed frames (one sweep of the fit, started at the predictions) centre as well as the full detector with
    # its two sweeps: the two paths differ by 0.04-0.06 px rms per disk, the size of either's error, as one sweep
    # and two do on one frame (the fit's sector weights follow the path), not in accuracy
    from synthetic_data.pairs import moving_pack

    imgs = moving_pack(6, shape=(192, 192), step_px=(0.6, 0.4), seed=6)
    err = {"followed": [], "every frame": []}
    lev = floor_level(imgs[0], radii)
    followed = list(follow_block(((k, imgs[k], None) for k in range(6)), radii, level=lev))
    _, _, tr0 = photoelastic_pair(Uniform(0.0, 0.0), (192, 192), seed=6, disk_diameter_px=20.0, noise=0.02,
                                  bit_depth=8)
    for k, dk, _ in followed[2:]:
        tc, trr = tr0.cols_a + 0.6 * k, tr0.rows_a + 0.4 * k
        for name, d in (("followed", dk), ("every frame", detect_disks(imgs[k], radii, level=lev))):
            dd, j = cKDTree(np.column_stack([tc, trr])).query(np.column_stack([d.col, d.row]))
            ok = (dd < 0.5 * tr0.radius[j]) & _inside(tc, trr, tr0.radius, (192, 192))[j]
            err[name].append(np.mean(dd[ok] ** 2) / 2)
    assert np.sqrt(np.mean(err["followed"])) < 1.1 * np.sqrt(np.mean(err["every frame"]))
