"""The photoelastic image model: disk stress against the analytic solutions, polariscope optics, contacts
from overlaps, the force-driven renderer, the camera, and the PIV pair generator."""

import numpy as np
import pytest

from synthetic_data.photoelastic import disk_stress, fringe_order_field, polariscope

R, T, F = 0.005, 0.003, 40.0   # m, m, N


def _brazilian(x, z, *, radius, thickness, load):
    """Frocht's closed form for diametral compression by ``load`` along z (loads at z = -R and z = +R)."""
    d = 2.0 * radius
    a, b = radius + z, radius - z            # distances along z to the loads at z = -R and z = +R
    r1, r2 = x * x + a * a, x * x + b * b
    k = -2.0 * load / (np.pi * thickness)
    sxx = k * (a * x * x / r1 ** 2 + b * x * x / r2 ** 2 - 1.0 / d)
    szz = k * (a ** 3 / r1 ** 2 + b ** 3 / r2 ** 2 - 1.0 / d)
    sxz = k * (a * a * x / r1 ** 2 - b * b * x / r2 ** 2)    # tau_xy of the y-up textbook form, z = -y
    return sxx, szz, sxz


def _disk_points(n, radius, frac=0.97):
    rng = np.random.default_rng(1)
    rho = frac * radius * np.sqrt(rng.uniform(0, 1, n))
    phi = rng.uniform(0, 2 * np.pi, n)
    return rho * np.cos(phi), rho * np.sin(phi)


def test_brazilian_disk_full_field_and_centre():
    x, z = _disk_points(4000, R)
    # loads at the top (angle pi/2: z = -R) and bottom (-pi/2: z = +R)
    got = disk_stress(x, z, R, [np.pi / 2, -np.pi / 2], [F, F], thickness=T)
    want = _brazilian(x, z, radius=R, thickness=T, load=F)
    scale = F / (np.pi * R * T)
    for g, w in zip(got, want):
        np.testing.assert_allclose(g, w, rtol=1e-9, atol=1e-9 * scale)
    cx, cz, cxz = disk_stress(0.0, 0.0, R, [np.pi / 2, -np.pi / 2], [F, F], thickness=T)
    d = 2 * R
    assert cx == pytest.approx(2 * F / (np.pi * d * T), rel=1e-12)
    assert cz == pytest.approx(-6 * F / (np.pi * d * T), rel=1e-12)
    assert abs(cxz) < 1e-9 * scale


def _balanced_loads():
    """Four loads with tangential parts whose net force and torque vanish (solved, not guessed)."""
    ang = np.array([0.3, 1.9, 3.4, 4.8])
    fn = np.array([30.0, 22.0, 0.0, 0.0])
    ft = np.array([4.0, -3.0, 0.0, 0.0])
    c, s = np.cos(ang), np.sin(ang)
    fx, fz = -fn * c - ft * s, fn * s - ft * c
    # unknown normal and tangential parts of the last two loads: force x, force z and torque balance
    a = np.array([[-c[2], -c[3], -s[2], -s[3]], [s[2], s[3], -c[2], -c[3]], [0, 0, 1, 1], [0, 0, 0, 0]])
    rhs = np.array([-fx[:2].sum(), -fz[:2].sum(), -ft[:2].sum(), 0.0])
    a[3] = [0, 0, 1, -1]                    # one free choice: equal tangential parts on the last two
    sol = np.linalg.solve(a, rhs)
    fn[2:], ft[2:] = sol[:2], sol[2:]
    assert (fn > 0).all()
    return ang, fn, ft


def test_rim_is_traction_free_away_from_balanced_loads():
    ang, fn, ft = _balanced_loads()
    phi = np.linspace(0, 2 * np.pi, 721)
    far = np.min(np.abs(np.angle(np.exp(1j * (phi[:, None] - ang[None, :])))), axis=1) > 0.05
    phi = phi[far]
    nx, nz = np.cos(phi), -np.sin(phi)
    sxx, szz, sxz = disk_stress(R * nx, R * nz, R, ang, fn, ft, thickness=T)
    tx, tz = sxx * nx + sxz * nz, sxz * nx + szz * nz
    scale = fn.max() / (np.pi * R * T)
    assert np.abs(tx).max() < 1e-9 * scale and np.abs(tz).max() < 1e-9 * scale
    # and the field is not trivially zero there
    assert np.abs(sxx - szz).max() > 0.1 * scale


def test_cut_through_the_disk_carries_the_load():
    # equilibrium of the half disk below the horizontal diameter: the normal stress integrated over the
    # cut balances the bottom load
    x = np.linspace(-R, R, 20001)[1:-1]
    _, szz, sxz = disk_stress(x, 0 * x, R, [np.pi / 2, -np.pi / 2], [F, F], thickness=T)
    assert np.trapezoid(szz, x) * T == pytest.approx(-F, rel=2e-3)
    assert abs(np.trapezoid(sxz, x) * T) < 1e-6 * F
    # a general balanced set: both cut resultants balance the loads on one side of the cut
    ang, fn, ft = _balanced_loads()
    sxx, szz, sxz = disk_stress(x, 0 * x, R, ang, fn, ft, thickness=T)
    c, s = np.cos(ang), np.sin(ang)
    below = -np.sin(ang) > 0                # contact points with z > 0
    fx, fz = (-fn * c - ft * s)[below].sum(), (fn * s - ft * c)[below].sum()
    # traction on the cut face of the lower half (outward normal -z): -(sxz, szz)
    assert -np.trapezoid(sxz, x) * T + fx == pytest.approx(0.0, abs=5e-3 * fn.max())
    assert -np.trapezoid(szz, x) * T + fz == pytest.approx(0.0, abs=5e-3 * fn.max())


def test_fringe_order_grows_linearly_with_load_and_matches_the_centre_formula():
    x, z = _disk_points(200, R, 0.9)
    n1 = fringe_order_field(*disk_stress(x, z, R, [0.4, 0.4 + np.pi], [F, F], thickness=T), thickness=T,
                            fringe_value=7e3)
    n3 = fringe_order_field(*disk_stress(x, z, R, [0.4, 0.4 + np.pi], [3 * F, 3 * F], thickness=T), thickness=T,
                            fringe_value=7e3)
    np.testing.assert_allclose(n3, 3 * n1, rtol=1e-12)
    n0 = fringe_order_field(*disk_stress(0.0, 0.0, R, [0.4, 0.4 + np.pi], [F, F], thickness=T), thickness=T,
                            fringe_value=7e3)
    assert n0 == pytest.approx(8 * F / (np.pi * 2 * R * 7e3), rel=1e-12)
    # thickness cancels in the fringe order
    n_thick = fringe_order_field(*disk_stress(x, z, R, [0.4, 0.4 + np.pi], [F, F], thickness=2 * T),
                                 thickness=2 * T, fringe_value=7e3)
    np.testing.assert_allclose(n_thick, n1, rtol=1e-12)


def test_dark_and_bright_field_sum_to_i0():
    n = np.linspace(0, 4.3, 97)
    dark, bright = polariscope(n, field="dark", i0=0.8), polariscope(n, field="bright", i0=0.8)
    np.testing.assert_allclose(dark + bright, 0.8, atol=1e-12)
    assert dark[0] == 0 and polariscope(0.5, field="dark") == pytest.approx(1.0)
    with pytest.raises(ValueError, match="dark"):
        polariscope(n, field="grey")
