"""Kinematics: exact derivatives on linear/quadratic fields with holes, shear and divergence of analytic A."""

import numpy as np
import pytest

from compare.kinematics import gradient, inertial_number, kinematics, strain_rate
from compare.steady import steady_state
from synthetic_data import analytic_fields as af

R = af.R_DEFAULT


def test_gradient_respects_holes_and_is_second_order():
    dx = 0.01
    z, x = np.meshgrid(np.arange(20) * dx, np.arange(25) * dx, indexing="ij")
    f = 3 * z**2 - 2 * x * z + 0.5 * x**2 + x  # quadratic: central and one-sided 2nd-order stencils are exact
    rng = np.random.default_rng(0)
    f[rng.random(f.shape) < 0.15] = np.nan
    dfz, dfx = gradient(f, dx=dx)
    ok = np.isfinite(dfx)
    np.testing.assert_allclose(dfx[ok], (-2 * z + x + 1)[ok], atol=1e-9)
    okz = np.isfinite(dfz)
    np.testing.assert_allclose(dfz[okz], (6 * z - 2 * x)[okz], atol=1e-9)
    assert ok.mean() > 0.7 and okz.mean() > 0.7
    # no stencil -> NaN: an isolated valid node, and invalid nodes themselves
    g = np.full((5, 5), np.nan)
    g[2, 2] = 1.0
    gz, gx = gradient(g, dx=dx)
    assert np.all(np.isnan(gx)) and np.all(np.isnan(gz))
    assert np.all(np.isnan(dfx[np.isnan(f)]))
    with pytest.raises(ValueError, match="spacing"):
        gradient(f, dx=0.0)


def test_simple_shear_and_rotation():
    dx, G = 0.004, 12.0
    z, x = np.meshgrid(np.arange(30) * dx, np.arange(30) * dx, indexing="ij")
    k = strain_rate(G * z, np.zeros_like(z), dx=dx)
    np.testing.assert_allclose(k["shear_rate"], G / 2, rtol=1e-9)
    np.testing.assert_allclose(k["divergence"], 0, atol=1e-9)
    np.testing.assert_allclose(k["vorticity"], -G, rtol=1e-9)
    # solid rotation has no strain; a source has divergence 2c and no shear
    k2 = strain_rate(-z, x, dx=dx)
    np.testing.assert_allclose(k2["shear_rate"], 0, atol=1e-9)
    np.testing.assert_allclose(k2["vorticity"], 2.0, rtol=1e-9)
    k3 = strain_rate(5 * x, 5 * z, dx=dx)
    np.testing.assert_allclose(k3["divergence"], 10.0, rtol=1e-9)
    np.testing.assert_allclose(k3["shear_rate"], 0, atol=1e-9)


def _shear_error(kin, truth_fn, r_min=1.3, rms=False):
    """Max (or RMS) shear-rate error relative to the largest true shear rate, front half beyond r_min R."""
    X, Z = np.meshgrid(kin.x_rel.values, kin.z_rel.values)
    r = np.hypot(X, Z)
    sel = (r >= r_min * R) & (Z >= 0) & np.isfinite(kin.shear_rate.values)
    truth = truth_fn(X, Z)
    err = np.abs(kin.shear_rate.values[sel] - truth[sel]) / np.max(truth[sel])
    return np.sqrt(np.mean(err**2)) if rms else np.max(err)


def test_potential_flow_shear_and_zero_divergence():
    kin = kinematics(steady_state(af.make_field(af.potential)))
    # shear rate 2 R^2 / r^3 (1/m), to 3 % of its maximum beyond 1.3 R (dx = R/10)
    assert _shear_error(kin, lambda X, Z: af.potential_shear(X, Z, R)) < 0.03
    assert kin.attrs["divergence_rms_over_shear_rms"] < 0.03
    assert kin.attrs["max_shear_rate_over_v"] == pytest.approx(2 / (R * 1.1**3), rel=0.3)
    # with noise and holes: the divergence is its computed noise (the discretisation residue, rms
    # 0.8 1/m beside a noise of 2.8 1/m, is barely seen: p = 0.04 for this seed)
    noisy = kinematics(steady_state(af.make_field(af.potential, noise=0.05, holes=0.1, seed=2)))
    assert noisy.attrs["divergence_noise_rms"] == pytest.approx(noisy.attrs["divergence_rms"], rel=0.1)
    assert noisy.attrs["divergence_zero_p"] > 0.01
    assert _shear_error(noisy, lambda X, Z: af.potential_shear(X, Z, R), rms=True) < 0.06


