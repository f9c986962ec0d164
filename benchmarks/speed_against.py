"""This tree's speed against another tree's (a refactor's before), side by side in one run.

Two workloads, each in a fresh process pinned to one core, the trees alternating round by round
so that a change in the machine's load falls on both:

- ``piv_pair``: one 1024² pair of 8-bit particle images with 1 % noise (a uniform 3.3, -1.7 px shift),
  default settings, nodes every 8 px: the median of 5 warm ``correlate_pair`` calls;
- ``dem_steps``: this tree's shipped demo bed (2,299 grains, walls, intruder at 1.5 m/s) in both trees,
  3,000 steps on one thread: the time of the stepping alone.  ``--dem-variant`` steps it with other
  contact laws too (each its own stepper, so its own JIT): ``demo`` (the shipped scene: linear, friction,
  disk), ``hertz``, ``frictionless`` (grains and walls), ``ogive`` (a 2 cm tail); a row each.

JIT time is not run time: each tree first runs with an empty numba cache (the compile time is its
first call) and then with that cache warm.  Use it with ``behaviour_fingerprint.py`` (same values)
to show a refactor changed neither what nor how fast.

    python benchmarks/speed_against.py --against /path/to/other/tree [--rounds 5]
        [--dem-variant demo hertz ...] [--only dem_steps]

Writes benchmarks/results/speed_against.md and .json.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
from pathlib import Path

from _common import ROOT, machine_info, run_pinned, write_results

# the workloads import through either layout, so that a tree from before a move can be timed
PIV = r'''
import json, sys, time
try:
    from piv.pair import correlate_pair
except ImportError:
    from piv.correlate import correlate_pair
import numpy as np
from piv.settings import PIVSettings
from synthetic_data.flows import Uniform
from synthetic_data.pairs import particle_image_pair
a, b = particle_image_pair(Uniform(dcol=3.3, drow=-1.7), (1024, 1024), seed=7, noise=0.01, bit_depth=8)
cols, rows = np.meshgrid(7.5 + 8 * np.arange(127), 7.5 + 8 * np.arange(127))
s = PIVSettings()
t = time.perf_counter(); r = correlate_pair(a, b, cols=cols, rows=rows, settings=s); first = time.perf_counter() - t
runs = []
for _ in range(5):
    t = time.perf_counter(); correlate_pair(a, b, cols=cols, rows=rows, settings=s); runs.append(time.perf_counter() - t)
print(json.dumps({"first_s": first, "run_s": sorted(runs)[2], "check": float(np.nansum(r.dcol))}))
'''

DEM = r'''
import dataclasses, json, os, time
from dem.build import engine_for
from dem.prepare import Packing
from dem.run import place_intruder
from dem.scene import load_scene
sc = load_scene("demo")
for part, changes in json.loads(os.environ["SPEED_AGAINST_DEM_VARIANT"]).items():  # {"contact": {"mu": 0.0}}
    sc = dataclasses.replace(sc, **{part: dataclasses.replace(getattr(sc, part), **changes)})
pk = Packing.load(os.environ["SPEED_AGAINST_PACKING"])  # both trees step the same bed
intr = place_intruder(sc, pk.pos, pk.radius, pk.kind)
eng = engine_for(sc, pk.pos, pk.vel, pk.radius, pk.kind, intruder=intr, omega=pk.omega, threads=1)
t = time.perf_counter(); eng.step(1); first = time.perf_counter() - t
eng.step(200)
t = time.perf_counter(); eng.step(3000); run = time.perf_counter() - t
print(json.dumps({"first_s": first, "run_s": run, "check": float(abs(eng.state_dict()["pos"]).sum())}))
'''

# the scene changes of each --dem-variant: each flips a compile-time switch of the stepper
DEM_VARIANTS = {
    "demo": {},
    "hertz": {"contact": {"model": "hertz"}},
    "frictionless": {"contact": {"mu": 0.0}, "walls": {"mu": 0.0}},
    "ogive": {"intruder": {"shape": "ogive", "tail_length": 0.02}},
}


def workloads(dem_variants) -> dict:
    """Workload name -> (script, extra environment)."""
    out = {"piv_pair": (PIV, {})}
    for v in dem_variants:
        name = "dem_steps" if v == "demo" else f"dem_steps[{v}]"
        out[name] = (DEM, {"SPEED_AGAINST_DEM_VARIANT": json.dumps(DEM_VARIANTS[v])})
    return out


def run_once(tree: Path, script: str, cache: str, extra_env: dict) -> dict:
    env = dict(os.environ, PYTHONPATH=str(tree), NUMBA_CACHE_DIR=cache, PYTHONDONTWRITEBYTECODE="1",
               SPEED_AGAINST_PACKING=str(ROOT / "dem" / "packings" / "demo.nc"), **extra_env)
    out = run_pinned([sys.executable, "-c", script], 0, env=env, capture_output=True, text=True, cwd=tree)  # 1 thread
    if out.returncode:
        raise SystemExit(f"{tree}: workload failed:\n{out.stderr[-2000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--against", type=Path, required=True, help="the other tree (e.g. a worktree of the old commit)")
    p.add_argument("--rounds", type=int, default=5)
    p.add_argument("--dem-variant", nargs="+", choices=list(DEM_VARIANTS), default=["demo"],
                   help="the DEM bed's contact laws, one dem_steps row each (default: demo)")
    p.add_argument("--only", choices=["piv_pair", "dem_steps"], help="run only this workload")
    args = p.parse_args()
    work = {w: v for w, v in workloads(args.dem_variant).items() if args.only is None or w.startswith(args.only)}
    trees = {"this": ROOT, "against": args.against.resolve()}
    res = {w: {t: {"cold_first_s": None, "warm_first_s": [], "run_s": []} for t in trees} for w in work}
    with tempfile.TemporaryDirectory(prefix="speed_against_") as tmp:
        for w, (script, extra) in work.items():
            caches = {t: os.path.join(tmp, w, t) for t in trees}  # cold: no other workload's kernels
            for t, tree in trees.items():                  # empty cache: the first call compiles
                res[w][t]["cold_first_s"] = run_once(tree, script, caches[t], extra)["first_s"]
            for k in range(args.rounds):
                for t in (("this", "against") if k % 2 == 0 else ("against", "this")):
                    r = run_once(trees[t], script, caches[t], extra)
                    res[w][t]["warm_first_s"].append(r["first_s"])
                    res[w][t]["run_s"].append(r["run_s"])
    info = machine_info()
    opts = "".join([f" --dem-variant {' '.join(args.dem_variant)}" if args.dem_variant != ["demo"] else "",
                    f" --only {args.only}" if args.only else ""])
    lines = ["# This tree against another, side by side", "",
             f"`python benchmarks/speed_against.py --against {args.against} --rounds {args.rounds}{opts}`; "
             f"this = {ROOT}, against = {trees['against']}. One core each, trees alternating.", "",
             "| workload | tree | JIT (cold first call) s | run s, median of rounds | min | max | this / against |",
             "|---|---|---|---|---|---|---|"]
    for w in work:
        med = {t: statistics.median(res[w][t]["run_s"]) for t in trees}
        for t in trees:
            rs = res[w][t]["run_s"]
            ratio = f"{med['this'] / med['against']:.3f}" if t == "this" else ""
            lines.append(f"| {w} | {t} | {res[w][t]['cold_first_s']:.2f} | {med[t]:.4f} | {min(rs):.4f} | "
                         f"{max(rs):.4f} | {ratio} |")
    lines += ["", "Run-to-run noise: the spread (max - min) / median of one tree's rounds, shown above."]
    write_results("speed_against", lines, {"results": res, "trees": {t: str(p) for t, p in trees.items()}},
                  machine=info)
    print("\n".join(lines))


if __name__ == "__main__":
    main()
