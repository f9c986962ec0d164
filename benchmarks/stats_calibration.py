"""Calibration of the comparison's error model and verdicts on analytic fields with correlated noise.

Run: ``nice -n 10 python benchmarks/stats_calibration.py`` (200 realisations of each field and 200
null pairs per condition, about 40 CPU-min) or ``--quick`` (30, minutes); in parts with ``--only``,
``--range`` and ``--merge``.  Writes
``benchmarks/results/stats_calibration{,_quick}.md`` / ``.json`` and ``..._pvalues.png``.

Every realisation goes through the real path (``compare.metrics.analyse`` and ``compare``) of a
FlowField from ``synthetic_data.analytic_fields.make_field``: divergence-free stream-function
fields of a decelerating intruder (R = 3 cm, R/dx = 10, 40 frames at 2 kHz), noise of standard
deviation 0.05 v per component smoothed over 1 or 2 nodes (and AR(1) from frame to frame), 5 %
holes.  Measured:

- coverage of the 95 % intervals (value +- t(dof) x standard error) of a_r, b_r (field with
  decaying b_r), a_theta, b_theta (field with constant b = 1.3) at every radius from 1.2 R, and of
  the decay lengths xi_ar, xi_br, against the analytic truth and against the noise-free field's
  result (which isolates the noise from the method's own discretisation error);
- false "differ": pairs of realisations of one truth judged to differ anywhere (Holm family over
  everything the report judges), and the uniformity of every test's p-values (Kolmogorov-Smirnov);
- power: pairs whose xi_ar differs by 30 % judged to differ, at the demo's data size (R/dx = 3.9,
  230 frames at 2333 Hz, v 0.9 -> 0.3 m/s), with this noise and with demo-like noise;
- the divergence test: noise estimate against the measured rms of the divergence-free field.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np
from _common import RESULTS, machine_info, write_results
from scipy import stats

from compare.errors import t_quantile
from compare.metrics import analyse, compare
from synthetic_data import analytic_fields as af

R = af.R_DEFAULT
BASE = {"noise": 0.05, "holes": 0.05, "nt": 40}
CONDITIONS = {  # label: make_field options
    "corr 1 node": {"noise_length": 1.0, "noise_rho": 0.0},
    "corr 2 nodes": {"noise_length": 2.0, "noise_rho": 0.0},
    "corr 1 node, frames rho 0.5": {"noise_length": 1.0, "noise_rho": 0.5},
}
DEMO = {"R": 0.0125, "dx": 0.0032, "nt": 230, "fps": 2333.0, "v0": 0.9, "tau": 0.09, "holes": 0.05}
DEMO_NOISE = {"calibration noise (0.05, 1 node, rho 0.5)": {"noise": 0.05, "noise_length": 1.0, "noise_rho": 0.5},
              "demo-like noise (0.2, 1 node, rho 0.9)": {"noise": 0.2, "noise_length": 1.0, "noise_rho": 0.9}}
PARAMS = ("a_r", "b_r", "a_theta", "b_theta")
#: What the diagnosis of this benchmark found behind a test whose p-values are not uniform.
DIAGNOSIS = {
    "A": "with correlated frames, slightly liberal (10 % of the p-values below 0.05, mean p 0.46): the test of "
         "sum |dA|^2 has nu ~ 1000 effective nodes, so a 1-2 % error in the noise variance moves its p-values; "
         "the integrated time of 40 correlated frames is now unbiased on AR(1) series (within 1 %, "
         "tests/compare/test_errors.py; it was 2-3 % low), what remains is not located; at the demo's size "
         "(230 frames) the same test is conservative instead (mean p 0.60 over 50 pairs)",
    "b_r": "with correlated frames, mildly liberal (25 % of the p-values below 0.2): as xi_br, its error is low "
           "with correlated frames (sd z 1.13 in the coverage table)",
    "a_r": "the estimated correlation between radii is lower than the measured one, which narrows the null",
    "a_theta": "the fits' linearised errors (soft-L1) overstated the variance by 8 % at a scale of one MAD; "
               "at two the remainder is within the spread of 100-200 pairs",
    "b_theta": "as a_theta",
    "xi_br_over_R": "with correlated frames, liberal (10 % of the p-values below 0.05; sd z 1.24 in the coverage "
                    "table): the decay length's error is about 20 % low there and right with independent frames; "
                    "the fits' pooled integrated time, not xi's own, is a candidate not tested",
    "max_shear_rate_over_v": "conservative with correlated frames only (1 % of the p-values below 0.05, 28 % above "
                             "0.8): the peak's own tau (1.9 frames against the region's 2.05) removed a little of "
                             "it; the rest is not tau: at the peak node the linearised error of the shear is 1.24-"
                             "1.29 times the spread over realisations even with tau = 1 (R/dx = 6, 27 realisations), "
                             "where A_x at the same node is right (1.00)",
    "inertial_number": "the maximum shear rate times a constant: as max_shear_rate_over_v",
    "divergence_rms_over_shear_rms": "conservative: Var(sum div^2) takes the positive part of a noisy "
                                     "estimate of mu' S mu, which is zero for a divergence-free field",
    "A_prime_rms_beneath": "liberal in the lowest bin (10-11 % below 5 %) while the error is right on average: "
                           "not diagnosed",
}


#: What the diagnosis found behind a divergence test whose p-values are not uniform.
DIVERGENCE_NOTE = ("with correlated frames the p-values pile up above 0.9 (2.7 times uniform) while 5.5 % fall "
                   "below 0.05: the noise estimate is 1.5 % above the measured rms (median), which a chi2 of "
                   "~1000 effective nodes reads as conservative, and it varies between realisations more than "
                   "the null allows; the rms agreement itself (the acceptance line) holds")

#: What the diagnosis found behind a coverage outside 93-97 %.
COVERAGE_DIAGNOSIS = {
    "a_theta": "the spread, not a bias (mean z -0.07 since the cubic samples removed the bilinear bias; sd z 1.11): "
               "the error is about 10 % low at a 2-node correlation; 40 realisations of the constant-b field only "
               "(their radii correlated: this coverage is itself uncertain by about 1.5 %); not diagnosed further",
    "xi_br": "the spread (sd z 1.23, mean z +0.09): the decay length's error is about 20 % low with correlated frames, "
             "as its KS line says",
    "xi_ar": "a bias, not the error bar: the decay fit itself is unbiased (the analytic 1 - a_r plus normal noise "
             "of one realisation's covariance between radii: mean z -0.02, sd 0.96, 1500 draws), so the mean z "
             "comes from a_r's own small bias (mean z about -0.1, coherent over the radii), which xi's relative "
             "error of 0.8 % magnifies; its cause in the fits of a_r is not found",
}


def _fields(R_):
    decaying = af.StreamField(R_, xi_a=0.5, xi_b=1.85, beta=0.3)
    constant = af.StreamField(R_, xi_a=0.7, xi_b=None, beta=0.3)
    return decaying, constant


def _coverage_rows(an, truth, clean, xi_truth):
    """Per parameter and radius (>= 1.2 R): (covered by truth, covered by clean, z vs truth); per xi too."""
    dec = an.decomposition
    q = dec["r_over_R"].values
    far = q >= 1.15
    zq = t_quantile(dec.attrs["noise_dof"])
    out = {}
    for p, tv in truth.items():
        v, e = dec[p].values[far], dec[p + "_err"].values[far]
        ok = np.isfinite(v) & np.isfinite(e)
        out[p] = {"truth": list(np.abs(v - tv[far])[ok] <= zq * e[ok]),
                  "clean": list(np.abs(v - clean[p].values[far])[ok] <= zq * e[ok]),
                  "z": list(((v - tv[far]) / e)[ok])}
    for key, xt in xi_truth.items():
        lo, hi = dec.attrs[key + "_ci_low"], dec.attrs[key + "_ci_high"]
        c = clean.attrs[key + "_over_R"]
        if np.isfinite(lo):
            half = np.log(hi / lo) / 2
            out[key] = {"truth": [bool(lo <= xt <= hi)], "clean": [bool(lo <= c <= hi)],
                        "z": [float(np.log(dec.attrs[key + "_over_R"] / xt) / (half / zq))]}
    return out


def _merge(acc, rows):
    for k, d in rows.items():
        for kk, v in d.items():
            acc.setdefault(k, {}).setdefault(kk, []).extend(v)


def _pair(a, b, acc, *, tag):
    c = compare([a, b])
    fam = c["family"]
    acc.setdefault(tag + "_differ", []).append(fam["verdict"][b.label] == "differ")
    for t in fam["tests"]:
        acc.setdefault(tag + "_p", {}).setdefault(t["quantity"], []).append(t["p"])
    return c


def run_condition(opts, n, npairs, *, n_const=None, lo=0, hi=None, log):
    """Realisations ``lo``..``hi`` of one condition: raw coverage rows, null-pair p-values, divergence rows.

    Realisation i of the decaying field (seed 1000 + i) serves the coverage when i < n and the
    null pairs (2j, 2j + 1) when i < 2 npairs; the constant-b field (seed 51000 + i) the coverage
    of a_theta, b_theta when i < n_const (default n).
    """
    n_const = n if n_const is None else n_const
    dec_f, con_f = _fields(R)
    clean_d = analyse(af.make_field(dec_f, nt=BASE["nt"]), label="clean").decomposition
    clean_c = analyse(af.make_field(con_f, nt=BASE["nt"]), label="clean").decomposition
    kw = dict(BASE, **opts)
    total = max(n, 2 * npairs)
    hi = total if hi is None else min(hi, total)
    if lo % 2:
        raise ValueError(f"--range {lo} {hi}: start at an even realisation (the null pairs are (2j, 2j + 1)).")
    cov, pairs, div = {}, {}, []
    prev = None
    for i in range(lo, hi):
        seed = 1000 + i
        a = analyse(af.make_field(dec_f, seed=seed, **kw), label=f"d{i}")
        done = [a]
        if i < n:
            tr = dec_f.params(a.decomposition["r_over_R"].values)
            _merge(cov, _coverage_rows(a, tr, clean_d, {"xi_ar": 0.5, "xi_br": 1.85}))
        if i < n_const:
            b = analyse(af.make_field(con_f, seed=50000 + seed, **kw), label=f"c{i}")
            tb = con_f.params(b.decomposition["r_over_R"].values)
            _merge(cov, _coverage_rows(b, {p: tb[p] for p in ("a_theta", "b_theta")}, clean_c, {}))
            done.append(b)
        for an in done:
            k = an.kinematics.attrs
            div.append((k["divergence_rms"], k["divergence_noise_rms"], k["divergence_zero_p"]))
        if i % 2 == 1 and i < 2 * npairs:
            _pair(prev, a, pairs, tag="null")
        prev = a
        if (i + 1) % 20 == 0:
            log(f"  {i + 1}/{hi}")
    return {"cov": cov, "null_p": pairs.get("null_p", {}), "null_differ": pairs.get("null_differ", []),
            "div": [list(map(float, d)) for d in div]}


def summarise_condition(raw):
    """The table rows of one condition from its (merged) raw records."""
    row = {}
    for k, d in raw["cov"].items():
        z = np.asarray(d["z"], float)
        row[k] = {"coverage_truth": float(np.mean(d["truth"])), "coverage_clean": float(np.mean(d["clean"])),
                  "n": len(d["truth"]), "z_sd": float(np.std(z)), "z_mean": float(np.mean(z))}
    div = np.asarray(raw["div"], float)
    ratio = div[:, 1] / div[:, 0]
    return {"coverage": row, "false_differ": float(np.mean(raw["null_differ"])),
            "n_pairs": len(raw["null_differ"]), "ks": {q: _ks(p) for q, p in raw["null_p"].items()},
            "divergence": {"noise_over_rms_median": float(np.median(ratio)),
                           "noise_over_rms_p05_p95": [float(np.percentile(ratio, 5)), float(np.percentile(ratio, 95))],
                           "within_20pct": float(np.mean(np.abs(ratio - 1) <= 0.2)), "n": int(len(div)),
                           "zero_p_ks": _ks(div[:, 2])[0], "zero_rejected": float(np.mean(div[:, 2] < 0.05))}}


def merge_raw(a, b):
    """Concatenate the raw records of two ranges of one condition."""
    out = {"cov": {}, "null_p": {}, "null_differ": a["null_differ"] + b["null_differ"], "div": a["div"] + b["div"]}
    for src in (a, b):
        _merge(out["cov"], src["cov"])
        for q, p in src["null_p"].items():
            out["null_p"].setdefault(q, []).extend(p)
    return out


def run_demo_size(noise, n, *, log):
    base = af.StreamField(DEMO["R"], xi_a=1.25, xi_b=1.85, beta=0.3)
    moved = af.StreamField(DEMO["R"], xi_a=1.25 * 1.3, xi_b=1.85, beta=0.3)
    kw = dict(R=DEMO["R"], dx=DEMO["dx"], nt=DEMO["nt"], fps=DEMO["fps"], v0=DEMO["v0"], tau=DEMO["tau"],
              holes=DEMO["holes"], z_start=1.5 * DEMO["R"], **noise)
    acc = {}
    for i in range(n):
        a = analyse(af.make_field(base, seed=7000 + i, **kw), label="a")
        b = analyse(af.make_field(moved, seed=8000 + i, **kw), label="b")
        c = analyse(af.make_field(base, seed=9000 + i, **kw), label="c")
        _pair(a, b, acc, tag="power")
        _pair(a, c, acc, tag="null")
        acc.setdefault("xi_ar_mdd", []).append(
            next(r for r in compare([a, b])["scalars"]["xi_ar_over_R"] if r["label"] == "b").get("mdd"))
        if (i + 1) % 10 == 0:
            log(f"  {i + 1}/{n}")
    return acc


def _ks(p):
    p = np.asarray([x for x in p if x is not None], float)
    return (float(stats.kstest(p, "uniform").pvalue), int(p.size)) if p.size >= 5 else (None, int(p.size))


def _hist_png(path, pvals_by_cond):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    quants = sorted({q for d in pvals_by_cond.values() for q in d})
    fig = Figure(figsize=(2.0 * len(quants), 1.8 * len(pvals_by_cond) + 0.6), constrained_layout=True)
    FigureCanvasAgg(fig)
    axs = fig.subplots(len(pvals_by_cond), len(quants), squeeze=False)
    for r, (cond, d) in enumerate(pvals_by_cond.items()):
        for c, q in enumerate(quants):
            ax = axs[r, c]
            p = [x for x in d.get(q, []) if x is not None]
            if p:
                ax.hist(p, bins=10, range=(0, 1), color="0.4")
                ax.axhline(len(p) / 10, color="k", lw=0.8, ls="--")
            ax.set_title(f"{q}" if r == 0 else "", fontsize=7)
            ax.tick_params(labelsize=6)
            if c == 0:
                ax.set_ylabel(cond, fontsize=6)
    fig.suptitle("p-values of two realisations of one truth (dashed: uniform)", fontsize=9)
    fig.savefig(path, metadata={"Software": None})


def run_jobs(jobs, n, npairs, ndemo, *, n_const=None, rng=(0, None), log):
    """Run the named conditions (realisations ``rng``) and demo-size noises: raw records per job."""
    res = {"n": n, "n_const": n if n_const is None else n_const, "pairs": npairs, "demo_pairs": ndemo, "raw": {},
           "demo_size": {}, "pvalues": {}}
    for cond in (j for j in jobs if j in CONDITIONS):
        log(cond)
        res["raw"][cond] = run_condition(CONDITIONS[cond], n, npairs, n_const=n_const, lo=rng[0], hi=rng[1], log=log)
    for label in (j for j in jobs if j in DEMO_NOISE):
        log(f"demo size, {label}")
        acc = run_demo_size(DEMO_NOISE[label], ndemo, log=log)
        res["demo_size"][label] = {"power": float(np.mean(acc["power_differ"])),
                                   "false_differ": float(np.mean(acc["null_differ"])), "pairs": ndemo,
                                   "ks": {q: _ks(p) for q, p in acc["null_p"].items()},
                                   "xi_ar_mdd_median": float(np.nanmedian([m for m in acc["xi_ar_mdd"] if m]))}
        res["pvalues"]["demo size, " + label.split(" (")[0]] = acc["null_p"]
    return res


def finish(res):
    """Summarise the raw records of every condition (after any merge) into ``conditions`` and ``pvalues``."""
    res["conditions"] = {c: summarise_condition(res["raw"][c]) for c in CONDITIONS if c in res["raw"]}
    pv = {c: res["raw"][c]["null_p"] for c in CONDITIONS if c in res["raw"]}
    res["pvalues"] = {**pv, **{k: v for k, v in res["pvalues"].items() if k not in pv}}
    return res


def tables(res, *, quick):
    """The markdown of a (merged) results dict."""
    n, md = res["n"], []
    nc = res.get("n_const", n)
    md += ["# Calibration of the comparison's uncertainties and verdicts", "",
           f"Realisations through `compare.metrics.analyse` / `compare` (R = 3 cm, R/dx = 10, {BASE['nt']} frames, noise "
           f"{BASE['noise']} v per component, {BASE['holes']:.0%} holes): up to {n} of the decaying-b field per condition "
           f"(a_r, b_r, xi_ar, xi_br; the same realisations make the null pairs) and {nc} of the constant-b field "
           "(a_theta, b_theta). Coverage of the "
           "95 % intervals (value +- t(dof) x se) over every radius from 1.2 R and realisation, against the analytic "
           "truth and against the noise-free field's own result (the difference is the method's discretisation "
           "error, which no noise model contains). z: (value - truth) / se, whose sd should be 1 (a little more "
           "for t-distributed errors of few degrees of freedom).", "",
           "| condition | quantity | coverage (truth) | coverage (noise-free) | sd z | mean z | n |",
           "|---|---|---|---|---|---|---|"]
    for cond, r in res["conditions"].items():
        for k in PARAMS + ("xi_ar", "xi_br"):
            if k in r["coverage"]:
                c = r["coverage"][k]
                md.append(f"| {cond} | {k} | {c['coverage_truth']:.1%} | {c['coverage_clean']:.1%} | {c['z_sd']:.2f} | "
                          f"{c['z_mean']:+.2f} | {c['n']} |")
    short = [(cond, k, r["coverage"][k]["coverage_truth"]) for cond, r in res["conditions"].items()
             for k in PARAMS + ("xi_ar", "xi_br") if k in r["coverage"]
             and not 0.93 <= r["coverage"][k]["coverage_truth"] <= 0.97]
    if short:
        md += ["", "Outside 93-97 %, with what the diagnosis found:", ""]
        md += [f"- {cond}, {k} ({c:.1%}): {COVERAGE_DIAGNOSIS.get(k, 'not diagnosed')}" for cond, k, c in short]
    md += ["", "Two realisations of one truth (decaying-b field, realisations 2j and 2j + 1), judged as a report "
           "judges them: one Holm family (alpha 0.05) over the four curves, A and every scalar with an uncertainty "
           "but A_prime_rms_max, which is reported and not judged (the maximum over thousands of nodes of a field "
           "that is pure noise here: an extreme value whose spread no bootstrap over 40 frames gives, "
           "docs/physics.md §5). KS: Kolmogorov-Smirnov p of each test's p-values against uniform (uniform: "
           "KS p > 0.01; **bold** where not).", "",
           "| condition | pairs | judged to differ (family-wise) | KS p per test |", "|---|---|---|---|"]
    for cond, r in res["conditions"].items():
        ks = ", ".join((f"**{q} {v[0]:.2g}**" if v[0] < 0.01 else f"{q} {v[0]:.2g}")
                       for q, v in sorted(r["ks"].items()) if v[0] is not None)
        md.append(f"| {cond} | {r['n_pairs']} | {r['false_differ']:.1%} | {ks} |")
    bad = [(cond, q, v[0]) for cond, r in res["conditions"].items() for q, v in sorted(r["ks"].items())
           if v[0] is not None and v[0] < 0.01]
    if bad:
        md += ["", "Not uniform (KS p < 0.01), with what the diagnosis found (docs/physics.md §5):", ""]
        for cond, q, k in bad:
            md.append(f"- {cond}, {q} (KS p {k:.2g}): {DIAGNOSIS.get(q, 'not diagnosed')}")
    md += ["", f"At the demo's data size (R/dx = {DEMO['R'] / DEMO['dx']:.1f}, {DEMO['nt']} frames at {DEMO['fps']:g} Hz, "
           f"v {DEMO['v0']} m/s decaying over {DEMO['tau'] * 1e3:.0f} ms): xi_ar = 1.25 R against 1.625 R (+30 %), "
           "and against another realisation of 1.25 R.", "",
           "| noise | pairs | power (judged to differ) | false differ | median smallest detectable xi_ar change (R) | "
           "min KS p (test) |", "|---|---|---|---|---|---|"]
    if not res["demo_size"]:
        md.append("| not re-run with this error model (the machine's CPU went to the 200 null pairs per condition); "
                  "the run before it (git history of this file: 60 pairs per noise) judged 100 % and 98 % of the "
                  "+30 % pairs to differ | | | | | |")
    for label, r in res["demo_size"].items():
        ks = [(v[0], q) for q, v in r["ks"].items() if v[0] is not None]
        kmin = min(ks, default=(np.nan, "-"))
        md.append(f"| {label} | {r['pairs']} | {r['power']:.0%} | {r['false_differ']:.0%} | "
                  f"{r['xi_ar_mdd_median']:.3g} | {kmin[0]:.2g} ({kmin[1]}) |")
    md += ["", "Divergence of the divergence-free fields: the noise estimate (the divergence of every frame's share "
           "of A, summed with its own time correlation) against the measured rms.", "",
           "| condition | noise / rms, median [5 %, 95 %] | within 20 % | 'not zero' at 5 % | KS p of the test |",
           "|---|---|---|---|---|"]
    for cond, r in res["conditions"].items():
        d = r["divergence"]
        md.append(f"| {cond} | {d['noise_over_rms_median']:.3f} [{d['noise_over_rms_p05_p95'][0]:.3f}, "
                  f"{d['noise_over_rms_p05_p95'][1]:.3f}] | {d['within_20pct']:.0%} | {d['zero_rejected']:.1%} | "
                  f"{d['zero_p_ks'] if d['zero_p_ks'] is not None else float('nan'):.2g} |")
    if any((r["divergence"]["zero_p_ks"] or 1.0) < 0.01 for r in res["conditions"].values()):
        md += ["", "Where the divergence test's p-values are not uniform (KS p < 0.01): " + DIVERGENCE_NOTE]
    stem = "stats_calibration_quick" if quick else "stats_calibration"
    md += ["", f"p-value histograms: `{stem}_pvalues.png`. Run time {res.get('cpu_seconds', np.nan) / 60:.1f} CPU-min, "
           f"{res['seconds'] / 60:.1f} min of wall time summed over the parts run side by side, load average at the start "
           f"{', '.join(f'{v:.1f}' for v in res['loadavg_before'])} (a shared, loaded machine).", "",
           f"Re-run: `nice -n 10 python benchmarks/stats_calibration.py{' --quick' if quick else ''}` (or in parts: "
           "`--only JOB [--range LO HI] ... --part-out FILE`, then `--merge FILE ...`; this table: two parts side "
           "by side, each job in turn, `OPENBLAS_NUM_THREADS=1 nice -n 10 python benchmarks/stats_calibration.py "
           "-n 400 --const 40 --null-pairs 200 --pairs 50 --only J --part-out F` for J = 2, 0 and J = 3, 1, 4; one "
           "BLAS thread: on the loaded machine OpenBLAS's threads made a 40 x 40 eigh take 0.13 s)."]
    return md


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="30 realisations and 15 null pairs per condition, "
                                                         "15 demo-size pairs")
    ap.add_argument("-n", type=int, default=None, help="realisations per condition for the coverage (default 200)")
    ap.add_argument("--const", type=int, default=None,
                    help="realisations of the constant-b field (coverage of a_theta, b_theta; default -n)")
    ap.add_argument("--null-pairs", type=int, default=None,
                    help="pairs of realisations of one truth per condition (default 200: the KS test of "
                         "uniform p-values needs them to see a departure)")
    ap.add_argument("--pairs", type=int, default=None, help="demo-size pairs per noise (default 100, quick 15)")
    ap.add_argument("--only", nargs="+", type=int, metavar="JOB",
                    help=f"run only these jobs (0-{len(CONDITIONS) + len(DEMO_NOISE) - 1}: the conditions, then the "
                         "demo-size noises) and write their partial JSON to --part-out")
    ap.add_argument("--range", nargs=2, type=int, metavar=("LO", "HI"),
                    help="with --only: realisations LO..HI-1 of the conditions (LO even), to split one condition")
    ap.add_argument("--part-out", help="partial results file of --only")
    ap.add_argument("--merge", nargs="+", metavar="PART", help="merge partial JSONs into the results tables")
    args = ap.parse_args(argv)
    from _common import read_json, write_json

    jobs = list(CONDITIONS) + list(DEMO_NOISE)
    if args.merge:
        parts = [read_json(p) for p in args.merge]
        res = {"n": parts[0]["n"], "n_const": parts[0].get("n_const", parts[0]["n"]), "pairs": parts[0]["pairs"],
               "demo_pairs": parts[0]["demo_pairs"], "raw": {},
               "demo_size": {}, "pvalues": {}, "seconds": sum(p["seconds"] for p in parts),
               "cpu_seconds": sum(p["cpu_seconds"] for p in parts), "loadavg_before": parts[0]["loadavg_before"]}
        for p in parts:
            for c, raw in p["raw"].items():
                res["raw"][c] = merge_raw(res["raw"][c], raw) if c in res["raw"] else raw
            res["demo_size"].update(p["demo_size"])
            res["pvalues"].update(p["pvalues"])
        res["demo_size"] = {c: res["demo_size"][c] for c in DEMO_NOISE if c in res["demo_size"]}
    else:
        n = args.n or (30 if args.quick else 200)
        npairs = args.null_pairs or (15 if args.quick else 200)
        ndemo = args.pairs or (15 if args.quick else 100)
        load0 = os.getloadavg()
        t0, c0 = time.perf_counter(), time.process_time()

        def log(msg):
            print(f"[{time.perf_counter() - t0:7.1f} s] {msg}", flush=True)

        res = run_jobs([jobs[j] for j in args.only] if args.only else jobs, n, npairs, ndemo, n_const=args.const,
                       rng=tuple(args.range) if args.range else (0, None), log=log)
        res["seconds"], res["cpu_seconds"] = time.perf_counter() - t0, time.process_time() - c0
        res["loadavg_before"], res["loadavg_after"] = load0, os.getloadavg()
        if args.only:
            tag = "_".join(map(str, args.only)) + (f"_{args.range[0]}_{args.range[1]}" if args.range else "")
            write_json(args.part_out or RESULTS / f"_part_{tag}.json", res, default=float)
            return
    finish(res)
    raw = res.pop("raw")  # the p-values stay (pvalues); the per-realisation rows are summarised
    res["raw_sizes"] = {c: len(r["div"]) for c, r in raw.items()}
    stem = "stats_calibration_quick" if args.quick else "stats_calibration"
    _hist_png(RESULTS / f"{stem}_pvalues.png", res["pvalues"])
    print(write_results(stem, tables(res, quick=args.quick), res, indent=1, default=float, machine=machine_info()))


if __name__ == "__main__":
    main()
