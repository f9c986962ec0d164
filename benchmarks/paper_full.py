"""The paper's full table (issue 17): 4 intruders x 3 models with seed spreads, resumable over sessions.

    python benchmarks/paper.py --full [--quick] [--jobs 2] [--work DIR] [--only CASE ...] [--no-closure]
    python benchmarks/paper.py --full [--quick] --table-only

Every case is a shipped paper scene (dem/scenes/paper_<intruder>_<model>.toml) with its preparation
seed set; ``--full`` runs them as shipped (0.90 m x 0.90 m bed, v_f = 300 m/s, v0 = 4 m/s), the
R = 6.35 cm intruder with seeds 1-3 and the others with seed 1.  ``--quick`` proves the plumbing on a
reduced bed (QUICK: 0.32 m x 0.30 m, v_f = 40 m/s, v0 = 2 m/s, a short preparation, 0.12 s runs), the
R = 6.35 cm intruder with seeds 1-2: its table is labelled as such and says nothing about the paper.

Per case: the packing (dem.prepare, cached by its hash: shared by every intruder of one model and
seed), the DEM run (resumed from its checkpoint when interrupted), the analysis over the frames and
nodes the steady state reads (dem.coarse_grain.analysis_window), the drag law fitted to the
intruder's trajectory (compare.drag) and the final depth.  Each case's result is cached on disk as
``WORK/cases/CASE.json`` with the record of what made it (scene, packing hash, analysis settings,
code); a trajectory has its record beside it (``.CASE.nc.inputs.json``), as ``granflow batch``
keeps them.  A result or trajectory made from other inputs is refused, naming what changed, until it
is deleted.  The closure row renders the R = 6.35 cm linear seed-1 run, runs PIV on it and compares
it with its coarse-graining (benchmarks/closure.py's row).  The table gives mean +- seed spread
(sample standard deviation; one seed: the value alone) beside the paper's values and is written to
benchmarks/results/ as ``paper_full`` (``--quick``: ``paper_full_quick``), markdown and a JSON of every case.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import _common
import numpy as np
from _common import WORK, fmt_value, loadavg, machine_info, write_results

INTRUDERS = ("R635", "R318", "R1015", "ogive465")
MODELS = ("linear", "hertz", "frictionless")
SEEDS = {"full": {"R635": (1, 2, 3)}, "quick": {"R635": (1, 2)}}  # the other intruders: seed 1
QUICK = {"bed": {"width": 0.32, "depth": 0.30}, "contact": {"v_f": 40.0}, "intruder": {"v0": 2.0},
         "preparation": {"vibration_time": 2 / 30.0, "settle_speed": 0.01, "max_settle_time": 0.6, "k_n": 2.0e4},
         "run": {"duration": 0.12}}
ANALYSIS = {"dx_over_d": 0.5, "window": "analysis_window", "v_fraction": 0.15,
            "r_over_R": [1.25, 1.5, 1.75, 2.0, 2.25, 2.5, 2.75, 3.0], "drag_v_min_fraction": 0.25}
CLOSURE_CASE = "R635_linear_s1"
PAPER = {  # quantity: (the paper's statement, reference value or None) -- docs/physics.md §6
    "final_depth_cm": ("42 (mu = 0.8), 60 (mu = 0); R = 6.35 cm", None),
    "h0_over_D": ("~5 kg/m^2", 5.0),
    "xi_ar_over_R": ("0.25-0.7 (exp.); sims 0.45-1.3", None),
    "xi_br_over_R": ("~1.85 (exp.)", 1.85),
    "A_prime_rms_beneath": ("~0.1", 0.1),
    "A_prime_rms_max": ("< 0.2", 0.2),
    "max_shear_rate_over_v": ("~20 /m", 20.0),
    "inertial_number": ("~0.09", 0.09),
    "correlation_time_ms": ("~3 ms", 3.0),
    "divergence_rms_over_shear_rms": ("~0 (within noise)", 0.0),
}


class Refused(RuntimeError):
    """A cached output was made from other inputs."""


def cases(size: str) -> list[str]:
    return [f"{i}_{m}_s{s}" for i in INTRUDERS for m in MODELS for s in SEEDS[size].get(i, (1,))]


def case_scene(case: str, size: str):
    """The scene of a case: the shipped paper scene, its preparation seed, and (quick) the reductions."""
    from dem.scene import load_scene

    intr, model, seed = case.rsplit("_", 2)
    sc = load_scene(f"paper_{intr}_{model}").replace(preparation={"seed": int(seed[1:])})
    return sc.replace(**QUICK) if size == "quick" else sc


def _code(*packages) -> dict:
    import compare
    import dem
    from compare.outputs import code_digest
    from compare.provenance import granflow_version

    mods = {"compare": compare, "dem": dem}
    return {"granflow": granflow_version(), **{n: code_digest(Path(mods[n].__file__).parent) for n in packages}}


def run_record(sc) -> dict:
    """What makes a trajectory: the scene, its packing and the DEM code."""
    from dem.prepare import packing_hash

    return json.loads(json.dumps({"config": sc.config(), "packing": packing_hash(sc), "code": _code("dem")},
                                 default=str))


def _check(path: Path, old: dict | None, new: dict):
    """Refuse ``path`` when its record differs from ``new``, naming the change."""
    from compare.outputs import config_changes

    if old is None:
        raise Refused(f"{path} exists without a record of its inputs: move it away, or delete it to make it again.")
    if old != new:
        ch = config_changes(old, new)
        raise Refused(f"{path} was made from other inputs ({'; '.join(ch[:6])}{' ...' if len(ch) > 6 else ''}): "
                      "restore them, or delete it to make it again.")


def packing_for(sc, work: Path) -> dict:
    """Prepare (or reuse) the case's packing; its preparation time (s) when it was made here."""
    from dem.prepare import prepare

    t0, c0 = time.perf_counter(), time.process_time()
    pk = prepare(sc, cache_dir=work / "packings")
    a = pk.attrs
    return {"hash": str(a["hash"]), "cache_hit": bool(a.get("cache_hit")), "n_grains": pk.n_grains,
            "packing_fraction": float(a["packing_fraction"]), "bed_depth_m": float(a["bed_depth"]),
            "wall_s": float(a.get("prep_wall_s", np.nan)), "cpu_s": float(a.get("prep_cpu_s", np.nan)),
            "lookup_s": time.perf_counter() - t0, "lookup_cpu_s": time.process_time() - c0}, pk


