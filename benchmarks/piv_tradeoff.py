"""Run time against error: window sequences, overlaps, iterations, sub-pixel estimators, interpolation.

Run: ``python benchmarks/piv_tradeoff.py [--size 1024] [--repeats 2]``. One factor at a time
around the default PIVSettings, on a particle pair (uniform 2.37, -1.62 px) and a disk pair (shear
0.02 px/px); final nodes every ``windows[-1] (1 - overlap)`` px. Also times the FFT backends
(batched scipy.fft, batched numpy.fft, cv2.dft per window) on the window stacks of a 1024^2 pass.
Pinned to CPU 0, one thread. Writes ``benchmarks/results/piv_tradeoff.md``, ``piv_tradeoff.json``
and ``piv_tradeoff.png`` (ms per pair against RMS error).
"""

from __future__ import annotations

import argparse
import os
from dataclasses import replace

import numpy as np
from _common import RESULTS, load_text, machine_info, pin_to_core, time_calls, write_results
from piv_accuracy import error_stats, make_flow, make_pair, run_granflow


def variants():
    from piv.settings import PIVSettings

    base = PIVSettings()
    out = [("default", base)]
    for w in ((32, 16), (64, 32), (128, 64, 32), (64, 32, 16, 16), (48, 24, 12)):
        out.append((f"windows={w}", replace(base, windows=w, iterations=None)))
    for ov in (0.25, 0.75):
        out.append((f"overlap={ov}", replace(base, overlap=ov)))
    out.append(("first_overlap=0", replace(base, first_overlap=0.0)))
    out.append(("no peak-height tests", replace(base, min_peak_height=0.0, peak_height_drop=0.0)))
    for it in ((1, 1, 1), (1, 3, 1), (3, 3, 1), (2, 3, 2)):
        out.append((f"iterations={it}", replace(base, iterations=it)))
    out.append(("refine_threshold=0 (every window)", replace(base, refine_threshold=0.0)))
    out.append(("bin_first_pass=False", replace(base, bin_first_pass=False)))
    for db in ("all", "none"):
        out.append((f"debias={db}", replace(base, debias=db)))
    out.append(("median_threshold=2.5", replace(base, median_threshold=2.5)))
    for sp in ("parabolic", "centroid"):
        out.append((f"subpixel={sp}", replace(base, subpixel=sp)))
    for ip in ("bspline", "cubic", "linear"):
        out.append((f"interpolation={ip}", replace(base, interpolation=ip)))
    for ip in ("linear", "bspline"):
        out.append((f"predictor_interpolation={ip}", replace(base, predictor_interpolation=ip)))
    out.append(("fast: bspline/linear", replace(base, interpolation="bspline", predictor_interpolation="linear")))
    out.append(("predictor_mask_fraction=0.05", replace(base, predictor_mask_fraction=0.05)))
    out.append(("predictor_field=bicubic", replace(base, predictor_field="bicubic")))
    out.append(("predictor_filter=False", replace(base, predictor_filter=False)))
    out.append(("replacement=mean", replace(base, replacement="mean")))
    out.append(("windows=(64, 32), replacement=mean", replace(base, windows=(64, 32), iterations=None,
                                                             replacement="mean")))
    out.append(("deform=False", replace(base, deform=False)))
    out.append(("smooth=True", replace(base, smooth=True)))
    return out


