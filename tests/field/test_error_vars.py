"""The optional uncertainty variables u_x_err, u_z_err of the FlowField contract."""

import numpy as np
import pytest

from compare.field import Flag, FlowFieldError, Grid, make_flowfield, validate
from compare.netcdf import append_flowfield, open_flowfield, write_flowfield

G = Grid(0.0, 0.0, 0.01, 4, 3)


def _field(t=(0.0,), err=0.02):
    nt = len(t)
    u = np.full((nt, 3, 4), 0.5)
    flag = np.zeros((nt, 3, 4), np.int8)
    flag[:, 0, 0] = Flag.MASKED
    flag[:, 1, 1] = Flag.REPLACED
    e = np.full(u.shape, err)
    return make_flowfield(G, t, u, -u, source="piv", flag=flag, u_x_err=e, u_z_err=2 * e)


def test_errors_are_nan_where_hidden_and_survive_write_and_append(tmp_path):
    ds = _field()
    assert np.isnan(ds["u_x_err"].values[0, 0, 0]) and ds["u_x_err"].values[0, 1, 1] == pytest.approx(0.02)
    assert ds["u_z"].attrs["ancillary_variables"] == "u_z_err" and ds["u_z_err"].attrs["units"] == "m s-1"
    path = write_flowfield(ds, tmp_path / "f.nc")
    append_flowfield(_field(t=(1.0, 2.0), err=0.03), path)
    back = open_flowfield(path)
    assert back["u_x_err"].shape == (3, 3, 4)
    np.testing.assert_allclose(back["u_x_err"].values[1:, 2, 3], 0.03, rtol=1e-6)
    np.testing.assert_allclose(back["u_z_err"].values[0, 2, 3], 0.04, rtol=1e-6)


def test_bad_error_variables_are_refused():
    u = np.zeros((1, 3, 4))
    with pytest.raises(FlowFieldError, match="both u_x_err and u_z_err"):
        make_flowfield(G, [0.0], u, u, source="dem", u_x_err=u)
    with pytest.raises(FlowFieldError, match="negative"):
        make_flowfield(G, [0.0], u, u, source="dem", u_x_err=u - 1, u_z_err=u)
    ds = _field()
    ds["u_x_err"].values[0, 0, 0] = 0.1
    with pytest.raises(FlowFieldError, match="masked/outside"):
        validate(ds)
    with pytest.raises(FlowFieldError, match="come together"):
        validate(_field().drop_vars("u_z_err"))
