"""Camera calibration and the exact displacement fields."""

import numpy as np
import pytest

from synthetic_data.camera import Camera
from synthetic_data.flows import CylinderFlow, SimpleShear, SolidRotation, Uniform


def test_camera_calibration_matches_design():
    cam = Camera(m_per_px=4e-4, origin_px=(512.0, 100.0))
    # docs/design.md: the centre of pixel (row i, col j) is at x = (j - oc) m_per_px, z = (i - orow) m_per_px
    x, z = cam.m_from_px(612, 350)
    assert x == pytest.approx(100 * 4e-4) and z == pytest.approx(250 * 4e-4)
    col, row = cam.px_from_m(x, z)
    assert (col, row) == pytest.approx((612.0, 350.0))
    assert cam.shape == (1024, 1024) and cam.fps == 2333.0
    assert Camera.from_sidecar(cam.to_sidecar(), shape=cam.shape) == cam


@pytest.mark.parametrize("kw, word", [({"m_per_px": -1}, "m_per_px"), ({"fps": 0}, "fps"),
                                      ({"width_px": 0}, "width_px"), ({"origin_px": (1.0,)}, "origin_px")])
def test_camera_rejects_bad_values(kw, word):
    with pytest.raises(ValueError, match=word):
        Camera(**kw)


def test_uniform_and_shear_are_exact():
    c, r = np.meshgrid(np.arange(0, 100, 7.0), np.arange(0, 80, 5.0))
    dc, dr = Uniform(0.37, -1.25).displacement(c, r)
    assert np.all(dc == 0.37) and np.all(dr == -1.25)
    sh = SimpleShear(0.02, center_row=40.0)
    dc, dr = sh.displacement(c, r)
    np.testing.assert_allclose(dc, 0.02 * (r - 40.0), atol=1e-12)
    assert np.all(dr == 0)
    # rows below the centre move right: counterclockwise as viewed, rate / 2
    np.testing.assert_allclose(sh.rotation(c, r), 0.01)
    np.testing.assert_allclose(super(SimpleShear, sh).rotation(c, r), 0.01, atol=1e-9)


def test_solid_rotation_is_a_rigid_counterclockwise_turn():
    rot = SolidRotation(0.05, center=(50.0, 40.0))
    c, r = np.meshgrid(np.arange(0, 100, 9.0), np.arange(0, 80, 7.0))
    ca, ra, cb, rb = rot.positions(c, r)
    # distances to the centre are preserved and the chord angle is omega
    np.testing.assert_allclose(np.hypot(ca - 50, ra - 40), np.hypot(cb - 50, rb - 40), atol=1e-12)
    ang_a = np.arctan2(-(ra - 40), ca - 50)       # angles measured with rows pointing up
    ang_b = np.arctan2(-(rb - 40), cb - 50)
    np.testing.assert_allclose(np.angle(np.exp(1j * (ang_b - ang_a)))[np.hypot(c - 50, r - 40) > 1], 0.05, atol=1e-12)
    # a point right of the centre moves up (row decreases) for omega > 0
    dc, dr = rot.displacement(60.0, 40.0)
    assert dr < 0
    np.testing.assert_allclose(super(SolidRotation, rot).rotation(c, r), 0.05, rtol=1e-3)


def test_cylinder_flow_is_potential_flow_of_a_moving_cylinder():
    cyl = CylinderFlow(radius=30.0, speed=6.0, center=(100.0, 100.0))
    th = np.linspace(0, 2 * np.pi, 37)
    c, r = 100 + 30.0001 * np.cos(th), 100 + 30.0001 * np.sin(th)
    dc, dr = cyl.displacement(c, r)
    # no flow through the moving surface: normal displacement = U n . e_row; |u| = U on the surface
    np.testing.assert_allclose(dc * np.cos(th) + dr * np.sin(th), 6.0 * np.sin(th), atol=1e-3)
    np.testing.assert_allclose(np.hypot(dc, dr), 6.0, rtol=1e-3)
    # divergence-free and irrotational away from the body; decays as (a/r)^2
    h = 1e-3
    cc, rr = np.meshgrid(np.linspace(20, 180, 9), np.linspace(20, 180, 9))
    out = np.hypot(cc - 100, rr - 100) > 35
    div = ((cyl.displacement(cc + h, rr)[0] - cyl.displacement(cc - h, rr)[0])
           + (cyl.displacement(cc, rr + h)[1] - cyl.displacement(cc, rr - h)[1])) / (2 * h)
    assert np.abs(div[out]).max() < 1e-6
    assert np.abs(cyl.rotation(cc, rr, h=h)[out]).max() < 1e-6
    far = np.hypot(*cyl.displacement(100.0, 160.0))
    assert far == pytest.approx(6.0 * (30 / 60) ** 2, rel=1e-9)
    # inside: undefined and masked
    assert np.isnan(cyl.displacement(100.0, 110.0)[0])
    m = cyl.mask((200, 200))
    assert m[100, 100] and not m[100, 140] and m.sum() == pytest.approx(np.pi * 900, rel=0.02)
    with pytest.raises(ValueError, match="flow map"):
        cyl.advance(1.0, 1.0, 1.0)
