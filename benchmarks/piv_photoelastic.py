"""granflow and OpenPIV 0.26.1 windef side by side on physical photoelastic renders whose forces change.

Run: ``python benchmarks/piv_photoelastic.py [--quick] [--seeds 3] [--size 512] [--configs default,...]
[--no-openpiv]``. Every pair is :func:`synthetic_data.pairs.photoelastic_pair` (dense bidisperse pack,
contact-force network, dark-field polariscope, camera noise, integer counts; docs/physics.md §8), frame b's
contact forces changed by ``force_change`` (rms, relative). Frames are written as files (8 bit: PNG, 12
bit: 16-bit TIFF; ``--format`` swaps them) and read back (granflow: ``piv.frames.open_frames``, OpenPIV:
``openpiv.tools.imread``), cached in benchmarks/_work/piv_photoelastic. Cases: force change 0 / 10 / 30 %
x disk diameter 8 / 16 / 30 px x uniform, shear and cylinder flows at 2 % noise, 8 bit (the acceptance
block); noise 0.5 / 5 %; 12 bit; uniform displacements 0-8 px. Both tools run windows 64 -> 32 -> 16
with 50 % overlap on the same nodes (7.5 + 8k px) and the same mask (the cylinder, + 1 px); OpenPIV
``windef.simple_multipass`` with ``num_iterations=3``, pure NumPy and Rust (``piv_vs_openpiv.py``; the
RMS figures are the pure run's), in one process pinned to CPU 0 with one thread.

Truth: the disks' rigid motion averaged over the disk pixels of each final window
(``piv_accuracy.disk_window_truth`` on the pair's own DiskTruth; 16 px for OpenPIV and the default, the
config's own final window otherwise: 'disks', ``PIVSettings.for_disks`` of the size measured on frame a). In-bed nodes: windows at most 5 %
masked with disk pixels in them. Per case, pooled over the seeds: RMS error, bias and outliers
(|error| > 0.5 px) over the nodes every tool reports; '% valid' = in-bed nodes whose vector was
measured and passed validation (granflow flag OK, OpenPIV flag 0: neither replaced nor dropped);
times are the fastest correlation call over the seeds (wall and CPU; file reading not included).
Writes ``benchmarks/results/piv_photoelastic.md`` and ``.json`` (``--quick``: ``piv_photoelastic_quick``).
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

import numpy as np
from _common import WORK, load_text, machine_info, pin_to_core, run_pinned, time_calls, write_json, write_results
from piv_accuracy import cylinder_mask, disk_window_truth, make_flow, nodes

CACHE = WORK / "piv_photoelastic"
TRUTH_WINDOWS = (16, 32, 48, 64)  # px: the final windows a config may use, each with its own truth

# one direction for every uniform displacement: the default uniform case's (2.37, -1.62) px
_DIRECTION = np.arctan2(-1.62, 2.37)

_DRIVER = r"""
import json, sys, time, numpy as np
from openpiv import pyprocess, tools, validation, windef
from openpiv.settings import PIVSettings
jobs, backend = json.load(open(sys.argv[1])), sys.argv[2]
if backend == "pure":
    pyprocess.HAS_RUST = validation.HAS_RUST = False
def run(job):
    a = np.asarray(tools.imread(job["a"]), float); b = np.asarray(tools.imread(job["b"]), float)
    mask = np.load(job["mask"]) if job["mask"] else None
    s = PIVSettings(windowsizes=(64, 32, 16), overlap=(32, 16, 8), num_iterations=3,
                    backend="scipy" if backend == "pure" else "rust", static_mask=mask,
                    show_plot=False, save_plot=False)
    t, c = time.perf_counter(), time.process_time()
    x, y, u, v, flags = windef.simple_multipass(a, b, s)
    return time.perf_counter() - t, time.process_time() - c, u, v, flags
run(jobs[0])  # warm: imports, caches
for job in jobs:
    wall, cpu, u, v, flags = run(job)
    np.savez(job["out"] + "_" + backend + ".npz", u=np.asarray(u), v=np.asarray(v), flags=np.asarray(flags),
             seconds=wall, cpu_seconds=cpu)
