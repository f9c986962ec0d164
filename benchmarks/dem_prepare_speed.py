"""Where a paper-bed preparation spends its time, and what a softer, more damped protocol saves.

Prepares a column of the paper bed (the scene's depth, a reduced width: the settling of a column
is the full bed's, with fewer grains) under protocol variants and reports each stage's wall, CPU and
simulated time (dem.prepare's stage clock), the packing fraction and the settled depth:

    python benchmarks/dem_prepare_speed.py --variant shipped  # the scene's bed and protocol (its cached packing)
    python benchmarks/dem_prepare_speed.py --variant old --width 0.10   # the protocol before: k_n 1e5, drag 5 /s
    python benchmarks/dem_prepare_speed.py --variant soft --width 0.10  # k_n 2e4, drag 5 /s
    python benchmarks/dem_prepare_speed.py --variant soft_drag20 --width 0.10
    python benchmarks/dem_prepare_speed.py --variant NAME --packing FILE.nc   # a row from a packing made elsewhere
    python benchmarks/dem_prepare_speed.py --table            # the table of every variant measured

Each variant's row is kept in benchmarks/_work/prepare_speed/<variant>.json (run variants in parallel
processes); --table writes benchmarks/results/dem_prepare_speed.md and .json.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
from pathlib import Path

import _common
import numpy as np
from _common import machine_info, write_results

VARIANTS = {  # [preparation] overrides
    "old": {"k_n": 1.0e5, "drag": 5.0},
    "soft": {"k_n": 2.0e4, "drag": 5.0},
    "soft_drag20": {"k_n": 2.0e4, "drag": 20.0},
    "shipped": {},
}
STAGES = ("settle", "vibrate", "settle_again", "stiffen", "settle_stiff")


def row_of(pk, variant, scene_name, drag) -> dict:
    """A table row from a packing's attributes (its stage clock)."""
    a = pk.attrs
    row = {"variant": variant, "scene": scene_name, "width_m": float(a["bed_width"]), "n_grains": pk.n_grains,
           "k_n_prep": float(a["k_n_prep"]), "drag": drag, "wall_s": float(a["prep_wall_s"]),
           "cpu_s": float(a["prep_cpu_s"]), "packing_fraction": float(a["packing_fraction"]),
           "bed_depth_m": float(a["bed_depth"]), "load": os.getloadavg()[0],
           "threads": os.environ.get("NUMBA_NUM_THREADS", "all"), "cached": bool(a.get("cache_hit"))}
    for s in STAGES:
        for q in ("wall", "cpu", "sim"):
            row[f"{s}_{q}_s"] = float(a.get(f"prep_{s}_{q}_s", float("nan")))
    return row


