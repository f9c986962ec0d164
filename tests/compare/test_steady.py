"""Intruder frame and steady state: A independent of v(t), thresholds, fluctuations, errors."""

import numpy as np
import pytest

from compare.field import Flag, FlowFieldError, Grid
from compare.steady import (
    autocorrelation,
    box_coordinates,
    efolding_time,
    resample_bilinear,
    select_frames,
    steady_state,
)
from synthetic_data import analytic_fields as af

R = af.R_DEFAULT


def _rescaled(ds, v_new):
    """The same frames with u rescaled to another speed history (positions unchanged)."""
    v_old = ds.intruder_v.values
    out = ds.copy(deep=True)
    out["u_x"] = ds.u_x * (v_new / v_old)[:, None, None]
    out["u_z"] = ds.u_z * (v_new / v_old)[:, None, None]
    out["intruder_v"] = ds.intruder_v * 0 + v_new
    return out


def test_box_and_bilinear_resampling():
    x, z = box_coordinates(R, R / 10)
    assert np.isclose(x[0], -3 * R) and np.isclose(x[-1], 3 * R)
    assert np.isclose(z[0], -1.5 * R) and np.isclose(z[-1], 4 * R)
    g = Grid(0.0, 0.0, 0.1, 5, 4)
    X, Z = np.meshgrid(g.x, g.z)
    f = 2 * X - 3 * Z + 1
    xs, zs = np.array([0.05, 0.37, 0.4]), np.array([0.05, 0.21, 0.3])
    np.testing.assert_allclose(resample_bilinear(f, g, xs, zs), 2 * xs - 3 * zs + 1)  # exact for linear
    f[1, 1] = np.nan
    out = resample_bilinear(f, g, np.array([0.05, 0.1, 0.25, 1.0]), np.array([0.05, 0.0, 0.25, 0.0]))
    assert np.isnan(out[0])  # a NaN neighbour with weight propagates
    assert np.isfinite(out[1])  # a node exactly on a valid node ignores zero-weight NaNs
    assert np.isfinite(out[2]) and np.isnan(out[3])  # outside the grid


def test_A_is_independent_of_an_arbitrary_decelerating_speed():
    sf = af.StreamField(R)
    ds = af.make_field(sf, noise=0.05, holes=0.05, seed=4)
    t = ds.time.values
    v2 = 5.0 - 40.0 * t - 2000.0 * t**2  # a different decelerating history, same positions
    assert np.all(np.diff(v2) < 0)
    a = steady_state(ds)
    b = steady_state(_rescaled(ds, v2), v_fraction=0.0)
    a0 = steady_state(ds, v_fraction=0.0)
    np.testing.assert_allclose(b.A_x.values, a0.A_x.values, rtol=1e-9, atol=1e-12, equal_nan=True)
    np.testing.assert_allclose(b.A_z.values, a0.A_z.values, rtol=1e-9, atol=1e-12, equal_nan=True)
    np.testing.assert_allclose(b.Ap_z.values, a0.Ap_z.values, rtol=1e-9, atol=1e-12, equal_nan=True)
    assert a.attrs["n_selected"] == a0.attrs["n_selected"] == ds.sizes["time"]


def test_never_divides_by_a_speed_below_the_threshold():
    ds = af.make_field(af.potential, nt=30)
    v = ds.intruder_v.values.copy()
    slow = np.arange(30) >= 20
    v[slow] = np.linspace(0.3, 0.0, slow.sum())  # includes v = 0 exactly
    garbage = ds.copy(deep=True)
    garbage["intruder_v"] = ds.intruder_v * 0 + v
    # in the slow frames u is pure noise unrelated to v: dividing by v would blow it up
    rng = np.random.default_rng(0)
    ux = garbage.u_x.values
    ux[slow] = np.where(np.isfinite(ux[slow]), rng.normal(0, 1.0, ux[slow].shape), np.nan)
    garbage["u_x"] = garbage.u_x * 0 + ux
    keep, info = select_frames(garbage)
    assert info["v_threshold"] == pytest.approx(0.15 * 4.0)
    assert keep.sum() == 20 and not keep[slow].any()
    with np.errstate(divide="raise"):
        st = steady_state(garbage)
    assert np.all(st.intruder_v.values >= info["v_threshold"])
    ref = steady_state(ds.isel(time=slice(0, 20)))
    np.testing.assert_allclose(st.A_x.values, ref.A_x.values, atol=1e-12, equal_nan=True)


