"""Known-displacement image pairs and sequences: the truth holds in the pixels."""

import numpy as np
import pytest

from synthetic_data.flows import CylinderFlow, SimpleShear, SolidRotation, Uniform
from synthetic_data.packing import random_packing
from synthetic_data.pairs import disk_image_pair, particle_image_pair, render_particles, sequence
from synthetic_data.render import DiskStyle


def _xcorr_shift(a, b):
    """Displacement of b relative to a by FFT cross-correlation with a 3-point Gaussian sub-pixel fit."""
    a = a - a.mean()
    b = b - b.mean()
    c = np.real(np.fft.ifft2(np.conj(np.fft.fft2(a)) * np.fft.fft2(b)))
    c = np.fft.fftshift(c)
    i, j = np.unravel_index(np.argmax(c), c.shape)
    lc = np.log(np.maximum(c[i - 1:i + 2, j - 1:j + 2], 1e-12))
    di = (lc[0, 1] - lc[2, 1]) / (2 * lc[0, 1] - 4 * lc[1, 1] + 2 * lc[2, 1])
    dj = (lc[1, 0] - lc[1, 2]) / (2 * lc[1, 0] - 4 * lc[1, 1] + 2 * lc[1, 2])
    return j + dj - c.shape[1] // 2, i + di - c.shape[0] // 2


def test_gaussian_particles_are_exact_pixel_integrals():
    img = render_particles([10.3], [12.8], shape=(25, 25), diameter=3.2, peak=1.0)
    sigma = 3.2 / 4
    # total intensity = the Gaussian's integral, centroid = its centre
    from math import erf, sqrt
    norm = 1.0 / erf(0.5 / (sqrt(2) * sigma)) ** 2
    assert img.sum() == pytest.approx(norm, rel=1e-5)
    r, c = np.indices(img.shape)
    assert (img * c).sum() / img.sum() == pytest.approx(10.3, abs=1e-4)
    assert (img * r).sum() / img.sum() == pytest.approx(12.8, abs=1e-4)


@pytest.mark.parametrize("kind", ["particles", "disks"])
def test_uniform_pair_is_shifted_by_the_commanded_subpixel_displacement(kind):
    flow = Uniform(2.35, -1.6)
    if kind == "particles":
        a, b = particle_image_pair(flow, (128, 128), seed=3, density=0.05)
    else:
        a, b = disk_image_pair(flow, (128, 128), seed=3, disk_diameter_px=14, noise=False)
    dc, dr = _xcorr_shift(a, b)
    assert dc == pytest.approx(2.35, abs=0.05) and dr == pytest.approx(-1.6, abs=0.05)


def test_integer_shift_of_disks_is_an_exact_image_shift():
    style = DiskStyle(vignetting=0.0, tilt=0.0, texture_seed=4)
    a, b = disk_image_pair(Uniform(3.0, 2.0), (96, 96), seed=4, noise=False, style=style)
    np.testing.assert_array_equal(a[10:80, 10:80], b[12:82, 13:83])


@pytest.mark.parametrize("flow", [Uniform(0.7, 1.3), SolidRotation(0.02, center=(64.0, 60.0))])
def test_disk_truth_equals_the_flow_for_rigid_flows(flow):
    a, b, truth = disk_image_pair(flow, (128, 128), seed=5, disk_diameter_px=16, return_truth=True, noise=False)
    c, r = np.meshgrid(np.arange(0, 128, 3.0), np.arange(0, 128, 3.0))
    dc, dr = truth.displacement(c, r)
    fc, fr = flow.displacement(c, r)
    inside = np.isfinite(dc)
    assert 0.6 < inside.mean() < 0.95                   # gaps between disks are NaN
    np.testing.assert_allclose(dc[inside], fc[inside], atol=1e-9)
    np.testing.assert_allclose(dr[inside], fr[inside], atol=1e-9)


def test_disk_truth_in_shear_is_the_rigid_motion_of_each_disk():
    flow = SimpleShear(0.03, center_row=64.0)
    a, b, truth = disk_image_pair(flow, (128, 128), seed=6, disk_diameter_px=20, return_truth=True, noise=False)
    i = int(np.argmin(np.hypot(truth.cols_mid - 64, truth.rows_mid - 90)))
    c0, r0, rad = truth.cols_mid[i], truth.rows_mid[i], truth.radius[i]
    # at the disk centre the truth is the flow; off-centre it is rigid (turn = rate / 2), not the shear
    dc, dr = truth.displacement(c0, r0)
    assert dc == pytest.approx(0.03 * (r0 - 64.0), abs=1e-9) and dr == pytest.approx(0.0, abs=1e-12)
    p = (c0, r0 + 0.5 * rad)
    dc, dr = truth.displacement(*p)
    h, th = 0.5 * rad, 0.015
    assert dc == pytest.approx(0.03 * (r0 - 64.0) + 2 * h * np.sin(th / 2), abs=1e-9)
    assert abs(dc - 0.03 * (r0 + h - 64.0)) > 0.1 * h * 0.015     # differs from the shear at that point
    assert dr == pytest.approx(0.0, abs=1e-9)
    # rigid: distances between two material points of one disk are preserved from a to b
    q = np.array([[c0 + 0.4 * rad, r0], [c0, r0 - 0.5 * rad]])
    d = np.array([truth.displacement(*pt) for pt in q])
    ca, cb = q - 0.5 * d, q + 0.5 * d
    assert np.hypot(*(ca[0] - ca[1])) == pytest.approx(np.hypot(*(cb[0] - cb[1])), rel=1e-4)
    assert truth.owner(c0, r0) == i


