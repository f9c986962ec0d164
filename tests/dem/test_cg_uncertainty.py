"""Coarse-graining's sampling uncertainty (u_x_err, u_z_err) against the spread of repeated samples."""

import numpy as np
import pytest

from compare.field import Grid
from compare.netcdf import open_flowfield, write_flowfield
from dem.coarse_grain import coarse_grain
from dem.trajectory import make_trajectory

D = 0.005  # m, grain diameter
M = 1e-4  # kg
U = (0.3, -0.2)  # m/s, the mean flow
S = (0.05, 0.08)  # m/s, the thermal velocity spread per component


def _pack(n, rng, box):
    return rng.uniform(box[0], box[1], n), rng.uniform(box[2], box[3], n)


def _traj(x, z, vx, vz, mass, box):
    nt = vx.shape[0]
    area = (box[1] - box[0]) * (box[3] - box[2])
    return make_trajectory(np.arange(nt) * 1e-3, radius=np.full(x.shape[-1], D / 2), mass=mass,
                           kind=np.zeros(x.shape[-1], np.int8), x=np.broadcast_to(x, vx.shape).copy(),
                           z=np.broadcast_to(z, vx.shape).copy(), v_x=vx, v_z=vz,
                           attrs={"intruder_radius": 0.02, "rho_bar": mass.sum() / area, "thickness": 0.003})


def _spread_and_error(normalise, moving):
    """CG of many independent thermal samples (one frame each) on one grid: the spread of the estimate
    per node over the samples, and the mean reported error there."""
    rng = np.random.default_rng(7)
    box = (-0.06, 0.06, 0.0, 0.06)
    n, nt = 1400, 150
    x, z = _pack(n, rng, box)
    if moving:  # every sample its own grain positions
        x = rng.uniform(box[0], box[1], (nt, n))
        z = rng.uniform(box[2], box[3], (nt, n))
    mass = rng.uniform(0.5, 1.5, n) * M
    vx = U[0] + S[0] * rng.standard_normal((nt, n))
    vz = U[1] + S[1] * rng.standard_normal((nt, n))
    grid = Grid(-0.03, 0.015, 0.006, 11, 6)  # interior nodes: the kernel sees grains all round
    ff = coarse_grain(_traj(x, z, vx, vz, mass, box), grid, width=D, normalise=normalise)
    out = []
    for comp in ("u_x", "u_z"):
        u = ff[comp].values
        if normalise == "rho_bar" and not moving:
            u = u - u.mean(axis=0)  # the fixed packing's density pattern is no sampling error
        else:
            u = u - U[int(comp == "u_z")]
        out.append((np.sqrt(np.mean(u**2, axis=0)), np.sqrt(np.mean(ff[comp + "_err"].values ** 2, axis=0))))
    return ff, out


def test_reported_error_matches_the_spread_of_the_estimate_over_thermal_samples():
    for normalise, moving in (("rho_bar", False), ("local", True)):
        ff, out = _spread_and_error(normalise, moving)
        for spread, err in out:
            ratio = np.median(spread / err)
            # 150 samples: the spread itself is known to 6 %
            assert 0.85 < ratio < 1.15, (normalise, ratio)
            # node by node too (the number of grains per kernel varies)
            assert np.all(np.abs(spread / err - 1) < 0.3)


def test_error_falls_as_one_over_sqrt_grains_and_survives_netcdf(tmp_path):
    rng = np.random.default_rng(3)
    box = (-0.06, 0.06, 0.0, 0.06)
    errs = []
    for n in (700, 2800):
        x, z = _pack(n, rng, box)
        mass = np.full(n, M)
        vx = U[0] + S[0] * rng.standard_normal((1, n))
        vz = U[1] + S[1] * rng.standard_normal((1, n))
        ff = coarse_grain(_traj(x, z, vx, vz, mass, box), Grid(-0.03, 0.015, 0.006, 11, 6), width=D,
                          normalise="local")
        errs.append(float(np.median(ff["u_x_err"].values)))
    # 4 x the grains in the kernel: half the error; and it is S / sqrt(n_eff) in size
    assert 0.42 < errs[1] / errs[0] < 0.58
    path = write_flowfield(ff, tmp_path / "cg.nc")
    back = open_flowfield(path)
    assert back["u_x_err"].attrs["units"] == "m s-1" and back["u_x"].attrs["ancillary_variables"] == "u_x_err"
    np.testing.assert_allclose(back["u_z_err"].values, ff["u_z_err"].values.astype(np.float32))


def test_frame_to_frame_correlation_of_the_sampling_error_is_the_grains_velocity_memory():
    rng = np.random.default_rng(5)
    box = (-0.06, 0.06, 0.0, 0.06)
    n, nt = 1400, 30
    x, z = _pack(n, rng, box)
    mass = rng.uniform(0.5, 1.5, n) * M
    for rho in (0.0, 0.7):
        xi = rng.standard_normal((2, nt, n))
        for t in range(1, nt):  # each grain's fluctuation an AR(1) process: correlation rho per frame
            xi[:, t] = rho * xi[:, t - 1] + np.sqrt(1 - rho**2) * xi[:, t]
        vx, vz = U[0] + S[0] * xi[0], U[1] + S[1] * xi[1]
        ff = coarse_grain(_traj(x, z, vx, vz, mass, box), Grid(-0.03, 0.015, 0.006, 11, 6), width=D,
                          normalise="local")
        assert ff.attrs["cg_err_frame_correlation"] == pytest.approx(rho, abs=0.06)
        # and the errors of the field itself persist alike: node errors of successive frames
        e = ff["u_x"].values - U[0]
        r = np.corrcoef(e[:-1].ravel(), e[1:].ravel())[0, 1]
        assert r == pytest.approx(ff.attrs["cg_err_frame_correlation"], abs=0.12)


def test_response_width_is_the_variance_of_the_averaged_window():
    import json

    import xarray as xr

    from dem.coarse_grain import matched_width, response_width

    mpp = 4e-4
    for avg, overlap in (("binomial", 0.5), ("box", 0.5), ("binomial", 0.75), ("none", 0.5)):
        ds = xr.Dataset(attrs={"smoothing_length": 8 * mpp,
                               "settings_json": json.dumps({"overlap": overlap, "correlation_average": avg})})
        # the 1D response: a 16 px box at each of the 3 block offsets, weighted; its variance
        step = round(16 * (1 - overlap))
        g = {"binomial": (1, 2, 1), "box": (1, 1, 1), "none": (0, 1, 0)}[avg]
        x = (np.arange(-8000, 8000) + 0.5) * 0.005  # px, cell midpoints
        resp = sum(wt * ((np.abs(x - o * step) < 8).astype(float)) for wt, o in zip(g, (-1, 0, 1)))
        var = np.sum(resp * x**2) / np.sum(resp)
        assert response_width(ds) == pytest.approx(np.sqrt(var) * mpp, rel=0.01), avg
    assert response_width(xr.Dataset(attrs={"smoothing_length": 8 * mpp})) == matched_width(
        xr.Dataset(attrs={"smoothing_length": 8 * mpp}))
