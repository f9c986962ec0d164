"""granflow PIV side by side with OpenPIV 0.26.1 windef: same images, same windows, one process.

Run: ``python benchmarks/piv_vs_openpiv.py [--size 1024] [--repeats 3] [--seeds 3] [--rounds 2]
[--noise 0.01] [--bit-depth 8,12]``. The frames are realistic (piv_accuracy.make_pair): photon and
read noise of ``--noise`` of full scale, integer counts of each ``--bit-depth``, written to image
files and read back by piv.frames; OpenPIV gets the same counts as float32 (its deformation
resamples in the input dtype, which would round a uint8 frame). Creates
``benchmarks/_venv_openpiv`` (``pip install "openpiv[rust]==0.26.1"``) on first use, pins every
process to CPU 0 with one thread, and runs OpenPIV's ``windef.simple_multipass`` with windows
64->32->16, overlap 32/16/8 px (50 %), ``num_iterations=3``, pure NumPy (``HAS_RUST=False``,
``backend="scipy"``) and Rust (``backend="rust"``); granflow with the same final windows
(centres 7.5 + 8k px, OpenPIV's 8 + 8k on its pixel-edge convention). Times are the fastest of
``--repeats`` warm calls in each of ``--rounds`` rounds over all the cases, for every tool (the
VM's other tenants only ever add time: one slow stretch moved a median by 35 %, another covered a
whole case), with CPU time beside wall time; the FFT-only floor is the
batched rfft2 / product / irfft2 of the very windows granflow correlates. The RMS ratio is also
given per image pair over ``--seeds`` pairs (untimed after the first).
Writes ``benchmarks/results/piv_vs_openpiv.md`` and ``piv_vs_openpiv.json``.
"""

from __future__ import annotations

import argparse
import contextlib
import itertools
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
from _common import (
    BENCH,
    RESULTS,
    fresh_numba_process,
    load_text,
    machine_info,
    pin_to_core,
    run_pinned,
    time_calls,
    write_json,
    write_results,
)
from piv_accuracy import (
    CASES,
    KINDS,
    NOISE,
    FixedTruth,
    clear_of_mask,
    disk_window_truth,
    error_stats,
    make_flow,
    make_pair,
    nodes,
    run_granflow,
)

VENV = BENCH / "_venv_openpiv"
OPENPIV_SPEC = "openpiv[rust]==0.26.1"

_DRIVER = r"""
import json, sys, time, numpy as np
from openpiv import pyprocess, validation, windef
from openpiv.settings import PIVSettings
folder, backend, repeats = sys.argv[1], sys.argv[2], int(sys.argv[3])
if backend == "pure":
    pyprocess.HAS_RUST = validation.HAS_RUST = False
a = np.load(folder + "/a.npy").astype(np.float32); b = np.load(folder + "/b.npy").astype(np.float32)
try:
    mask = np.load(folder + "/mask.npy")
except FileNotFoundError:
    mask = None
s = PIVSettings(windowsizes=(64, 32, 16), overlap=(32, 16, 8), num_iterations=3,
                backend="scipy" if backend == "pure" else "rust", static_mask=mask,
                show_plot=False, save_plot=False)
out = windef.simple_multipass(a, b, s)
ts, cpu = [], []
for _ in range(repeats):
    t, c = time.perf_counter(), time.process_time()
    out = windef.simple_multipass(a, b, s)
    ts.append(time.perf_counter() - t); cpu.append(time.process_time() - c)
x, y, u, v, flags = out
np.savez(folder + "/out_" + backend + ".npz", u=np.asarray(u), v=np.asarray(v), flags=np.asarray(flags))
print(json.dumps({"seconds": float(np.min(ts)), "cpu_seconds": float(np.min(cpu)), "shape": list(np.shape(u))}))
"""


def ensure_venv():
    py = VENV / "bin" / "python"
    if not py.exists():
        subprocess.run([sys.executable, "-m", "venv", str(VENV)], check=True)
    ok = subprocess.run([str(py), "-c", "import openpiv, openpiv_rust"], capture_output=True)
    if ok.returncode:
        subprocess.run([str(py), "-m", "pip", "install", "-q", OPENPIV_SPEC], check=True)
    ver = subprocess.run([str(py), "-c", "import importlib.metadata as m; print(m.version('openpiv'))"],
                         capture_output=True, text=True, check=True).stdout.strip()
    return py, ver


