"""Coarse-graining: conservation identities, rigid translation, frames, flags, grid alignment, CLI."""

import numpy as np
import pytest

from compare.field import Flag, FlowFieldError, Grid, check_same_grid, make_flowfield
from compare.netcdf import open_flowfield
from dem.coarse_grain import coarse_grain, deposit_frame, kernel_normalisation
from dem.trajectory import KIND_WALL, make_trajectory, write_trajectory

D = 0.005  # m, grain diameter
M = 1e-4  # kg


def _traj(n=1500, nt=3, *, seed=0, U=(0.3, -0.2), box=(-0.1, 0.1, 0.0, 0.15), walls=0, intruder=True):
    rng = np.random.default_rng(seed)
    x = rng.uniform(box[0], box[1], (nt, n))
    z = rng.uniform(box[2], box[3], (nt, n))
    vx = np.full((nt, n), U[0]) + (0 if U is not None else 0)
    vz = np.full((nt, n), U[1])
    radius = np.full(n, D / 2)
    mass = rng.uniform(0.5, 1.5, n) * M
    kind = np.zeros(n, np.int8)
    if walls:
        kind[:walls] = KIND_WALL
    area = (box[1] - box[0]) * (box[3] - box[2])
    intr = None
    if intruder:
        intr = {"intruder_x": np.zeros(nt), "intruder_z": 0.05 + 0.01 * np.arange(nt),
                "intruder_v_z": 3.0 - 0.1 * np.arange(nt), "intruder_v_x": np.zeros(nt)}
    return make_trajectory(np.arange(nt) * 1e-3, radius=radius, mass=mass, kind=kind, x=x, z=z, v_x=vx, v_z=vz,
                           intruder=intr, attrs={"intruder_radius": 0.02, "rho_bar": mass.sum() / area,
                                                 "thickness": 0.003, "penetration_depth_m": 0.42})


def test_kernel_integrates_to_one_on_a_fine_lattice():
    g = Grid(-0.03, -0.03, 0.0005, 121, 121)
    rho, px, pz, count = deposit_frame([0.00013], [-0.00021], [1.0], [2.0], [1.0], g, width=D, cutoff=3.0)
    assert abs(rho.sum() * g.dx**2 - 1.0) < 5e-4  # lattice sum of the truncated, renormalised kernel
    assert np.isclose(px.sum(), rho.sum()) and np.isclose(pz.sum(), 2 * rho.sum())
    # truncation: nothing beyond cutoff * width, and the prefactor matches the truncated integral
    X, Z = np.meshgrid(g.x - 0.00013, g.z + 0.00021)
    assert np.all(rho[np.hypot(X, Z) > 3 * D] == 0)
    assert np.isclose(rho.max(), kernel_normalisation(D, 3.0), rtol=1e-2)


def test_integrated_density_and_momentum_are_total_mass_and_momentum():
    traj = _traj(n=3000, nt=1, U=(0.3, -0.2))
    # grid covers the particles plus the cutoff everywhere: no wall losses
    g = Grid.covering(x_min=-0.12, x_max=0.12, z_min=-0.02, z_max=0.17, dx=D / 2)
    fr = traj.isel(time=0)
    rho, px, pz, _ = deposit_frame(fr.x.values, fr.z.values, fr.v_x.values, fr.v_z.values, traj.mass.values,
                                   g, width=D, cutoff=3.0)
    m_tot = traj.mass.values.sum()
    assert abs(rho.sum() * g.dx**2 / m_tot - 1) < 1e-4
    assert abs(px.sum() * g.dx**2 / (0.3 * m_tot) - 1) < 1e-4
    assert abs(pz.sum() * g.dx**2 / (-0.2 * m_tot) - 1) < 1e-4
    # varying velocities: integrated momentum equals sum m v
    rng = np.random.default_rng(3)
    v = rng.normal(size=fr.x.size)
    _, px2, _, _ = deposit_frame(fr.x.values, fr.z.values, v, v, traj.mass.values, g, width=D, cutoff=3.0)
    assert abs(px2.sum() * g.dx**2 - np.sum(traj.mass.values * v)) < 2e-3 * np.sum(traj.mass.values * np.abs(v))


