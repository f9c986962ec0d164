"""PIV stress: large displacements, low seeding, saturation, heavy noise, a texture that changes.

Run: ``python benchmarks/piv_stress.py [--size 512]``. Default PIVSettings, one core. Each series
varies one difficulty; the table gives RMS error over all reported vectors (ok + replaced), over the
ok ones only, the outlier fraction (|error| > 0.5 px) and the share of vectors validation rejected.
Any exception is recorded in the table (the point is that there is none). Writes
``benchmarks/results/piv_stress.md`` and ``piv_stress.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import traceback

import numpy as np
from _common import load_text, machine_info, pin_to_core, write_results
from piv_accuracy import error_stats, nodes


def series():
    from synthetic_data.flows import Uniform

    def diag(d):
        return Uniform(dcol=d * 0.8, drow=d * 0.6)

    out = []
    for d in (1, 2, 4, 8, 12, 16):
        out.append(("displacement |d| px (particles)", d, "particles", diag(d), {}))
    for d in (1, 4, 8, 12, 16):
        out.append(("displacement |d| px (disks)", d, "disks", diag(d), {}))
    for ppp in (0.05, 0.02, 0.01, 0.005, 0.002):
        out.append(("seeding ppp", ppp, "particles", diag(2.5), {"density": ppp}))
    for gain in (1, 2, 4, 8):
        out.append(("saturation gain (8 bit)", gain, "particles", diag(2.5),
                    {"peak_range": (0.5 * gain, 1.0 * gain), "bit_depth": 8}))
    for sd in (0.0, 0.05, 0.1, 0.2, 0.4):
        out.append(("noise std (fraction of full scale)", sd, "particles", diag(2.5), {"noise": sd}))
    for dfo in (0.0, 0.02, 0.05, 0.1, 0.2, 0.5, 1.0):
        out.append(("fringe change a->b (orders)", dfo, "disks", diag(2.5), {"fringe_order": (0.5, 0.5 + dfo)}))
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=512)
    ap.add_argument("--settings", default="{}", help='PIVSettings overrides as JSON, e.g. \'{"min_peak_height": 0.5}\'')
    ap.add_argument("--out", default="piv_stress", help="results file stem under benchmarks/results")
    args = ap.parse_args(argv)
    pin_to_core()
    from compare.field import Flag
    from piv.pair import correlate_pair
    from piv.settings import PIVSettings
    from synthetic_data.pairs import disk_image_pair, particle_image_pair

    shape = (args.size, args.size)
    cols, rows = nodes(shape)
    overrides = json.loads(args.settings)
    s = PIVSettings(**overrides)
    out = {"shape": shape, "settings": s.to_dict(), "load_before": os.getloadavg(), "rows": []}
    for name, value, kind, flow, kw in series():
        rec = {"series": name, "value": value, "kind": kind}
        try:
            gen = particle_image_pair if kind == "particles" else disk_image_pair
            a, b = gen(flow, shape, seed=400, **kw)
            res = correlate_pair(a, b, cols=cols, rows=rows, settings=s)
            ok = res.flag == Flag.OK
            rep = res.flag == Flag.REPLACED
            rec["all"] = error_stats(res.dcol, res.drow, flow, cols, rows, ok | rep)
            rec["ok"] = error_stats(res.dcol, res.drow, flow, cols, rows, ok)
            rec["rejected_pct"] = float(100 * np.mean(~ok))
            rec["dropped_pct"] = float(100 * np.mean(res.flag == Flag.OUTSIDE))
            # failures validation let through: reported (ok/replaced) vectors off by > 0.5 px, per node
            tc, tr = flow.displacement(cols, rows)
            err = np.hypot(res.dcol - tc, res.drow - tr)
            rec["unflagged_failures_pct"] = float(100 * np.mean((ok | rep) & (err > 0.5)))
            rec["median_peak_height"] = float(np.nanmedian(res.peak_height))
            rec["incoherence_px"] = float(res.incoherence)
            rec["error"] = None
        except Exception as exc:  # recorded, never hidden: a crash is a finding
            rec["error"] = f"{type(exc).__name__}: {exc}"
            rec["traceback"] = traceback.format_exc()
        out["rows"].append(rec)
        if rec["error"]:
            print(f"{name:38s} {value!s:6s} ERROR {rec['error']}", flush=True)
        else:
            print(f"{name:38s} {value!s:6s} rms {rec['all']['rms_px']:.4f} ok-only {rec['ok']['rms_px']:.4f} "
                  f"out {rec['all']['outliers_pct']:.2f}% rejected {rec['rejected_pct']:.1f}%", flush=True)
    out["load_after"] = os.getloadavg()
    cmd = f"python benchmarks/piv_stress.py --size {args.size}" + (f" --settings '{args.settings}'" if overrides else "")
    lines = [
        "# PIV stress",
        "",
        f"`{cmd}`: {shape[0]}x{shape[1]} px, PIVSettings {overrides or 'defaults'} "
        "(64-32-16, 50 % overlap), nodes every 8 px; flow = uniform along (0.8, 0.6) with |d| = 2.5 px unless "
        "the series varies it. 'rejected' = vectors that failed validation (replaced or dropped); 'dropped' = "
        "flagged OUTSIDE (NaN); 'outliers %' = share of the reported (ok + replaced) vectors off by > 0.5 px; "
        "'unflagged failures %' = reported vectors off by > 0.5 px per node (what validation let through); "
        "'peak h' = median energy-normalised peak height; 'incoherence' = the median over the pair's vectors "
        "of their distance from their neighbours' median (PairResult.incoherence): above max_incoherence (0.2 px) the whole pair is flagged OUTSIDE.",
        f"Load average before/after: {load_text(out['load_before'])} / {load_text(out['load_after'])}.",
        "",
        "| series | value | images | RMS all px | RMS ok-only px | outliers % | rejected % | dropped % | "
        "unflagged failures % | peak h | incoherence px | max error px | error |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in out["rows"]:
        if r["error"]:
            lines.append(f"| {r['series']} | {r['value']} | {r['kind']} | | | | | | | | | | {r['error']} |")
        else:
            lines.append(f"| {r['series']} | {r['value']} | {r['kind']} | {r['all']['rms_px']:.4f} | "
                         f"{r['ok']['rms_px']:.4f} | {r['all']['outliers_pct']:.2f} | {r['rejected_pct']:.1f} | "
                         f"{r['dropped_pct']:.1f} | {r['unflagged_failures_pct']:.2f} | {r['median_peak_height']:.2f} | "
                         f"{r.get('incoherence_px', float('nan')):.3f} | "
                         f"{r['all']['max_px']:.2f} | none |")
    write_results(args.out, lines, out, machine=machine_info())
    return out


if __name__ == "__main__":
    main()
