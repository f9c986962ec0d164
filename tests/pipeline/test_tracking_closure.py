"""Three producers, one analysis: a rendered impact tracked grain by grain and coarse-grained by the DEM's own
coarse-graining matches the coarse-grained truth it was rendered from, node by node on one grid."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("trackpy")


def test_coarse_grained_tracking_matches_the_coarse_grained_truth(tmp_path):
    from compare.trajectory import open_trajectory
    from dem.coarse_grain import bed_grid, coarse_grain
    from piv.grains.run import track_grains
    from synthetic_data.camera import Camera
    from synthetic_data.scenes import D_LARGE, D_SMALL, demo_trajectory
    from synthetic_data.video import render_trajectory

    # 17 and 24 px disks; the intruder (R = 1 cm, 40 px) enters at 3 m/s: 5 px per frame
    cam = Camera(width_px=320, height_px=224, m_per_px=2.5e-4, origin_px=(160.0, 24.0), fps=2333.0)
    truth = demo_trajectory(8, seed=2, camera=cam, v0=3.0, intruder_radius=0.01, deceleration=0.0)
    folder = render_trajectory(truth, cam, tmp_path / "video", bit_depth=8, fmt="png", seed=3, truth=False)
    traj = open_trajectory(track_grains(folder, tmp_path / "grains.nc", diameters=[D_SMALL, D_LARGE]), load=True)
    # one grid inside the frame, one kernel; the tracked field divides by its own measured rho_bar
    grid = bed_grid(truth, dx=2 * D_SMALL)
    frames = np.arange(1, 7)                                        # central differences need both neighbours
    ff_t = coarse_grain(traj, grid, width=D_LARGE, frames=frames)
    ff_d = coarse_grain(truth, grid, width=D_LARGE, frames=frames)
    x, z = np.meshgrid(ff_d["x"].values, ff_d["z"].values)
    seen = (x > -0.035) & (x < 0.035) & (z > 0.004) & (z < 0.045)  # well inside the frame and the bed
    ok = (ff_t["valid"].values & ff_d["valid"].values) & seen
    assert ok.sum() > 0.8 * seen.sum() * frames.size
    for comp in ("u_x", "u_z"):
        dt, dd = ff_t[comp].values[ok], ff_d[comp].values[ok]
        # the flow near the intruder reaches its 3 m/s; tracking agrees to a few % of it node by node
        assert np.sqrt(np.mean((dt - dd) ** 2)) < 0.05 * 3.0, comp
    np.testing.assert_allclose(traj.attrs["rho_bar"], truth.attrs["rho_bar"], rtol=0.08)