def test_rigid_translation_gives_U_rho_over_rho_bar():
    # a square lattice packing: its mean density is exactly m / s^2
    s = D
    xs, zs = np.meshgrid(np.arange(-0.1, 0.1 + 1e-9, s), np.arange(0.0, 0.15 + 1e-9, s))
    n = xs.size
    U = (0.7, 1.3)
    traj = make_trajectory([0.0], radius=np.full(n, s / 2), mass=np.full(n, M), kind=np.zeros(n),
                           x=xs.reshape(1, -1), z=zs.reshape(1, -1), v_x=np.full((1, n), U[0]),
                           v_z=np.full((1, n), U[1]), attrs={"intruder_radius": 0.02, "rho_bar": M / s**2,
                                                             "thickness": 0.003})
    g = Grid.covering(x_min=-0.12, x_max=0.12, z_min=-0.02, z_max=0.17, dx=D / 2)
    ff = coarse_grain(traj, g, width=D, local_density=True)
    rho = ff.rho.values[0]
    ok = ff.valid.values[0]
    # everywhere: u = U rho / rho_bar exactly (up to float32 storage)
    np.testing.assert_allclose(ff.u_x.values[0][ok], U[0] * rho[ok] / (M / s**2), rtol=1e-5)
    np.testing.assert_allclose(ff.u_z.values[0][ok], U[1] * rho[ok] / (M / s**2), rtol=1e-5)
    # deep inside the packing rho = rho_bar, so u = U (to the lattice/truncation error)
    X, Z = np.meshgrid(g.x, g.z)
    inner = (np.abs(X) < 0.07) & (Z > 0.03) & (Z < 0.12)
    assert np.max(np.abs(ff.u_x.values[0][inner] / U[0] - 1)) < 0.01
    # local normalisation gives U itself wherever there is material
    fl = coarse_grain(traj, g, width=D, normalise="local")
    okl = fl.valid.values[0]
    np.testing.assert_allclose(fl.u_z.values[0][okl], U[1], rtol=1e-5)


def test_frames_flags_intruder_and_attributes():
    traj = _traj(n=800, nt=4, walls=50)
    g = Grid.covering(x_min=-0.2, x_max=0.2, z_min=-0.05, z_max=0.25, dx=D)
    ff = coarse_grain(traj, g, frames=[3, 1])
    np.testing.assert_allclose(ff.time.values, traj.time.values[[1, 3]])
    one = coarse_grain(traj, g, frames=slice(3, 4))
    np.testing.assert_array_equal(ff.u_x.values[1], one.u_x.values[0])
    np.testing.assert_allclose(ff.intruder_z.values, traj.intruder_z.values[[1, 3]])
    np.testing.assert_allclose(ff.intruder_v.values, traj.intruder_v_z.values[[1, 3]])
    assert ff.attrs["source"] == "dem" and ff.attrs["penetration_depth_m"] == 0.42
    assert ff.attrs["intruder_radius"] == 0.02
    X, Z = np.meshgrid(g.x, g.z)
    for k, t in enumerate([1, 3]):
        inside = X**2 + (Z - traj.intruder_z.values[t]) ** 2 < 0.02**2
        assert np.all(ff.flag.values[k][inside] == Flag.MASKED)
        far = (np.abs(X) > 0.1 + 3 * D) | (Z > 0.15 + 3 * D) | (Z < -3 * D)
        assert np.all(ff.flag.values[k][far] == Flag.OUTSIDE)
        assert np.all(np.isnan(ff.u_x.values[k][far]))
    assert (ff.flag.values == Flag.OK).sum() > 0
    # wall particles (kind 1) carry no mass into the field
    fr = traj.isel(time=1)
    grains = traj.kind.values == 0
    rho, *_ = deposit_frame(fr.x.values[grains], fr.z.values[grains], fr.v_x.values[grains],
                            fr.v_z.values[grains], traj.mass.values[grains], g, width=D)
    ok = ff.valid.values[0]
    np.testing.assert_allclose(ff.u_x.values[0][ok], (0.3 * rho / traj.attrs["rho_bar"])[ok], rtol=1e-5)


def test_like_aligns_with_a_piv_grid_and_bad_input():
    traj = _traj(n=300, nt=2)
    piv_grid = Grid(-0.1013, -0.0207, 0.004, 50, 45)
    piv = make_flowfield(piv_grid, [0.0], np.zeros((1, 45, 50)), np.zeros((1, 45, 50)), source="piv")
    ff = coarse_grain(traj, like=piv)
    assert check_same_grid(piv, ff) == piv_grid
    with pytest.raises(ValueError, match="width"):
        coarse_grain(traj, like=piv, width=-1.0)
    with pytest.raises(ValueError, match="frame indices"):
        coarse_grain(traj, like=piv, frames=[0.5])
    with pytest.raises(ValueError, match="must lie in"):
        coarse_grain(traj, like=piv, frames=[7])
    with pytest.raises(ValueError, match="either grid= or like="):
        coarse_grain(traj, piv_grid, like=piv)
    bad = traj.copy()
    bad.attrs["rho_bar"] = 0.0
    with pytest.raises(FlowFieldError, match="rho_bar"):
        coarse_grain(bad, like=piv)