def test_stream_function_field_is_divergence_free_and_a_source_is_not():
    sf = af.StreamField(R, xi_a=0.5, xi_b=1.85, beta=0.3)
    kin = kinematics(steady_state(af.make_field(sf, noise=0.05, holes=0.1, seed=3)))
    assert kin.attrs["divergence_zero_within_noise"] == 1

    def source(x, z, R_):  # compressible: div A = 2 c
        return 20.0 * x * 0.1, 20.0 * z * 0.1

    ks = kinematics(steady_state(af.make_field(source, noise=0.05, holes=0.1, seed=3)))
    assert ks.attrs["divergence_zero_within_noise"] == 0
    assert np.nanmedian(ks.divergence.values) == pytest.approx(4.0, rel=0.02)


def test_inertial_number_of_the_paper():
    # gamma_dot / v = 20 /m, m = 0.1 g, h0/D = 5 kg/m^2 -> I ~ 0.09 (paper)
    assert inertial_number(20.0, grain_mass=1e-4, h0_over_D=5.0) == pytest.approx(0.0894, abs=5e-4)
    with pytest.raises(ValueError):
        inertial_number(20.0, grain_mass=-1.0)


def test_summaries_leave_out_the_smoothing_layer_next_to_the_intruder():
    # Potential flow plus a radial source confined to a layer 0.3 R thick on the surface: what a kernel
    # or window that straddles the intruder edge produces.  With the field's smoothing_length = 0.3 R
    # the summaries skip that layer and see the divergence-free flow; with margin=0 they see the source.
    def layered(x, z, R):
        ax, az = af.potential(x, z, R)
        r = np.hypot(x, z)
        src = np.where(r < 1.3 * R, 0.8 * (1.3 * R - r) / (0.3 * R), 0.0)
        return ax + src * x / np.maximum(r, 1e-12), az + src * z / np.maximum(r, 1e-12)

    ds = af.make_field(layered, nt=12)
    ds.attrs["smoothing_length"] = 0.3 * R
    st = steady_state(ds)
    assert st.attrs["smoothing_length"] == pytest.approx(0.3 * R)
    skip = kinematics(st)
    keep = kinematics(st, margin=0.0)
    assert skip.attrs["summary_margin_over_R"] == pytest.approx(0.3 + st.attrs["grid_spacing"] / R)
    assert skip.attrs["divergence_rms_over_shear_rms"] < 0.05
    assert keep.attrs["divergence_rms_over_shear_rms"] > 0.5


def test_error_of_the_maximum_shear_takes_the_time_of_the_peak():
    # with frames correlated 0.5 the shear's shares at the peak (the intruder's surface, where the
    # noise moves past fastest) decorrelate faster than the region's pooled ones: the maximum's
    # error takes the time of the shares within 2 nodes of the peak (issue 15)
    from compare.steady import steady_state

    sf = af.StreamField(af.R_DEFAULT, xi_a=0.5, xi_b=1.85, beta=0.3)
    taus = []
    for seed in range(3):
        ds = af.make_field(sf, dx=af.R_DEFAULT / 6, nt=40, noise=0.05, holes=0.05, seed=seed, noise_length=1.0,
                           noise_rho=0.5)
        k = kinematics(steady_state(ds)).attrs
        taus.append((k["max_shear_noise_tau_frames"], k["shear_noise_tau_frames"]))
    peak, pooled = np.mean(taus, axis=0)
    assert 1.0 <= peak < 0.95 * pooled