print("done", len(jobs))
"""


# -- cases ------------------------------------------------------------------------------------------

def case(flow, disk, force, noise=0.02, bits=8):
    return {"flow": flow, "disk": disk, "force": force, "noise": noise, "bits": bits}


def case_grid(quick, acceptance_only=False):
    """The cases: the acceptance block (force change x disk size x flow at 2 % noise, 8 bit) and
    one-factor sweeps round it at 16 px disks (noise, bit depth, displacement); ``acceptance_only``:
    the acceptance block at 0 and 30 % force change."""
    if acceptance_only:
        return [case(fl, d, f) for fl in ("uniform", "shear", "cylinder") for d in (8, 16, 30) for f in (0.0, 0.3)]
    if quick:
        return ([case("uniform", d, f) for d in (8, 16, 30) for f in (0.0, 0.3)]
                + [case("cylinder", 16, f) for f in (0.0, 0.3)])
    out = [case(fl, d, f) for fl in ("uniform", "shear", "cylinder") for d in (8, 16, 30) for f in (0.0, 0.1, 0.3)]
    out += [case("uniform", 16, f, noise=n) for n in (0.005, 0.05) for f in (0.0, 0.3)]
    out += [case("uniform", 16, f, noise=n, bits=12) for n in (0.005, 0.02) for f in (0.0, 0.3)]
    out += [case(f"uniform@{m:g}", 16, f) for m in (0.0, 0.5, 4.0, 8.0) for f in (0.0, 0.3)]
    return out


def case_key(c):
    return f"{c['flow']}_d{c['disk']:g}_f{c['force']:g}_n{c['noise']:g}_b{c['bits']}"


def flow_of(name, shape):
    from synthetic_data.flows import Uniform

    if name.startswith("uniform@"):  # |d| px along the default uniform case's direction
        m = float(name.split("@")[1])
        return Uniform(dcol=m * np.cos(_DIRECTION), drow=m * np.sin(_DIRECTION))
    return make_flow(name, shape)


# -- images as files ---------------------------------------------------------------------------------

def pair_files(c, seed, shape, fmt):
    """Folder holding frame_0/1 (PNG or TIFF), truth.npz (window truth, px) and mask.npy; rendered once."""
    import cv2

    folder = CACHE / f"{shape[0]}x{shape[1]}" / f"{case_key(c)}_s{seed}_{fmt}"
    if (folder / "truth.npz").exists() and "tc64" in np.load(folder / "truth.npz").files:
        return folder
    from synthetic_data.pairs import photoelastic_pair

    flow = flow_of(c["flow"], shape)
    a, b, truth = photoelastic_pair(flow, shape, seed=seed, disk_diameter_px=float(c["disk"]),
                                    force_change=c["force"], noise=c["noise"], bit_depth=c["bits"])
    folder.mkdir(parents=True, exist_ok=True)
    suffix = {"png": ".png", "tiff": ".tif"}[fmt]
    flags = [cv2.IMWRITE_TIFF_COMPRESSION, 1] if fmt == "tiff" else []  # uncompressed: any reader takes it
    for k, img in enumerate((a, b)):
        if not cv2.imwrite(str(folder / f"frame_{k}{suffix}"), img, flags):
            raise RuntimeError(f"could not write {folder / f'frame_{k}{suffix}'}")
    cols, rows = nodes(shape)
    tw = {}
    for w in TRUTH_WINDOWS:
        tw[f"tc{w}"], tw[f"tr{w}"] = disk_window_truth(flow, shape, seed, cols, rows, window=w, truth=truth)
    mask = cylinder_mask(flow, shape)
    if mask is not None:
        np.save(folder / "mask.npy", mask)
    np.savez(folder / "truth.npz", tc=tw["tc16"], tr=tw["tr16"], **tw)
    return folder


def read_pair(folder):
    from piv.frames import open_frames

    src = open_frames(folder)
    mask = np.load(folder / "mask.npy") if (folder / "mask.npy").exists() else None
    t = np.load(folder / "truth.npz")
    truths = {w: (t[f"tc{w}"], t[f"tr{w}"]) for w in TRUTH_WINDOWS}
    return src[0], src[1], mask, t["tc"], t["tr"], [str(folder / n) for n in src.names], truths


def in_bed(mask, tc, cols, rows, window=16, bar=0.05):
    """Nodes whose final window is at most ``bar`` masked and holds disk pixels."""
    ok = np.isfinite(tc)
    if mask is None:
        return ok
    sat = np.pad(np.cumsum(np.cumsum(mask, 0), 1), ((1, 0), (1, 0)))
    r0 = np.rint(rows - (window - 1) / 2).astype(int)
    c0 = np.rint(cols - (window - 1) / 2).astype(int)
    n = sat[r0 + window, c0 + window] - sat[r0, c0 + window] - sat[r0 + window, c0] + sat[r0, c0]
    return ok & (n <= bar * window * window)


# -- tools --------------------------------------------------------------------------------------------

def _for_disks(frame):
    """PIVSettings.for_disks with the disks' size measured on the frame (piv.disk_scale)."""
    from piv.disk_scale import disk_diameter
    from piv.settings import PIVSettings

    return PIVSettings.for_disks(disk_diameter(frame))


