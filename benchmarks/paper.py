"""The paper's table: PHYSICS.md section 6's checklist from granflow's DEM, beside the paper's values.

    python benchmarks/paper.py [--size small|large] [--quick] [--work DIR] [--only NAME ...] [--progress]

For the R = 6.35 cm scene in the three force models (linear frictional, Hertz frictional, linear
frictionless), and other radii for the collapse with R, each run's scene is derived from the
shipped one (dem/scenes/paper_*.toml) with ``Scene.replace``:

* a smaller bed (``--size``: small = 0.40 m x 0.45 m, large = 0.60 m x 0.70 m, instead of
  0.90 m x 0.70 m), so that the machine runs it in minutes; every run of one size shares one
  settled packing (prepared once with the linear frictional contact and passed to
  ``run_impact(packing=...)``), so the models and radii differ only in what they are meant to;
* softer grains, ``contact.v_f`` = 40 m/s instead of 300 m/s (v_f / v0 = 10; the paper: the flow
  field does not depend on the force law while v_f >> v0); the Hertz scene gets the same force at
  1 % compression as that linear one (dem.scene.stiffness_k_n);
* a shorter preparation: 2 vibration cycles (0.067 s at 30 Hz, Gamma = 2) instead of 0.3 s, a
  settling criterion of 0.01 m/s instead of 0.005 m/s, and a softer preparation stiffness
  (k_n = 2e4; the bed is re-stiffened to the run's k_n in stages by dem.prepare).

Each trajectory is coarse-grained on a bed grid of spacing half a mean grain diameter
(``coarse_grain(traj, dx=d/2)``, default kernel width d), over the frames where the intruder moves
faster than 10 % of v0, and reduced by ``compare.metrics.analyse``.  Writes
benchmarks/results/paper.md (the table, the command at its top, what was reduced and why, where
granflow disagrees with the paper) and paper.json (raw summaries, fits, wall times, load
averages).  Resumable: packings, trajectories (and interrupted runs, from their checkpoints) and
fields already in the work folder are reused.  ``--quick``: the linear R = 6.35 cm run only, on the
small bed (a smoke run).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

from compare.field import open_flowfield, write_flowfield  # noqa: E402
from compare.metrics import PARAMETERS, analyse  # noqa: E402
from dem.coarse_grain import coarse_grain  # noqa: E402
from dem.prepare import prepare  # noqa: E402
from dem.run import run_impact  # noqa: E402
from dem.scene import load_scene  # noqa: E402
from dem.trajectory import open_trajectory  # noqa: E402

V_F = 40.0  # m/s, softened contact (shipped: 300)
PREP = {"gamma": 2.0, "frequency": 30.0, "vibration_time": 2 / 30.0, "settle_speed": 0.01,
        "max_settle_time": 0.6, "k_n": 2.0e4}
BEDS = {"small": {"width": 0.40, "depth": 0.45}, "large": {"width": 0.60, "depth": 0.70}}
DURATION = 0.35  # s: cap of a run that stops when the intruder is at rest
# (name, shipped scene, model label); the first of a size prepares the shared packing
RUNS = {
    "small": [("R635_linear", "paper_R635_linear", "linear, mu = 0.8"),
              ("R635_hertz", "paper_R635_hertz", "Hertz, mu = 0.8"),
              ("R635_frictionless", "paper_R635_frictionless", "linear, mu = 0"),
              ("R318_linear", "paper_R318_linear", "linear, mu = 0.8"),
              ("R318_frictionless", "paper_R318_frictionless", "linear, mu = 0")],
    "large": [("R635_linear", "paper_R635_linear", "linear, mu = 0.8"),
              ("R635_hertz", "paper_R635_hertz", "Hertz, mu = 0.8"),
              ("R635_frictionless", "paper_R635_frictionless", "linear, mu = 0"),
              ("R318_linear", "paper_R318_linear", "linear, mu = 0.8"),
              ("R1015_linear", "paper_R1015_linear", "linear, mu = 0.8")],
}
PAPER = {  # PHYSICS.md section 6 / the paper
    "A_prime_rms_beneath": ("~0.1", 0.1),
    "A_prime_rms_max": ("< 0.2", 0.2),
    "correlation_time_s": ("~3 ms", 3e-3),
    "divergence_rms_over_shear_rms": ("~0 (within noise)", 0.0),
    "max_shear_rate_over_v": ("~20 /m", 20.0),
    "inertial_number": ("~0.09", 0.09),
    "xi_ar_over_R": ("0.25-0.7 (exp.); sims 0.45-1.3", None),
    "xi_br_over_R": ("~1.85 (exp.)", 1.85),
}
FIT_R = np.round(np.arange(1.25, 3.01, 0.25), 3)  # r / R of the collapse


def _load():
    return [round(x, 2) for x in os.getloadavg()]


def _read_json(path):
    return json.loads(path.read_text()) if path.exists() else {}


def _write_json(path, data):
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=1, default=float))
    tmp.replace(path)


def derived_scene(shipped: str, size: str):
    """The shipped paper scene with the reductions of this benchmark applied (see the module doc)."""
    sc = load_scene(shipped)
    return sc.replace(bed=BEDS[size], contact={"v_f": V_F}, preparation=PREP,
                      run={"stop": "rest", "duration": DURATION})


def _locked(out):
    """True while another live process of this script is running ``out`` (parallel invocations)."""
    lock = out.with_name(out.name + ".lock")
    if not lock.exists():
        return False
    try:
        os.kill(int(lock.read_text()), 0)
    except (OSError, ValueError):
        return False
    return True


def run_all(size, names, work, log, *, progress):
    """Prepare the shared packing and run every DEM case of ``size`` (reusing what exists)."""
    runs = [r for r in RUNS[size] if names is None or r[0] in names]
    base = derived_scene(RUNS[size][0][1], size)
    key = f"{size}/packing"
    load0, t0 = _load(), time.perf_counter()
    pk = prepare(base, cache_dir=work / "packings", progress=progress)
    if not pk.attrs.get("cache_hit"):
        log[key] = {"wall_s": time.perf_counter() - t0, "load_before": load0, "load_after": _load(),
                    "n_grains": int((pk.kind == 0).sum()), "packing_fraction": float(pk.attrs["packing_fraction"]),
                    "bed_depth_m": float(pk.attrs["bed_depth"])}
        _write_json(work / "log.json", log)
    paths = {}
    for name, shipped, _ in runs:
        out = work / size / f"{name}.nc"
        out.parent.mkdir(parents=True, exist_ok=True)
        paths[name] = out
        if out.exists() or _locked(out):
            continue
        scene = derived_scene(shipped, size)
        resume = (out.with_name(out.name + ".parts") / "checkpoint.npz").exists()
        load0, t0 = _load(), time.perf_counter()
        lock = out.with_name(out.name + ".lock")
        lock.write_text(str(os.getpid()))
        try:
            run_impact(scene, out, packing=pk, progress=progress, resume=resume)
        finally:
            lock.unlink(missing_ok=True)
        log[f"{size}/{name}"] = {"wall_s": time.perf_counter() - t0, "load_before": load0, "load_after": _load(),
                                 "resumed": resume}
        _write_json(work / "log.json", log)
    return paths


def analyse_run(traj_path, field_path):
    """Coarse-grain (reused if on disk) and analyse one run; returns a JSON-able dict."""
    traj = open_trajectory(traj_path, load=True)
    v0 = float(traj.attrs["v0"])
    R = float(traj.attrs["intruder_radius"])
    vz = traj["intruder_v_z"].values
    fast = np.flatnonzero(vz >= 0.1 * v0)
    frames = slice(0, int(fast[-1]) + 2)  # contiguous: the correlation time needs consecutive frames
    d = float(2 * np.mean(traj["radius"].values[traj["kind"].values == 0]))
    t0 = time.perf_counter()
    if field_path.exists():
        field = open_flowfield(field_path)
        t_cg = None
    else:
        field = coarse_grain(traj, dx=0.5 * d, frames=frames)
        t_cg = time.perf_counter() - t0
        write_flowfield(field, field_path)
    t0 = time.perf_counter()
    an = analyse(field, label=traj_path.stem, r_over_R=FIT_R)
    t_an = time.perf_counter() - t0
    s = dict(an.summary)
    stop = str(traj.attrs.get("stop_reason", "?"))
    depth = float(traj.attrs["penetration_depth_m"])
    bed_depth = float(traj.attrs["bed_depth"])
    z_low = traj["intruder_z"].values + R
    t = traj["time"].values
    row = {"summary": s, "problems": an.problems, "stop_reason": stop, "final_depth_m": depth,
           "bed_depth_m": bed_depth, "bottomed": bool(depth > bed_depth - 2 * d),
           "time_end_s": float(t[-1]), "v_end": float(vz[-1]), "v0": v0, "R": R, "d_mean": d,
           "n_grains": int((traj["kind"].values == 0).sum()), "frames": int(traj.sizes["time"]),
           "frames_coarse_grained": frames.stop, "n_selected": int(an.steady.attrs["n_selected"]),
           "dt_s": float(traj.attrs["dt"]), "k_n": float(traj.attrs["k_n"]), "model": traj.attrs["model"],
           "mu": float(traj.attrs["mu"]), "engine_wall_s": float(traj.attrs.get("wall_time_s", np.nan)),
           "particle_steps_per_s": float(traj.attrs.get("particle_steps_per_s", np.nan)),
           "coarse_grain_s": t_cg, "analyse_s": t_an, "grid_spacing_m": float(field.attrs["grid_spacing"]),
           "depth_at_50ms_m": float(np.interp(0.05, t - t[0], z_low)),
           "depth_at_100ms_m": float(np.interp(0.10, t - t[0], z_low))}
    # shear rate against A'_rms (the paper: well correlated), over the nodes where both exist
    try:
        sh = an.kinematics["shear_rate"].values
        ap = an.steady["Ap_rms"].values
        ok = np.isfinite(sh) & np.isfinite(ap)
        row["corr_shear_Ap_rms"] = float(np.corrcoef(sh[ok], ap[ok])[0, 1]) if ok.sum() > 10 else None
    except (KeyError, ValueError):
        row["corr_shear_Ap_rms"] = None
    row["divergence_zero_within_noise"] = bool(an.kinematics.attrs.get("divergence_zero_within_noise", False))
    dec = an.decomposition
    row["fits"] = {"r_over_R": [float(q) for q in dec["r_over_R"].values]}
    for p in PARAMETERS:
        row["fits"][p] = [None if not np.isfinite(v) else float(v) for v in dec[p].values]
        row["fits"][p + "_err"] = [None if not np.isfinite(v) else float(v) for v in dec[p + "_err"].values]
    return row


def _f(x, fmt="{:.3g}"):
    if x is None or (isinstance(x, float) and not np.isfinite(x)):
        return "-"
    return fmt.format(x)


def collapse(rows):
    """Max spread over radii (linear frictional runs) of each parameter at each r / R."""
    lin = {k: v for k, v in rows.items() if k.endswith("_linear")}
    if len(lin) < 2:
        return None
    out = {}
    rr = next(iter(lin.values()))["fits"]["r_over_R"]
    for p in PARAMETERS:
        spread = []
        for i in range(len(rr)):
            vals = [r["fits"][p][i] for r in lin.values() if r["fits"][p][i] is not None]
            errs = [r["fits"][p + "_err"][i] for r in lin.values() if r["fits"][p + "_err"][i] is not None]
            spread.append((max(vals) - min(vals), max(errs) if errs else None) if len(vals) == len(lin) else None)
        out[p] = spread
    return {"radii": sorted(lin), "r_over_R": rr, "spread": out}


def write_table(size, rows, log, argv, load_start, order):
    res = HERE / "results"
    res.mkdir(exist_ok=True)
    cmd = "python benchmarks/paper.py " + " ".join(argv)
    col = collapse(rows)
    _write_json(res / "paper.json", {"command": cmd, "size": size, "bed": BEDS[size], "v_f": V_F,
                                     "preparation": PREP, "runs": rows, "log": log, "collapse": col,
                                     "load_at_start": load_start, "load_at_end": _load()})
    names = [n for n in order if n in rows]
    any_row = rows[names[0]]
    pk = log.get(f"{size}/packing", {})
    L = [f"# The paper's checklist (PHYSICS.md 6) from granflow's DEM", "",
         f"Made by `{cmd}`.", "",
         f"**Reduced size (say so):** bed {BEDS[size]['width']:.2f} m wide x {BEDS[size]['depth']:.2f} m deep "
         f"(paper 0.90 x 0.70 m) to fit the machine's time: {any_row['n_grains']} grains (full size ~24,000); "
         f"all runs of this table share one packing (linear frictional preparation, passed with `packing=`). "
         f"Softer grains: v_f = {V_F:.0f} m/s instead of 300 m/s (v_f / v0 = {V_F / any_row['v0']:.0f}, the "
         f"paper's condition v_f >> v0), collision time d / v_f = {any_row['d_mean'] / V_F * 1e6:.0f} us, "
         f"dt = {any_row['dt_s'] * 1e6:.2f} us. Shorter preparation: 2 vibration cycles (Gamma = 2, 30 Hz) "
         f"instead of 0.3 s, settled at 0.01 m/s instead of 0.005 m/s, prepared at k_n = 2e4 and re-stiffened. "
         f"Runs stop when the intruder is at rest (or after {DURATION} s). v0 = {any_row['v0']} m/s, "
         f"intruder bronze disks as shipped. Fields: `coarse_grain(traj, dx = d/2 = "
         f"{any_row['grid_spacing_m'] * 1e3:.2f} mm)`, kernel width d, frames with v > 0.1 v0; "
         f"`analyse` defaults (box -1.5R..+4R, +-3R; frames with v > 0.15 v0, intruder submerged).", "",
         "| quantity | paper | " + " | ".join(n.replace("_", " ") for n in names) + " |",
         "|---|---|" + "---|" * len(names)]
    for key, (ptxt, _) in PAPER.items():
        cells = []
        for n in names:
            s = rows[n]["summary"]
            v = s.get(key)
            if key == "correlation_time_s":
                cells.append(_f(v and v * 1e3, "{:.2g} ms"))
            elif key.startswith("xi_") and v is not None:
                ci = s.get(key + "_ci") or [None, None]
                cells.append(f"{v:.2f} [{_f(ci[0], '{:.2f}')}, {_f(ci[1], '{:.2f}')}]")
            else:
                cells.append(_f(v))
        L.append(f"| {key} | {ptxt} | " + " | ".join(cells) + " |")
    L.append("| divergence zero within noise (computed) | yes | " +
             " | ".join("yes" if rows[n]["divergence_zero_within_noise"] else "no" for n in names) + " |")
    L.append("| corr(shear rate, A'_rms) over the box | 'well correlated' | " +
             " | ".join(_f(rows[n]["corr_shear_Ap_rms"], "{:.2f}") for n in names) + " |")
    L.append("| final penetration (lowest point, cm) | 42 (mu=0.8), 60 (mu=0), R = 6.35 cm | " +
             " | ".join(_f(rows[n]["final_depth_m"] * 100, "{:.1f}") +
                        ("" if rows[n]["stop_reason"] == "rest" else f" (not at rest: {rows[n]['stop_reason']})") +
                        (" BOTTOMED" if rows[n]["bottomed"] else "") for n in names) + " |")
    L.append("| depth at 50 ms / 100 ms after the start (cm) | - | " +
             " | ".join(f"{rows[n]['depth_at_50ms_m'] * 100:.1f} / {rows[n]['depth_at_100ms_m'] * 100:.1f}"
                        for n in names) + " |")
    L.append("| frames selected for A | - | " + " | ".join(str(rows[n]["n_selected"]) for n in names) + " |")
    L.append("| DEM wall time, s (load avg 1 min before) | - | " +
             " | ".join(_f(log.get(f"{size}/{n}", {}).get("wall_s"), "{:.0f}") +
                        f" ({_f((log.get(f'{size}/{n}', {}).get('load_before') or [None])[0], '{:.1f}')})"
                        for n in names) + " |")
    L.append("| engine particle-steps/s | - | " + " | ".join(_f(rows[n]["particle_steps_per_s"]) for n in names) + " |")
    L += ["", f"Packing: {_f(pk.get('wall_s'), '{:.0f}')} s wall (load {pk.get('load_before')}), "
          f"packing fraction {_f(pk.get('packing_fraction'), '{:.3f}')}, settled depth "
          f"{_f(pk.get('bed_depth_m'), '{:.3f}')} m (reused from the work folder when no time is given)."]
    pen = {n: rows[n] for n in names}
    for R in ("R635", "R318"):
        a, b = pen.get(f"{R}_linear"), pen.get(f"{R}_frictionless")
        if a and b:
            L.append(f"Penetration with / without friction, {R}: {a['final_depth_m'] * 100:.1f} / "
                     f"{b['final_depth_m'] * 100:.1f} cm, ratio {b['final_depth_m'] / a['final_depth_m']:.2f} "
                     f"(paper, R = 6.35 cm, full scale: 60 / 42 = 1.43)" +
                     ("; at least one of the two is not a final depth (see the table)" if
                      a["bottomed"] or b["bottomed"] or a["stop_reason"] != "rest" or b["stop_reason"] != "rest"
                      else "") + ".")
    if col:
        L += ["", f"**Collapse with R** (linear frictional runs {', '.join(col['radii'])}): largest difference "
              "between radii of each parameter at the same r/R (in brackets the larger fit uncertainty there).", "",
              "| r/R | " + " | ".join(PARAMETERS) + " |", "|---|" + "---|" * len(PARAMETERS)]
        for i, q in enumerate(col["r_over_R"]):
            L.append(f"| {q:g} | " + " | ".join(
                "-" if col["spread"][p][i] is None else
                f"{col['spread'][p][i][0]:.3f} ({_f(col['spread'][p][i][1], '{:.3f}')})" for p in PARAMETERS) + " |")
    L += ["", "Fit parameters against r/R (value +- standard error):", "",
          "| run | r/R | " + " | ".join(PARAMETERS) + " |", "|---|---|" + "---|" * len(PARAMETERS)]
    for n in names:
        f = rows[n]["fits"]
        for i, q in enumerate(f["r_over_R"]):
            if q in (1.5, 2.0, 3.0):
                L.append(f"| {n} | {q:g} | " + " | ".join(
                    f"{_f(f[p][i], '{:.3f}')} +- {_f(f[p + '_err'][i], '{:.3f}')}" for p in PARAMETERS) + " |")
    probs = [(n, p) for n in names for p in rows[n]["problems"]]
    if probs:
        L += ["", "What analyse could not compute:", ""] + [f"- {n}: {p}" for n, p in probs]
    notes = NOTES_FILE.read_text() if NOTES_FILE.exists() else ""
    if notes:
        L += ["", notes.strip()]
    (res / "paper.md").write_text("\n".join(L) + "\n")
    return "\n".join(L)


NOTES_FILE = HERE / "_work" / "paper" / "notes.md"  # hand-written notes on the disagreements, if any


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--size", choices=sorted(BEDS), default="small")
    ap.add_argument("--quick", action="store_true", help="the linear R = 6.35 cm run only, small bed")
    ap.add_argument("--only", nargs="*", help="run names to do (default all of the size)")
    ap.add_argument("--work", default=str(HERE / "_work" / "paper"))
    ap.add_argument("--progress", action="store_true", help="tqdm bars")
    ap.add_argument("--runs-only", action="store_true", help="DEM runs only, no analysis or table")
    args = ap.parse_args(argv)
    size = "small" if args.quick else args.size
    names = ["R635_linear"] if args.quick else args.only
    work = Path(args.work)
    work.mkdir(parents=True, exist_ok=True)
    load_start = _load()
    log = _read_json(work / "log.json")
    paths = run_all(size, names, work, log, progress=args.progress)
    if args.runs_only:
        return
    rows = {}
    order = [r[0] for r in RUNS[size]]
    for name in order:
        if name not in paths or not paths[name].exists():
            continue  # not run (--only) or being run by another invocation
        rows[name] = analyse_run(paths[name], work / size / f"{name}_field.nc")
        print(json.dumps({name: rows[name]["summary"]}, default=float), flush=True)
    print(write_table(size, rows, log, argv, load_start, order))


if __name__ == "__main__":
    main()