def run_case(case: str, size: str, work: Path) -> dict:
    """The result of one case, from its cache when the same inputs made it (refused when others did)."""
    from compare.netcdf import atomic_path
    from compare.outputs import read_record, write_record

    sc = case_scene(case, size)
    rec = {**run_record(sc), "analysis": ANALYSIS, "analysis_code": _code("compare", "dem")}
    res_path = work / "cases" / f"{case}.json"
    if res_path.exists():
        old = json.loads(res_path.read_text())
        _check(res_path, old.get("record"), rec)
        return old["result"]
    traj = work / "runs" / f"{case}.nc"
    traj.parent.mkdir(parents=True, exist_ok=True)
    rec_path = traj.with_name(f".{traj.name}.inputs.json")
    run_rec = run_record(sc)
    if traj.exists() or traj.with_name(traj.name + ".parts").exists():
        _check(rec_path, read_record(rec_path), run_rec)
    prep, pk = packing_for(sc, work)
    dem = {}
    if not traj.exists():
        write_record(rec_path, run_rec)
        dem = _run(sc, traj, pk)
    result = {"case": case, "size": size, "packing": prep, "dem": dem, **analyse_case(traj)}
    res_path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(res_path) as tmp:
        tmp.write_text(json.dumps({"record": rec, "result": result}, indent=1, default=float))
    return result


def _run(sc, out: Path, pk) -> dict:
    from dem.engine import BlowUpError
    from dem.run import run_impact, salvage_parts

    ckpt = out.with_name(out.name + ".parts") / "checkpoint.npz"
    load0, t0, c0 = loadavg(), time.perf_counter(), time.process_time()
    stop = None
    try:
        run_impact(sc, out, packing=pk, resume=ckpt.exists())
    except BlowUpError as exc:  # e.g. an intruder at the floor: the frames before are good
        stop = str(exc).split(": ", 1)[-1].split(" The last good state")[0].strip()
        salvage_parts(out, stop=stop, wall=time.perf_counter() - t0)
    return {"wall_s": time.perf_counter() - t0, "cpu_s": time.process_time() - c0, "load_before": load0,
            "resumed": ckpt.exists(), "engine_stop": stop}


