"""compare.drag: the drag law M dv/dt = M g - h0 v^2 (- f0) recovered from analytic trajectories."""

import numpy as np
import pytest

from compare.drag import G, fit_drag

M, R, FPS = 0.3545, 0.0635, 2333.0  # kg (bronze, 3.18 mm thick), m, frames/s (the camera)


def analytic(h0, f0, v0=4.0, duration=0.3):
    """(t, z, v) of M v' = M g - f0 - h0 v^2 from v0 at z = 0, closed form (SI)."""
    t = np.arange(0.0, duration, 1.0 / FPS)
    a, b = G - f0 / M, h0 / M
    if a > 0:  # falls towards the terminal speed sqrt(a / b) from above
        w, k = np.sqrt(a / b), np.sqrt(a * b)
        c = np.arctanh(w / v0)
        v = w / np.tanh(k * t + c)
        z = (w / k) * np.log(np.sinh(k * t + c) / np.sinh(c))
    else:  # the static force beats gravity: stops
        w, k = np.sqrt(-a / b), np.sqrt(-a * b)
        th = np.arctan(v0 / w)
        keep = k * t < th
        t = t[keep]
        v = w * np.tan(th - k * t)
        z = (w / k) * np.log(np.cos(th - k * t) / np.cos(th))
    return t, z, v


def test_paper_law_recovered_from_a_noisy_speed():
    t, z, v = analytic(h0=0.635, f0=0.0)  # h0 / D = 5 kg/m^2, the paper's
    rng = np.random.default_rng(17)
    vn = v + rng.normal(scale=0.02, size=v.size)  # 2 cm/s noise on each frame's speed
    fit = fit_drag(t, z + 0.1 * R, vn, mass=M, radius=R, z_min=0.0)
    assert fit.h0_over_D == pytest.approx(5.0, rel=0.02)
    assert fit.f0 == 0.0 and fit.n_frames == t.size
    exact = fit_drag(t, z + 0.1 * R, v, mass=M, radius=R, z_min=0.0)
    assert exact.h0 == pytest.approx(0.635, rel=1e-4)  # the trapezoid rule's error only


def test_static_term_recovered_and_needed_for_a_stop():
    t, z, v = analytic(h0=0.5, f0=6.0, duration=1.0)  # f0 > M g: the intruder stops
    assert v[-1] < 0.05 * v[0]
    fit = fit_drag(t, z, v, mass=M, radius=R, static=True, z_min=0.0, v_min_fraction=0.05)
    assert fit.h0 == pytest.approx(0.5, rel=1e-3) and fit.f0 == pytest.approx(6.0, rel=1e-3)
    # the paper's law alone on the same trajectory puts the static force into h0 and fits worse
    v2 = fit_drag(t, z, v, mass=M, radius=R, z_min=0.0, v_min_fraction=0.05)
    assert v2.h0 > 0.6 and v2.residual_rms > 100 * fit.residual_rms


def test_window_and_bad_input():
    t, z, v = analytic(h0=0.635, f0=0.0)
    fit = fit_drag(t, z, v, mass=M, radius=R)  # default: from the centre one R deep
    assert z[np.searchsorted(t, fit.t_start)] >= R
    with pytest.raises(ValueError, match="never reaches"):
        fit_drag(t, z, v, mass=M, radius=R, z_min=10.0)
    with pytest.raises(ValueError, match="mass"):
        fit_drag(t, z, v, mass=0.0, radius=R)


def test_depth_static_term_recovered():
    """M v' = M g - h0 v^2 - k z (z of the lowest point) integrated numerically, fitted back."""
    from scipy.integrate import solve_ivp

    h0, k = 0.6, 40.0
    sol = solve_ivp(lambda _, y: [y[1], G - (h0 * y[1] ** 2 + k * (y[0] + R)) / M], (0, 0.4), [-R, 4.0],
                    t_eval=np.arange(0, 0.4, 1 / FPS), rtol=1e-10, atol=1e-12)
    z, v = sol.y
    keep = v > 0.2
    fit = fit_drag(sol.t[keep], z[keep], v[keep], mass=M, radius=R, static="depth", z_min=-R, v_min_fraction=0.0)
    assert fit.h0 == pytest.approx(h0, rel=2e-3) and fit.f0 == pytest.approx(k, rel=2e-3)
    with pytest.raises(ValueError, match="static"):
        fit_drag(sol.t, z, v, mass=M, radius=R, static="linear")
