"""compare: a label that is broken mathtext is drawn literally; a co-moving box of 10^9 nodes is refused."""

import json

import numpy as np
import pytest

from compare.field import FlowFieldError, check_grid_size
from compare.report import _figure, _plot_text, write_report
from compare.steady import box_coordinates, intruder_frame
from synthetic_data import analytic_fields as af

SF = af.StreamField(af.R_DEFAULT, xi_a=0.5, xi_b=1.85, beta=0.3)


def _png(title):
    import io

    fig = _figure(figsize=(2, 1))
    fig.suptitle(title)
    fig.subplots().plot([0, 1], [0, 1], label=title)
    fig.axes[0].legend()
    fig.savefig(io.BytesIO(), format="png")


@pytest.mark.parametrize("label", ["$\\alpha", "$\\foo$", "a$^$b", "50$ a $x^$ b", "$x$ and $y"])
def test_broken_mathtext_is_drawn_literally(label):
    if label.count("$") % 2 == 0:
        with pytest.raises(ValueError):
            _png(label)  # what the report used to hit inside savefig
    _png(_plot_text(label))
    _png("fit parameters: " + " vs ".join(_plot_text(s) for s in (label, "$x$", "y$")))


def test_good_labels_unchanged():
    for label in ("exp", "sim_linear", "$x_1$", "$\\alpha$ run", "a \\$ b"):
        assert _plot_text(label) == label


def test_report_with_a_broken_mathtext_label(tmp_path):
    ds = af.make_field(SF, seed=1, dx=0.01, nt=6, noise=0.03)
    out = write_report([ds], tmp_path / "r", labels=["$\\foo$"])
    assert out.is_file() and list(json.loads((tmp_path / "r" / "summary.json").read_text())) == ["$\\foo$"]


def test_a_box_of_a_billion_nodes_is_refused():
    x, z = box_coordinates(0.0635, 0.005)
    assert x.size == 77 and z.size == 70
    with pytest.raises(FlowFieldError, match=r"co-moving box of R = 0.0635 m: 76201 x 69851 = 5.32e\+09 nodes of "
                                             r"spacing 5e-06 m .* would need .* GB \(the limit is 4 GB\)"):
        box_coordinates(0.0635, 5e-6)
    ds = af.make_field(SF, seed=1, dx=0.01, nt=3, noise=0.0)
    ds = ds.assign_coords(x=ds.x * 1e-3, z=ds.z * 1e-3)  # a field whose coordinates came in km
    ds.attrs["grid_spacing"] = ds.attrs["grid_spacing"] * 1e-3
    with pytest.raises(FlowFieldError, match=r"the co-moving box of R = .* m: .* nodes of spacing 1e-05 m"):
        intruder_frame(ds)
    with pytest.raises(FlowFieldError, match=r"grid: 100000 x 100000 = 1e\+10 nodes over 3 frame\(s\) would need "
                                             r"240 GB"):
        check_grid_size(1e5, 1e5, frames=3)
    check_grid_size(1000, 1000, frames=100, bytes_per_node=8)  # 0.8 GB: fine
    assert np.isfinite(ds.u_x).any()