@contextlib.contextmanager
def pair_folder(a, b, mask):
    """A temporary folder holding a.npy, b.npy (and mask.npy) for the OpenPIV driver."""
    with tempfile.TemporaryDirectory() as folder:
        np.save(Path(folder) / "a.npy", a)
        np.save(Path(folder) / "b.npy", b)
        if mask is not None:
            np.save(Path(folder) / "mask.npy", mask)
        yield folder


def run_openpiv(py, folder, backend, repeats):
    p = run_pinned([py, "-c", _DRIVER, folder, backend, repeats], 0, capture_output=True, text=True)
    if p.returncode:
        raise RuntimeError(f"OpenPIV ({backend}) failed:\n{p.stderr[-3000:]}")
    info = json.loads(p.stdout.strip().splitlines()[-1])
    out = np.load(Path(folder) / f"out_{backend}.npz")
    # OpenPIV returns y up (rows reversed in y only) and v = -drow; u, v rows are the image rows top-down
    return info, np.asarray(out["u"], float), -np.asarray(out["v"], float), np.asarray(out["flags"])


def fft_floor(res, repeats):
    """Time of only the batched FFT correlations granflow performed for a pair (``res``, its
    PairResult): the same windows, size by size (``PairResult.correlated``: masked ones skipped,
    the binned first pass at half size, refinement iterations included)."""
    from piv.pair.fft import _batch_size, correlate_windows

    stacks = []
    for k, (w, n) in enumerate(res.correlated):
        rng = np.random.default_rng(k)
        wa = rng.standard_normal((n, w, w)).astype(np.float32)
        stacks.append((wa, wa.copy()))
    def run():  # in granflow's batches (correlate_pair's, the fastest way through pocketfft)
        for wa, wb in stacks:
            m = _batch_size(wa.shape[1])
            for s in range(0, wa.shape[0], m):
                correlate_windows(wa[s:s + m], wb[s:s + m])

    t = time_calls(run, repeats)
    return t.fastest, t.cpu_fastest, sum(s[0].shape[0] for s in stacks)


_COLD = r"""
import time, numpy as np
t0 = time.perf_counter()
from piv.pair import correlate_pair
from piv.settings import PIVSettings
from piv_accuracy import make_flow, make_pair, nodes
a, b, m = make_pair("particles", make_flow("uniform", (256, 256)), (256, 256), seed=1)
cols, rows = nodes((256, 256))
t1 = time.perf_counter()
correlate_pair(a, b, cols=cols, rows=rows, settings=PIVSettings(), mask=m)
t2 = time.perf_counter()
correlate_pair(a, b, cols=cols, rows=rows, settings=PIVSettings(), mask=m)
t3 = time.perf_counter()
print(t1 - t0, t2 - t1, t3 - t2)
"""


