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


# --------------------------------------------------------------------------- the camera
@pytest.mark.parametrize("bits, dtype", [(8, np.uint8), (10, np.uint16), (12, np.uint16), (16, np.uint16)])
def test_sensor_writes_integer_counts_at_its_bit_depth(bits, dtype):
    from synthetic_data.sensor import Sensor, expose

    ramp = np.tile(np.linspace(0, 1.2, 64, dtype=np.float32), (16, 1))
    out = expose(ramp, Sensor(bit_depth=bits, psf_sigma_px=0, noise=False), seed=0)
    assert out.dtype == dtype and out.max() == 2 ** bits - 1 and out.min() == 0
    assert out[0, 16] == round(float(ramp[0, 16]) * (2 ** bits - 1))


def test_sensor_noise_is_the_asked_level_and_seeded():
    from synthetic_data.sensor import Sensor, expose

    flat = np.full((128, 128), 0.3, np.float32)
    sensor = Sensor(bit_depth=16, psf_sigma_px=0).with_noise(0.02, mean_signal=0.3)
    a = expose(flat, sensor, seed=5).astype(float) / 65535
    assert a.std() == pytest.approx(0.02, rel=0.05) and a.mean() == pytest.approx(0.3, abs=1e-3)
    np.testing.assert_array_equal(expose(flat, sensor, seed=5), expose(flat, sensor, seed=5))
    assert (expose(flat, sensor, seed=6) != expose(flat, sensor, seed=5)).mean() > 0.9
    # photon noise grows with the signal: half the variance at the mean, none in the dark
    dark = expose(np.zeros((128, 128), np.float32), sensor.replace(bit_depth=None), seed=1)
    assert dark.std() == pytest.approx(0.02 / np.sqrt(2), rel=0.05)


def test_sensor_blur_illumination_colour_and_jpeg():
    from synthetic_data.sensor import Sensor, expose

    img = np.zeros((3, 64, 64), np.float32)
    img[1, 32, 32] = 1.0                       # a point in the green channel only
    out = expose(img, Sensor(bit_depth=None, psf_sigma_px=1.5, noise=False), seed=0)
    assert out.shape == (64, 64, 3) and out[..., 0].max() == 0 and out[..., 2].max() == 0
    assert out[..., 1].sum() == pytest.approx(1.0, rel=1e-3)
    assert out[31:34, 31:34, 1].sum() < 0.5    # spread by the PSF
    flat = np.full((64, 64), 0.5, np.float32)
    lit = expose(flat, Sensor(bit_depth=None, psf_sigma_px=0, noise=False, vignetting=0.2, tilt=0.05), seed=0)
    assert lit[32, 0] < lit[32, 63] and lit[0, 0] < lit[32, 32]
    rgb = np.stack([flat * 0.8, np.tile(np.linspace(0.1, 0.9, 64, dtype=np.float32), (64, 1)), flat * 0.2])
    raw = expose(rgb, Sensor(psf_sigma_px=0.8), seed=2)
    jpg = expose(rgb, Sensor(psf_sigma_px=0.8, jpeg_quality=90), seed=2)
    assert jpg.dtype == np.uint8 and jpg.shape == (64, 64, 3)
    assert np.abs(jpg.astype(int) - raw).mean() < 3
    assert jpg[..., 1].mean() == pytest.approx(raw[..., 1].mean(), abs=2) and jpg[..., 2].mean() < jpg[..., 0].mean()
    with pytest.raises(ValueError, match="bit_depth=8"):
        Sensor(bit_depth=12, jpeg_quality=90)


# --------------------------------------------------------------------------- the PIV pair
def _pair(**kw):
    from synthetic_data.flows import Uniform
    from synthetic_data.pairs import photoelastic_pair

    args = dict(flow=Uniform(3.0, 2.0), shape=(128, 160), seed=7, disk_diameter_px=16)
    args.update(kw)
    return photoelastic_pair(args.pop("flow"), args.pop("shape"), **args)


@pytest.mark.parametrize("bits, dtype", [(8, np.uint8), (12, np.uint16)])
def test_pair_frames_are_integer_counts_with_the_asked_noise(bits, dtype):
    a, b, _ = _pair(noise=0.02, bit_depth=bits)
    clean, _, _ = _pair(noise=0, bit_depth=bits)
    assert a.dtype == dtype and b.dtype == dtype and a.shape == (128, 160) and a.max() <= 2 ** bits - 1
    resid = (a.astype(float) - clean) / (2 ** bits - 1)
    assert resid.std() == pytest.approx(0.02, rel=0.1)


