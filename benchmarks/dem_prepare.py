"""Preparation: packing fraction of the settled bed against the vibration intensity Γ.

The paper vibrates with Γ = a ω² / g in [1, 5] "without any systematic change in the results".
This prepares a medium bed (test_small widened to 0.15 m x 0.10 m, ~600 grains) at several Γ and
seeds, and reports the packing fraction (centres in a window 4 d from walls and surface), the bed
depth and the preparation wall time.  Each preparation is cached by its hash, so a rerun only
rebuilds the table.

    python benchmarks/dem_prepare.py [--gammas 1 2 3 5] [--seeds 1 2]

Writes benchmarks/results/dem_prepare.md and dem_prepare.json.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np
from _common import machine_info, write_results


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--gammas", type=float, nargs="+", default=[1.0, 2.0, 3.0, 5.0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2])
    a = ap.parse_args(argv)
    from dem.prepare import prepare
    from dem.scene import load_scene

    base = load_scene("test_small").replace(bed={"width": 0.15, "depth": 0.10},
                                            preparation={"vibration_time": 0.2, "max_settle_time": 2.0})
    rows = []
    for gam in a.gammas:
        for seed in a.seeds:
            sc = base.replace(preparation={"gamma": gam, "seed": seed})
            t0 = time.perf_counter()
            pk = prepare(sc)
            rows.append({"gamma": gam, "seed": seed, "packing_fraction": float(pk.attrs["packing_fraction"]),
                         "bed_depth_m": float(pk.attrs["bed_depth"]), "wall_s": time.perf_counter() - t0,
                         "cached": bool(pk.attrs.get("cache_hit")), "n_grains": pk.n_grains})
    phis = {g: np.mean([r["packing_fraction"] for r in rows if r["gamma"] == g]) for g in a.gammas}
    slope = float(np.polyfit(list(phis), list(phis.values()), 1)[0]) if len(phis) > 1 else float("nan")
    spread = float(np.std([r["packing_fraction"] for r in rows]))
    data = {"rows": rows, "slope_per_gamma": slope, "std_all": spread, "load": os.getloadavg()[0]}
    md = ["# Preparation: packing fraction against vibration Γ", "",
          f"Bed {base.bed.width} m x {base.bed.depth} m, {rows[0]['n_grains']} grains (4.3/6.0 mm, equal numbers), "
          f"vibration {base.preparation.frequency} Hz for {base.preparation.vibration_time} s. Load average "
          f"{os.getloadavg()[0]:.2f}. Command: `python benchmarks/dem_prepare.py`.", "",
          "| Γ | seed | packing fraction | bed depth (m) | wall (s) |", "|---|---|---|---|---|"]
    for r in rows:
        md.append(f"| {r['gamma']:g} | {r['seed']} | {r['packing_fraction']:.4f} | {r['bed_depth_m']:.4f} | "
                  f"{r['wall_s']:.3g}{' (cached)' if r['cached'] else ''} |")
    md += ["", f"Linear trend of the mean packing fraction with Γ: {slope:+.4f} per unit Γ; "
           f"standard deviation over all runs: {spread:.4f}."]
    print(write_results("dem_prepare", md, data, indent=2, machine=machine_info()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
