"""The FlowField contract: construction, validation, netCDF round trips, atomicity, append."""


import numpy as np
import pytest
import xarray as xr
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from compare import convert, netcdf
from compare import field as ff
from compare.field import FlowFieldError, Grid


def _field(nt=3, nz=6, nx=8, *, seed=0, intruder=True, **kw):
    rng = np.random.default_rng(seed)
    grid = Grid(-0.02, -0.01, 0.005, nx, nz)
    u = rng.normal(size=(nt, nz, nx))
    w = rng.normal(size=(nt, nz, nx))
    flag = rng.integers(0, 4, size=u.shape)
    t = 1e-3 * np.arange(nt) + 5e-4
    extra = {}
    if intruder:
        extra = dict(intruder_x=np.zeros(nt), intruder_z=0.01 * np.arange(nt), intruder_v=4 - 0.1 * np.arange(nt),
                     intruder_radius=0.0635, frame_time=1e-3 * np.arange(nt + 1),
                     frame_intruder_x=np.zeros(nt + 1), frame_intruder_z=0.01 * np.arange(nt + 1),
                     frame_intruder_v=np.full(nt + 1, 4.0))
    extra.update(kw)
    return ff.make_flowfield(grid, t, u, w, flag=flag, source="piv",
                             time_bnds=np.stack([t - 5e-4, t + 5e-4], 1), fps=1000.0, m_per_px=4e-4,
                             origin_px=(100.5, 20.0), input="frames/", config_hash="abc", **extra)


def test_masked_and_outside_are_nan_and_valid_is_flag_ok():
    ds = _field()
    flag = ds.flag.values
    hidden = (flag == ff.Flag.MASKED) | (flag == ff.Flag.OUTSIDE)
    assert np.isnan(ds.u_x.values[hidden]).all() and np.isnan(ds.u_z.values[hidden]).all()
    assert np.isfinite(ds.u_x.values[~hidden]).all()
    np.testing.assert_array_equal(ds.valid.values, flag == ff.Flag.OK)
    assert ds.z.attrs["positive"] == "down" and ds.u_x.attrs["units"] == "m s-1"
    assert list(ds.flag.attrs["flag_values"]) == [0, 1, 2, 3]


def test_grid_node_pixels_follow_the_calibration():
    g = Grid(-0.004, 0.0, 0.002, 5, 3)
    cols, rows = g.node_pixels(m_per_px=4e-4, origin_px=(100.0, 50.5))
    # x = (col - origin_col) * m_per_px
    np.testing.assert_allclose((cols[0] - 100.0) * 4e-4, g.x)
    np.testing.assert_allclose((rows[:, 0] - 50.5) * 4e-4, g.z)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(nt=st.integers(1, 4), nz=st.integers(1, 7), nx=st.integers(2, 9), seed=st.integers(0, 2**31 - 1),
       dtype=st.sampled_from([np.float32, np.float64]), intruder=st.booleans())
def test_netcdf_round_trip_is_identical(tmp_path_factory, nt, nz, nx, seed, dtype, intruder):
    rng = np.random.default_rng(seed)
    grid = Grid(rng.uniform(-1, 1), rng.uniform(-1, 0), rng.uniform(1e-3, 1e-2), nx, nz)
    u = rng.normal(size=(nt, nz, nx)).astype(dtype)
    w = rng.normal(size=(nt, nz, nx)).astype(dtype)
    u[rng.random(u.shape) < 0.1] = np.nan  # NaNs become 'outside' unless flagged otherwise
    flag = np.where(np.isfinite(u), rng.integers(0, 4, size=u.shape), ff.Flag.OUTSIDE)
    t = np.cumsum(rng.uniform(1e-4, 1e-3, nt))
    kw = {}
    if intruder:
        kw = dict(intruder_x=rng.normal(size=nt), intruder_z=rng.normal(size=nt), intruder_v=rng.normal(size=nt),
                  intruder_radius=0.05)
    ds = ff.make_flowfield(grid, t, u, w, flag=flag, source="dem", **kw)
    path = tmp_path_factory.mktemp("rt") / "f.nc"
    netcdf.write_flowfield(ds, path)
    back = netcdf.open_flowfield(path)
    assert back.identical(ds)
    assert back.u_x.dtype == ds.u_x.dtype