def test_unchanged_forces_give_frames_that_differ_only_by_the_motion_and_noise():
    a, b, truth = _pair(noise=0, force_change=0.0)
    # an integer shift (3, 2) px: frame b is frame a moved, pixel for pixel, away from the borders
    pa, pb = a[8:-8, 8:-8].astype(int), b[10:-6, 11:-5].astype(int)
    assert np.abs(pb - pa).max() <= 1 and (pb != pa).mean() < 1e-3
    a3, b3, t3 = _pair(noise=0, force_change=0.3)
    np.testing.assert_array_equal(a3, a)                  # same scene and forces in frame a
    assert np.abs(b3[10:-6, 11:-5].astype(int) - pa).mean() > 1.0
    ratio = t3.contacts_b.normal / np.maximum(t3.contacts_a.normal, 1e-30)
    loaded = t3.contacts_a.normal > 0
    assert np.std(ratio[loaded] - 1) == pytest.approx(0.3, rel=0.25)
    # the two sides of a contact change together
    for p in np.unique(t3.contacts_b.pair)[:20]:
        assert np.ptp(t3.contacts_b.normal[t3.contacts_b.pair == p]) == 0
    # the truth is the disks' rigid motion
    dc, dr = truth.displacement(truth.cols_mid[:20], truth.rows_mid[:20])
    np.testing.assert_allclose(dc, 3.0) and np.testing.assert_allclose(dr, 2.0)
    # noise on top: frames differ by motion plus twice the noise variance
    an, bn, _ = _pair(noise=0.02, force_change=0.0)
    d = (bn[10:-6, 11:-5].astype(float) - an[8:-8, 8:-8]) / 255
    assert d.std() == pytest.approx(0.02 * np.sqrt(2), rel=0.15)


def test_the_force_network_is_dense_exponential_like_and_nearly_balanced():
    _, _, tr = _pair(shape=(256, 256), noise=0)
    c, n = tr.contacts_a, tr.radius.size
    inner = (tr.cols_mid > 30) & (tr.cols_mid < 226) & (tr.rows_mid > 30) & (tr.rows_mid < 226)
    z = np.bincount(c.disk, minlength=n)[inner].mean()
    assert 3.0 < z < 5.0                                  # coordination of a dense pack
    fx = np.bincount(c.disk, weights=-c.normal * np.cos(c.angle), minlength=n)
    fz = np.bincount(c.disk, weights=c.normal * np.sin(c.angle), minlength=n)
    load = c.load_on(n)
    assert np.median((np.hypot(fx, fz) / np.maximum(load, 1e-30))[inner]) < 0.1
    f = c.normal / c.normal.mean()
    assert 0.5 < f.std() < 1.0 and (f > 2).mean() > 0.04   # broad, with a tail


def test_pair_ranges_colour_and_jpeg():
    from synthetic_data.flows import CylinderFlow, Uniform
    from synthetic_data.photoelastic import PEGS_RGB, PhotoelasticStyle
    from synthetic_data.sensor import Sensor

    for d, u in ((8.0, 8.0), (30.0, 0.0)):
        a, b, _ = _pair(flow=Uniform(u, 0.0), disk_diameter_px=d, noise=0.05)
        assert a.dtype == np.uint8 and a.std() > 5
    a, b, tr = _pair(style=PhotoelasticStyle(channels=PEGS_RGB), sensor=Sensor(jpeg_quality=85), noise=0.01)
    assert a.shape == (128, 160, 3) and a.dtype == np.uint8
    disk = np.isfinite(tr.displacement(*np.meshgrid(np.arange(160), np.arange(128)))[0])
    assert a[..., 0][disk].mean() > a[..., 2][disk].mean()   # red disks, as in the PeGS photograph
    a, b, tr = _pair(flow=CylinderFlow(center=(80.0, 64.0), radius=20.0, speed=2.0, direction=(0.0, 1.0)),
                     noise=0.01)
    assert a[64, 80] < 10                                  # the opaque intruder
    assert (tr.contacts_a.pair >= tr.contacts_a.pair.max() - 3).any()


