"""Closure: PIV of a rendered video against the coarse-grained field of the same grains.

Both measure the same particles, so after the same reduction (steady field A, decomposition)
they must agree.  At test size the "simulation" is synthetic_data's kinematic impact (grains
advected by the potential flow of the moving intruder), which is cheap and has a known answer;
benchmarks/closure.py runs the same closure on the DEM demo scene.
"""

import numpy as np
import pytest

from compare.metrics import analyse, compare
from compare.netcdf import open_flowfield, write_flowfield
from dem.coarse_grain import coarse_grain, matched_width
from piv.run import run_piv
from piv.settings import PIVSettings
from synthetic_data.camera import Camera
from synthetic_data.scenes import demo_trajectory
from synthetic_data.video import render_trajectory

R = 0.015  # m


@pytest.fixture(scope="module")
def closure(tmp_path_factory):
    work = tmp_path_factory.mktemp("closure")
    cam = Camera(width_px=320, height_px=384, m_per_px=4e-4, origin_px=(160.0, 50.0), fps=2333.0)
    traj = demo_trajectory(44, seed=3, camera=cam, v0=4.0, intruder_radius=R, deceleration=40.0)
    render_trajectory(traj, cam, work / "video", seed=3)
    run_piv(work / "video", work / "piv.nc", settings=PIVSettings(windows=(64, 32, 16), overlap=0.5))
    piv = open_flowfield(work / "piv.nc")
    # a box window of side W has the variance of a Gaussian of sigma W/sqrt(12) ("matched"); on this scene's
    # steep potential-flow near field twice that is closest (RMS 0.038 vs 0.046, a_r at 1.5 R 0.07 vs 0.09)
    assert matched_width(piv) == pytest.approx(16 * cam.m_per_px / np.sqrt(12))
    dem = coarse_grain(traj, like=piv, width=2 * matched_width(piv))
    write_flowfield(dem, work / "dem.nc")
    radii = np.round(np.arange(1.5, 3.01, 0.25), 3)
    a = analyse(piv, label="piv", r_over_R=radii)
    b = analyse(open_flowfield(work / "dem.nc"), label="dem", r_over_R=radii)
    return piv, dem, a, b, compare([a, b])


def test_piv_and_coarse_graining_share_the_grid_and_track(closure):
    piv, dem, *_ = closure
    np.testing.assert_array_equal(piv.x.values, dem.x.values)
    np.testing.assert_array_equal(piv.z.values, dem.z.values)
    # the PIV side tracked the intruder from the video alone; the simulation knows it exactly
    # PIV times are pair midpoints, the simulation's are frames: compare at the PIV times
    zt = np.interp(piv.time.values, dem.time.values, dem.intruder_z.values)
    ok = np.isfinite(piv.intruder_z.values)
    assert ok.sum() > 20
    assert np.max(np.abs(piv.intruder_z.values[ok] - zt[ok])) < 4e-4  # 1 px


def test_steady_fields_agree(closure):
    *_, comp = closure
    row = comp["A_rms_difference"][0]
    assert row["n_nodes"] > 200
    assert row["rms"] < 0.06, row  # measured 0.038 (2 cores); the DEM demo scene: benchmarks/results/closure.md


@pytest.mark.parametrize("param", ["a_r", "b_r", "a_theta", "b_theta"])
def test_fit_parameters_agree_beyond_1_5_R(closure, param):
    *_, a, b, comp = closure
    d = comp["curves"][param + "_diff"].sel(source="dem").values
    ok = np.isfinite(d)
    assert ok.sum() >= 4
    assert np.max(np.abs(d[ok])) < 0.08, (param, d)  # measured <= 0.07 (a_r at 1.5 R; a_theta 0.058)


def test_both_recover_the_potential_flow_they_sample(closure):
    # grains advected by the potential flow of a cylinder: a_r = 1 - R^2/r^2, a_theta = 1 + R^2/r^2, b = 1;
    # both sides smooth over a window / kernel, so the steep near field is flattened by a few hundredths
    *_, comp = closure
    c = comp["curves"]
    q = c.r_over_R.values
    for src in ("piv", "dem"):
        # PIV leaves out the windows the intruder's mask enters (PIVSettings.mask_fraction): with
        # R = 37.5 px here, the ring at 1.5 R (19 px out, the mask dilated) is within about one window
        ok = np.isfinite(c.a_r.sel(source=src).values)
        assert ok[1:].all() and (ok[0] or src == "piv")
        for name, truth, tol in (("a_r", 1 - q ** -2, 0.12), ("a_theta", 1 + q ** -2, 0.12),
                                 ("b_r", np.ones_like(q), 0.04), ("b_theta", np.ones_like(q), 0.05)):
            np.testing.assert_allclose(c[name].sel(source=src).values[ok], truth[ok], atol=tol)
