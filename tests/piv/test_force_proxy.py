"""G² per disk against exact gradients, the calibration's fit and inverse, and G² against force on a realistic
render (2 % noise, 8 bit): monotonic and calibrated."""

import numpy as np
import pytest

from piv.grains.force_proxy import ForceCalibration, gradient_squared, peak_force


def test_a_linear_ramp_gives_its_squared_slope_in_every_direction():
    rows, cols = np.mgrid[0:64, 0:64].astype(float)
    for a, b in ((0.01, 0.0), (0.006, -0.008), (0.0, 0.002)):
        img = 0.3 + a * cols + b * rows                      # fraction of full scale
        g2, n = gradient_squared(img, [30.3, 20.0, 63.5, 60.0], [31.7, 25.0, 30.0, 30.0], [9.5, 6.0, 5.0, 5.0])
        assert np.allclose(g2[[0, 1, 3]], a * a + b * b, rtol=1e-12) and n[0] > 250
        assert np.isnan(g2[2]) and n[2] == 0                 # mostly outside the frame
        assert 0.5 * np.pi * 25 <= n[3] < np.pi * 25         # cut by the edge: its part inside
    counts = np.round(255 * (0.3 + 0.01 * cols)).astype(np.uint8)
    assert np.isclose(gradient_squared(counts, [30.0], [30.0], 9.0)[0][0], 1e-4, rtol=0.02)
    with pytest.raises(ValueError, match="2D grey"):
        gradient_squared(np.zeros((4, 4, 3)), [1.0], [1.0], 1.0)


def test_calibration_recovers_a_known_saturating_law_and_inverts_it():
    rng = np.random.default_rng(0)
    true = ForceCalibration(3e-4, 4e-3, 30.0, 1.5)
    f = rng.uniform(0, 60, 3000)
    g = true.g2(f) + 5e-5 * rng.standard_normal(f.size)
    cal = ForceCalibration.fit(g, f)
    assert np.allclose([cal.g0, cal.g_sat, cal.f_sat, cal.p], [3e-4, 4e-3, 30.0, 1.5], rtol=0.05, atol=2e-5)
    assert cal.r2 > 0.98 and cal.n == 3000
    ff = np.array([0.0, 5.0, 20.0, 50.0])
    assert np.allclose(cal.force(cal.g2(ff)), ff, atol=1e-6)
    sat = cal.g0 + 0.999 * cal.g_sat
    assert np.isnan(cal.force([sat], cap=False))[0]                     # saturated: no trusted force ...
    assert np.isclose(cal.force([sat])[0], cal.force([cal.g0 + 0.98 * cal.g_sat])[0])   # ... but a lower bound
    assert cal.force([0.0])[0] == 0.0                               # below the unloaded level


def test_g2_rises_with_force_on_a_realistic_render():
    from synthetic_data.flows import Uniform
    from synthetic_data.pairs import photoelastic_pair

    g2, force, rad = [], [], []
    for load in (0.1, 0.25):
        a, _, tr = photoelastic_pair(Uniform(0.0, 0.0), (320, 320), seed=3, disk_diameter_px=24, noise=0.02,
                                     bit_depth=8, mean_fringe_order=load)
        g2.append(gradient_squared(a, tr.cols_a, tr.rows_a, tr.radius)[0])
        force.append(tr.contacts_a.load_on(tr.cols_a.size))
        rad.append(tr.radius)
    g2, force, rad = map(np.concatenate, (g2, force, rad))
    large = rad > rad.mean()
    g, f = g2[large], force[large]
    cal = ForceCalibration.fit(g, f, f_max=peak_force(g, f, bins=6))
    ok = np.isfinite(g) & (f <= cal.f_max)
    rank = np.corrcoef(np.argsort(np.argsort(g[ok])), np.argsort(np.argsort(f[ok])))[0, 1]
    assert rank > 0.9 and cal.r2 >= 0.9, (rank, cal)
    assert 1e-4 < cal.g0 < 1e-3       # unloaded: 0.75 x (2 % noise)^2 = 3e-4 plus texture and edge