def analyse_case(traj_path: Path) -> dict:
    """Coarse-grain where the analysis reads, analyse, fit the drag law; JSON-able."""
    from compare.drag import fit_drag
    from compare.metrics import analyse
    from dem.coarse_grain import analysis_window, coarse_grain
    from dem.trajectory import open_trajectory

    traj = open_trajectory(traj_path, load=True)
    a = traj.attrs
    R, M = float(a["intruder_radius"]), float(a["intruder_mass"])
    d = float(2 * np.mean(traj["radius"].values[traj["kind"].values == 0]))
    t, zc, v = (traj[k].values.astype(float) for k in ("time", "intruder_z", "intruder_v_z"))
    out = {"final_depth_m": float(a["penetration_depth_m"]), "stop_reason": str(a.get("stop_reason", "?")),
           "time_end_s": float(t[-1]), "v_end": float(v[-1]), "bed_depth_m": float(a["bed_depth"]),
           "engine_wall_s": float(a.get("wall_time_s", np.nan)),
           "particle_steps_per_s": float(a.get("particle_steps_per_s", np.nan)), "intruder_mass_kg": M,
           "R": R, "n_grains": int((traj["kind"].values == 0).sum()), "problems": []}
    for static in (False, True):
        key = "drag_static" if static else "drag"
        try:
            out[key] = fit_drag(t, zc, v, mass=M, radius=R, static=static,
                                v_min_fraction=ANALYSIS["drag_v_min_fraction"]).as_dict()
        except ValueError as exc:
            out[key] = None
            out["problems"].append(f"{key}: {exc}")
    t0, c0 = time.perf_counter(), time.process_time()
    try:
        grid, frames = analysis_window(traj, dx=ANALYSIS["dx_over_d"] * d, v_fraction=ANALYSIS["v_fraction"])
        field = coarse_grain(traj, grid=grid, frames=frames)
        out["coarse_grain_s"], out["coarse_grain_cpu_s"] = time.perf_counter() - t0, time.process_time() - c0
        out["nodes"], out["frames_coarse_grained"] = int(grid.nx * grid.nz), int(frames.size)
        an = analyse(field, label=traj_path.stem, r_over_R=np.asarray(ANALYSIS["r_over_R"]))
        out["summary"] = {k: v for k, v in an.summary.items()}
        out["problems"] += list(an.problems)
        out["divergence_zero_within_noise"] = bool(an.kinematics.attrs.get("divergence_zero_within_noise", False))
    except Exception as exc:  # noqa: BLE001 - a case the analysis cannot reduce is a row of the table, not a crash
        out["summary"] = {}
        out["problems"].append(f"analysis: {type(exc).__name__}: {exc}")
    return out


def closure(size: str, work: Path) -> dict | None:
    """PIV of the rendered R = 6.35 cm linear seed-1 run against its coarse-graining (cached)."""
    from closure import closure_row

    from compare.netcdf import atomic_path, open_flowfield
    from dem.coarse_grain import coarse_grain
    from dem.trajectory import open_trajectory
    from piv.run import run_piv
    from piv.settings import PIVSettings
    from synthetic_data.camera import Camera
    from synthetic_data.video import render_trajectory
    from synthetic_data.workflows.demo import demo_camera

    traj_path = work / "runs" / f"{CLOSURE_CASE}.nc"
    if not traj_path.exists():
        return None
    st = PIVSettings(windows=(64, 32, 16), overlap=0.5)
    rec = {"run": run_record(case_scene(CLOSURE_CASE, size)), "piv": st.to_dict(), "render_seed": 1}
    if size == "full":  # the paper-like camera (1024 x 1024 px at 0.4 mm/px, synthetic_data/camera.py), not the
        rec["camera"] = "Camera()"  # whole 0.9 m bed; the quick bed fits a whole-bed camera of about that size
    rec = json.loads(json.dumps(rec, default=str))
    path = work / "cases" / "closure.json"
    if path.exists():
        old = json.loads(path.read_text())
        _check(path, old.get("record"), rec)
        return old["result"]
    traj = open_trajectory(traj_path, load=True)
    video, piv_path = work / "closure" / "video", work / "closure" / "piv.nc"
    t0 = time.perf_counter()
    if not (video / "granflow.json").exists():
        render_trajectory(traj, demo_camera(traj) if size == "quick" else Camera(fps=float(traj.attrs["output_fps"])),
                          video, seed=1)
    t_render = time.perf_counter() - t0
    t0 = time.perf_counter()
    if not piv_path.exists():
        run_piv(video, piv_path, settings=st, workers=1)
    t_piv = time.perf_counter() - t0
    piv = open_flowfield(piv_path)
    row = closure_row(piv, coarse_grain(traj, like=piv), label=f"{CLOSURE_CASE}: PIV 64-32-16, 50 % | kernel 1 d")
    row.update(render_s=t_render, piv_s=t_piv)
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps({"record": rec, "result": row}, indent=1, default=float))
    return row


