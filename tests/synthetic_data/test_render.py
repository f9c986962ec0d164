"""The photoelastic renderer: exact geometry, body-frame texture, fringes, sensor, errors."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import ndimage

from synthetic_data.camera import Camera
from synthetic_data.render import DiskStyle, fringe_order, render_frame, render_pixels, to_bit_depth

FLAT = DiskStyle(background=0.0, rim_depth=0.0, texture_contrast=0.0, vignetting=0.0, tilt=0.0)


def _centroid(img):
    img = np.asarray(img, float)
    r, c = np.indices(img.shape)
    w = img.sum()
    return (img * c).sum() / w, (img * r).sum() / w


@pytest.mark.parametrize("radius", [4.3, 10.0])
def test_centroid_follows_subpixel_shifts(radius):
    # a rim-free, texture-free bright disk: its intensity centroid is its centre
    errs = []
    for s in np.linspace(0.0, 1.0, 13):
        c0, r0 = 24.31 + s, 25.07 + 0.61 * s
        img = render_pixels([c0], [r0], radius, shape=(52, 52), style=FLAT, noise=False, bit_depth=None)
        cx, cy = _centroid(img)
        errs.append(max(abs(cx - c0), abs(cy - r0)))
        # the anti-aliased area is the disk's area
        assert img.sum() / FLAT.disk_level == pytest.approx(np.pi * radius ** 2, rel=0.01)
    assert max(errs) <= 0.01


def test_rotation_turns_the_body_frame_texture_counterclockwise():
    style = DiskStyle(background=0.0, rim_depth=0.0, vignetting=0.0, tilt=0.0, texture_contrast=0.6, n_blobs=10)
    c0, r0, rad, a = 40.3, 39.6, 34.0, 0.7
    kw = dict(shape=(80, 80), style=style, noise=False, bit_depth=None, ids=[5])
    ref = render_pixels([c0], [r0], rad, angle=[0.0], **kw).astype(float)
    rot = render_pixels([c0], [r0], rad, angle=[a], **kw).astype(float)
    rows, cols = np.indices(ref.shape).astype(float)

    def turned(angle):
        # value at p of the reference turned by +angle (counterclockwise as viewed, rows down):
        # sample the reference at R(-angle)(p - c) + c
        dc, dr = cols - c0, rows - r0
        ca, sa = np.cos(angle), np.sin(angle)
        return ndimage.map_coordinates(ref, [r0 + dc * sa + dr * ca, c0 + dc * ca - dr * sa], order=3)

    inner = np.hypot(cols - c0, rows - r0) < 0.85 * rad
    err = np.sqrt(np.mean((turned(a) - rot)[inner] ** 2))
    wrong = np.sqrt(np.mean((turned(-a) - rot)[inner] ** 2))
    contrast = np.std(rot[inner])
    assert contrast > 0.05                  # the texture is there
    assert err < 0.03 * contrast            # matches the commanded rotation (interpolation error only)
    assert wrong > 0.5 * contrast           # and the sense is right


def test_texture_is_fixed_in_the_body_and_moves_with_the_disk():
    style = DiskStyle(vignetting=0.0, tilt=0.0)
    a = render_pixels([20.0, 44.0], [24.0, 24.0], 9.0, shape=(48, 64), style=style, noise=False, ids=[3, 8])
    b = render_pixels([30.0, 54.0], [29.0, 29.0], 9.0, shape=(48, 64), style=style, noise=False, ids=[3, 8])
    # integer shifts of the states give exactly shifted images: nothing is resampled
    np.testing.assert_array_equal(a[10:40, 5:54], b[15:45, 15:64])
    # textures are seeded by particle id, not by the array index
    c = render_pixels([44.0, 20.0], [24.0, 24.0], 9.0, shape=(48, 64), style=style, noise=False, ids=[8, 3])
    np.testing.assert_array_equal(a, c)


def test_seeds_reproduce_and_differ():
    cam = Camera(width_px=96, height_px=64)
    x, z = cam.m_from_px(np.array([20.0, 50.0, 75.0]), np.array([30.0, 25.0, 40.0]))
    kw = dict(camera=cam, load=[0.0, 5.0, 20.0], angle=[0.1, 0.2, 0.3], bit_depth=16)
    f1 = render_frame(x, z, 4e-3, seed=11, **kw)
    np.testing.assert_array_equal(f1, render_frame(x, z, 4e-3, seed=11, **kw))
    f2 = render_frame(x, z, 4e-3, seed=12, **kw)
    assert (f1 != f2).mean() > 0.9


def test_sensor_noise_is_shot_plus_read():
    style = DiskStyle(full_well=1.0e4, read_noise=20.0)
    sig = np.full((256, 256), 0.5, np.float32)
    a = to_bit_depth(sig, bit_depth=16, seed=1, style=style).astype(float)
    b = to_bit_depth(sig, bit_depth=16, seed=2, style=style).astype(float)
    e = 0.5 * 1.0e4
    expected = np.sqrt(e + 20.0 ** 2) / 1.0e4 * 65535
    assert np.std(a - b) / np.sqrt(2) == pytest.approx(expected, rel=0.03)
    assert np.mean(a) == pytest.approx(0.5 * 65535, rel=1e-3)
    # the deviates are independent between neighbouring pixels
    d = a - a.mean()
    assert abs(np.mean(d[:, 1:] * d[:, :-1])) / np.var(d) < 0.02


@pytest.mark.parametrize("bits, dtype", [(8, np.uint8), (12, np.uint16), (16, np.uint16)])
def test_bit_depths_scale_to_full_range(bits, dtype):
    sig = np.linspace(0.0, 1.2, 1000, dtype=np.float32).reshape(20, 50)
    out = to_bit_depth(sig, bit_depth=bits, noise=False)
    top = 2 ** bits - 1
    assert out.dtype == dtype and out.max() == top
    ok = sig <= 1.0
    np.testing.assert_allclose(out[ok], np.round(sig[ok].astype(float) * top), atol=0.51)
    assert np.all(out[~ok] == top)          # saturates, never wraps


def test_fringes_increase_with_load():
    style = DiskStyle(background=0.0, rim_depth=0.0, texture_contrast=0.0, vignetting=0.0, tilt=0.0)
    cam = Camera(width_px=101, height_px=101, origin_px=(50.0, 50.0), m_per_px=1e-4)
    counts = []
    for load in (0.0, 2.0, 6.0, 15.0):
        img = render_frame([0.0], [0.0], 4.5e-3, camera=cam, load=[load], style=style, noise=False, bit_depth=None)
        prof = img[50, 50:94].astype(float)    # centre to just inside the rim (45 px radius)
        minima = np.sum((prof[1:-1] < prof[:-2]) & (prof[1:-1] < prof[2:]) & (prof[1:-1] < 0.5 * style.disk_level))
        n0 = float(fringe_order(load, 4.5e-3))
        expected = np.floor(n0 * (1 + 3 * (43 / 45) ** 2)) - np.floor(n0)    # integers of N(rho) crossed
        counts.append(minima)
        # dark fringes between centre and rim: where N(rho) = N0 (1 + 3 rho^2) passes an integer
        assert abs(minima - expected) <= 1
    assert counts[0] == 0 and counts == sorted(counts) and counts[-1] > counts[1]


def test_intruder_is_bronze_and_ogive_has_a_tail():
    cam = Camera(width_px=200, height_px=200, origin_px=(100.0, 100.0), m_per_px=1e-3)
    st = DiskStyle(vignetting=0.0, tilt=0.0)
    x, z = np.array([-0.06, 0.06]), np.array([0.06, 0.06])
    disk = render_frame(x, z, 0.01, camera=cam, intruder={"x": 0.0, "z": 0.0, "radius": 0.03}, style=st,
                        noise=False, bit_depth=None)
    ogive = render_frame(x, z, 0.01, camera=cam, style=st, noise=False, bit_depth=None,
                         intruder={"x": 0.0, "z": 0.0, "radius": 0.03, "shape": "ogive", "tail": 0.05})
    grains = disk[160, 30:50].mean()
    body = disk[100, 85:115].mean()
    assert st.background < body < 0.75 * grains        # darker than the grains, brighter than the gaps
    assert disk[60, 100] == pytest.approx(st.background) and ogive[60, 100] > 2 * st.background  # tail above
    assert disk[140, 100] == pytest.approx(ogive[140, 100])     # same nose
    # exact anti-aliased area: tail rectangle (2R x tail) minus the half nose it overlaps
    flat = DiskStyle(vignetting=0.0, tilt=0.0, intruder_highlight=0.0)
    areas = []
    for intr in ({"x": 0.0, "z": 0.0, "radius": 0.03},
                 {"x": 0.0, "z": 0.0, "radius": 0.03, "shape": "ogive", "tail": 0.05, "angle": 0.4}):
        img = render_frame([], [], [], camera=cam, intruder=intr, style=flat, noise=False, bit_depth=None)
        areas.append((img - flat.background).sum() / (flat.intruder_level - flat.background))
    assert areas[0] == pytest.approx(np.pi * 30 ** 2, rel=2e-3)
    assert areas[1] - areas[0] == pytest.approx(60 * 50 - np.pi * 30 ** 2 / 2, rel=5e-3)


def test_motion_blur_is_the_mean_of_sub_exposures():
    kw = dict(shape=(40, 60), noise=False, bit_depth=None, style=DiskStyle(vignetting=0.0, tilt=0.0))
    still = render_pixels([20.0], [20.0], 8.0, **kw)
    same = render_pixels([20.0], [20.0], 8.0, end_state={"cols": [20.0], "rows": [20.0]}, **kw)
    np.testing.assert_allclose(same, still, atol=1e-6)
    blur = render_pixels([20.0], [20.0], 8.0, end_state={"cols": [28.0], "rows": [20.0]}, blur_samples=4, **kw)
    subs = [render_pixels([20.0 + 8.0 * (k + 0.5) / 4], [20.0], 8.0, **kw) for k in range(4)]
    np.testing.assert_allclose(blur, np.mean(subs, axis=0), atol=1e-6)
    assert _centroid(blur - kw["style"].background)[0] == pytest.approx(24.0, abs=0.02)


def test_illumination_is_smooth_and_non_uniform():
    img = render_pixels([], [], 1.0, shape=(64, 64), noise=False, bit_depth=None,
                        style=DiskStyle(background=0.5, vignetting=0.3, tilt=0.05))
    assert img[32, 32] > img[0, 0] and img[32, 63] > img[32, 0]
    assert np.abs(np.diff(img, axis=1)).max() < 0.01


@pytest.mark.parametrize("kw, words", [
    (dict(radius=[-1e-3, 2e-3]), "radius must be > 0; disk index 0"),
    (dict(x=[np.nan, 0.0]), "x is not finite at disk index 0"),
    (dict(z=[0.0, 0.0, 0.0]), r"z has shape \(3,\); give one value per disk"),
    (dict(angle=[0.0]), "angle has shape"),
    (dict(load=[-1.0, 0.0]), "load must be >= 0"),
    (dict(bit_depth=10), "bit_depth=10: use 8, 12"),
    (dict(intruder={"x": 0.0, "z": 0.0}), "radius"),
    (dict(intruder={"x": 0.0, "z": 0.0, "radius": 0.01, "shape": "cone"}), "ogive"),
    (dict(camera=None), "Camera"),
])
def test_bad_input_says_what_to_fix(kw, words):
    args = dict(x=[0.0, 0.01], z=[0.01, 0.01], radius=[2e-3, 2e-3], camera=Camera(width_px=64, height_px=64))
    args.update(kw)
    x, z, r = args.pop("x"), args.pop("z"), args.pop("radius")
    with pytest.raises(ValueError, match=words):
        render_frame(x, z, r, **args)


@settings(max_examples=25, deadline=None)
@given(radius=st.floats(3.0, 14.0), dc=st.floats(0.0, 1.0), dr=st.floats(0.0, 1.0))
def test_centroid_property(radius, dc, dr):
    c0, r0 = 20.0 + dc, 21.0 + dr
    img = render_pixels([c0], [r0], radius, shape=(44, 44), style=FLAT, noise=False, bit_depth=None)
    cx, cy = _centroid(img)
    assert abs(cx - c0) <= 0.01 and abs(cy - r0) <= 0.01