def test_cylinder_pair_masks_and_draws_the_intruder():
    flow = CylinderFlow(radius=20.0, speed=5.0, center=(64.0, 64.0))
    style = DiskStyle(vignetting=0.0, tilt=0.0)
    a, b, truth = disk_image_pair(flow, (128, 128), seed=7, disk_diameter_px=12, return_truth=True, noise=False,
                                  style=style)
    assert np.isnan(truth.displacement(64.0, 64.0)[0])
    assert truth.mask((128, 128))[64, 64]
    # the bronze body sits at rows 61.5 and 66.5: it moved down by `speed` between the frames
    r, c = np.indices(a.shape)
    body = np.hypot(c - 64.0, r - 61.5) < 18.0
    np.testing.assert_allclose(a[body], b[np.nonzero(body)[0] + 5, np.nonzero(body)[1]], atol=1e-6)
    assert a[body].mean() < 0.6 * style.disk_level
    pa, pb, pt = particle_image_pair(flow, (128, 128), seed=7, return_truth=True)
    r, c = np.indices(pa.shape)
    inside = np.hypot(c - 64, r - 64) < 15
    assert pa[inside].max() < 0.05 and pb[inside].max() < 0.05          # no particles inside the cylinder


def test_sequence_advects_exactly_and_reproduces():
    flow = SolidRotation(0.01, center=(48.0, 48.0))
    frames, truth = sequence(flow, 3, (96, 96), seed=8, noise=False)
    frames2, _ = sequence(flow, 3, (96, 96), seed=8, noise=False)
    assert len(frames) == 3
    for f, g in zip(frames, frames2):
        np.testing.assert_array_equal(f, g)
    t1 = truth(1)
    i = int(np.argmin(np.hypot(t1.cols_mid - 60.0, t1.rows_mid - 50.0)))
    p = (t1.cols_mid[i] + 0.3 * t1.radius[i], t1.rows_mid[i])     # a material point of that disk at t = 1.5
    dc, dr = t1.displacement(*p)
    fc, fr = flow.displacement(*p)                  # a rigid rotation moves every disk rigidly with it
    assert dc == pytest.approx(fc, abs=1e-9) and dr == pytest.approx(fr, abs=1e-9)
    pf, ptruth = sequence(Uniform(1.0, 0.5), 3, (64, 64), seed=9, kind="particles", noise=False)
    dc, dr = _xcorr_shift(pf[0], pf[2])
    assert dc == pytest.approx(2.0, abs=0.05) and dr == pytest.approx(1.0, abs=0.05)
    with pytest.raises(ValueError, match="unsteady"):
        sequence(CylinderFlow(), 3, (64, 64), seed=0)


def test_packing_is_dense_and_nearly_overlap_free():
    x, y, r = random_packing(200.0, 150.0, mean_diameter=12.0, seed=1, packing_fraction=0.8)
    assert np.pi * np.sum(r ** 2) / (200 * 150) == pytest.approx(0.8, rel=0.02)
    from scipy.spatial import cKDTree
    pts = np.column_stack([x, y])
    tree = cKDTree(pts, boxsize=[200.0, 150.0])
    pairs = tree.query_pairs(2 * r.max(), output_type="ndarray")
    d = np.hypot(*(((pts[pairs[:, 0]] - pts[pairs[:, 1]] + [100, 75]) % [200, 150] - [100, 75]).T))
    overlap = (r[pairs[:, 0]] + r[pairs[:, 1]] - d) / np.minimum(r[pairs[:, 0]], r[pairs[:, 1]])
    assert overlap.max() < 0.02
    assert set(np.round(2 * r, 6)) == {round(2 * 12 / 2.4, 6), round(2 * 12 * 1.4 / 2.4, 6)}


@pytest.mark.parametrize("call, word", [
    (lambda: particle_image_pair("uniform", (64, 64), seed=0), "flow must be"),
    (lambda: particle_image_pair(Uniform(), (4, 64), seed=0), "at least 8"),
    (lambda: particle_image_pair(Uniform(), (64, 64), seed=0, density=2.0), "density"),
    (lambda: disk_image_pair(Uniform(), (64, 64), seed=0, disk_diameter_px=-3), "disk_diameter_px"),
    (lambda: disk_image_pair(Uniform(), (64, 64), seed=0, bit_depth=10), "bit_depth"),
])
def test_pair_bad_input(call, word):
    with pytest.raises(ValueError, match=word):
        call()