# ------------------------------------------------------------------------------------- the table
def values(r: dict) -> dict:
    """The table's quantities of one case (None where not computed)."""
    s = r.get("summary", {})
    ct = s.get("correlation_time_s")
    return {"final_depth_cm": 100 * r["final_depth_m"],
            "h0_over_D": (r.get("drag") or {}).get("h0_over_D"),
            "xi_ar_over_R": s.get("xi_ar_over_R"), "xi_br_over_R": s.get("xi_br_over_R"),
            "A_prime_rms_beneath": s.get("A_prime_rms_beneath"), "A_prime_rms_max": s.get("A_prime_rms_max"),
            "max_shear_rate_over_v": s.get("max_shear_rate_over_v"), "inertial_number": s.get("inertial_number"),
            "correlation_time_ms": None if ct is None else 1e3 * ct,
            "divergence_rms_over_shear_rms": s.get("divergence_rms_over_shear_rms")}


def mean_spread(xs):
    xs = [x for x in xs if x is not None and np.isfinite(x)]
    if not xs:
        return None, None, 0
    return float(np.mean(xs)), (float(np.std(xs, ddof=1)) if len(xs) > 1 else None), len(xs)


def _cell(m, s, n, n_all, fmt="{:.3g}"):
    if m is None:
        return "-"
    txt = fmt.format(m) + (f" ± {fmt.format(s)}" if s is not None else "")
    return txt + (f" ({n}/{n_all})" if n < n_all else "")


def write_table(size: str, results: dict, clos: dict | None, argv, *, folder=None) -> str:
    groups = {}
    for case, r in results.items():
        groups.setdefault(case.rsplit("_", 1)[0], []).append(r)
    cols = [f"{i}_{m}" for i in INTRUDERS for m in MODELS if f"{i}_{m}" in groups]
    quick = size == "quick"
    L = [f"# The paper's table{' -- QUICK (plumbing proof on a reduced bed, not the paper)' if quick else ''}", "",
         f"Made by `python benchmarks/paper.py {' '.join(argv)}` (benchmarks/paper_full.py). "
         + ("**Quick variant**: bed 0.32 m x 0.30 m, v_f = 40 m/s, v0 = 2 m/s, 0.12 s runs, short preparation: "
            "these numbers prove the plumbing (seeds, cache, spreads, table) and are not comparable with the paper. "
            if quick else "Full size: the shipped paper scenes (0.90 m x 0.90 m bed, v_f = 300 m/s, v0 = 4 m/s). ")
         + "Cells: mean ± sample standard deviation over the seeds (seed count in the header; one seed: the value); "
         "(k/n): only k of the n seeds gave a value. Drag: M dv/dt = M g - h0 v^2 fitted from the centre 1 R deep "
         "until v < 0.25 v0 (compare.drag). Fields: coarse-grained at d/2 on the frames and nodes the analysis "
         "reads (dem.coarse_grain.analysis_window), kernel width d.", "",
         "| quantity | paper | " + " | ".join(f"{c.replace('_', ' ')} ({len(groups[c])})" for c in cols) + " |",
         "|---|---|" + "---|" * len(cols)]
    for key, (ptxt, _) in PAPER.items():
        cells = [_cell(*mean_spread([values(r)[key] for r in groups[c]]), len(groups[c])) for c in cols]
        L.append(f"| {key} | {ptxt} | " + " | ".join(cells) + " |")
    L.append("| divergence zero within noise (seeds) | yes | " + " | ".join(
        f"{sum(bool(r.get('divergence_zero_within_noise')) for r in groups[c])}/{len(groups[c])}" for c in cols) + " |")
    L.append("| h0/D with a static term f0 (kg/m^2); f0 (N) | - | " + " | ".join(
        _cell(*mean_spread([(r.get("drag_static") or {}).get("h0_over_D") for r in groups[c]]), len(groups[c]))
        + "; " + _cell(*mean_spread([(r.get("drag_static") or {}).get("f0") for r in groups[c]]), len(groups[c]))
        for c in cols) + " |")
    L.append("| stop (seeds) | - | " + " | ".join(", ".join(sorted({_stop(r) for r in groups[c]})) for c in cols) + " |")
    L.append("| grains; DEM wall / CPU per run (s) | - | " + " | ".join(
        f"{groups[c][0]['n_grains']}; {_cell(*mean_spread([r['dem'].get('wall_s') for r in groups[c]]), 0, '{:.0f}')}"
        f" / {_cell(*mean_spread([r['dem'].get('cpu_s') for r in groups[c]]), 0, '{:.0f}')}" for c in cols) + " |")
    L.append("| coarse-grain wall (s), nodes x frames | - | " + " | ".join(
        f"{_cell(*mean_spread([r.get('coarse_grain_s') for r in groups[c]]), 0, '{:.1f}')}, "
        f"{groups[c][0].get('nodes', '-')} x {groups[c][0].get('frames_coarse_grained', '-')}" for c in cols) + " |")
    preps = {r["packing"]["hash"]: r["packing"] for r in results.values() if not r["packing"]["cache_hit"]}
    if preps:
        w = [p["wall_s"] for p in preps.values()]
        c = [p["cpu_s"] for p in preps.values()]
        L += ["", f"Packings made: {len(preps)} (shared by every intruder of one model and seed), "
              f"{np.nanmean(w):.0f} s wall / {np.nanmean(c):.0f} s CPU each on average, packing fraction "
              f"{np.mean([p['packing_fraction'] for p in preps.values()]):.3f}."]
    if clos:
        L += ["", f"**Closure** ({clos['case']}): RMS of A_piv - A_dem over the box {clos['A_rms_diff']:.3f} "
              f"(noise RMS {clos['A_noise_rms']:.3f}); largest |difference| of a_r, b_r, a_theta, b_theta over "
              f"r >= 1.5 R: " + ", ".join(fmt_value(clos.get(f"max_abs_d_{p}"), "{:.3f}")
                                          for p in ("a_r", "b_r", "a_theta", "b_theta")) + "."]
    probs = [(c, p) for c, r in results.items() for p in r.get("problems", [])]
    if probs:
        L += ["", "What could not be computed:", ""] + [f"- {c}: {p}" for c, p in probs]
    stem = "paper_full_quick" if quick else "paper_full"
    return write_results(stem, L, {"results": results, "closure": clos}, default=float, machine=machine_info(),
                         results=folder)


