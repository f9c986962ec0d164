"""Run time against error for the whole pipeline on the demo scene.

    python benchmarks/pipeline_cost.py [--work DIR] [--quick] [--workers 2] [--no-stages]

Two questions, one table (benchmarks/results/pipeline_cost.md, raw numbers in pipeline_cost.json):

1. What the DEM accuracy settings cost and buy: the demo scene is run with the contact stiffness
   ``contact.v_f`` = 20 / 40 / 80 m/s (at the demo's ``run.dt_fraction`` = 1/50) and with
   ``run.dt_fraction`` = 1/25 / 1/50 / 1/100 (at the demo's v_f = 40 m/s).  Each trajectory is
   coarse-grained on one bed grid (spacing half a mean diameter, default kernel width = one
   diameter) and reduced by ``compare.metrics.analyse``; the fit parameters a_r, b_r, a_theta,
   b_theta at r = 1.5, 2, 3 R and xi_ar/R are compared with the stiffest run of the stiffness
   series (v_f = 80 m/s) and the finest run of the time-step series (dt_fraction = 1/100).  Two
   runs at v_f = 40.4 and 39.6 m/s (1 %: nothing physical) measure the run-to-run scatter of one
   chaotic realisation, the floor below which a difference means nothing; differences are also
   given in units of the two fits' standard errors (``max abs d / sigma``).
   Every run starts from the shipped, pre-settled demo packing (dem/packings/demo.nc), passed
   as ``run_impact(..., packing=...)``: the packing's cache hash includes the contact and the
   time step, so without it each variant would be prepared from scratch (minutes).  That
   packing was settled at v_f = 40 m/s; stiffer or softer runs start from its overlaps and
   re-equilibrate in the first collision times (the bed is at rest, the pressure at 20 cm depth
   is small).
2. Which stage dominates the default demo's time: DEM (the v_f = 40, 1/50 run above, which is the
   shipped demo scene), render, PIV (default settings, ``--workers`` processes), coarse-graining on
   the PIV grid, and the comparison report; each timed here, on this machine.

PIV windows and kernel width are covered by benchmarks/closure.py.  Resumable: trajectories,
video, PIV and fields already in the work folder are reused (their recorded times are kept in
``DIR/times.json``).  os.getloadavg() is recorded with every figure: the machine is shared.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
from _common import RESULTS, WORK, fmt_value, loadavg, machine_info, read_json, write_json, write_results

from compare.metrics import PARAMETERS, analyse
from compare.netcdf import open_flowfield, write_flowfield
from dem.coarse_grain import coarse_grain
from dem.prepare import PACKING_DIR, Packing
from dem.run import run_impact
from dem.scene import load_scene
from dem.trajectory import open_trajectory

RADII_AT = (1.5, 2.0, 3.0)  # r / R where the parameters are compared
CASES = {  # name: (series, scene changes)
    "v_f=20": ("stiffness", {"contact": {"v_f": 20.0}}),
    "v_f=40 (demo)": ("both", {}),
    "v_f=80": ("stiffness", {"contact": {"v_f": 80.0}}),
    "dt=1/25": ("time step", {"run": {"dt_fraction": 1 / 25}}),
    "dt=1/100": ("time step", {"run": {"dt_fraction": 1 / 100}}),
    # a 1 % change of stiffness changes nothing physical: the difference is the chaotic run-to-run
    # scatter of one realisation, the floor below which no difference above means anything
    "v_f=40.4 (1 %)": ("chaos floor", {"contact": {"v_f": 40.4}}),
    "v_f=39.6 (-1 %)": ("chaos floor", {"contact": {"v_f": 39.6}}),
}
REFERENCE = {"stiffness": "v_f=80", "time step": "dt=1/100", "chaos floor": "v_f=40 (demo)"}
ORDER = ["v_f=40 (demo)", "v_f=20", "dt=1/25", "v_f=80", "dt=1/100", "v_f=40.4 (1 %)",
         "v_f=39.6 (-1 %)"]  # cheapest first after the demo
QUICK = ["v_f=40 (demo)", "v_f=20", "v_f=80"]


def _slug(name):
    return name.split(" ")[0].replace("=", "").replace("/", "_").replace(".", "p")


def _times(work):
    return read_json(work / "times.json")


def _save_times(work, times):
    write_json(work / "times.json", times)


def run_case(name, base, packing, work, times, *, progress):
    """DEM run of one variant (reused if its trajectory exists); returns the trajectory path."""
    series, changes = CASES[name]
    scene = base.replace(**changes) if changes else base
    out = work / f"traj_{_slug(name)}.nc"
    if not out.exists():
        load0 = loadavg()
        t0 = time.perf_counter()
        run_impact(scene, out, packing=packing, progress=progress)
        times[f"dem {name}"] = {"wall_s": time.perf_counter() - t0, "load_before": load0, "load_after": loadavg()}
        _save_times(work, times)
    return out, scene


def fit_row(traj_path, dx):
    traj = open_trajectory(traj_path, load=True)
    t0 = time.perf_counter()
    field = coarse_grain(traj, dx=dx)
    t_cg = time.perf_counter() - t0
    an = analyse(field, label=traj_path.stem)
    dec = an.decomposition
    rr = dec["r_over_R"].values
    row = {"coarse_grain_s": t_cg, "xi_ar_over_R": an.summary["xi_ar_over_R"],
           "xi_br_over_R": an.summary["xi_br_over_R"], "penetration_depth_m": an.summary["penetration_depth_m"],
           "A_prime_rms_beneath": an.summary["A_prime_rms_beneath"], "n_selected": int(an.steady.attrs["n_selected"]),
           "frames": int(traj.sizes["time"]), "engine_wall_s": float(traj.attrs.get("wall_time_s", np.nan)),
           "particle_steps_per_s": float(traj.attrs.get("particle_steps_per_s", np.nan)),
           "dt_s": float(traj.attrs["dt"]), "k_n": float(traj.attrs["k_n"])}
    for p in PARAMETERS:
        for q in RADII_AT:
            k = int(np.argmin(np.abs(rr - q)))
            row[f"{p}@{q:g}R"] = float(dec[p].values[k]) if abs(rr[k] - q) < 1e-6 else None
            row[f"{p}_err@{q:g}R"] = float(dec[p + "_err"].values[k]) if abs(rr[k] - q) < 1e-6 else None
    return row


def demo_stages(traj_path, work, times, *, workers, progress):
    """Render, PIV, coarse-grain on the PIV grid, report: the default demo's later stages, each timed."""
    from compare.report import write_report
    from piv.run import run_piv
    from synthetic_data.video import render_trajectory
    from synthetic_data.workflows.demo import demo_camera

    traj = open_trajectory(traj_path)
    video, piv_path, dem_path = work / "video", work / "piv.nc", work / "dem_on_piv.nc"

    def stage(key, done, fn):
        if key in times and done():
            return
        load0 = loadavg()
        t0 = time.perf_counter()
        fn()
        times[key] = {"wall_s": time.perf_counter() - t0, "load_before": load0, "load_after": loadavg()}
        _save_times(work, times)

    scene_seed = load_scene("demo").preparation.seed
    stage("render", lambda: (video / "granflow.json").exists(),
          lambda: render_trajectory(traj, demo_camera(traj), video, progress=progress, seed=scene_seed))
    stage("piv", piv_path.exists, lambda: run_piv(video, piv_path, workers=workers, progress=progress))
    piv = open_flowfield(piv_path)
    stage("coarse-grain", dem_path.exists,
          lambda: write_flowfield(coarse_grain(traj, like=piv, progress=progress), dem_path))
    dem = open_flowfield(dem_path)
    stage("compare", (work / "report" / "report.html").exists,
          lambda: write_report([piv, dem], work / "report", labels=["piv", "dem"], progress=progress))