def jit_times():
    """(first call s, second call s) on a 256^2 pair with an empty numba cache, then with a warm cache."""
    runs = fresh_numba_process(_COLD, runs=2, pin=0)  # this tree and benchmarks/ on PYTHONPATH
    return {label: {"first_call_s": first, "second_call_s": second}
            for label, (_, first, second) in zip(("cold_cache", "warm_cache"), runs, strict=True)}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=1024)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--rounds", type=int, default=2,
                    help="timing rounds over all the cases (each tool's fastest is kept)")
    ap.add_argument("--cases", default=",".join(CASES))
    ap.add_argument("--kinds", default=",".join(KINDS))
    ap.add_argument("--seeds", type=int, default=3,
                    help="image pairs per case for the RMS ratio (the first one is also timed)")
    ap.add_argument("--noise", type=float, default=NOISE,
                    help="sensor read noise, and shot noise at full scale (fraction of full scale)")
    ap.add_argument("--bit-depth", default="8,12", help="bit depths of the frames, comma-separated (8, 12, 16)")
    ap.add_argument("--table-only", action="store_true", help="rewrite the markdown table from the JSON")
    args = ap.parse_args(argv)
    if args.table_only:
        out = json.loads((RESULTS / "piv_vs_openpiv.json").read_text())
        write_table(out, args)
        return out
    pin_to_core()
    from compare.field import Flag
    from piv.settings import PIVSettings

    py, version = ensure_venv()
    shape = (args.size, args.size)
    cols, rows = nodes(shape)
    # one configuration: the common nodes are those granflow and OpenPIV both report (first_overlap=0,
    # once 15 % faster, lost its edge when the first pass went binned: piv_tradeoff.py has it)
    configs = {"granflow default": PIVSettings()}
    out = {"openpiv_version": version, "shape": shape, "load_before": os.getloadavg(), "jit": jit_times(),
           "noise": args.noise, "rows": []}
    for bits, kind, case in itertools.product([int(v) for v in args.bit_depth.split(",")], args.kinds.split(","),
                                              args.cases.split(",")):
        flow = make_flow(case, shape)
        sensor = {"noise": args.noise, "bit_depth": bits}
        a, b, mask = make_pair(kind, flow, shape, seed=200, **sensor)
        clear = clear_of_mask(flow, cols, rows)
        with pair_folder(a, b, mask) as folder:
            peers = {}
            for backend in ("pure", "rust"):
                info, dc, dr, flags = run_openpiv(py, folder, backend, args.repeats)
                if dc.shape != cols.shape:
                    raise RuntimeError(f"OpenPIV grid {dc.shape} differs from granflow's {cols.shape}")
                peers[backend] = (info, dc, dr, flags)
        gran = {}
        for name, s in configs.items():
            gran[name] = run_granflow(a, b, cols, rows, s, mask, repeats=args.repeats)
        floor, floor_cpu, nwin = fft_floor(gran["granflow default"][0], args.repeats)
        common = common_nodes([r for r, _, _ in gran.values()], [(dc, dr) for _, dc, dr, _ in peers.values()],
                              mask)
        row = {"kind": kind, "case": case, "bit_depth": bits, "fft_floor_s": floor, "fft_floor_cpu_s": floor_cpu,
               "fft_floor_windows": nwin, "tools": {}}
        unmasked = gran["granflow default"][0].flag != Flag.MASKED
        row["n_unmasked"] = int(unmasked.sum())
        row["n_common"] = int(common.sum())
        for backend, (info, dc, dr, flags) in peers.items():
            own = np.isfinite(dc) & np.isfinite(dr) & unmasked
            row["tools"][f"openpiv windef {backend}"] = {
                "seconds": info["seconds"], "cpu_seconds": info["cpu_seconds"],
                "reported_pct": float(100 * own.sum() / max(1, unmasked.sum())),
                "own": error_stats(dc, dr, flow, cols, rows, own),
                "all": error_stats(dc, dr, flow, cols, rows, common),
                "clear": error_stats(dc, dr, flow, cols, rows, common, clear),
                "n_invalid_flagged": int(np.sum(flags != 0))}
        for name, (res, t, c) in gran.items():
            own = (res.flag == Flag.OK) | (res.flag == Flag.REPLACED)
            row["tools"][name] = {
                "seconds": t, "cpu_seconds": c, "n_correlated": res.n_correlated,
                "reported_pct": float(100 * own.sum() / max(1, unmasked.sum())),
                "own": error_stats(res.dcol, res.drow, flow, cols, rows, own),
                "all": error_stats(res.dcol, res.drow, flow, cols, rows, common),
                "clear": error_stats(res.dcol, res.drow, flow, cols, rows, common, clear),
                "n_invalid_flagged": int(np.sum(res.flag != Flag.OK) - np.sum(res.flag == Flag.MASKED))}
        row["grain_bound"] = []
        if kind == "disks":
            row["grain_bound"].append(grain_bound(flow, shape, 200, cols, rows, common,
                                                  gran["granflow default"][0], *peers["pure"][1:3]))
        row["seed_ratios"] = seed_ratios(py, kind, case, flow, shape, cols, rows, configs, args.seeds, row, sensor)
        if hasattr(flow, "radius"):  # where round the cylinder the error is
            res = gran["granflow default"][0]
            row["bands"] = radial_bands(flow, cols, rows, common, res.dcol, res.drow,
                                        peers["pure"][1], peers["pure"][2])
        out["rows"].append(row)
        for name, r in row["tools"].items():
            print(f"{bits:2d} bit {kind:9s} {case:8s} {name:28s} rms {r['all']['rms_px']:.4f} clear {r['clear']['rms_px']:.4f} "
                  f"out {r['all']['outliers_pct']:.2f}%  {r['seconds'] * 1e3:.0f} ms (cpu {r['cpu_seconds'] * 1e3:.0f})",
                  flush=True)
        print(f"{'':19s}FFT-only floor {floor * 1e3:.0f} ms (cpu {floor_cpu * 1e3:.0f}, {nwin} windows)", flush=True)
    for _ in range(1, args.rounds):
        retime(py, out, configs, shape, cols, rows, args.repeats, args.noise)
    out["load_after"] = os.getloadavg()
    out["machine"] = machine_info()
    write_json(RESULTS / "piv_vs_openpiv.json", out)
    write_table(out, args)
    return out