def test_fluctuations_rms_and_correlation_time():
    # spatially uniform AR(1) fluctuations: A'_rms = sqrt(2) sigma, e-folding time tau
    nt, fps, tau, sigma = 400, 2000.0, 4 / 2000.0, 0.1
    rng = np.random.default_rng(7)
    phi = np.exp(-1 / (fps * tau))
    e = np.zeros((nt, 2))
    e[0] = rng.normal(0, sigma, 2)
    for k in range(1, nt):
        e[k] = phi * e[k - 1] + np.sqrt(1 - phi**2) * rng.normal(0, sigma, 2)

    base = af.make_field(af.potential, nt=nt, fps=fps, v0=4.0, tau=1.0, z_start=0.04, dx=0.006)
    ds = base.copy(deep=True)
    v = ds.intruder_v.values[:, None, None]
    ds["u_x"] = ds.u_x + v * e[:, 0, None, None]
    ds["u_z"] = ds.u_z + v * e[:, 1, None, None]
    st = steady_state(ds)
    ben = st.beneath.values
    rms = st.Ap_rms.values[ben]
    rms = rms[np.isfinite(rms)]
    assert rms.size > 0.8 * ben.sum()
    np.testing.assert_allclose(rms, np.sqrt(np.sum(e.var(axis=0))), rtol=0.05)
    assert st.attrs["correlation_time_resolved"] == 1
    assert st.attrs["correlation_time_s"] == pytest.approx(tau, rel=0.3)
    assert np.isfinite(st.Ap_beneath.values).all()
    # white noise decorrelates within a frame: no fake correlation time
    st2 = steady_state(af.make_field(af.potential, noise=0.05, seed=3))
    assert np.isnan(st2.attrs["correlation_time_s"]) and st2.attrs["correlation_time_resolved"] == 0


def test_autocorrelation_estimator():
    rng = np.random.default_rng(1)
    nt, npts, phi = 300, 200, np.exp(-1 / 5.0)
    a = np.zeros((nt, npts))
    a[0] = rng.normal(size=npts)
    for k in range(1, nt):
        a[k] = phi * a[k - 1] + np.sqrt(1 - phi**2) * rng.normal(size=npts)
    a[rng.random(a.shape) < 0.1] = np.nan  # gaps are skipped, never closed up
    c = autocorrelation(a, max_lag=30)
    np.testing.assert_allclose(c[:10], phi ** np.arange(10), atol=0.03)
    tau, zero = efolding_time(c, 1e-3)
    assert tau == pytest.approx(5e-3, rel=0.05)


def test_steady_state_test_thirds():
    sf = af.StreamField(R)
    st = steady_state(af.make_field(sf, noise=0.02, seed=5, nt=60))
    assert np.all(st.thirds_n.values > 0) and st.thirds_n.values.sum() == 60
    assert np.all(st.thirds_v_min.values[:-1] > st.thirds_v_max.values[1:])  # early = fastest

    ratio = st.thirds_rms_diff.values / st.thirds_noise_rms.values
    assert np.all(ratio < 2.0)

    # a field whose amplitude is 60 % larger in the late (slow) frames is not steady, and the test says so
    def unsteady(ds):
        out = ds.copy(deep=True)
        v = ds.intruder_v.values
        s = np.where(v < np.median(v), 1.6, 1.0)[:, None, None]
        out["u_x"] = ds.u_x * s
        out["u_z"] = ds.u_z * s
        return out

    su = steady_state(unsteady(af.make_field(sf, noise=0.02, seed=5, nt=60)))
    ratio_u = su.thirds_rms_diff.values / su.thirds_noise_rms.values
    assert ratio_u[2] > 3.0  # early vs late
    assert ratio_u[2] > 3 * ratio[2]


def test_bad_inputs_are_clear_errors():
    ds = af.make_field(af.potential, nt=8)
    bare = ds.drop_vars(["intruder_x", "intruder_z", "intruder_v"])
    with pytest.raises(FlowFieldError, match="no intruder variables"):
        steady_state(bare)
    above = af.make_field(af.potential, nt=8, z_start=-0.05, v0=0.5)  # centre stays above z = R
    with pytest.raises(FlowFieldError, match="never enters the bed"):
        steady_state(above)
    empty = ds.copy(deep=True)
    empty["flag"] = empty.flag * 0 + int(Flag.OUTSIDE)  # a plain int keeps the int8 dtype
    empty["valid"] = empty.flag == 0
    empty["u_x"] = empty.u_x * np.nan
    empty["u_z"] = empty.u_z * np.nan
    with pytest.raises(FlowFieldError, match="no valid frame"):
        steady_state(empty)
    stopped = ds.copy(deep=True)
    stopped["intruder_v"] = stopped.intruder_v * 0
    with pytest.raises(FlowFieldError, match="never moves"):
        steady_state(stopped)
    with pytest.raises(ValueError, match="v_fraction"):
        steady_state(ds, v_fraction=1.5)
