"""Intruder tracking on rendered frames: centre, v(t), impact and rest against the known trajectory."""

import numpy as np
import pytest

from piv.frames import open_frames
from piv.track import detect_disk, impact_and_rest, locate_disk, smooth_velocity, track_intruder
from synthetic_data.camera import Camera
from synthetic_data.scenes import demo_trajectory
from synthetic_data.video import render_trajectory

CAM = Camera(width_px=192, height_px=192, m_per_px=4e-4, origin_px=(96.0, 40.0), fps=2333.0)
RADIUS = 0.012  # m, 30 px


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    folder = tmp_path_factory.mktemp("impact")
    # 2 m/s decelerated at 150 m/s^2: stops after ~31 frames, then rests
    traj = demo_trajectory(48, seed=3, camera=CAM, v0=2.0, intruder_radius=RADIUS, deceleration=150.0)
    render_trajectory(traj, CAM, folder, seed=5)
    col = traj["intruder_x"].values / CAM.m_per_px + CAM.origin_px[0]
    row = traj["intruder_z"].values / CAM.m_per_px + CAM.origin_px[1]
    v = traj["intruder_v_z"].values / (CAM.m_per_px * CAM.fps)  # px/frame
    return folder, col, row, v


def test_track_centre_and_velocity_on_rendered_frames(rendered):
    folder, col, row, v = rendered
    src = open_frames(folder)
    tr = track_intruder(src, radius_px=RADIUS / CAM.m_per_px, surface_row=CAM.origin_px[1])
    assert np.all(np.isfinite(tr.row))
    err = np.hypot(tr.col - col, tr.row - row)
    assert err.max() <= 0.1, f"centre error up to {err.max():.3f} px"
    # v(t) within 1 % of the truth away from the ends (the 21-frame filter's half-window) and while moving
    stop = int(np.flatnonzero(v <= 0)[0])
    inner = slice(10, stop - 10)
    assert stop - 20 >= 8
    rel = np.abs(tr.v_row[inner] - v[inner]) / v[inner]
    assert rel.max() <= 0.01, f"v(t) off by up to {100 * rel.max():.2f} %"
    assert tr.impact_frame == 0  # the intruder starts touching the surface
    assert tr.rest_frame is not None and abs(tr.rest_frame - stop) <= 3
    pairs = tr.pair_range()
    assert pairs.start == 0 and pairs.stop == tr.rest_frame


def test_detect_finds_a_half_visible_disk_and_rejects_its_absence():
    from synthetic_data.packing import random_packing
    from synthetic_data.render import render_pixels

    x, z, r = random_packing(200, 150, mean_diameter=13.0, seed=1)
    cols, rows = x - 4, z + 40  # grains below row 40
    R, tc, tr = 30.0, 90.4, 12.3  # centre 18 px below the top edge: the top of the disk is cut
    keep = np.hypot(cols - tc, rows - tr) > R + r
    img = render_pixels(cols[keep], rows[keep], r[keep], shape=(160, 180), intruder={"col": tc, "row": tr, "radius": R},
                        seed=2, bit_depth=16)
    c0, r0, s = detect_disk(img, R)
    assert s > 0 and np.hypot(c0 - tc, r0 - tr) < 2.0
    c, rr, score = locate_disk(img, R, seed=(c0, r0))
    assert np.hypot(c - tc, rr - tr) < 0.1 and score > 0.6
    empty = render_pixels(cols, rows, r, shape=(160, 180), seed=2, bit_depth=16)
    c0, r0, s = detect_disk(empty, R)
    assert locate_disk(empty, R, seed=(c0, r0))[2] < 0.4  # below track_intruder's min_score


def test_smooth_velocity_is_exact_on_a_cubic_and_keeps_gaps():
    t = np.arange(40.0)
    pos = 3.0 + 2.0 * t - 0.05 * t ** 2 + 1e-3 * t ** 3
    pos[20] = np.nan
    v = smooth_velocity(pos, window=7, polyorder=3)
    truth = 2.0 - 0.1 * t + 3e-3 * t ** 2
    ok = np.isfinite(pos)
    assert np.isnan(v[20])
    np.testing.assert_allclose(v[ok], truth[ok], atol=1e-9)
    with pytest.raises(ValueError, match="odd"):
        smooth_velocity(pos, window=8)


def test_impact_and_rest_frames():
    row = np.array([0.0, 5, 10, 15, 18, 20, 20.6, 21, 21.05, 20.98, 21, 21.02, 21, 21])
    col = np.full_like(row, 7.0)
    impact, rest = impact_and_rest(col, row, radius_px=10.0, surface_row=24.0)
    assert impact == 3  # 15 + 10 >= 24 first
    assert rest == 7  # within 0.25 px of the final position from frame 7 on
    assert impact_and_rest(col, row, radius_px=1.0, surface_row=100.0) == (None, None)
    assert impact_and_rest(col[:10], row[:10], radius_px=10.0, surface_row=24.0) == (3, None)  # too short to tell
