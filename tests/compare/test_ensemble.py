"""Ensembles: groups of runs averaged, their spread as the uncertainty, judged against each other; the CLI."""

import numpy as np
import pytest

from compare.ensemble import ensemble
from compare.metrics import DIFFER, analyse, compare
from compare.netcdf import write_flowfield
from compare.report import _html
from synthetic_data import analytic_fields as af

R = af.R_DEFAULT
KW = {"dx": R / 6, "nt": 12, "noise": 0.05, "noise_length": 1.0, "holes": 0.05}


def _runs(xi_a, seeds, *, gain=0.0):
    # runs differ by more than their noise: each has its own a_r amplitude (a packing, a seed)
    out = []
    for s in seeds:
        g = 1.0 + gain * np.random.default_rng(s).standard_normal()
        sf = af.StreamField(R, xi_a=xi_a * g, xi_b=1.85, beta=0.3)
        out.append(analyse(af.make_field(sf, seed=s, **KW), label=f"run{s}"))
    return out


def test_ensemble_mean_and_spread_and_verdicts_against_the_spread():
    runs = _runs(0.5, [1, 2, 3], gain=0.1)
    ens = ensemble(runs, label="exp")
    assert ens.members == ["run1", "run2", "run3"]
    xis = [r.summary["xi_ar_over_R"] for r in runs]
    assert ens.summary["xi_ar_over_R"] == pytest.approx(np.mean(xis))
    assert ens.spread["xi_ar_over_R"] == pytest.approx(np.std(xis, ddof=1))
    assert ens.errors["xi_ar_over_R"]["dof"] == 2
    # the spread between runs (10 % in xi) is far larger than the noise within one run
    assert ens.errors["xi_ar_over_R"]["se"] > 2 * runs[0].errors["xi_ar_over_R"]["se"]
    # a second ensemble of the same set-up agrees; one whose xi_ar is twice as long differs
    same = ensemble(_runs(0.5, [4, 5, 6], gain=0.1), label="dem")
    other = ensemble(_runs(1.0, [7, 8, 9], gain=0.1), label="dem2")
    c = compare([ens, same, other])
    assert c["family"]["verdict"] == {"dem": "agree within uncertainty", "dem2": DIFFER}
    # the maximum of A'_rms, not judged between single runs, is judged against the spread between runs
    assert {t["quantity"] for t in c["family"]["tests"] if t["label"] == "dem"} >= {"A_prime_rms_max"}
    # a single run is itself, relabelled
    assert ensemble(runs[:1], label="one").summary == runs[0].summary
    page = _html([ens, same, other], c, [], title="t")
    assert "<h2>Ensembles</h2>" in page and "run1, run2, run3" in page


def test_compare_cli_takes_groups(tmp_path, monkeypatch):
    import compare.report
    from synthetic_data.workflows.cli import main

    seen = {}
    monkeypatch.setattr(compare.report, "write_report", lambda fields, out, **kw: seen.update(fields=fields, **kw))
    files = []
    for s in range(3):
        files.append(tmp_path / f"run{s}.nc")
        write_flowfield(af.make_field(af.potential, nt=4), files[-1])
    out = str(tmp_path / "out")
    assert main(["compare", "--group", "exp", str(files[0]), str(files[1]), "--group", "dem", str(files[2]),
                 "-o", out, "-q"]) == 0
    assert seen["labels"] == ["exp", "dem"] and seen["member_labels"] == [["run0", "run1"], ["run2"]]
    assert [len(g) for g in seen["fields"]] == [2, 1]
    # one way of giving inputs at a time, and a group needs a file
    assert main(["compare", str(files[0]), "--group", "dem", str(files[2]), "-o", out, "-q"]) == 2
    assert main(["compare", "--group", "dem", "-o", out, "-q"]) == 2
