"""The report directory: files, fits.nc and summary.json layout, determinism, headless browser, CLI."""

import json
import os
import re
import shutil
import signal
import subprocess

import numpy as np
import pytest
import xarray as xr

from compare.metrics import SUMMARY_KEYS
from compare.netcdf import write_flowfield
from synthetic_data import analytic_fields as af
from synthetic_data.workflows.cli import main

R = af.R_DEFAULT
SF = af.StreamField(R, xi_a=0.5, xi_b=1.85, beta=0.3)
SMALL = {"dx": 0.005, "nt": 12, "noise": 0.03}


def _partly_empty(ds, *, beyond=2.45):
    """The field lost (flagged outside) farther than ``beyond`` R from the intruder: the outer fits fail."""
    X, Z = np.meshgrid(ds.x.values, ds.z.values)
    lost = np.hypot(X[None] - ds.intruder_x.values[:, None, None],
                    Z[None] - ds.intruder_z.values[:, None, None]) > beyond * R
    out = ds.copy(deep=True)
    out["flag"] = out.flag.where(~lost, 3).astype(np.int8)
    out["valid"] = out.flag == 0
    out["u_x"] = out.u_x.where(~lost)
    out["u_z"] = out.u_z.where(~lost)
    return out


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    d = tmp_path_factory.mktemp("report")
    exp = _partly_empty(af.make_field(SF, seed=1, **SMALL))
    sim = af.make_field(SF, seed=2, source="dem", **SMALL)
    sim.attrs["penetration_depth_m"] = 0.42
    for k, ds in enumerate((exp, sim)):  # grain fields: the report compares them (tests/compare/test_grain_report.py)
        ds["granular_temperature"] = (("time", "z", "x"), np.full(ds["u_x"].shape, 0.01 * (1 + 0.1 * k)),
                                      {"units": "m2 s-2"})
    write_flowfield(exp, d / "exp.nc")
    write_flowfield(sim, d / "sim_linear.nc")
    rc = main(["compare", str(d / "exp.nc"), str(d / "sim_linear.nc"), "-o", str(d / "out"), "--pdf", "-q"])
    assert rc == 0
    return d


def test_report_files_and_interfaces(report):
    out = report / "out"
    for name in ("report.html", "fits.nc", "summary.json", "comparison.json", "report.pdf"):
        assert (out / name).stat().st_size > 0, name
    pngs = sorted(p.name for p in (out / "figures").glob("*.png"))
    assert len(pngs) == 2 * 8 + 2 and "overlay_parameters.png" in pngs and "grain_fields.png" in pngs
    grains = json.loads((out / "comparison.json").read_text())["grain_fields"]["granular_temperature"]["rows"]
    assert grains[1]["relative_rms_difference"] == pytest.approx(0.1, rel=1e-5)
    assert "Grain-scale fields" in (out / "report.html").read_text()
    summary = json.loads((out / "summary.json").read_text())
    assert list(summary) == ["exp", "sim_linear"]  # labels default to the file stems
    for _lab, s in summary.items():
        assert set(SUMMARY_KEYS) <= set(s)
        assert all(v is None or isinstance(v, (int, float, list)) for k, v in s.items() if k != "verdicts")
    # the non-reference input carries the family's verdicts, each with its effect and detectable size
    ver = summary["sim_linear"]["verdicts"]
    assert ver["family"] in ("agree within uncertainty", "differ") and ver["reference"] == "exp"
    assert {"a_r", "b_r", "a_theta", "b_theta", "A", "xi_ar_over_R"} <= set(ver["tests"])
    assert all(0 <= t["p"] <= t["p_holm"] <= 1 and t["smallest_detectable"] > 0 for t in ver["tests"].values())
    assert "verdicts" not in summary["exp"]
    assert summary["sim_linear"]["penetration_depth_m"] == 0.42 and summary["exp"]["penetration_depth_m"] is None
    assert 0 < summary["exp"]["valid_fraction"] < 1 and summary["exp"]["triplet_residual_rms"] is None
    lo, hi = summary["exp"]["xi_ar_over_R_ci"]
    assert lo < summary["exp"]["xi_ar_over_R"] < hi
    fits = xr.open_dataset(out / "fits.nc")
    assert fits["a_r"].dims == ("source", "r") and fits["r"].attrs["units"] == "m"
    assert list(fits["source"].values) == ["exp", "sim_linear"]
    assert fits.attrs["intruder_radius"] == pytest.approx(R)
    for v in ("a_r", "b_r", "a_theta", "b_theta", "a_r_err", "b_r_err", "a_theta_err", "b_theta_err"):
        assert v in fits and "units" in fits[v].attrs
    np.testing.assert_allclose(fits["r"].values / R, fits["r_over_R"].values)
    page = (out / "report.html").read_text()
    imgs = re.findall(r"<img [^>]*src='([^']*)'", page)
    assert len(imgs) == len(pngs) and all(s.startswith("data:image/png;base64,") for s in imgs)
    assert "http://" not in page and "https://" not in page  # readable offline
    assert "What could not be computed" in page and "penetration depth" in page
    assert "Measurement quality" in page and "triplet residual" in page
    assert "<h2>Verdicts</h2>" in page and "Holm" in page and "smallest detectable" in page
    assert re.search(r"too little valid data at r/R = [0-9., ]*2\.9", page)  # the partly empty field says what it lacks
    assert np.isnan(fits["a_r"].sel(source="exp").values[-1])
    assert np.isfinite(fits["a_r"].sel(source="sim_linear").values[-1])
    fits.close()