def lattice(shape, window, step):
    nr, nc = shape
    r = (window - 1) / 2.0 + step * np.arange(int((nr - window) // step) + 1)
    c = (window - 1) / 2.0 + step * np.arange(int((nc - window) // step) + 1)
    rows, cols = np.meshgrid(r, c, indexing="ij")
    return cols, rows


def fft_backends(shape, repeats):
    from piv.pair import correlate_windows

    rows = []
    for w in (64, 32, 16):
        step = w // 2
        n = ((shape[0] - w) // step + 1) * ((shape[1] - w) // step + 1)
        rng = np.random.default_rng(w)
        wa = rng.standard_normal((n, w, w)).astype(np.float32)
        wb = np.roll(wa, (1, 2), axis=(1, 2))
        row = {"window": w, "n_windows": n}
        for fft in ("scipy", "numpy", "cv2"):
            correlate_windows(wa[:64], wb[:64], fft=fft)
            row[fft] = time_calls(lambda: correlate_windows(wa, wb, fft=fft), repeats, warm=False).median  # noqa: B023
        rows.append(row)
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=1024)
    ap.add_argument("--repeats", type=int, default=2)
    args = ap.parse_args(argv)
    pin_to_core()
    from compare.field import Flag

    shape = (args.size, args.size)
    images = []
    for kind, case in (("particles", "uniform"), ("particles", "cylinder"), ("disks", "shear"), ("disks", "cylinder")):
        flow = make_flow(case, shape)
        a, b, mask = make_pair(kind, flow, shape, seed=300)
        images.append((f"{kind} {case}", flow, a, b, mask))
    out = {"shape": shape, "load_before": os.getloadavg(), "rows": []}
    for name, s in variants():
        step = max(1, int(round(s.windows[-1] * (1 - s.overlap))))
        cols, rows = lattice(shape, s.windows[-1], step)
        rec = {"variant": name, "settings": s.to_dict(), "node_step_px": step, "images": {}}
        for label, flow, a, b, mask in images:
            res, seconds, cpu_seconds = run_granflow(a, b, cols, rows, s, mask, repeats=args.repeats)
            use = (res.flag == Flag.OK) | (res.flag == Flag.REPLACED)
            st = error_stats(res.dcol, res.drow, flow, cols, rows, use)
            st.update(seconds=seconds, cpu_seconds=cpu_seconds, n_correlated=res.n_correlated,
                      n_nodes=int(cols.size), replaced_pct=float(100 * np.mean(res.flag == Flag.REPLACED)),
                      reported_pct=float(100 * use.sum() / max(1, np.sum(res.flag != Flag.MASKED))))
            rec["images"][label] = st
            print(f"{name:34s} {label:16s} rms {st['rms_px']:.4f} px  {st['seconds'] * 1e3:6.0f} ms "
                  f"(cpu {st['cpu_seconds'] * 1e3:.0f})", flush=True)
        out["rows"].append(rec)
    out["fft_backends"] = fft_backends(shape, args.repeats)
    out["load_after"] = os.getloadavg()
    labels = [lab for lab, *_ in images]
    lines = [
        "# PIV run time against error",
        "",
        f"`python benchmarks/piv_tradeoff.py --size {args.size} --repeats {args.repeats}`: {shape[0]}x{shape[1]} px, "
        "one core; one factor varied at a time from the default PIVSettings (windows 64-32-16, overlap 0.5, "
        "iterations 1-1-1, gauss3 with the predictor passes debiased, median test 2.0, final-pass quintic B-spline, "
        "predictor cubic B-spline, mask_fraction 0.05 final / 0.5 predictor passes, predictor filtered, max_incoherence 0.2 px). "
        "Final nodes every "
        "windows[-1] (1 - overlap) px.",
        f"Load average before/after: {load_text(out['load_before'])} / "
        f"{load_text(out['load_after'])} (shared machine: compare times within this table; "
        "CPU time beside wall time).",
        "",
        "RMS over the vectors each variant reports (ok + replaced); beside it, their share of the unmasked "
        "nodes: a variant that reports more nodes next to the intruder, where the error is largest, can show a "
        "larger RMS while being more accurate node for node.",
        "",
        "| variant | nodes | " + " | ".join(f"{label} RMS px (reported) | {label} ms (CPU ms)" for label in labels)
        + " | windows correlated |",
        "|---|---|" + "---|---|" * len(labels) + "---|",
    ]
    for rec in out["rows"]:
        cells = []
        for label in labels:
            st = rec["images"][label]
            cells.append(f"{st['rms_px']:.4f} ({st.get('reported_pct', float('nan')):.1f} %) | "
                         f"{st['seconds'] * 1e3:.0f} ({st['cpu_seconds'] * 1e3:.0f})")
        n = rec["images"][labels[0]]
        lines.append(f"| {rec['variant']} | {n['n_nodes']} | " + " | ".join(cells) + f" | {n['n_correlated']} |")
    lines += ["", "## FFT backends (correlation of one pass's window stack, 50 % overlap, one core)", "",
              "| window px | windows | scipy.fft batched ms | numpy.fft batched ms | cv2.dft per window ms |",
              "|---|---|---|---|---|"]
    for r in out["fft_backends"]:
        lines.append(f"| {r['window']} | {r['n_windows']} | {r['scipy'] * 1e3:.1f} | {r['numpy'] * 1e3:.1f} | "
                     f"{r['cv2'] * 1e3:.1f} |")
    lines += ["", "![ms per pair against RMS error](piv_tradeoff.png)"]
    write_results("piv_tradeoff", lines, out, machine=machine_info())
    plot(out, labels)
    return out


def plot(out, labels):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    ncol = min(2, len(labels))
    nrow = -(-len(labels) // ncol)
    fig = Figure(figsize=(5.5 * ncol, 4.5 * nrow))
    FigureCanvasAgg(fig)  # its own canvas: the caller's backend is left alone
    for k, label in enumerate(labels):
        ax = fig.add_subplot(nrow, ncol, k + 1)
        for rec in out["rows"]:
            st = rec["images"][label]
            ax.plot(st["seconds"] * 1e3, st["rms_px"], "o", ms=4)
            ax.annotate(rec["variant"], (st["seconds"] * 1e3, st["rms_px"]), fontsize=5)
        ax.set_xlabel("ms per pair (one core)")
        ax.set_ylabel("RMS error (px)")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_title(label)
    fig.tight_layout()
    fig.savefig(RESULTS / "piv_tradeoff.png", dpi=150)


if __name__ == "__main__":
    main()