def one(variant, scene_name, width):
    from dem.prepare import prepare
    from dem.scene import load_scene

    sc = load_scene(scene_name)
    if width is None:  # the scene's own bed: its cached packing (the default cache) if one was made
        pk = prepare(sc)
    else:  # a small intruder so that it fits the column (the intruder is no input of the packing)
        sc = sc.replace(bed={"width": width}, intruder={"radius": 0.2 * width}, preparation=VARIANTS[variant])
        with tempfile.TemporaryDirectory() as tmp:
            pk = prepare(sc, cache_dir=tmp, force=True)
    return row_of(pk, variant, scene_name, sc.preparation.drag)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--variant", help=f"one of {sorted(VARIANTS)}, or with --packing any label")
    ap.add_argument("--scene", default="paper_R635_linear")
    ap.add_argument("--width", type=float, default=None,
                    help="column width (m); default the scene's bed, whose packing is taken from the cache when made")
    ap.add_argument("--packing", type=Path, help="a row from this packing file's stage clock (with --variant as its label)")
    ap.add_argument("--drag", type=float, default=20.0, help="with --packing: its settling drag (1/s)")
    ap.add_argument("--table", action="store_true")
    a = ap.parse_args(argv)
    work = _common.WORK / "prepare_speed"
    work.mkdir(parents=True, exist_ok=True)
    if a.packing:
        from dem.prepare import Packing

        row = row_of(Packing.load(a.packing), a.variant or a.packing.stem, a.scene, a.drag)
        _common.write_json(work / f"{row['variant']}_{row['width_m']:g}m.json", row, indent=2)
    elif a.variant:
        if a.variant not in VARIANTS:
            ap.error(f"--variant {a.variant}: choose one of {sorted(VARIANTS)} (any label only with --packing)")
        row = one(a.variant, a.scene, a.width)
        _common.write_json(work / f"{a.variant}_{row['width_m']:g}m.json", row, indent=2)
        print(json.dumps(row, indent=1))
    if not a.table:
        return 0
    rows = [json.loads(p.read_text()) for p in sorted(work.glob("*.json"))]
    md = ["# Preparation: where the time goes", "",
          "Per stage: wall / CPU / simulated time (s), from each packing's stage clock (dem.prepare). Rows: a "
          "column of the paper bed under a protocol variant (`--variant V --width W`), the shipped scene's own bed "
          "(`--variant shipped`), or a packing made elsewhere (`--variant LABEL --packing FILE`: the 0.40 m x "
          "0.40 m bed of benchmarks/paper_drag.py at the paper's stiffness, the quick table's beds at v_f = 40 m/s). "
          "Rows before stop 25: a loaded machine (2 cores shared by several jobs, one thread), compare CPU times; "
          "'shipped': the paper scene's whole preparation on 2 threads of a quiet machine (`NUMBA_NUM_THREADS=2`). "
          "Then `--table`.", "",
          "| variant | grains | k_n prep | drag (1/s) | " + " | ".join(STAGES) + " | total wall / CPU (s) | "
          "packing fraction | depth (m) | load |",
          "|---|---|---|---|" + "---|" * len(STAGES) + "---|---|---|---|"]
    for r in rows:
        cells = [f"{r[s + '_wall_s']:.0f} / {r[s + '_cpu_s']:.0f} / {r[s + '_sim_s']:.3g}" for s in STAGES]
        md.append(f"| {r['variant']} | {r['n_grains']} | {r['k_n_prep']:.3g} | {r['drag']:g} | " + " | ".join(cells)
                  + f" | {r['wall_s']:.0f} / {r['cpu_s']:.0f} | {r['packing_fraction']:.4f} | {r['bed_depth_m']:.4f} |"
                  f" {r['load']:.1f} |")
    for r in rows:
        if r["k_n_prep"] >= 0.5 * 8.8e6 or not ("v_f300" in r["variant"] or r["variant"] == "shipped"):
            continue
        line = f"{r['variant']} ({r.get('threads', 'all')} threads, load {r['load']:.1f}): "
        if np.isfinite(r["settle_stiff_cpu_s"]):  # prep-6: stiffening in 64 stages, then a dynamic settle
            share = (r["stiffen_cpu_s"] + r["settle_stiff_cpu_s"]) / r["cpu_s"]
            floor = r["settle_stiff_sim_s"] < 0.025
            line += (f"stiffening and the settling at the run's stiffness take {share:.0%} of the CPU time; the last "
                     f"settle ({r['settle_stiff_sim_s']:.3g} s simulated, {r['settle_stiff_cpu_s']:.0f} s CPU at the run's "
                     "step) " + ("is its floor of 0.02 s" if floor else "ran past its 0.02 s floor to reach the settling "
                     "speed"))
        else:  # the quasi-static stiff end (dem/relax.py): its damped stages are the whole 'stiffen' stage
            line += (f"the quasi-static stiff end (dem/relax.py) takes {r['stiffen_cpu_s'] / r['cpu_s']:.0%} of the CPU "
                     f"time, {r['stiffen_wall_s']:.0f} s wall; there is no separate settle at the run's stiffness")
        md += ["", line + f"; a sound crossing of this bed at 300 m/s takes {r['width_m'] / 300 * 1e3:.1f} ms."]
    print(write_results("dem_prepare_speed", md, rows, indent=2, machine=machine_info()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