def _for_photoelastic(frame, **overrides):
    """PIVSettings.for_photoelastic with the disks' size measured on the frame (piv.disk_scale)."""
    from piv.disk_scale import disk_diameter
    from piv.settings import PIVSettings

    return PIVSettings.for_photoelastic(disk_diameter(frame), **overrides)


def _options(text):
    """'key=value;key=value' -> dict of floats, bools ('true') and int tuples ('64x32')."""
    out = {}
    for item in filter(None, text.split(";")):
        k, v = item.split("=")
        v = v.strip()
        out[k.strip()] = ({"true": True, "false": False}[v.lower()] if v.lower() in ("true", "false")
                          else tuple(int(x) for x in v.split("x")) if "x" in v else float(v))
    return out


def granflow_configs(names):
    """Named granflow settings to compare ('default' = PIVSettings(); 'disks' = PIVSettings.for_disks
    and 'preset' = PIVSettings.for_photoelastic of the disk size measured on frame a, callables of the
    frame). 'NAME[key=value;...]' overrides options of a named config."""
    from piv.settings import PIVSettings

    known = {"default": PIVSettings(), "no highpass": PIVSettings(highpass=0.0), "disks": _for_disks,
             "preset": _for_photoelastic}
    if hasattr(PIVSettings, "photoelastic"):
        known["photoelastic"] = PIVSettings.photoelastic()
    out = {}
    for n in names:
        base, _, opts = n.partition("[")
        if base not in known:
            raise SystemExit(f"--configs: unknown {n!r}; choose from {sorted(known)} (with [key=value;...])")
        if not opts:
            out[n] = known[base]
            continue
        kw = _options(opts.rstrip("]"))
        if base == "disks":
            out[n] = lambda f, kw=kw: _for_disks_with(f, kw)
        elif base == "preset":
            out[n] = lambda f, kw=kw: _for_photoelastic(f, **kw)
        else:
            out[n] = PIVSettings(**{**known[base].to_dict(), **kw})
    return out


def _for_disks_with(frame, kw):
    from piv.disk_scale import disk_diameter
    from piv.settings import PIVSettings

    return PIVSettings.for_disks(disk_diameter(frame), **kw)


def run_openpiv_batch(py, jobs, backend):
    with tempfile.NamedTemporaryFile("w", suffix=".json", delete=False) as f:
        json.dump(jobs, f)
    try:
        p = run_pinned([py, "-c", _DRIVER, f.name, backend], 0, capture_output=True, text=True)
    finally:
        os.unlink(f.name)
    if p.returncode:
        raise RuntimeError(f"OpenPIV ({backend}) failed:\n{p.stderr[-3000:]}")


def load_openpiv(out, backend):
    z = np.load(f"{out}_{backend}.npz")
    # OpenPIV returns v = -drow (y up); its u, v rows are the image rows top-down
    return (np.asarray(z["u"], float), -np.asarray(z["v"], float), np.asarray(z["flags"]) == 0,
            float(z["seconds"]), float(z["cpu_seconds"]))


