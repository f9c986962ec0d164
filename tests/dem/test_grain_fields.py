"""Grain-scale fields against ground truth: D²_min of affine and of known non-affine motion, the granular
temperature of Maxwellian grains on a known mean flow, spin and contact pressure on the grid."""

import numpy as np
import pytest

from compare.field import Grid
from dem.grain_fields import d2min, d2min_frames, grain_fields, granular_temperature, local_mean_velocity

D = 0.005  # m, mean grain diameter


def _cloud(n, *, seed, box=0.2):
    rng = np.random.default_rng(seed)
    return rng.uniform(0, box, n), rng.uniform(0, box, n), rng


def test_affine_motion_has_no_non_affine_part():
    x, z, _ = _cloud(2000, seed=1)
    J = np.array([[1.03, 0.04], [-0.02, 0.98]])
    x1 = J[0, 0] * x + J[0, 1] * z + 0.011
    z1 = J[1, 0] * x + J[1, 1] * z - 0.007
    d2, cnt = d2min(x, z, x1, z1, cutoff=2.5 * D)
    ok = np.isfinite(d2)
    assert ok.mean() > 0.99 and cnt[ok].min() >= 3
    assert np.nanmax(d2) < 1e-26  # m^2: round-off (grains are 5 mm apart)


def _expected_d2(x, z, i, cutoff, sigma):
    """E[D²_min,i] for deformed = affine + iid N(0, sigma^2) per component: 2 sigma^2 (n - 2 + 1' P 1) / n, P the
    projector off the span of the neighbour vectors (the neighbours' noise shares grain i's own)."""
    d = np.column_stack([x - x[i], z - z[i]])
    r = np.hypot(d[:, 0], d[:, 1])
    d = d[(r < cutoff) & (r > 0)]
    n = d.shape[0]
    one = np.ones(n)
    perp = one - d @ np.linalg.solve(d.T @ d, d.T @ one)
    return 2 * sigma**2 * (n - 2 + one @ perp) / n


def test_random_non_affine_displacement_gives_its_expected_d2min():
    x, z, rng = _cloud(3000, seed=2)
    sigma = 0.05 * D
    x1 = 1.01 * x + 0.02 * z + sigma * rng.standard_normal(x.size)
    z1 = -0.01 * x + 0.99 * z + sigma * rng.standard_normal(x.size)
    rc = 2.5 * D
    d2, _ = d2min(x, z, x1, z1, cutoff=rc)
    inner = np.flatnonzero((x > rc) & (x < 0.2 - rc) & (z > rc) & (z < 0.2 - rc))
    # the vectorised fit against a per-grain least squares
    for i in inner[:5]:
        d0 = np.column_stack([x - x[i], z - z[i]])
        r = np.hypot(*d0.T)
        nb = (r < rc) & (r > 0)
        d1 = np.column_stack([x1 - x1[i], z1 - z1[i]])[nb]
        Jt, *_ = np.linalg.lstsq(d0[nb], d1, rcond=None)
        assert np.isclose(d2[i], np.sum((d1 - d0[nb] @ Jt) ** 2) / nb.sum(), rtol=1e-9)
    expect = np.array([_expected_d2(x, z, i, rc, sigma) for i in inner]).sum()
    ratios = [d2[inner].sum() / expect]
    for seed in range(5):  # more draws of the noise on the same grains: neighbours share noise, so draws decide
        r = np.random.default_rng(100 + seed)
        x1 = 1.01 * x + 0.02 * z + sigma * r.standard_normal(x.size)
        z1 = -0.01 * x + 0.99 * z + sigma * r.standard_normal(x.size)
        ratios.append(d2min(x, z, x1, z1, cutoff=rc)[0][inner].sum() / expect)
    se = np.std(ratios, ddof=1) / np.sqrt(len(ratios))
    assert abs(np.mean(ratios) - 1) < max(4 * se, 0.01) and se < 0.02, (ratios, se)