def retime(py, out, configs, shape, cols, rows, repeats, noise):
    """One more timing round over every case, after all of them ran once, keeping each tool's
    fastest: a slow stretch of the VM lasts seconds to minutes and can cover one case's calls (its
    FFT floor rose by half in one run), so the rounds are minutes apart."""
    for row in out["rows"]:
        flow = make_flow(row["case"], shape)
        a, b, mask = make_pair(row["kind"], flow, shape, seed=200, noise=noise, bit_depth=row["bit_depth"])
        times = {}
        with pair_folder(a, b, mask) as folder:
            for backend in ("pure", "rust"):
                info = run_openpiv(py, folder, backend, repeats)[0]
                times[f"openpiv windef {backend}"] = (info["seconds"], info["cpu_seconds"])
        for name, s in configs.items():
            res, t, c = run_granflow(a, b, cols, rows, s, mask, repeats=repeats)
            times[name] = (t, c)
        for name, (t, c) in times.items():
            tool = row["tools"][name]
            tool["seconds"], tool["cpu_seconds"] = min(tool["seconds"], t), min(tool["cpu_seconds"], c)
        floor, floor_cpu, _ = fft_floor(res, repeats)
        row["fft_floor_s"], row["fft_floor_cpu_s"] = min(row["fft_floor_s"], floor), min(row["fft_floor_cpu_s"], floor_cpu)
        print(f"{row['kind']:9s} {row['case']:8s} retimed: " + ", ".join(f"{k} {v[1] * 1e3:.0f} ms" for k, v in times.items()),
              flush=True)


def common_nodes(results, openpiv, mask):
    """Nodes every granflow result reports (ok / replaced) and every OpenPIV (dc, dr) has finite;
    with a mask, OpenPIV's exact zeros are its masked vectors and are left out too."""
    from compare.field import Flag

    common = np.ones(results[0].flag.shape, bool)
    for res in results:
        common &= (res.flag == Flag.OK) | (res.flag == Flag.REPLACED)
    for dc, dr in openpiv:
        common &= np.isfinite(dc) & np.isfinite(dr) & ~((dc == 0) & (dr == 0) & (mask is not None))
    return common


def common_rms(gran, dc, dr, mask, flow, cols, rows):
    """RMS error of OpenPIV (dc, dr) and of each granflow result over the nodes all of them measured."""
    common = common_nodes(list(gran.values()), [(dc, dr)], mask)
    rms = {name: error_stats(res.dcol, res.drow, flow, cols, rows, common)["rms_px"] for name, res in gran.items()}
    return rms, error_stats(dc, dr, flow, cols, rows, common)["rms_px"]


BANDS = (1.0, 1.2, 1.3, 1.4, 1.6, 2.0, 3.0, np.inf)


def radial_bands(flow, cols, rows, common, dc, dr, odc, odr):
    """RMS error of granflow (dc, dr) and OpenPIV (odc, odr) on the common nodes by distance from the
    cylinder's axis (r/R bands), with each band's share of the tool's summed squared error."""
    tc, tr = flow.displacement(cols, rows)
    rr = np.hypot(cols - flow.center[0], rows - flow.center[1]) / flow.radius
    eg = np.hypot(dc - tc, dr - tr) ** 2
    eo = np.hypot(odc - tc, odr - tr) ** 2
    out = []
    for lo, hi in zip(BANDS, BANDS[1:]):
        s = common & (rr >= lo) & (rr < hi)
        if s.any():
            out.append({"lo": lo, "hi": float(hi), "n": int(s.sum()),
                        "granflow_rms_px": float(np.sqrt(eg[s].mean())), "openpiv_rms_px": float(np.sqrt(eo[s].mean())),
                        "granflow_share": float(eg[s].sum() / eg[common].sum()),
                        "openpiv_share": float(eo[s].sum() / eo[common].sum())})
    return out


