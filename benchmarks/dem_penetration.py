"""Final penetration depth with and without grain friction (the paper: ~42 cm vs ~60 cm, R = 6.35 cm).

Runs a scene and its frictionless twin (grain mu = 0; walls keep theirs), each on its own prepared
bed, to rest, and reports final depth, simulated time, wall time (preparation separately) and
particle-steps per second.  The default is the demo scene (small, ~1 min); the paper-scale
comparison is

    python benchmarks/dem_penetration.py --scene paper_R635_linear --twin paper_R635_frictionless

(~24,000 grains at v_f = 300 m/s; add --parallel to run both models at once, one core each).  Runs
live in benchmarks/_work/penetration/<scene>/: a finished run is reused, an interrupted one resumes.
Writes benchmarks/results/dem_penetration_<scene>.md and .json.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import _common
import numpy as np
from _common import machine_info, write_results


def one_model(label, scene_ref, contact_override, workdir, progress, intruder_override=None):
    """Prepare (or reuse) the bed of one model and run its impact to the stop rule; resumable."""
    from dem.engine import BlowUpError
    from dem.prepare import prepare
    from dem.run import run_impact, salvage_parts
    from dem.scene import load_scene
    from dem.trajectory import open_trajectory

    s = load_scene(scene_ref)
    if contact_override:
        s = s.replace(contact=contact_override)
    if intruder_override:
        s = s.replace(intruder=intruder_override)
    t0 = time.perf_counter()
    pk = prepare(s, progress=progress)
    t_prep = time.perf_counter() - t0
    out = Path(workdir) / f"{label}.nc"
    if not out.exists():  # a finished run is kept; an interrupted one resumes from its checkpoint
        ckpt = out.with_name(out.name + ".parts") / "checkpoint.npz"
        t0 = time.perf_counter()
        try:
            run_impact(s, out, packing=pk, progress=progress, resume=ckpt.exists())
        except BlowUpError as exc:
            # an intruder that reaches the bottom at speed: the engine stops; keep the frames before
            salvage_parts(out, stop=str(exc).split(":")[0] + " (intruder at the bottom)",
                          wall=time.perf_counter() - t0)
    ds = open_trajectory(out)
    row = {"label": label, "mu": s.contact.mu, "depth_m": float(ds.attrs["penetration_depth_m"]),
           "sim_time_s": float(ds["time"].values[-1]), "run_wall_s": float(ds.attrs["wall_time_s"]),
           "prep_wall_s": t_prep, "prep_cached": bool(pk.attrs.get("cache_hit")),
           "particle_steps_per_s": float(ds.attrs.get("particle_steps_per_s", np.nan)),
           "stop": str(ds.attrs["stop_reason"]), "n_grains": pk.n_grains, "load": os.getloadavg()[0],
           "threads": os.environ.get("NUMBA_NUM_THREADS", "all")}
    ds.close()
    return row


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default="demo")
    ap.add_argument("--twin", default=None, help="frictionless scene (default: the scene with contact mu = 0)")
    ap.add_argument("--parallel", action="store_true",
                    help="run the two models at once, one core each (NUMBA_NUM_THREADS=1 in each)")
    ap.add_argument("--intruder-thickness", type=float, default=None,
                    help="override the intruder's thickness (m) in both models (its mass is density x area x thickness)")
    ap.add_argument("--progress", action="store_true")
    a = ap.parse_args(argv)
    from dem.scene import load_scene

    sc = load_scene(a.scene)
    jobs = [("frictional", a.scene, None),
            ("frictionless", a.twin, None) if a.twin else ("frictionless", a.scene, {"mu": 0.0})]
    io = {"thickness": a.intruder_thickness} if a.intruder_thickness else None
    if io:
        sc = sc.replace(intruder=io)
    tag = sc.name + (f"_thickness{a.intruder_thickness * 1e3:g}mm" if io else "")
    workdir = _common.WORK / "penetration" / tag
    workdir.mkdir(parents=True, exist_ok=True)
    if a.parallel:
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor

        os.environ["NUMBA_NUM_THREADS"] = "1"  # inherited by the spawned workers before numba loads
        with ProcessPoolExecutor(2, mp_context=mp.get_context("spawn")) as ex:
            futs = [ex.submit(one_model, *j, workdir, a.progress, io) for j in jobs]
            rows = [f.result() for f in futs]
    else:
        rows = [one_model(*j, workdir, a.progress, io) for j in jobs]
    machine = machine_info()
    _common.write_json(_common.RESULTS / f"dem_penetration_{tag}.json", rows, indent=2)
    md = [f"# Penetration with and without friction: {sc.name}", "",
          f"{rows[0]['n_grains']} grains, intruder R = {sc.intruder.radius} m, {sc.intruder.thickness} m thick, at v0 = {sc.intruder.v0} m/s, "
          f"model {sc.contact.model}. Command: `python benchmarks/dem_penetration.py {' '.join(sys.argv[1:]) or '--scene demo'}`.", "",
          "| grains | mu | final depth (m) | simulated (s) | stop | run wall (s) | particle-steps/s | prep wall (s) | threads | load |",
          "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        md.append(f"| {r['label']} | {r['mu']:g} | {r['depth_m']:.4g} | {r['sim_time_s']:.3g} | {r['stop']} | "
                  f"{r['run_wall_s']:.3g} | {r['particle_steps_per_s']:.3g} | {r['prep_wall_s']:.3g}"
                  f"{' (cached)' if r['prep_cached'] else ''} | {r['threads']} | {r['load']:.2f} |")
    from compare.provenance import granflow_version

    md += ["", f"granflow {granflow_version()}.", "", f"frictionless / frictional depth: {rows[1]['depth_m'] / rows[0]['depth_m']:.2f} "
           "(paper, R = 6.35 cm: ~60 / ~42 = 1.43)"]
    print(write_results(f"dem_penetration_{tag}", md, machine=machine))
    return 0


if __name__ == "__main__":
    sys.exit(main())
