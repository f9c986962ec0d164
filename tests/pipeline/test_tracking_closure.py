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
    # next to the intruder the grains it hides (and its 2 px mask margin) are missing from the tracking: the
    # comparison keeps to nodes farther than three kernel widths from its edge
    ix, iz = truth["intruder_x"].values[frames], truth["intruder_z"].values[frames]
    far = np.hypot(x[None] - ix[:, None, None], z[None] - iz[:, None, None]) > 0.01 + 3 * D_LARGE
    ok = (ff_t["valid"].values & ff_d["valid"].values) & seen & far
    assert ok.sum() > 0.5 * seen.sum() * frames.size
    # the sampling noise of the comparison: the truth with its centres jittered by the tracking's own measured
    # centre error, velocities differenced as tracking does, coarse-grained the same way
    from scipy.spatial import cKDTree

    from piv.grains.run import _velocity

    err = []
    for k in frames:
        have = np.isfinite(traj["x"].values[k])
        d, _ = cKDTree(np.column_stack([truth["x"].values[k], truth["z"].values[k]])).query(
            np.column_stack([traj["x"].values[k][have], traj["z"].values[k][have]]))
        err.append(d[d < 0.5 * D_SMALL])
    sigma = np.sqrt(np.mean(np.concatenate(err) ** 2) / 2)            # m, per axis
    assert sigma < 0.3 * cam.m_per_px
    rng = np.random.default_rng(5)
    jit = truth.copy(deep=True)
    for c in ("x", "z"):
        jit[c].values = truth[c].values + rng.normal(0.0, sigma, truth[c].shape)
        jit["v_" + c].values = _velocity(jit[c].values.astype(float), cam.fps)
    ff_j = coarse_grain(jit, grid, width=D_LARGE, frames=frames)
    okj = ok & ff_j["valid"].values
    for comp in ("u_x", "u_z"):
        diff = np.sqrt(np.mean((ff_t[comp].values[ok] - ff_d[comp].values[ok]) ** 2))
        noise = np.sqrt(np.mean((ff_j[comp].values[okj] - ff_d[comp].values[okj]) ** 2))
        # measured: u_x 0.009 / 0.026 m/s, u_z 0.006 / 0.027 m/s (tracking / noise model; the field's rms is
        # 0.22 m/s); with the intruder's surroundings kept, 0.031 and 0.052 m/s: the grains it hides are missing
        assert diff < noise, (comp, diff, noise)
    # rho_bar measured from the first frame's tracked grains and the bed area they fill
    np.testing.assert_allclose(traj.attrs["rho_bar"], truth.attrs["rho_bar"], rtol=0.05)