def test_round_trip_with_time_bnds_and_frame_track(tmp_path):
    ds = _field()
    netcdf.write_flowfield(ds, tmp_path / "a.nc")
    back = netcdf.open_flowfield(tmp_path / "a.nc")
    assert back.identical(ds)
    assert back.attrs["origin_px"].tolist() == [100.5, 20.0]


def test_interrupted_write_keeps_the_previous_file(tmp_path, monkeypatch):
    path = tmp_path / "out.nc"
    good = _field(seed=1)
    netcdf.write_flowfield(good, path)
    before = path.read_bytes()

    real = xr.Dataset.to_netcdf

    def crash_half_way(self, target, *a, **k):
        real(self, target, *a, **k)
        with open(target, "r+b") as fh:  # a truncated temporary, then the process dies
            fh.truncate(100)
        raise KeyboardInterrupt("simulated crash")

    monkeypatch.setattr(xr.Dataset, "to_netcdf", crash_half_way)
    with pytest.raises(KeyboardInterrupt):
        netcdf.write_flowfield(_field(seed=2), path)
    monkeypatch.undo()
    assert path.read_bytes() == before
    assert netcdf.open_flowfield(path).identical(good)
    assert [p.name for p in tmp_path.iterdir()] == ["out.nc"]  # no temporary left behind


def test_append_time_slices_equals_one_write(tmp_path):
    ds = _field(nt=5)
    path = tmp_path / "long.nc"
    netcdf.append_flowfield(ds.isel(time=slice(0, 2), frame_time=slice(0, 3)), path)
    netcdf.append_flowfield(ds.isel(time=slice(2, 5), frame_time=slice(2, 6)), path)
    back = netcdf.open_flowfield(path)
    assert back.sizes["time"] == 5 and back.sizes["frame_time"] == 6
    for v in ds.variables:
        np.testing.assert_array_equal(back[v].values, ds[v].values)


def test_append_refuses_overlap_and_other_grids(tmp_path):
    ds = _field(nt=4)
    path = tmp_path / "long.nc"
    netcdf.write_flowfield(ds.isel(time=slice(0, 2)), path)
    with pytest.raises(FlowFieldError, match="resume from the first missing time"):
        netcdf.append_flowfield(ds.isel(time=slice(1, 3)), path)
    other = ds.assign_coords(x=ds.x + 0.001)
    with pytest.raises(FlowFieldError, match="different grids"):
        netcdf.append_flowfield(other.isel(time=slice(2, 4)), path)


def test_interrupted_append_keeps_the_previous_file(tmp_path, monkeypatch):
    ds = _field(nt=4)
    path = tmp_path / "long.nc"
    netcdf.write_flowfield(ds.isel(time=slice(0, 2), frame_time=slice(0, 3)), path)
    before = path.read_bytes()

    def dies_before_rename(src, dst):  # appended copy complete, the process dies before the rename
        raise KeyboardInterrupt("simulated crash")

    monkeypatch.setattr(netcdf.os, "replace", dies_before_rename)
    with pytest.raises(KeyboardInterrupt):
        netcdf.append_flowfield(ds.isel(time=slice(2, 4), frame_time=slice(3, 5)), path)
    monkeypatch.undo()
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["long.nc"]
    netcdf.append_flowfield(ds.isel(time=slice(2, 4), frame_time=slice(3, 5)), path)  # the resume still works
    assert netcdf.open_flowfield(path).sizes["time"] == 4


