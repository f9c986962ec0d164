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


# --------------------------------------------------------------------------- contacts from a simulation
def test_contacts_from_overlap_give_k_x_and_hertz():
    from synthetic_data.photoelastic import ContactLaw, contact_forces

    r = np.array([2e-3, 3e-3, 2e-3, 2.5e-3])
    x = np.array([0.0, 4.9e-3, 0.0, 20e-3])
    z = np.array([0.0, 0.0, 3.98e-3, 0.0])        # 0-1 overlap 0.1 mm, 0-2 overlap 0.02 mm, 3 alone
    kind = np.array([0, 0, 0, 1])
    c = contact_forces(x, z, r, law=ContactLaw(k=2e5), kind=kind)
    assert len(c) == 4 and sorted(set(c.pair)) == [0, 1]
    on0 = c.disk == 0
    got = dict(zip(np.round(np.degrees(c.angle[on0])).astype(int) % 360, c.normal[on0]))
    assert got[0] == pytest.approx(2e5 * 1e-4, rel=1e-9)      # disk 1 to the right: angle 0
    assert got[270] == pytest.approx(2e5 * 2e-5, rel=1e-9)    # disk 2 below (z down): -90 degrees
    # the other side of each contact points back, with the same force
    on1 = c.disk == 1
    assert np.degrees(c.angle[on1])[0] % 360 == pytest.approx(180.0)
    np.testing.assert_allclose(c.load_on(4), [2e5 * 1.2e-4, 2e5 * 1e-4, 2e5 * 2e-5, 0.0])
    # Hertz: k x sqrt(2 r_i r_j / (r_i + r_j) x) / d_mean, as docs/physics.md §2 gives it
    h = contact_forces(x, z, r, law=ContactLaw(k=2e5, law="hertz", d_mean=4.5e-3))
    f01 = 2e5 * 1e-4 * np.sqrt(2 * 2e-3 * 3e-3 / 5e-3 * 1e-4) / 4.5e-3
    assert h.normal[(h.disk == 0) & (np.abs(h.angle) < 0.1)][0] == pytest.approx(f01, rel=1e-9)
    # the intruder loads the disks it overlaps; a pair of wall particles carries nothing
    ci = contact_forces(x, z, r, law=ContactLaw(k=2e5), intruder={"x": 0.0, "z": -6.9e-3, "radius": 5e-3})
    top = ci.disk[ci.pair == ci.pair.max()]
    assert list(top) == [0] and ci.normal[-1] == pytest.approx(2e5 * 1e-4, rel=1e-6)
    walls = contact_forces([0.0, 3.9e-3], [0.0, 0.0], 2e-3, law=ContactLaw(k=1.0), kind=[1, 1])
    assert len(walls) == 0
    with pytest.raises(ValueError, match="d_mean"):
        ContactLaw(k=1.0, law="hertz")


# --------------------------------------------------------------------------- the renderer
def test_rendered_disk_centre_matches_the_polariscope_law():
    from synthetic_data.photoelastic import Channel, Contacts, PhotoelasticStyle, render_disks

    m_per_px, rpx = 4e-4, 40.0
    ch = Channel(level=0.7, unpolarised=0.1, background=0.05)
    for field, load in (("dark", 3.0), ("dark", 9.0), ("bright", 9.0)):
        st = PhotoelasticStyle(field=field, channels=(ch,), texture_contrast=0.0, rim_depth=0.0)
        c = Contacts.from_pairs([0], [0], [np.pi / 2], [load])     # both sides on disk 0: top and bottom
        img = render_disks([60.0], [60.0], rpx, shape=(121, 121), m_per_px=m_per_px, contacts=c, style=st)
        n0 = 8 * load / (np.pi * 2 * rpx * m_per_px * st.fringe_value)
        p = polariscope(n0, field=field)
        assert img[0, 60, 60] == pytest.approx(0.7 * (0.1 + 0.9 * p), abs=2e-4)
    assert img[0, 2, 2] == pytest.approx(0.05)
    # an unloaded disk in dark field shows only its unpolarised light
    st = PhotoelasticStyle(channels=(ch,), texture_contrast=0.0, rim_depth=0.0)
    img = render_disks([60.0], [60.0], rpx, shape=(121, 121), m_per_px=m_per_px, style=st)
    assert img[0, 60, 60] == pytest.approx(0.07, rel=1e-6)


def test_colour_channels_see_the_fringe_order_scaled_by_wavelength():
    from synthetic_data.photoelastic import Channel, Contacts, PhotoelasticStyle, render_disks

    chans = tuple(Channel(wavelength=w, level=1.0, unpolarised=0.0, background=0.0) for w in (630e-9, 546e-9, 460e-9))
    st = PhotoelasticStyle(channels=chans, texture_contrast=0.0, rim_depth=0.0)
    c = Contacts.from_pairs([0], [0], [0.3], [6.0])
    img = render_disks([40.0], [40.0], 30.0, shape=(81, 81), m_per_px=4e-4, contacts=c, style=st)
    assert img.shape == (3, 81, 81)
    n0 = 8 * 6.0 / (np.pi * 60 * 4e-4 * st.fringe_value)
    for k, w in enumerate((630e-9, 546e-9, 460e-9)):
        assert img[k, 40, 40] == pytest.approx(np.sin(np.pi * n0 * 546e-9 / w) ** 2, abs=2e-4)


def test_adaptive_pixel_integration_stays_close_to_full_integration():
    from synthetic_data.flows import Uniform
    from synthetic_data.pairs import photoelastic_pair
    from synthetic_data.photoelastic import render_disks

    _, _, tr = photoelastic_pair(Uniform(0.0, 0.0), (96, 96), seed=4, disk_diameter_px=16, noise=0)
    kw = dict(shape=(96, 96), m_per_px=tr.m_per_px, contacts=tr.contacts_a)
    ref = render_disks(tr.cols_a, tr.rows_a, tr.radius, supersample=8, dense_fringes=0, **kw)
    full3 = render_disks(tr.cols_a, tr.rows_a, tr.radius, supersample=3, dense_fringes=0, **kw)
    adapt = render_disks(tr.cols_a, tr.rows_a, tr.radius, supersample=3, **kw)
    centre = render_disks(tr.cols_a, tr.rows_a, tr.radius, supersample=1, **kw)

    def rms(a):
        return float(np.sqrt(np.mean((a - ref) ** 2)))

    assert rms(adapt) < 0.01 and rms(adapt) < 1.5 * rms(full3) and rms(centre) > 2 * rms(adapt)