def seed_ratios(py, kind, case, flow, shape, cols, rows, configs, nseeds, row, sensor):
    """granflow / OpenPIV RMS ratio per image pair (seed 200 is the timed pair, then 201, ...): one
    seed's common nodes near the cylinder are few and dominate its RMS, so one pair can mislead.
    OpenPIV runs pure NumPy here (the Rust backend returned the same vectors on every timed pair)."""
    ratios = {name: [row["tools"][name]["all"]["rms_px"] / row["tools"]["openpiv windef pure"]["all"]["rms_px"]]
              for name in configs}
    for seed in range(201, 200 + nseeds):
        a, b, mask = make_pair(kind, flow, shape, seed=seed, **sensor)
        with pair_folder(a, b, mask) as folder:
            _, dc, dr, _ = run_openpiv(py, folder, "pure", 1)
        gran = {name: run_granflow(a, b, cols, rows, s, mask, repeats=0)[0] for name, s in configs.items()}
        rms, rms_openpiv = common_rms(gran, dc, dr, mask, flow, cols, rows)
        for name in configs:
            ratios[name].append(rms[name] / rms_openpiv)
        if kind == "disks":
            common = common_nodes(list(gran.values()), [(dc, dr)], mask)
            row["grain_bound"].append(grain_bound(flow, shape, seed, cols, rows, common,
                                                  gran["granflow default"], dc, dr))
    return ratios


def grain_bound(flow, shape, seed, cols, rows, common, res, dc, dr):
    """How far the grains' own motion is from the flow on disk images: the mean rigid displacement
    of the disk pixels in each 16 px window (DiskTruth) against the continuum flow, on the common
    nodes, beside granflow's and OpenPIV's errors against both. Near the cylinder the 20 px disks
    move rigidly with the flow at their own centres, so what the images carry differs from the
    flow at the window centre."""
    grains = FixedTruth(*disk_window_truth(flow, shape, seed, cols, rows))
    use = common & np.isfinite(grains.tc)
    stats = lambda x, y, truth: error_stats(x, y, truth, cols, rows, use)["rms_px"]  # noqa: E731
    return {"seed": seed, "n": int(use.sum()),
            "grains_vs_flow_px": stats(grains.tc, grains.tr, flow),
            "openpiv_vs_flow_px": stats(dc, dr, flow), "granflow_vs_flow_px": stats(res.dcol, res.drow, flow),
            "openpiv_vs_grains_px": stats(dc, dr, grains), "granflow_vs_grains_px": stats(res.dcol, res.drow, grains)}