def test_d2min_frames_centres_the_lag_and_skips_absent_grains():
    x, z, rng = _cloud(800, seed=3, box=0.1)
    nt = 7
    X = np.stack([x + 1e-3 * k for k in range(nt)])     # a translation: D² = 0 wherever defined
    Z = np.stack([z - 5e-4 * k for k in range(nt)])
    X[3, :10] = np.nan                                   # absent in one frame
    out = d2min_frames(X, Z, cutoff=2.5 * D, lag=4)
    assert np.isnan(out[:2]).all() and np.isnan(out[-2:]).all()   # frames 2..4 have k-2 and k+2
    assert np.nanmax(out[2:5]) < 1e-26
    assert np.isfinite(out[2, 10:]).mean() > 0.95 and np.isfinite(out[3, :10]).all()   # frame 3 spans 1 -> 5
    with pytest.raises(ValueError, match="lag"):
        d2min_frames(X, Z, cutoff=0.01, lag=0)


def _maxwellian(n, *, seed, sigma, gamma=2.0, U=(0.4, -0.3), box=0.25):
    x, z, rng = _cloud(n, seed=seed, box=box)
    mass = rng.uniform(0.5, 1.5, n) * 1e-4
    vx = U[0] + gamma * z + sigma * rng.standard_normal(n)   # a gentle shear: the kernel mean follows it
    vz = U[1] + sigma * rng.standard_normal(n)
    return x, z, vx, vz, mass


def test_granular_temperature_of_maxwellian_grains_is_their_variance():
    sigma = 0.1  # m/s per component: T = <|v - u|^2>/2 = sigma^2 per unit mass
    ts, raw = [], []
    for seed in range(4):
        x, z, vx, vz, m = _maxwellian(4000, seed=seed, sigma=sigma)
        t = granular_temperature(x, z, vx, vz, m, width=D)
        inner = (x > 3 * D) & (x < 0.25 - 3 * D) & (z > 3 * D) & (z < 0.25 - 3 * D)
        ts.append(t[inner])
        ux, uz, _ = local_mean_velocity(x, z, vx, vz, m, width=D)
        raw.append((0.5 * ((vx - ux) ** 2 + (vz - uz) ** 2))[inner])
    t = np.concatenate(ts) / sigma**2
    se = t.std() / np.sqrt(t.size)
    assert abs(t.mean() - 1) < 4 * 1.5 * se, (t.mean(), se)  # 1.5: neighbours share their mean
    assert np.concatenate(raw).mean() / sigma**2 < 1 - 10 * se   # without the correction it is biased low


def test_grain_fields_on_the_grid():
    sigma, n, nt = 0.1, 4000, 5
    g = Grid(0.0, 0.0, D, 51, 51)
    pos, vel = np.empty((nt, n, 2)), np.empty((nt, n, 2))
    for k in range(nt):
        x, z, vx, vz, m = _maxwellian(n, seed=10 + k, sigma=sigma)
        pos[k] = np.column_stack([x, z])
        vel[k] = np.column_stack([vx, vz])
    radius = np.full(n, D / 2)
    pos[:, :50] = np.nan                      # absent grains carry nothing
    force = np.full((nt, n), 0.3)             # N
    omega = np.full((nt, n), 12.0)            # rad/s
    f = grain_fields(pos, vel, radius, g, width=D, mass=m, omega=omega, force=force, lag=2)
    inner = (slice(None), slice(6, -6), slice(6, -6))
    T = f["granular_temperature"][inner]
    assert np.isfinite(T).all() and abs(np.mean(T) / sigma**2 - 1) < 0.03
    assert np.allclose(f["spin"][np.isfinite(f["spin"])], 12.0)
    # the pressure integrates to sum R F / 2 over the grains whose kernel lies inside the grid
    x, z = pos[0, :, 0], pos[0, :, 1]
    far = np.isfinite(x) & (x > 3 * D) & (x < 0.25 - 3 * D) & (z > 3 * D) & (z < 0.25 - 3 * D)
    f1 = grain_fields(pos[:1, far], vel[:1, far], radius[far], g, width=D, force=force[:1, far])
    total = np.nansum(f1["contact_pressure"][0]) * g.dx**2
    assert abs(total / (0.5 * D / 2 * 0.3 * far.sum()) - 1) < 2e-3
    # random positions and velocities: D² is finite and positive, never negative
    assert np.nanmin(f["d2min"]) > 0 and np.isfinite(f["d2min"][1:-1][inner[1:]]).all()
    assert np.isnan(f["d2min"][0]).all() and f["attrs"]["d2min_lag_frames"] == 2
    assert "spin" not in grain_fields(pos, vel, radius, g, width=D, omega=np.full((nt, n), np.nan))
