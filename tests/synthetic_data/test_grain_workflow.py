"""The grain-field workflow: a trajectory and its photoelastic video into one FlowField with T, D²_min, spin and
the contact pressure, from the trajectory's forces and from the video's G² through a render calibration."""

import numpy as np
import pytest

from compare.field import GRAIN_VARS, validate
from dem.trajectory import make_trajectory
from synthetic_data.camera import Camera
from synthetic_data.photoelastic import ContactLaw, PhotoelasticStyle, contact_forces
from synthetic_data.sensor import Sensor
from synthetic_data.video import render_trajectory
from synthetic_data.workflows.grains import calibrate_render, grain_flowfield

M_PER_PX = 4e-4
FPS = 2333.0
LAW = ContactLaw(k=2e4, law="linear")


def _packed_traj(nt=4, seed=0):
    """A jammed-looking bidisperse hex pack (grains pressed 0-6 % of a diameter into each other), drifting."""
    rng = np.random.default_rng(seed)
    d = 0.008                                    # m: 20 px
    rows, cols = np.mgrid[0:11, 0:11]
    x0 = (cols + 0.5 * (rows % 2)) * d * 0.97 - 0.045
    z0 = rows * d * 0.97 * np.sqrt(3) / 2 + 0.01
    n = x0.size
    radius = np.where(rng.random(n) < 0.5, 0.5, 0.46) * d
    x0, z0 = x0.ravel() + 2e-4 * rng.standard_normal(n), z0.ravel() + 2e-4 * rng.standard_normal(n)
    t = np.arange(nt) / FPS
    vx = 0.3 + 0.05 * rng.standard_normal((nt, n))
    vz = 0.1 * rng.standard_normal((nt, n))
    x = x0 + np.cumsum(vx, 0) / FPS
    z = z0 + np.cumsum(vz, 0) / FPS
    force = np.stack([np.bincount((c := contact_forces(x[k], z[k], radius, law=LAW)).disk,
                                  weights=c.normal, minlength=n) for k in range(nt)])
    return make_trajectory(t, radius=radius, mass=1200 * 0.003 * np.pi * radius**2, kind=np.zeros(n, np.int8),
                           x=x, z=z, v_x=vx, v_z=vz, omega=np.full((nt, n), 3.0), force=force,
                           attrs={"intruder_radius": 0.02, "rho_bar": 3.0, "thickness": 0.003, "output_fps": FPS})


def test_grain_flowfield_from_forces_and_from_g2(tmp_path):
    traj = _packed_traj()
    ff = grain_flowfield(traj, dx=0.004, lag=2)
    validate(ff)
    for v in GRAIN_VARS:
        assert ff[v].attrs["units"] == GRAIN_VARS[v][0]
    assert np.nanmax(ff["spin"].values) == np.float32(3.0)
    dt = float(np.median(np.diff(traj["time"].values)))
    assert ff.attrs["contact_force_source"] == "trajectory" and ff.attrs["d2min_lag"] == pytest.approx(2 * dt)
    assert "d2min_lag_frames" not in ff.attrs  # frames stay inside the producers
    assert np.isfinite(ff["d2min"].values[1:3]).any() and np.isnan(ff["d2min"].values[0]).all()

    cam = Camera(width_px=256, height_px=256, m_per_px=M_PER_PX, origin_px=(128.0, 0.0), fps=FPS)
    sensor = Sensor().with_noise(0.02, mean_signal=0.2)
    style = PhotoelasticStyle(fringe_value=7e3)
    render_trajectory(traj, cam, tmp_path / "v", bit_depth=8, fmt="png", photoelastic=style, contact_law=LAW,
                      sensor=sensor)
    cal = calibrate_render(traj, tmp_path / "v", contact_law=LAW, bins=6)
    assert len(cal) == 2 and min(c.r2 for c in cal.values()) > 0.6
    fv = grain_flowfield(traj, dx=0.004, lag=2, video=tmp_path / "v", calibration=cal)
    assert fv.attrs["contact_force_source"] == "G2"
    a, b = ff["contact_pressure"].values, fv["contact_pressure"].values
    ok = np.isfinite(a) & np.isfinite(b)
    assert ok.sum() > 100 and np.corrcoef(a[ok], b[ok])[0, 1] > 0.7
    assert 0.7 < np.nanmean(b[ok]) / np.nanmean(a[ok]) < 1.3


def test_a_tracked_trajectory_without_spins_forces_or_some_grains():
    traj = _packed_traj(nt=5, seed=1)
    x = traj["x"].values.copy()
    z = traj["z"].values.copy()
    x[2, :7] = z[2, :7] = np.nan                          # lost in one frame
    tracked = traj.assign(x=(("time", "particle"), x, traj["x"].attrs), z=(("time", "particle"), z, traj["z"].attrs),
                          omega=(("time", "particle"), np.full(x.shape, np.nan), traj["omega"].attrs),
                          force=(("time", "particle"), np.zeros(x.shape), traj["force"].attrs))
    ff = grain_flowfield(tracked, dx=0.004, lag=2)
    assert "spin" not in ff and "contact_pressure" not in ff and "contact_force_source" not in ff.attrs
    ref = grain_flowfield(traj, dx=0.004, lag=2)
    t, r = ff["granular_temperature"].values, ref["granular_temperature"].values
    assert np.allclose(t[[0, 1, 3, 4]], r[[0, 1, 3, 4]], rtol=1e-6, equal_nan=True)   # frames nobody was lost in
    lost = np.isfinite(r[2]) & ~np.isfinite(t[2])
    assert np.isfinite(t[2]).sum() > 0.9 * np.isfinite(r[2]).sum() and lost.sum() < 0.1 * np.isfinite(r[2]).sum()
    d, dr = ff["d2min"].values[2], ref["d2min"].values[2]  # frame 2 spans 1 -> 3, where no grain is lost:
    both = np.isfinite(d) & np.isfinite(dr)                # the same D² per grain, missing only where deposited
    assert both.sum() > 0.9 * np.isfinite(dr).sum() and np.isclose(d[both], dr[both], rtol=1e-5).mean() > 0.7