# -- statistics ---------------------------------------------------------------------------------------

def pooled(errs):
    """Statistics of stacked error vectors (ec, er): RMS |e|, bias, outliers > 0.5 px."""
    ec = np.concatenate([e[0] for e in errs])
    er = np.concatenate([e[1] for e in errs])
    e = np.hypot(ec, er)
    if not e.size:
        return {"n": 0, "rms_px": float("nan"), "bias_col_px": float("nan"), "bias_row_px": float("nan"),
                "outliers_pct": float("nan")}
    return {"n": int(e.size), "rms_px": float(np.sqrt(np.mean(e ** 2))), "bias_col_px": float(ec.mean()),
            "bias_row_px": float(er.mean()), "outliers_pct": float(100 * np.mean(e > 0.5))}


def evaluate(c, seeds, shape, fmt, configs, py, backends):
    """Run every tool on the case's pairs; per tool: pooled errors (common and own nodes), % valid, times."""
    from compare.field import Flag
    from piv.pair import correlate_pair

    cols, rows = nodes(shape)
    pairs = [read_pair(pair_files(c, s, shape, fmt)) for s in seeds]
    per = {}  # tool -> list over seeds of (dc, dr, reported, valid, wall, cpu)
    final = {}  # tool -> final window (px) per seed: the truth its vectors are judged against
    for name, s in configs.items():
        per[name], final[name] = [], []
        for a, b, mask, *_ in pairs:
            st = s(a) if callable(s) else s  # a config sized on the frame: its time includes the sizing
            t = time_calls(lambda a=a, b=b, s=s, mask=mask: correlate_pair(
                a, b, cols=cols, rows=rows, settings=s(a) if callable(s) else s, mask=mask), 1, warm=False)
            r = t.result
            per[name].append((r.dcol, r.drow, (r.flag == Flag.OK) | (r.flag == Flag.REPLACED), r.flag == Flag.OK,
                              t.fastest, t.cpu_fastest))
            final[name].append(st.windows[-1])
    if py is not None:
        with tempfile.TemporaryDirectory() as tmp:
            jobs = []
            for k, (_, _, mask, _, _, files, _) in enumerate(pairs):
                mpath = ""
                if mask is not None:
                    mpath = str(Path(tmp) / f"mask{k}.npy")
                    np.save(mpath, mask)
                jobs.append({"a": files[0], "b": files[1], "mask": mpath, "out": str(Path(tmp) / f"out{k}")})
            for backend in backends:
                run_openpiv_batch(py, jobs, backend)
                per[f"openpiv {backend}"] = []
                for job, (_, _, mask, *_r) in zip(jobs, pairs):
                    dc, dr, valid, wall, cpu = load_openpiv(job["out"], backend)
                    if dc.shape != cols.shape:
                        raise RuntimeError(f"OpenPIV grid {dc.shape} differs from granflow's {cols.shape}")
                    rep = np.isfinite(dc) & np.isfinite(dr)
                    if mask is not None:  # OpenPIV's masked vectors are exact zeros
                        rep &= ~((dc == 0) & (dr == 0))
                    per[f"openpiv {backend}"].append((dc, dr, rep, valid & rep, wall, cpu))
                final[f"openpiv {backend}"] = [16] * len(pairs)
    tools = {}
    common = []
    for k, (_, _, mask, tc, *_) in enumerate(pairs):
        bed = in_bed(mask, tc, cols, rows)
        com = bed.copy()
        for runs in per.values():
            com &= runs[k][2]
        common.append((bed, com))
    for name, runs in per.items():
        ec, eo, seed_rms, valid, reported = [], [], [], [], []
        for (dc, dr, rep, val, _, _), (bed, com), p, w in zip(runs, common, pairs, final[name]):
            tc, tr = p[6][w]  # the truth of the tool's own final window
            e = (dc[com] - tc[com], dr[com] - tr[com])
            ec.append(e)
            seed_rms.append(float(np.sqrt(np.mean(e[0] ** 2 + e[1] ** 2))) if com.any() else float("nan"))
            own = bed & rep
            eo.append((dc[own] - tc[own], dr[own] - tr[own]))
            valid.append(100 * float(np.mean(val[bed])))
            reported.append(100 * float(np.mean(rep[bed])))
        tools[name] = {"common": pooled(ec), "own": pooled(eo), "seed_rms_px": seed_rms,
                       "final_window_px": sorted(set(final[name])),
                       "valid_pct": float(np.mean(valid)), "valid_pct_min": float(np.min(valid)),
                       "reported_pct": float(np.mean(reported)),
                       "seconds": float(min(r[4] for r in runs)), "cpu_seconds": float(min(r[5] for r in runs))}
    ref = per.get("openpiv pure")
    if ref is not None:  # each granflow config against OpenPIV on the nodes the two of them report
        for name in configs:  # each against the truth of its own final window
            eg, er_, seeds_ratio = [], [], []
            for k, (bed, _) in enumerate(common):
                tc, tr = pairs[k][3], pairs[k][4]
                gc, gr = pairs[k][6][final[name][k]]
                both = bed & per[name][k][2] & ref[k][2]
                g = (per[name][k][0][both] - gc[both], per[name][k][1][both] - gr[both])
                o = (ref[k][0][both] - tc[both], ref[k][1][both] - tr[both])
                eg.append(g)
                er_.append(o)
                seeds_ratio.append(pooled([g])["rms_px"] / pooled([o])["rms_px"] if both.any() else float("nan"))
            tools[name]["vs_openpiv"] = {"granflow": pooled(eg), "openpiv": pooled(er_), "seed_ratios": seeds_ratio}
    n_bed = int(sum(b.sum() for b, _ in common))
    return {**c, "key": case_key(c), "seeds": list(seeds), "n_in_bed": n_bed, "tools": tools}


