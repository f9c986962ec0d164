"""CPU per simulated millisecond of the full-size paper impact (31,040 grains, v_f = 300 m/s, 4 m/s), on a
short window from the cached packing, one thread and two; the full run extrapolated from it.

    nice -n 10 python benchmarks/paper_impact_speed.py --ms 3 --threads 1 --packing /work/cache/packings/packing-000ee1b9d017e800.nc
    nice -n 10 python benchmarks/paper_impact_speed.py --ms 3 --threads 2 --packing ...   (the prep-6 paper bed)

Each call prints one JSON row (and keeps it in benchmarks/_work/paper_impact_speed/); the first output
frame (JIT or cache load, forces of the first state) is timed apart.  On a shared machine the two-thread
figure is a lower bound of the speed-up: say the load beside it.  ``--table`` writes
results/paper_impact_speed.md/.json from the kept rows (the speed-up of each two-thread row against the
one-thread row of the same window).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time

import _common


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default="paper_R635_linear")
    ap.add_argument("--ms", type=float, default=3.0, help="simulated ms of impact timed")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--packing", default=None, help="a packing file (default: the scene's, from the cache)")
    ap.add_argument("--full-ms", type=float, default=310.0, help="length of the full run to extrapolate to (ms)")
    ap.add_argument("--table", action="store_true", help="only write the results table from the kept rows")
    a = ap.parse_args(argv)
    work = _common.WORK / "paper_impact_speed"
    if a.table:
        return table(work)
    from dem.build import engine_for
    from dem.prepare import Packing, prepare
    from dem.run import frame_steps, place_intruder
    from dem.scene import load_scene

    sc = load_scene(a.scene)
    pk = Packing.load(a.packing) if a.packing else prepare(sc)
    if not a.packing and not pk.attrs.get("cache_hit"):
        print("warning: the packing was prepared, not taken from the cache", file=sys.stderr)
    dt, nper = frame_steps(sc)
    eng = engine_for(sc, pk.pos, pk.vel, pk.radius, pk.kind, intruder=place_intruder(sc, pk.pos, pk.radius, pk.kind),
                     omega=pk.omega, threads=a.threads)
    eng.dt = eng.prm[0] = dt
    w0, c0 = time.perf_counter(), time.process_time()
    eng.step(nper, record=True)
    first = (time.perf_counter() - w0, time.process_time() - c0)
    frames = max(1, int(round(a.ms * 1e-3 * sc.run.output_fps)))
    w0, c0, l0 = time.perf_counter(), time.process_time(), os.getloadavg()[0]
    for _ in range(frames):
        eng.step(nper, record=True)
    wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    sim_ms = frames * nper * dt * 1e3
    n = pk.n_grains
    row = {"scene": a.scene, "grains": n, "threads": eng.threads, "sim_ms": sim_ms, "steps": frames * nper,
           "wall_s": wall, "cpu_s": cpu, "cpu_s_per_ms": cpu / sim_ms, "wall_s_per_ms": wall / sim_ms,
           "psteps_cpu": frames * nper * n / cpu, "psteps_wall": frames * nper * n / wall,
           "first_frame_wall_s": first[0], "first_frame_cpu_s": first[1],
           "full_run_cpu_min": cpu / sim_ms * a.full_ms / 60, "full_ms": a.full_ms,
           "depth_m": float(eng.q[1] + sc.intruder.radius), "speed_m_s": float(math.hypot(eng.u[0], eng.u[1])),
           "load_start": l0, "load_end": os.getloadavg()[0]}
    work.mkdir(parents=True, exist_ok=True)
    _common.write_json(work / f"{a.scene}_{eng.threads}threads_{a.ms:g}ms.json", row, indent=2)
    print(json.dumps(row, indent=1))
    return 0


def table(work) -> int:
    rows = [_common.read_json(p) for p in sorted(work.glob("*.json"))]
    if not rows:
        raise SystemExit(f"paper_impact_speed: no rows in {work}: run it with --threads 1 and --threads 2 first")
    one = {(r["scene"], round(r["sim_ms"], 6)): r for r in rows if r["threads"] == 1}
    lines = ["# The full-size paper impact: time per simulated millisecond", "",
             "`python benchmarks/paper_impact_speed.py --ms MS --threads T --packing FILE`, then `--table`: the "
             "scene's bed from a packing file, the intruder placed at the surface at v0, MS of impact after a first "
             "output frame timed apart (JIT or cache load). Wall time is the figure on a quiet machine (load < 1); "
             "on a shared one only the one-thread CPU time means anything (the OpenMP threads spin at the step's "
             "barriers). 'full run': the time per ms times --full-ms (the frictional run's time to rest).", "",
             "| scene | grains | threads | simulated ms | steps | wall s | CPU s | wall s per ms | particle-steps/s (wall) "
             "| speed-up (wall) | full run, wall min | load start / end |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in sorted(rows, key=lambda r: (r["scene"], r["sim_ms"], r["threads"])):
        base = one.get((r["scene"], round(r["sim_ms"], 6)))
        up = f"{base['wall_s'] / r['wall_s']:.2f}" if base and r["threads"] > 1 else ""
        lines.append(f"| {r['scene']} | {r['grains']} | {r['threads']} | {r['sim_ms']:.2f} | {r['steps']} | "
                     f"{r['wall_s']:.1f} | {r['cpu_s']:.1f} | {r['wall_s_per_ms']:.2f} | {r['psteps_wall']:.3g} | {up} | "
                     f"{r['wall_s_per_ms'] * r['full_ms'] / 60:.1f} | {r['load_start']:.2f} / {r['load_end']:.2f} |")
    _common.write_results("paper_impact_speed", lines, {"rows": rows}, machine=_common.machine_info())
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
