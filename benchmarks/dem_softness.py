"""Run time against error: softer grains and larger time steps against the stiff reference.

Scene: dem/scenes/test_small.toml (~160 grains, 1 cm bronze disk at 1 m/s) on its settled
packing; the same packing is used for every stiffness (re-equilibrated by the run itself), so only
the contact law changes.  For each force speed v_f (m/s; k_n = pi^2 v_f^2 / (2 g d)) and time-step
fraction, the intruder trajectory z(t) is compared with the stiffest, finest run: RMS difference
over the run (m), final penetration depth (m) and its relative error, wall time (s).

    python benchmarks/dem_softness.py [--scene test_small] [--vf 300 100 30 15] [--fractions 0.02 0.05 0.1]

Writes benchmarks/results/dem_softness_<scene>.md and .json.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from _common import machine_info, write_results


def one_run(scene, pk, out):
    from dem.run import run_impact
    from dem.trajectory import open_trajectory

    t0 = time.perf_counter()
    path = run_impact(scene, out, packing=pk)
    wall = time.perf_counter() - t0
    ds = open_trajectory(path, load=True)
    return {"t": ds["time"].values, "z": ds["intruder_z"].values, "depth": float(ds.attrs["penetration_depth_m"]),
            "wall_s": wall, "steps_per_frame": round(1 / (ds.attrs["dt"] * ds.attrs["output_fps"]))}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default="test_small")
    ap.add_argument("--vf", type=float, nargs="+", default=[300.0, 100.0, 30.0, 15.0])
    ap.add_argument("--fractions", type=float, nargs="+", default=[0.02, 0.05, 0.1])
    ap.add_argument("--duration", type=float, default=0.12, help="simulated time of each run (s)")
    a = ap.parse_args(argv)
    from dem.prepare import prepare
    from dem.scene import load_scene

    base = load_scene(a.scene).replace(run={"stop": "duration", "duration": a.duration})
    pk = prepare(base)
    tmp = Path(tempfile.mkdtemp(prefix="softness_"))
    runs = []
    for vf in sorted(a.vf, reverse=True):
        for frac in sorted(a.fractions):
            sc = base.replace(contact={"v_f": vf}, run={"dt_fraction": frac})
            try:
                r = one_run(sc, pk, tmp / f"vf{vf}_f{frac}.nc")
                r.update(v_f=vf, fraction=frac, status="ok")
            except Exception as exc:  # a refused or blown-up combination is a result too
                r = {"v_f": vf, "fraction": frac, "status": f"{type(exc).__name__}: {str(exc)[:120]}"}
            runs.append(r)
    ref = next(r for r in runs if r["status"] == "ok")
    rows = []
    for r in runs:
        if r["status"] != "ok":
            rows.append({k: r[k] for k in ("v_f", "fraction", "status")})
            continue
        n = min(len(r["z"]), len(ref["z"]))
        rms = float(np.sqrt(np.mean((r["z"][:n] - ref["z"][:n]) ** 2)))
        rows.append({"v_f": r["v_f"], "fraction": r["fraction"], "status": "ok", "wall_s": r["wall_s"],
                     "depth_m": r["depth"], "depth_rel_err": r["depth"] / ref["depth"] - 1, "z_rms_m": rms,
                     "speedup": ref["wall_s"] / r["wall_s"]})
    data = {"scene": a.scene, "reference": {"v_f": ref["v_f"], "fraction": ref["fraction"]}, "rows": rows,
            "load": os.getloadavg()[0]}
    md = ["# Run time against error: grain stiffness and time step", "",
          f"Scene {a.scene} (v0 = {base.intruder.v0} m/s, R = {base.intruder.radius} m), reference: "
          f"v_f = {ref['v_f']} m/s, dt_fraction = {ref['fraction']}. {a.duration} s of impact. Load average {os.getloadavg()[0]:.2f}. "
          f"Command: `python benchmarks/dem_softness.py {' '.join(sys.argv[1:] if argv is None else argv)}`.", "",
          "| v_f (m/s) | dt fraction | status | wall (s) | speed-up | final depth (m) | depth error | z(t) RMS diff (m) |",
          "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        if r["status"] != "ok":
            md.append(f"| {r['v_f']:g} | {r['fraction']:g} | {r['status']} | | | | | |")
        else:
            md.append(f"| {r['v_f']:g} | {r['fraction']:g} | ok | {r['wall_s']:.3g} | {r['speedup']:.3g} | "
                      f"{r['depth_m']:.4g} | {100 * r['depth_rel_err']:+.2f} % | {r['z_rms_m']:.2e} |")
    print(write_results(f"dem_softness_{a.scene}", md, data, indent=2, machine=machine_info()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