# -- tables -------------------------------------------------------------------------------------------

def _ratio(x, y):
    return x / y if y and np.isfinite(y) and y > 0 else float("nan")


def acceptance(rows, configs, ref="openpiv pure"):
    """Per flow and disk size, for each granflow config: RMS at 30 % / RMS at 0 % force change (its own),
    granflow / OpenPIV RMS at 30 %, % valid at 30 % (2 % noise, 8 bit)."""
    by = {(r["flow"], r["disk"], r["force"]): r for r in rows if r["noise"] == 0.02 and r["bits"] == 8}
    out = []
    for (fl, d, f), r in sorted(by.items()):
        if f != 0.3 or (fl, d, 0.0) not in by:
            continue
        r0 = by[(fl, d, 0.0)]
        for name in configs:
            g, g0 = r["tools"][name], r0["tools"][name]
            o = r["tools"].get(ref)
            vs = g.get("vs_openpiv")
            out.append({"flow": fl, "disk": d, "config": name, "final_px": g.get("final_window_px", [16]),
                        "rms_0_px": g0["own"]["rms_px"], "rms_30_px": g["own"]["rms_px"],
                        "force_ratio": _ratio(g["own"]["rms_px"], g0["own"]["rms_px"]),
                        "default_0_px": r0["tools"]["default"]["own"]["rms_px"] if "default" in r0["tools"] else None,
                        "openpiv_rms_30_px": vs["openpiv"]["rms_px"] if vs else float("nan"),
                        "openpiv_force_ratio": _ratio(o["own"]["rms_px"], r0["tools"][ref]["own"]["rms_px"])
                        if o else float("nan"),
                        "vs_openpiv": _ratio(vs["granflow"]["rms_px"], vs["openpiv"]["rms_px"]) if vs else float("nan"),
                        "vs_openpiv_seeds": vs["seed_ratios"] if vs else [],
                        "valid_pct_30": g["valid_pct"], "valid_pct_30_min": g["valid_pct_min"],
                        "openpiv_valid_pct_30": o["valid_pct"] if o else float("nan"),
                        "cpu_vs_openpiv": _ratio(g["cpu_seconds"], o["cpu_seconds"]) if o else float("nan")})
    return out