@pytest.mark.parametrize("breakage, message", [
    (lambda ds: ds.assign(intruder_z=ds.intruder_z.copy().drop_attrs()), "no 'units'"),
    (lambda ds: ds.transpose("time", "x", "z", ...), "dims"),
    (lambda ds: ds.assign_coords(z=ds.z.assign_attrs(positive="up")), "point down"),
    (lambda ds: ds.isel(z=slice(None, None, -1)), "increase"),
    (lambda ds: ds.assign_coords(x=ds.x * np.r_[1, 1, 1, 1.3, 1, 1, 1, 1]), "uniform lattice"),
    (lambda ds: ds.assign(u_x=ds.u_x.fillna(0.0)), "must be NaN"),
    (lambda ds: ds.assign(valid=~ds.valid), "valid must be exactly"),
    (lambda ds: ds.drop_vars("intruder_v"), "must come together"),
    (lambda ds: ds.assign_attrs(source="camera"), "source"),
    (lambda ds: ds.assign(u_x=ds.u_x.assign_attrs(units="px")), "m s-1"),
])
def test_validator_rejects_with_a_fix(breakage, message):
    ds = _field()
    broken = breakage(ds.copy(deep=True))
    with pytest.raises(FlowFieldError, match=message):
        ff.validate(broken)


def test_mismatched_grids_are_named():
    a = _field()
    b = ff.make_flowfield(Grid(-0.02, -0.01, 0.004, 8, 6), a.time.values, np.zeros((3, 6, 8)),
                          np.zeros((3, 6, 8)), source="dem")
    with pytest.raises(FlowFieldError, match=r"different grids \(dx: 0.005 vs 0.004\).*--like"):
        ff.check_same_grid(a, b, names=("piv", "dem"))


def test_open_names_the_file(tmp_path):
    with pytest.raises(FileNotFoundError, match="nope.nc"):
        netcdf.open_flowfield(tmp_path / "nope.nc")
    bad = tmp_path / "bad.nc"
    bad.write_text("not netcdf")
    with pytest.raises(FlowFieldError, match="bad.nc"):
        netcdf.open_flowfield(bad)


def test_shape_errors_say_the_expected_shape():
    g = Grid(0, 0, 0.01, 4, 3)
    with pytest.raises(FlowFieldError, match=r"expected \(time, z, x\) = \(2, 3, 4\)"):
        ff.make_flowfield(g, [0, 1], np.zeros((2, 4, 3)), np.zeros((2, 4, 3)), source="piv")


def test_pivpy_layout_flips_to_y_up():
    ds = _field()
    p = convert.to_pivpy(ds)
    assert p.u.dims == ("y", "x", "t")
    np.testing.assert_array_equal(p.y.values, -ds.z.values)
    np.testing.assert_array_equal(p.v.values, -ds.u_z.transpose("z", "x", "time").values)
    np.testing.assert_array_equal(p.chc.values.astype(bool), ds.valid.transpose("z", "x", "time").values)


def test_from_openpiv_text_recovers_pixel_centres_and_si(tmp_path):
    # A field that OpenPIV would write for a 64x48 image, windows centred on pixel centres 15.5..47.5 px
    # (pixel-edge convention: +0.5), y up, displacement (+1.0 px right, +2.0 px down) per frame.
    H = 48
    cols = np.array([15.0, 31.0, 47.0])
    rows = np.array([7.0, 23.0, 39.0])
    lines = []
    for r in rows:
        for c in cols:
            lines.append((c + 0.5, H - (r + 0.5), 1.0, -2.0, 0, 0))
    txt = tmp_path / "pair0.txt"
    np.savetxt(txt, np.array(lines), header="x y u v flags mask")
    ds = convert.from_openpiv([txt], fps=1000.0, m_per_px=1e-4, origin_px=(15.0, 7.0), image_height_px=H)
    np.testing.assert_allclose(ds.x.values, (cols - 15.0) * 1e-4)
    np.testing.assert_allclose(ds.z.values, (rows - 7.0) * 1e-4)
    np.testing.assert_allclose(ds.u_x.values, 1.0 * 1e-4 * 1000)
    np.testing.assert_allclose(ds.u_z.values, 2.0 * 1e-4 * 1000)
    assert ds.attrs["source"] == "piv"