# --------------------------------------------------------------------------- rendering a simulation
def test_trajectory_render_follows_the_contact_forces(tmp_path):
    import cv2

    from dem.trajectory import make_trajectory
    from synthetic_data.camera import Camera
    from synthetic_data.photoelastic import ContactLaw, PhotoelasticStyle
    from synthetic_data.video import render_trajectory

    cam = Camera(width_px=64, height_px=48, m_per_px=1e-3, origin_px=(32.0, 24.0), fps=1000.0)
    r = 6e-3
    gap = np.array([0.0, 2e-4, 4e-4, 4e-4])           # overlap per frame (m): unloaded, F, 2F, 2F
    nt = gap.size
    x = np.stack([[-r + g / 2, r - g / 2, 0.02] for g in gap])
    z = np.zeros((nt, 3))
    nan = np.full(nt, np.nan)
    traj = make_trajectory(np.arange(nt) / cam.fps, radius=np.full(3, r), mass=np.full(3, 1e-4),
                           kind=np.zeros(3, np.int8),
                           intruder={"intruder_x": nan, "intruder_z": nan, "intruder_v_x": nan, "intruder_v_z": nan,
                                     "intruder_angle": nan},
                           attrs={"intruder_radius": 0.01, "rho_bar": 1.0, "thickness": 3e-3},
                           x=x, z=z, v_x=np.zeros((nt, 3)), v_z=z, force=np.zeros((nt, 3)))
    law = ContactLaw(k=8e4)
    out = render_trajectory(traj, cam, tmp_path / "v", photoelastic=PhotoelasticStyle(), contact_law=law,
                            noise=False, bit_depth=16, truth=False)
    f = [cv2.imread(str(out / f"frame_{k:05d}.tif"), cv2.IMREAD_UNCHANGED).astype(float) for k in range(nt)]
    pair, alone = (slice(16, 32), slice(20, 44)), (slice(18, 30), slice(48, 60))
    assert np.abs(f[1] - f[0])[pair].max() > 3000        # fringes appear with the load ...
    assert np.abs(f[2] - f[1])[pair].max() > 3000        # ... and change with it
    np.testing.assert_array_equal(f[3], f[2])            # same forces, same frame
    np.testing.assert_array_equal(f[1][alone], f[0][alone])   # the untouched disk stays dark
    with pytest.raises(ValueError, match="contact_law"):
        render_trajectory(traj, cam, tmp_path / "w", photoelastic=PhotoelasticStyle())


def test_cli_photoelastic_render_takes_the_contact_law_from_the_trajectory(tmp_path):
    from dem.trajectory import make_trajectory, write_trajectory
    from piv.sidecar import read_sidecar
    from synthetic_data.workflows.cli import main, scene_contact_law

    nt, r = 2, 3e-3
    x = np.array([[-r + 1e-4, r - 1e-4]] * nt)
    nan = np.full(nt, np.nan)
    traj = make_trajectory(np.arange(nt) / 1000.0, radius=np.full(2, r), mass=np.full(2, 1e-4),
                           kind=np.zeros(2, np.int8),
                           intruder={"intruder_x": nan, "intruder_z": nan, "intruder_v_x": nan, "intruder_v_z": nan,
                                     "intruder_angle": nan},
                           attrs={"intruder_radius": 0.01, "rho_bar": 1.0, "thickness": 3e-3, "scene": "not-shipped",
                                  "k_n": 5e5, "model": "hertz"},
                           x=x, z=np.zeros((nt, 2)) + 0.05, v_x=np.zeros((nt, 2)), v_z=np.zeros((nt, 2)),
                           force=np.zeros((nt, 2)))
    law = scene_contact_law(traj)
    assert law.law == "hertz" and law.d_mean == pytest.approx(2 * r)
    assert law.k == pytest.approx(5e5 * 1e-4 * 9.81 / (2 * r))
    path = write_trajectory(traj, tmp_path / "traj.nc")
    assert main(["render", str(path), "-o", str(tmp_path / "v"), "--quiet", "--photoelastic", "dark",
                 "--bit-depth", "8"]) == 0
    assert read_sidecar(tmp_path / "v")["n_frames"] == 2