def _stop(r):
    s = r["stop_reason"]
    return "rest" if s == "rest" else ("duration" if s == "duration" else "engine stop")


def _one(args):
    case, size, work = args
    try:
        return case, run_case(case, size, Path(work)), None
    except Refused as exc:
        return case, None, str(exc)


def main(argv=None):
    argv = sys.argv[1:] if argv is None else list(argv)
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--full", action="store_true", required=True)
    ap.add_argument("--quick", action="store_true", help="reduced beds, seeds 1-2: the plumbing proof")
    ap.add_argument("--work", default=None, help="work folder (default benchmarks/_work/paper_full[_quick])")
    ap.add_argument("--only", nargs="*", help="cases to run (default all), e.g. R635_linear_s2")
    ap.add_argument("--jobs", type=int, default=1, help="cases at once, one core each")
    ap.add_argument("--no-closure", action="store_true")
    ap.add_argument("--table-only", action="store_true", help="the table from the cached results only")
    a = ap.parse_args(argv)
    size = "quick" if a.quick else "full"
    work = Path(a.work) if a.work else WORK / f"paper_full{'_quick' if a.quick else ''}"
    work.mkdir(parents=True, exist_ok=True)
    todo = cases(size) if not a.only else a.only
    unknown = sorted(set(todo) - set(cases(size)))
    if unknown:
        sys.exit(f"--only {' '.join(unknown)}: not a case of the {size} table; cases: {' '.join(cases(size))}.")
    results, refused = {}, []
    if a.table_only:
        for c in cases(size):
            p = work / "cases" / f"{c}.json"
            if p.exists():
                results[c] = json.loads(p.read_text())["result"]
    else:
        # packings first (one per model and seed, in the order of the cases), then the runs
        jobs = [(c, size, str(work)) for c in todo]
        if a.jobs > 1:
            import multiprocessing as mp
            from concurrent.futures import ProcessPoolExecutor

            os.environ.update(_common.one_thread_env())  # inherited by the spawned workers
            with ProcessPoolExecutor(a.jobs, mp_context=mp.get_context("spawn")) as ex:
                done = list(ex.map(_one, jobs))
        else:
            done = [_one(j) for j in jobs]
        for case, res, err in done:
            if err:
                refused.append(err)
            else:
                results[case] = res
                print(json.dumps({case: values(res)}, default=float), flush=True)
    clos = None
    if not a.no_closure and (a.table_only or CLOSURE_CASE in results):
        try:
            clos = closure(size, work)
        except Refused as exc:
            refused.append(str(exc))
        if clos:
            clos["case"] = CLOSURE_CASE
    if results:  # a partial set (--only) must not overwrite the committed table
        print(write_table(size, results, clos, argv, folder=work if a.only else None))
    if refused:
        sys.exit("refused: " + " | ".join(refused))
    return 0


if __name__ == "__main__":
    sys.exit(main())