def test_pdf_is_deterministic(report):
    again = report / "again"
    assert main(["compare", str(report / "exp.nc"), str(report / "sim_linear.nc"), "-o", str(again), "--pdf",
                 "-q"]) == 0
    first = (report / "out" / "report.pdf").read_bytes()
    assert first == (again / "report.pdf").read_bytes()
    assert b"CreationDate" not in first


def test_report_leaves_the_callers_matplotlib_alone(report):
    """The report draws on its own Agg canvases (no matplotlib.use) with its style in an rc_context:
    after it (the fixture ran it in this process) the caller's rcParams hold."""
    import matplotlib

    assert matplotlib.rcParams["svg.hashsalt"] != "granflow"  # one of the report's own style values


def test_cli_errors(report, tmp_path):
    other = af.make_field(SF, seed=3, dx=0.006, nt=6)
    write_flowfield(other, tmp_path / "coarse.nc")
    assert main(["compare", str(report / "exp.nc"), str(tmp_path / "coarse.nc"), "-o", str(tmp_path / "x"), "-q"]) == 2
    assert not (tmp_path / "x" / "report.html").exists()
    assert main(["compare", str(report / "exp.nc"), "-o", str(tmp_path / "y"), "--label", "a", "--label", "b",
                 "-q"]) == 2
    bare = af.make_field(SF, nt=4).drop_vars(["intruder_x", "intruder_z", "intruder_v"])
    write_flowfield(bare, tmp_path / "bare.nc")
    assert main(["compare", str(tmp_path / "bare.nc"), "-o", str(tmp_path / "z"), "-q"]) == 2


def _chromium():
    for name in ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable"):
        if shutil.which(name):
            return shutil.which(name)
    return None


# Headless as root in a container: no sandbox, no GPU, a new empty profile, and none of Chromium's own
# network traffic (QUIC, first-run, background networking, component updates, sync), which a closed
# network refuses and which can stall the page load. Under CI=true a skip of this test fails the run
# (tests/conftest.py); .ci/run installs Chromium when it is missing.
CHROMIUM_FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                  "--disable-background-networking", "--disable-component-update", "--disable-sync",
                  "--allow-file-access-from-files", "--virtual-time-budget=5000", "--dump-dom")
CHROMIUM_TIMEOUT_S = 120


@pytest.mark.browser
@pytest.mark.skipif(_chromium() is None, reason="headless Chromium is not installed")
def test_report_renders_in_headless_chromium(report, tmp_path):
    page = report / "out" / "report.html"
    profile = tmp_path / "chromium-profile"
    profile.mkdir()
    cmd = [_chromium(), *CHROMIUM_FLAGS, f"--user-data-dir={profile}", page.as_uri()]
    # its own session, so a timeout kills the renderer and GPU children too, not only the launcher
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        stdout, stderr = proc.communicate(timeout=CHROMIUM_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.communicate()
        pytest.fail(f"headless Chromium did not finish rendering {page} in {CHROMIUM_TIMEOUT_S} s")
    m = re.search(r'id="selfcheck" data-loaded="(\d+)" data-total="(\d+)"', stdout)
    assert m, stdout[-2000:] + stderr[-2000:]
    loaded, total = int(m.group(1)), int(m.group(2))
    assert total == 18 and loaded == total  # every figure decoded with naturalWidth > 0
