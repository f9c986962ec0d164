"""Tolerances of the comparison layer on analytic fields (steady state -> kinematics -> decomposition).

Run: ``python benchmarks/compare_analytic.py``.  Writes ``benchmarks/results/compare_analytic.md``
(the tolerance table) and ``compare_analytic.json`` (raw numbers).  Fields (synthetic_data/analytic_fields.py):
no motion, rigid co-motion, potential flow past the cylinder, and divergence-free stream-function
fields with exponentially decaying ``1 - a_r`` (b_r(r) decaying, or b constant = 1.3), written as
FlowFields of a decelerating intruder (40 frames at 2 kHz, v 4 -> 2.7 m/s), with white noise (in
units of v, per component and frame) and random holes (fraction of nodes flagged outside per frame).
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np
from _common import fmt_value, machine_info, write_results

from compare.decompose import decompose
from compare.kinematics import kinematics
from compare.steady import steady_state
from synthetic_data import analytic_fields as af

R = af.R_DEFAULT
PARAMS = ("a_r", "b_r", "a_theta", "b_theta")


def fields():
    sf = af.StreamField(R, xi_a=0.5, xi_b=1.85, beta=0.3)
    sfc = af.StreamField(R, xi_a=0.7, xi_b=None, beta=0.3)
    ones = lambda q: {k: np.ones_like(q) for k in PARAMS}  # noqa: E731
    return {
        "no motion": (af.no_motion, ones, None, None, None),
        "rigid co-motion": (af.co_motion, lambda q: {"a_r": 0 * q, "a_theta": 0 * q}, None, None, None),
        "potential flow": (af.potential, af.potential_params, None, None, af.potential_shear),
        "stream, b_r(r) decaying": (sf, sf.params, 0.5, 1.85, None),
        "stream, b = 1.3": (sfc, sfc.params, 0.7, None, None),
    }


CONDITIONS = [  # (label, R/dx, noise, holes)
    ("clean, R/dx=10", 10, 0.0, 0.0),
    ("noise 0.02", 10, 0.02, 0.0),
    ("noise 0.05 + 10% holes", 10, 0.05, 0.1),
    ("noise 0.10 + 20% holes", 10, 0.10, 0.2),
    ("clean, R/dx=6", 6, 0.0, 0.0),
    ("noise 0.05 + 10% holes, R/dx=6", 6, 0.05, 0.1),
    ("clean, R/dx=15", 15, 0.0, 0.0),
]


def run_one(A, truth, xi_a, xi_b, shear_fn, rdx, noise, holes, seed=0):
    t0 = time.perf_counter()
    ds = af.make_field(A, dx=R / rdx, noise=noise, holes=holes, seed=seed)
    t1 = time.perf_counter()
    st = steady_state(ds)
    kin = kinematics(st)
    dec = decompose(st)
    t2 = time.perf_counter()
    q = dec.r_over_R.values
    tr = truth(q)
    row = {"analysis_s": t2 - t1, "build_s": t1 - t0}
    for p in PARAMS:
        if p in tr:
            d = np.abs(dec[p].values - tr[p])
            far = q >= 1.15
            row[p + "_max_err"] = float(np.nanmax(d[far])) if np.isfinite(d[far]).any() else None
            row[p + "_err_1.1R"] = float(d[0]) if np.isfinite(d[0]) else None
            row[p + "_nan"] = int(np.isnan(dec[p].values).sum())
            e = dec[p + "_err"].values
            ok = np.isfinite(d) & np.isfinite(e)
            row[p + "_within_2se"] = float(np.mean(d[ok] <= 2 * e[ok] + 1e-3)) if ok.any() else None
        else:
            row[p + "_nan"] = int(np.isnan(dec[p].values).sum())
    for key, truth_xi in (("xi_ar_over_R", xi_a), ("xi_br_over_R", xi_b)):
        got = dec.attrs[key]
        row[key] = float(got) if np.isfinite(got) else None
        row[key + "_rel_err"] = float(abs(got / truth_xi - 1)) if truth_xi and np.isfinite(got) else None
    row["div_rms_over_shear_rms"] = kin.attrs["divergence_rms_over_shear_rms"]
    row["div_zero_within_noise"] = kin.attrs["divergence_zero_within_noise"]
    if shear_fn is not None:
        X, Z = np.meshgrid(kin.x_rel.values, kin.z_rel.values)
        sel = (np.hypot(X, Z) >= 1.3 * R) & (Z >= 0) & np.isfinite(kin.shear_rate.values)
        tru = shear_fn(X, Z, R)
        err = np.abs(kin.shear_rate.values[sel] - tru[sel]) / tru[sel].max()
        row["shear_rel_err_rms"] = float(np.sqrt(np.mean(err**2)))
        row["shear_rel_err_max"] = float(err.max())
    return row


def _f(v, fmt="{:.2g}"):
    return fmt_value(v, fmt)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=10, help="seeds for the confidence-interval coverage study")
    args = ap.parse_args(argv)
    load0 = os.getloadavg()
    # numba JIT of the kernels (first call), separately from the timed runs
    t0 = time.perf_counter()
    run_one(af.potential, af.potential_params, None, None, None, 6, 0.0, 0.0)
    jit_s = time.perf_counter() - t0
    rows = []
    for fname, (A, truth, xa, xb, shear) in fields().items():
        for cname, rdx, noise, holes in CONDITIONS:
            r = run_one(A, truth, xa, xb, shear, rdx, noise, holes)
            r.update(field=fname, condition=cname)
            rows.append(r)
    # coverage of the 95 % decay-length intervals over seeds (noise 0.05 + 10 % holes)
    sf = af.StreamField(R, xi_a=0.5, xi_b=1.85, beta=0.3)
    cov = {"xi_ar": 0, "xi_br": 0}
    xis = {"xi_ar": [], "xi_br": []}
    for seed in range(args.seeds):
        st = steady_state(af.make_field(sf, noise=0.05, holes=0.1, seed=100 + seed))
        dec = decompose(st)
        for key, truth in (("xi_ar", 0.5), ("xi_br", 1.85)):
            lo, hi = dec.attrs[key + "_ci_low"], dec.attrs[key + "_ci_high"]
            cov[key] += int(lo <= truth <= hi)
            xis[key].append(float(dec.attrs[key + "_over_R"]))
    load1 = os.getloadavg()
    res = {"rows": rows, "jit_first_call_s": jit_s, "coverage": cov, "coverage_seeds": args.seeds,
           "xi_over_seeds": xis, "loadavg_before": load0, "loadavg_after": load1}

    md = ["# Comparison layer on analytic fields: tolerances reached", "",
          f"R = {R * 100:.0f} cm, box ±3R x [-1.5R, 4R], fits at r/R = 1.1 ... 3.0 (step 0.1), 40 frames, "
          "v(t) = 4 exp(-t / 50 ms) m/s. Errors are max |fit - truth| over r >= 1.2R (the value at 1.1R, "
          "next to the intruder, in the JSON). 'NaN' counts radii where a parameter is (honestly) not "
          "determined. 'in 2 SE': fraction of radii where the truth lies within two standard errors (+1e-3).", "",
          "| field | condition | a_r | b_r | a_theta | b_theta | NaN (a_r,b_r,a_t,b_t) | in 2 SE (a_r, b_r) | "
          "xi_ar/R (err) | xi_br/R (err) | rms div / rms shear | div = 0 within noise | shear err rms / max | s |",
          "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        nan = ",".join(str(r.get(p + "_nan", "-")) for p in PARAMS)
        in2 = ", ".join(_f(r.get(p + "_within_2se"), "{:.2f}") for p in ("a_r", "b_r"))
        xa = f"{_f(r['xi_ar_over_R'], '{:.3f}')} ({_f(r['xi_ar_over_R_rel_err'], '{:.1%}')})"
        xb = f"{_f(r['xi_br_over_R'], '{:.3f}')} ({_f(r['xi_br_over_R_rel_err'], '{:.1%}')})"
        sh = (f"{_f(r.get('shear_rel_err_rms'), '{:.3f}')} / {_f(r.get('shear_rel_err_max'), '{:.3f}')}"
              if "shear_rel_err_rms" in r else "-")
        w = {1.0: "yes", 0.0: "no"}.get(r["div_zero_within_noise"], "n/a")
        md.append(f"| {r['field']} | {r['condition']} | " + " | ".join(_f(r.get(p + '_max_err'), '{:.1e}') for p in PARAMS)
                  + f" | {nan} | {in2} | {xa} | {xb} | {_f(r['div_rms_over_shear_rms'], '{:.3f}')} | {w} | {sh} | "
                  f"{r['analysis_s']:.2f} |")
    md += ["", f"Decay-length 95 % intervals, stream field (xi_ar = 0.5R, xi_br = 1.85R), noise 0.05 + 10 % holes, "
           f"{args.seeds} seeds: xi_ar covered {cov['xi_ar']}/{args.seeds} "
           f"(mean {np.mean(xis['xi_ar']):.3f}, sd {np.std(xis['xi_ar']):.3f}), xi_br covered {cov['xi_br']}/{args.seeds} "
           f"(mean {np.mean(xis['xi_br']):.3f}, sd {np.std(xis['xi_br']):.3f}).", "",
           "Notes: clean fields are limited by bilinear resampling into the moving box and the second-order "
           "differences (dx = R/10 by default); 'div = 0 within noise' is 'no' for clean fields because their "
           "residual divergence is discretisation error, not noise (noise estimate ~ 0). Rigid co-motion has "
           "a_r = a_theta = 0, so b_r and b_theta are not identifiable and are reported as NaN by design. "
           "For potential flow 1 - a_r = R^2/r^2 is not exponential: its xi_ar is a fit, not a truth.", "",
           f"Numba JIT / first analysis: {jit_s:.2f} s (not in the per-analysis times). Load average before / after: "
           f"{', '.join(f'{v:.2f}' for v in load0)} / {', '.join(f'{v:.2f}' for v in load1)}.", "",
           "Re-run: `python benchmarks/compare_analytic.py`."]
    print(write_results("compare_analytic", md, res, indent=2, default=float, machine=machine_info()))


if __name__ == "__main__":
    main()