def test_cli_coarse_grain(tmp_path):
    from compare.netcdf import write_flowfield
    from synthetic_data.workflows.cli import main

    traj = _traj(n=400, nt=3)
    write_trajectory(traj, tmp_path / "traj.nc")
    piv_grid = Grid(-0.1, -0.02, 0.004, 51, 46)
    write_flowfield(make_flowfield(piv_grid, [0.0], np.zeros((1, 46, 51)), np.zeros((1, 46, 51)), source="piv"),
                    tmp_path / "piv.nc")
    rc = main(["coarse-grain", str(tmp_path / "traj.nc"), "-o", str(tmp_path / "f.nc"), "--like",
               str(tmp_path / "piv.nc"), "--frames", "1:3", "-q"])
    assert rc == 0
    ff = open_flowfield(tmp_path / "f.nc")
    assert ff.sizes["time"] == 2 and Grid.from_dataset(ff) == piv_grid
    assert main(["coarse-grain", str(tmp_path / "missing.nc"), "-o", str(tmp_path / "g.nc"), "-q"]) == 2
    assert not (tmp_path / "g.nc").exists()


def test_ogive_tail_is_masked_to_its_length():
    traj = _traj(n=800, nt=1)
    traj.attrs.update(intruder_shape="ogive", intruder_tail_length=0.03)
    g = Grid.covering(x_min=-0.1, x_max=0.1, z_min=-0.05, z_max=0.15, dx=D / 2)
    ff = coarse_grain(traj, g)
    X, Z = np.meshgrid(g.x, g.z)
    zc = float(traj.intruder_z.values[0])
    tail = (np.abs(X) < 0.018) & (Z < zc - 0.002) & (Z > zc - 0.028)
    above = (np.abs(X) < 0.018) & (Z < zc - 0.032)
    assert np.all(ff.flag.values[0][tail] == Flag.MASKED)
    assert not np.any(ff.flag.values[0][above] == Flag.MASKED)


def test_analysis_window_is_the_full_field_where_the_analysis_reads_it():
    """analysis_window: the frames the steady state selects and the nodes its co-moving box covers;
    the field there is the full bed field's, node for node."""
    from dem.coarse_grain import analysis_window, bed_grid

    nt = 12
    traj = _traj(n=2500, nt=nt, box=(-0.15, 0.15, 0.0, 0.25), seed=4)
    zc = np.linspace(0.0, 0.11, nt)  # R = 0.02 m: submerged from the third frame on
    vz = np.linspace(3.0, 0.2, nt)  # below 0.15 of the top speed in the last frame
    traj["intruder_z"].values[:] = zc
    traj["intruder_v_z"].values[:] = vz
    grid, frames = analysis_window(traj, dx=D / 2)
    keep = (zc > 0.02) & (vz >= 0.15 * 3.0)
    np.testing.assert_array_equal(frames, np.flatnonzero(keep))
    full_grid = bed_grid(traj, dx=D / 2)
    j0 = int(round((grid.x0 - full_grid.x0) / grid.dx))
    i0 = int(round((grid.z0 - full_grid.z0) / grid.dx))
    assert grid.nx < full_grid.nx and grid.dx == full_grid.dx
    assert grid.x[0] <= -3 * 0.02 and grid.z[0] <= zc[frames[0]] - 1.5 * 0.02  # the box, with its margin
    assert grid.z[-1] >= min(zc[frames[-1]] + 4 * 0.02, full_grid.z[-1])
    full = coarse_grain(traj, dx=D / 2)
    part = coarse_grain(traj, grid=grid, frames=frames)
    sub = full.isel(time=frames, z=slice(i0, i0 + grid.nz), x=slice(j0, j0 + grid.nx))
    for name in ("u_x", "u_z"):
        np.testing.assert_allclose(part[name].values, sub[name].values, rtol=1e-12, atol=1e-15, equal_nan=True)
    for name in ("u_x_err", "u_z_err"):  # ~0 for this rigid flow: the square root of a rounding error
        np.testing.assert_allclose(part[name].values, sub[name].values, atol=1e-8, equal_nan=True)
    np.testing.assert_array_equal(part["flag"].values, sub["flag"].values)
    np.testing.assert_array_equal(part["frame_intruder_v"].values, vz)  # the whole track: same speed scale
