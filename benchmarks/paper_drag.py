"""The drag law h0 v^2 fitted to DEM intruder trajectories at the paper's stiffness, against the intruder's thickness.

    python benchmarks/paper_drag.py [--width 0.40] [--depth 0.40] [--duration 0.10] [--thickness 0.00318 0.00635]

The R = 6.35 cm bronze disk at v0 = 4 m/s into the paper scene's grains at v_f = 300 m/s (the shipped
paper_R635_linear and paper_R635_frictionless scenes) in a reduced bed, once per intruder thickness
(mass), all runs of one contact law on one packing (the intruder is no input of the packing).  Each
trajectory is fitted by compare.drag.fit_drag: M dv/dt = M g - h0 v^2 (the paper's law) and with a
static term f0, from the centre one R deep until v < 0.25 v0.  The paper: h0 / D ~ 5 kg/m^2.  If the
bed sets the drag, h0 does not change with the thickness while M does.  Runs live in
benchmarks/_work/paper_drag/ (a finished run is reused).  Writes benchmarks/results/paper_drag.md and .json.
"""

from __future__ import annotations

import argparse
import sys
import time

import _common
import numpy as np
from _common import loadavg, machine_info, write_results


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--width", type=float, default=0.40)
    ap.add_argument("--depth", type=float, default=0.40)
    ap.add_argument("--duration", type=float, default=0.10)
    ap.add_argument("--thickness", type=float, nargs="+", default=[0.00318, 0.00635])
    ap.add_argument("--models", nargs="+", default=["linear"], choices=["linear", "frictionless", "hertz"])
    a = ap.parse_args(argv)
    from compare.drag import fit_drag
    from dem.prepare import prepare
    from dem.run import run_impact
    from dem.scene import load_scene
    from dem.trajectory import open_trajectory

    work = _common.WORK / "paper_drag"
    work.mkdir(parents=True, exist_ok=True)
    rows = []
    for model in a.models:
        base = load_scene(f"paper_R635_{model}").replace(bed={"width": a.width, "depth": a.depth},
                                                         run={"duration": a.duration, "stop": "rest"})
        t0, c0 = time.perf_counter(), time.process_time()
        pk = prepare(base, cache_dir=work / "packings")
        prep = {"wall_s": float(pk.attrs.get("prep_wall_s", np.nan)), "cpu_s": float(pk.attrs.get("prep_cpu_s", np.nan)),
                "cached": bool(pk.attrs.get("cache_hit")), "packing_fraction": float(pk.attrs["packing_fraction"])}
        for th in a.thickness:
            sc = base.replace(intruder={"thickness": th})
            out = work / f"{model}_w{a.width:g}_d{a.depth:g}_t{th * 1e3:g}mm_{a.duration:g}s.nc"
            load0, t0, c0 = loadavg(), time.perf_counter(), time.process_time()
            reused = out.exists()
            if not reused:
                run_impact(sc, out, packing=pk)
            wall, cpu = time.perf_counter() - t0, time.process_time() - c0
            tr = open_trajectory(out, load=True)
            if reused:  # the engine's own wall time; its CPU time was not kept
                wall, cpu = float(tr.attrs["wall_time_s"]), float("nan")
            t, z, v = (tr[k].values.astype(float) for k in ("time", "intruder_z", "intruder_v_z"))
            R, M = sc.intruder.radius, sc.intruder_mass
            fit = fit_drag(t, z, v, mass=M, radius=R)
            fit_s = fit_drag(t, z, v, mass=M, radius=R, static=True)
            fit_z = fit_drag(t, z, v, mass=M, radius=R, static="depth")
            rows.append({"model": model, "thickness_m": th, "mass_kg": M, "n_grains": pk.n_grains,
                         "rho_bar": float(pk.attrs["rho_bar"]), "drag": fit.as_dict(), "drag_static": fit_s.as_dict(),
                         "drag_depth": fit_z.as_dict(),
                         "depth_end_m": float(z[-1] + R), "v_end": float(v[-1]), "t_end_s": float(t[-1]),
                         "run_wall_s": wall, "run_cpu_s": cpu, "load_before": load0, "prep": prep})
            print(rows[-1], flush=True)
    md = ["# The drag law h0 v^2 from DEM trajectories at the paper's stiffness, against the intruder's thickness", "",
          f"Command: `python benchmarks/paper_drag.py {' '.join(sys.argv[1:])}`. R = 6.35 cm bronze disk, v0 = 4 m/s, "
          f"v_f = 300 m/s, **reduced bed {a.width} m x {a.depth} m** (walls at +-{a.width / 2 / 0.0635:.1f} R; the paper's "
          f"0.90 m bed: +-7.1 R), runs of {a.duration} s. Fit: M dv/dt = M g - h0 v^2 (the paper's law; and with a "
          "static f0, or k z with z the lowest point's depth) from the centre 1 R deep until v < 0.25 v0 (compare.drag). Paper: h0/D ~ 5 kg/m^2. Errors are "
          "least-squares standard errors of an integrated speed (lower bounds). Timings on a loaded machine.", "",
          "| model | thickness (mm) | M (kg) | h0/D (kg/m^2) | h0/D with f0; f0 (N) | h0/D with k z; k (N/m) | window (ms) | "
          "depth, speed at the end | run wall / CPU (s) |", "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        d, s, q = r["drag"], r["drag_static"], r["drag_depth"]
        md.append(f"| {r['model']} | {r['thickness_m'] * 1e3:.2f} | {r['mass_kg']:.3f} | {d['h0_over_D']:.2f} ± "
                  f"{d['h0_err'] / 0.127:.2f} | {s['h0_over_D']:.2f}; {s['f0']:.2f} | {q['h0_over_D']:.2f}; {q['f0']:.1f} | "
                  f"{d['t_start'] * 1e3:.0f}-"
                  f"{d['t_end'] * 1e3:.0f} | {r['depth_end_m'] * 100:.1f} cm, {r['v_end']:.2f} m/s at "
                  f"{r['t_end_s'] * 1e3:.0f} ms | {r['run_wall_s']:.0f} / {r['run_cpu_s']:.0f} |")
    for model in a.models:
        r = next(r for r in rows if r["model"] == model)
        md += ["", f"Packing ({model}): {r['n_grains']} grains, packing fraction {r['prep']['packing_fraction']:.3f}, "
               f"rho_bar = {r['rho_bar']:.3f} kg/m^2, prepared in {r['prep']['wall_s']:.0f} s wall / "
               f"{r['prep']['cpu_s']:.0f} s CPU."]
    print(write_results("paper_drag", md, rows, indent=1, default=float, machine=machine_info()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