def _fmt(x, f="{:.3f}"):
    return fmt_value(x, f)


def write_tables(rows, times, stages_done, argv, load_start, load_end=None, machine=None):
    """pipeline_cost.md and .json in benchmarks/results; ``machine``: machine_info() of the runs'
    machine (the saved one when the table is rewritten), its line goes under the table."""
    data = {"command": "python benchmarks/pipeline_cost.py " + " ".join(argv), "rows": rows, "times": times,
            "load_at_start": load_start, "load_at_end": load_end or loadavg()}
    demo = rows.get("v_f=40 (demo)")
    lines = ["# Pipeline cost: run time against error, demo scene", "",
             "Made by `python benchmarks/pipeline_cost.py " + " ".join(argv) + "`. Machine: 2 cores, shared with "
             "other engineers' jobs; the load average (1, 5, 15 min) is given beside each time. DEM wall times "
             "include the engine's set-up and JIT from the numba cache; `engine s` is the engine's own record "
             "(stepping and output only).", "",
             "Every run starts from the shipped demo packing (passed as `packing=`, no preparation; it was "
             "settled at v_f = 40 m/s). Fields: `coarse_grain(traj, dx = d/2)` on the bed grid, default kernel "
             "width (d), `analyse` with its defaults. Differences are against the stiffest run of the "
             "stiffness series (v_f = 80 m/s, dt = 1/50 tau_c) and the finest run of the time-step series "
             "(dt = 1/100 tau_c, v_f = 40 m/s); +- is the reference's own fit uncertainty, the scale below "
             "which a difference is noise.", "",
             "PIV windows and the coarse-graining kernel width, the other accuracy settings, are measured by "
             "benchmarks/closure.py (results/closure.md) and not repeated here. The JIT compile time is not in "
             "these figures: the numba cache was warm (wall - engine s = set-up, cache load and packing I/O).", "",
             "## DEM stiffness and time step", "",
             "| run | series | dt (us) | DEM wall s (load) | engine s | particle-steps/s | frames | "
             "penetration (cm) | xi_ar/R | " +
             " | ".join(f"d {p}@{q:g}R" for q in RADII_AT for p in PARAMETERS) + " | max abs d | max abs d / sigma | d xi_ar/R |",
             "|---|---|---|---|---|---|---|---|---|" + "---|" * (len(RADII_AT) * len(PARAMETERS) + 3)]
    maxd, maxz = {}, {}
    for name in ORDER:
        if name not in rows:
            continue
        r = rows[name]
        t = times.get(f"dem {name}", {})
        series = CASES[name][0]
        refs = [REFERENCE[s] for s in (("stiffness", "time step") if series == "both" else (series,))]
        for ref in refs:
            if ref not in rows:
                continue
            rf = rows[ref]
            diffs, absd, zsc = [], [], []
            for q in RADII_AT:
                for p in PARAMETERS:
                    a, b = r.get(f"{p}@{q:g}R"), rf.get(f"{p}@{q:g}R")
                    diffs.append("-" if a is None or b is None else
                                 ("ref ±" + _fmt(rf.get(f"{p}_err@{q:g}R"), "{:.3f}")) if name == ref else
                                 f"{a - b:+.3f}")
                    if a is not None and b is not None and name != ref:
                        absd.append(abs(a - b))
                        ea, eb = r.get(f"{p}_err@{q:g}R"), rf.get(f"{p}_err@{q:g}R")
                        if ea and eb:
                            zsc.append(abs(a - b) / np.hypot(ea, eb))
            dxi = ("ref" if name == ref else
                   _fmt(None if r["xi_ar_over_R"] is None or rf["xi_ar_over_R"] is None
                        else r["xi_ar_over_R"] - rf["xi_ar_over_R"], "{:+.2f}"))
            lines.append(f"| {name} | {series if series != 'both' else 'vs ' + ref} | {r['dt_s'] * 1e6:.2f} | "
                         f"{_fmt(t.get('wall_s'), '{:.0f}')} ({_fmt((t.get('load_before') or [None])[0], '{:.1f}')}) | "
                         f"{r['engine_wall_s']:.0f} | {r['particle_steps_per_s']:.3g} | {r['frames']} | "
                         f"{_fmt(r['penetration_depth_m'] and r['penetration_depth_m'] * 100, '{:.2f}')} | "
                         f"{_fmt(r['xi_ar_over_R'], '{:.2f}')} | " + " | ".join(diffs) +
                         f" | {'ref' if name == ref else _fmt(max(absd) if absd else None)} | "
                         f"{'ref' if name == ref else _fmt(max(zsc) if zsc else None, '{:.1f}')} | {dxi} |")
            if name != ref and absd:
                maxd[(name, ref)] = max(absd)
                maxz[(name, ref)] = max(zsc) if zsc else float("nan")
    floor = [v for (n, _), v in maxd.items() if CASES[n][0] == "chaos floor"]
    if floor:
        fl = max(floor)
        flz = max(v for (n, _), v in maxz.items() if CASES[n][0] == "chaos floor")
        lines += ["", f"Reading: runs that differ by 1 % in stiffness (nothing physical) differ by up to "
                  f"{fl:.3f} in a fit parameter ({flz:.1f} sigma, sigma = the two fits' standard errors in "
                  "quadrature): that is the run-to-run (chaotic) scatter of one realisation at this size, "
                  f"estimated from {len(floor)} pairs only. " + "; ".join(
                      f"{n} vs {ref}: max |d| {v:.3f}, {maxz[(n, ref)]:.1f} sigma "
                      f"({'a real change' if maxz[(n, ref)] > 2.5 else 'not distinguishable from noise'})"
                      for (n, ref), v in maxd.items() if CASES[n][0] != "chaos floor") +
                  ". (The largest of 12 |d|/sigma is about 2 from noise alone; above 2.5 is read as a real change.) "
                  "Cost: the number of steps is proportional to 1/dt (dt column); wall times also carry the load of "
                  "the shared machine (compare the particle-steps/s column: the 1 % runs ran beside another "
                  "engineer's jobs), so read the cost from dt and particle-steps/s, the wall time as measured."]
    if demo is not None:
        lines += ["", "Absolute values of the demo run (v_f = 40 m/s, dt = 1/50): " + ", ".join(
            f"{p}@{q:g}R = {_fmt(demo[f'{p}@{q:g}R'])} ± {_fmt(demo[f'{p}_err@{q:g}R'])}"
            for q in RADII_AT for p in PARAMETERS) + "."]
    if stages_done:
        keys = ["dem v_f=40 (demo)", "render", "piv", "coarse-grain", "compare"]
        tot = sum(times[k]["wall_s"] for k in keys if k in times)
        lines += ["", "## Where the default demo's time goes", "",
                  "| stage | wall s | share | load average before |", "|---|---|---|---|"]
        for k in keys:
            if k in times:
                lines.append(f"| {k.replace('dem v_f=40 (demo)', 'DEM run')} | {times[k]['wall_s']:.1f} | "
                             f"{100 * times[k]['wall_s'] / tot:.0f} % | {times[k]['load_before']} |")
        lines.append(f"| total | {tot:.1f} | 100 % | |")
    return write_results("pipeline_cost", lines, data, machine=machine)


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--work", default=str(WORK / "paper" / "pipeline_cost"), help="scratch folder (resumable)")
    ap.add_argument("--workers", type=int, default=2, help="PIV worker processes of the stage timing")
    ap.add_argument("--quick", action="store_true", help="the stiffness series only, no stage timing")
    ap.add_argument("--no-stages", action="store_true", help="skip the render/PIV/report stage timing")
    ap.add_argument("--progress", action="store_true", help="tqdm bars")
    ap.add_argument("--table-only", action="store_true",
                    help="rewrite the markdown table from results/pipeline_cost.json (no runs)")
    args = ap.parse_args(argv)
    if args.table_only:
        data = json.loads((RESULTS / "pipeline_cost.json").read_text())
        old_argv = data["command"].split()[2:]
        print(write_tables(data["rows"], data["times"], "piv" in data["times"], old_argv, data["load_at_start"],
                           data.get("load_at_end"), machine=data.get("machine")))
        return
    work = Path(args.work)
    work.mkdir(parents=True, exist_ok=True)
    load_start = loadavg()
    times = _times(work)
    base = load_scene("demo")
    packing = Packing.load(PACKING_DIR / "demo.nc")
    dx = 0.5 * base.d_mean
    names = QUICK if args.quick else ORDER
    rows = {}
    for name in names:
        path, _ = run_case(name, base, packing, work, times, progress=args.progress)
        rows[name] = fit_row(path, dx)
        print(json.dumps({name: rows[name]}), flush=True)
        write_tables(rows, times, False, argv, load_start, machine=machine_info())
        if name == "v_f=40 (demo)" and not (args.quick or args.no_stages):
            demo_stages(path, work, times, workers=args.workers, progress=args.progress)
    print(write_tables(rows, times, not (args.quick or args.no_stages), argv, load_start, machine=machine_info()))


if __name__ == "__main__":
    main()