def write_table(out, args):
    jit = out["jit"]
    lines = [
        f"# granflow vs OpenPIV {out['openpiv_version']} windef",
        "",
        f"`python benchmarks/piv_vs_openpiv.py --size {args.size} --repeats {args.repeats} --seeds {args.seeds} --rounds {args.rounds} "
        f"--noise {out['noise']} --bit-depth {args.bit_depth}`: {out['shape'][0]}x{out['shape'][1]} px, "
        f"frames with photon and read noise of {out['noise']:g} of full scale each (total sd {out['noise']:g} sqrt(1 + signal)), "
        "integer counts at the bit depth given ('bits'), written to PNG (8 bit) or 16-bit TIFF files and read back "
        "with piv.frames (OpenPIV gets the same counts as float32); "
        "windows 64->32->16 with 50 % overlap, the same final window centres, one process pinned to CPU 0, one thread; times are the fastest of the warm calls over the rounds, for every tool.",
        f"Load average before/after: {load_text(out['load_before'])} / "
        f"{load_text(out['load_after'])} (2 cores shared with other jobs: wall times are "
        "inflated; CPU time is given beside them).",
        f"Numba JIT (256^2 pair, fresh process): empty cache first call {jit['cold_cache']['first_call_s']:.1f} s "
        f"(second {jit['cold_cache']['second_call_s'] * 1e3:.0f} ms); warm cache first call "
        f"{jit['warm_cache']['first_call_s']:.2f} s. Not included in the times below.",
        "Errors over the nodes every tool measured (granflow ok/replaced, OpenPIV finite); 'clear' drops the windows "
        "touching the cylinder. Ratios: granflow / OpenPIV. 'reported %' = share of the unmasked nodes a tool "
        "reports (granflow drops weak-peak clusters and texture-less windows as OUTSIDE); 'RMS own' / "
        "'outliers own' = the same statistics over every vector the tool reports (not only the common nodes).",
        "",
        "| bits | images | case | tool | RMS px | RMS clear px | bias col, row px | outliers % | reported % | RMS own px | "
        "outliers own % | wall ms | CPU ms | "
        "RMS ratio vs OpenPIV | RMS ratio, mean (min-max) over seeds | "
        "wall ratio vs pure | wall ratio vs Rust | CPU ratio vs pure | CPU ratio vs Rust |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for row in out["rows"]:
        pure = row["tools"]["openpiv windef pure"]
        rust = row["tools"]["openpiv windef rust"]
        for name, r in row["tools"].items():
            A = r["all"]
            ratio = A["rms_px"] / pure["all"]["rms_px"]
            tp = r["seconds"] / pure["seconds"]
            tr = r["seconds"] / rust["seconds"]
            cp = r["cpu_seconds"] / pure["cpu_seconds"]
            cr = r["cpu_seconds"] / rust["cpu_seconds"]
            lines.append(f"| {row.get('bit_depth', '')} | {row['kind']} | {row['case']} | {name} | {A['rms_px']:.4f} | {r['clear']['rms_px']:.4f} | "
                         f"{A['bias_col_px']:+.4f}, {A['bias_row_px']:+.4f} | {A['outliers_pct']:.2f} | "
                         f"{r.get('reported_pct', float('nan')):.1f} | {r.get('own', A)['rms_px']:.4f} | "
                         f"{r.get('own', A)['outliers_pct']:.2f} | "
                         f"{r['seconds'] * 1e3:.0f} | {r['cpu_seconds'] * 1e3:.0f} | {ratio:.2f} | {_seeds(row, name)} | "
                         f"{tp:.2f} | {tr:.2f} | "
                         f"{cp:.2f} | {cr:.2f} |")
        lines.append(f"| {row.get('bit_depth', '')} | {row['kind']} | {row['case']} | FFT-only floor ({row['fft_floor_windows']} windows, "
                     f"granflow default) | | | | | | | | {row['fft_floor_s'] * 1e3:.0f} | "
                     f"{row.get('fft_floor_cpu_s', float('nan')) * 1e3:.0f} | | | | | | |")
    for row in out["rows"]:
        if row.get("bands"):
            lines += ["", f"### {row.get('bit_depth', '')} bit {row['kind']} round the cylinder, by distance from its axis (timed pair, common nodes, "
                      "granflow default vs OpenPIV pure)", "",
                      "| r/R | nodes | granflow RMS px | OpenPIV RMS px | ratio | granflow share of squared error | "
                      "OpenPIV share |", "|---|---|---|---|---|---|---|"]
            for b in row["bands"]:
                lines.append(f"| {b['lo']:.1f}-{b['hi']:.1f} | {b['n']} | {b['granflow_rms_px']:.4f} | "
                             f"{b['openpiv_rms_px']:.4f} | {b['granflow_rms_px'] / b['openpiv_rms_px']:.2f} | "
                             f"{b['granflow_share']:.2f} | {b['openpiv_share']:.2f} |")
    for row in out["rows"]:
        if row.get("grain_bound"):
            lines += ["", f"### {row.get('bit_depth', '')} bit {row['kind']} {row['case']}: against the grains' own motion (granflow default vs OpenPIV pure, "
                      "common nodes)", "",
                      "'grains' = the mean rigid displacement of the disk pixels in each 16 px window, what the grains "
                      "themselves carry of the flow at the window centre. Its error against the flow is a reference, not a "
                      "strict floor: a correlation weights the grains' edges, not their pixels (in shear both tools beat it).",
                      "",
                      "| seed | nodes | grains vs flow px | = x OpenPIV | granflow vs flow px | OpenPIV vs flow px | "
                      "granflow vs grains px | OpenPIV vs grains px | ratio vs grains |", "|---|---|---|---|---|---|---|---|---|"]
            for g in row["grain_bound"]:
                lines.append(f"| {g['seed']} | {g['n']} | {g['grains_vs_flow_px']:.4f} | "
                             f"{g['grains_vs_flow_px'] / g['openpiv_vs_flow_px']:.2f} | {g['granflow_vs_flow_px']:.4f} | "
                             f"{g['openpiv_vs_flow_px']:.4f} | {g['granflow_vs_grains_px']:.4f} | "
                             f"{g['openpiv_vs_grains_px']:.4f} | "
                             f"{g['granflow_vs_grains_px'] / g['openpiv_vs_grains_px']:.2f} |")
    write_results("piv_vs_openpiv", lines, machine=out.get("machine"))


def _seeds(row, name):
    r = row.get("seed_ratios", {}).get(name)
    if not r:
        return ""
    return f"{np.mean(r):.2f} ({min(r):.2f}-{max(r):.2f}, {len(r)} pairs)"


if __name__ == "__main__":
    main()