def write_tables(out, stem):
    f = lambda x, p=4: "-" if x is None or not np.isfinite(x) else f"{x:.{p}f}"  # noqa: E731
    a = out["args"]
    rust = any("openpiv rust" in r["tools"] for r in out["rows"])
    lines = [
        "# PIV on photoelastic renders whose contact forces change: granflow vs OpenPIV windef",
        "",
        f"`python benchmarks/piv_photoelastic.py{' --quick' if a['quick'] else ''}"
        f"{' --acceptance' if a.get('acceptance') else ''}{' --rust' if rust else ''} "
        f"--seeds {a['seeds']}{'' if a.get('first_seed', 1000) == 1000 else ' --first-seed ' + str(a['first_seed'])} "
        f"--size {a['size']} --configs {','.join(a['configs'])}`: {a['size']}x{a['size']} px "
        f"photoelastic_pair renders (dark field, physical stress-optic model, camera noise, integer counts), "
        f"written as files and read back; windows 64->32->16, 50 % overlap, the same nodes and mask for every "
        f"tool; OpenPIV {out.get('openpiv_version', '-')} windef simple_multipass (num_iterations=3).",
        f"Load average before/after: {load_text(out['load_before'])} / {load_text(out['load_after'])} "
        "(2 cores shared with other jobs: wall times are inflated; CPU time beside them).",
        "Errors against the disks' rigid motion averaged over the disk pixels of each final window (16 px; "
        "'disks': the config's own final window, listed as 'final px'), pooled over the "
        "seeds, on the in-bed nodes every tool reports ('own': every in-bed vector the tool reports). "
        "'valid %' = in-bed nodes measured and passing validation (granflow OK, OpenPIV flag 0; mean over seeds, "
        "min in brackets). Times: fastest correlation call over the seeds, files read beforehand.",
        "",
        "## Acceptance (issue 14): 30 % force change at 2 % noise, 8 bit",
        "",
        "RMS 0 % / 30 % and their ratio: over every in-bed vector the config reports; 'x default 0 %' = RMS at 30 % "
        "over the default's RMS with unchanged forces. granflow / OpenPIV: on the nodes both report, pooled over the "
        "seeds (per seed in brackets); OpenPIV 30 % / 0 %: its own ratio.",
        "",
        "| flow | disk px | granflow config | RMS 0 % px | RMS 30 % px | 30 % / 0 % | x default 0 % | "
        "OpenPIV RMS 30 % px (same nodes) | OpenPIV 30 % / 0 % | granflow / OpenPIV (per seed) | "
        "valid % at 30 % (min) | OpenPIV valid % | CPU / OpenPIV pure |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in out["acceptance"]:
        seeds = ", ".join(f(x, 2) for x in r["vs_openpiv_seeds"])
        cfg = r["config"] + ("" if r.get("final_px", [16]) == [16] else
                             " (final " + "/".join(str(x) for x in r["final_px"]) + " px)")
        lines.append(f"| {r['flow']} | {r['disk']:g} | {cfg} | {f(r['rms_0_px'])} | {f(r['rms_30_px'])} | "
                     f"{f(r['force_ratio'], 2)} | {f(_ratio(r['rms_30_px'], r.get('default_0_px')), 2)} | "
                     f"{f(r['openpiv_rms_30_px'])} | {f(r['openpiv_force_ratio'], 2)} | "
                     f"{f(r['vs_openpiv'], 2)} ({seeds}) | {f(r['valid_pct_30'], 1)} ({f(r['valid_pct_30_min'], 1)}) | "
                     f"{f(r['openpiv_valid_pct_30'], 1)} | {f(r['cpu_vs_openpiv'], 2)} |")
    lines += ["", "## Every case", "",
              "| flow | disk px | force change | noise | bits | tool | RMS px | bias col, row px | outliers % | "
              "RMS own px | outliers own % | valid % (min) | reported % | wall ms | CPU ms |",
              "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in out["rows"]:
        for name, t in r["tools"].items():
            C, Own = t["common"], t["own"]
            lines.append(f"| {r['flow']} | {r['disk']:g} | {100 * r['force']:g} % | {100 * r['noise']:g} % | "
                         f"{r['bits']} | {name} | {f(C['rms_px'])} | {f(C['bias_col_px'])}, {f(C['bias_row_px'])} | "
                         f"{f(C['outliers_pct'], 2)} | {f(Own['rms_px'])} | {f(Own['outliers_pct'], 2)} | "
                         f"{f(t['valid_pct'], 1)} ({f(t['valid_pct_min'], 1)}) | {f(t['reported_pct'], 1)} | "
                         f"{t['seconds'] * 1e3:.0f} | {t['cpu_seconds'] * 1e3:.0f} |")
    write_results(stem, lines, out, machine=out.get("machine"))


# -- main ---------------------------------------------------------------------------------------------

def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="uniform at 3 disk sizes and the cylinder at 16 px, "
                    "force change 0 / 30 %%")
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--size", type=int, default=512, help="image side (px)")
    ap.add_argument("--first-seed", type=int, default=1000, help="seeds first-seed, +1, ... (tune on others)")
    ap.add_argument("--configs", default="default", help="granflow settings, comma-separated")
    ap.add_argument("--acceptance", action="store_true", help="only the acceptance block, force change 0 / 30 %%")
    ap.add_argument("--no-openpiv", action="store_true", help="granflow only (iteration)")
    ap.add_argument("--rust", action="store_true", help="also time openpiv-rust")
    ap.add_argument("--format", default="png,tiff", help="file format for 8 bit, 12 bit")
    ap.add_argument("--match", default="", help="only cases whose key contains this")
    ap.add_argument("--stem", default=None, help="results file stem")
    ap.add_argument("--table-only", action="store_true", help="rewrite the markdown from the JSON")
    args = ap.parse_args(argv)
    from _common import RESULTS

    stem = args.stem or ("piv_photoelastic_quick" if args.quick else
                         "piv_photoelastic_acceptance" if args.acceptance else "piv_photoelastic")
    if args.table_only:
        write_tables(json.loads((RESULTS / f"{stem}.json").read_text()), stem)
        return
    pin_to_core()
    shape = (args.size, args.size)
    configs = granflow_configs(args.configs.split(","))
    fmt8, fmt12 = args.format.split(",")
    py = version = None
    backends = ("pure", "rust") if args.rust else ("pure",)
    if not args.no_openpiv:
        from piv_vs_openpiv import ensure_venv

        py, version = ensure_venv()
    seeds = list(range(args.first_seed, args.first_seed + args.seeds))
    out = {"args": {"quick": args.quick, "acceptance": args.acceptance, "seeds": args.seeds,
                    "first_seed": args.first_seed, "size": args.size, "configs": list(configs)},
           "openpiv_version": version, "load_before": os.getloadavg(), "rows": []}
    # warm granflow's JIT on a small pair, untimed
    from piv.pair import correlate_pair

    w = np.random.default_rng(0).random((128, 128)).astype(np.float32)
    for s in configs.values():
        s = s(w) if callable(s) else s
        correlate_pair(w, np.roll(w, 1, 1), cols=nodes((128, 128))[0], rows=nodes((128, 128))[1], settings=s)
    t0 = time.perf_counter()
    for c in case_grid(args.quick, args.acceptance):
        if args.match and args.match not in case_key(c):
            continue
        fmt = fmt8 if c["bits"] == 8 else fmt12
        row = evaluate(c, seeds, shape, fmt, configs, py, backends)
        out["rows"].append(row)
        write_json(WORK / f"{stem}.partial.json", out)  # a long run that stops keeps what it measured
        print(f"{row['key']:34s} " + "  ".join(
            f"{n}: {t['own']['rms_px']:.4f} px {t['valid_pct']:.0f}% {t['cpu_seconds'] * 1e3:.0f}ms"
            for n, t in row["tools"].items()) + f"  [{time.perf_counter() - t0:.0f} s]", flush=True)
    out["acceptance"] = acceptance(out["rows"], configs)
    out["load_after"] = os.getloadavg()
    out["machine"] = machine_info()
    write_tables(out, stem)
    for r in out["acceptance"]:
        print(f"{r['flow']:9s} d{r['disk']:<3g} {r['config']:14s} 30/0 {r['force_ratio']:.2f}  "
              f"vs OpenPIV {r['vs_openpiv']:.2f}  valid {r['valid_pct_30']:.1f}%")
    return out


if __name__ == "__main__":
    main()
