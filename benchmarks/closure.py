"""Closure at demo size: PIV of the rendered DEM video against the coarse-grained DEM, same grains.

    python benchmarks/closure.py [--work DIR] [--workers 2] [--quick]

1. the demo scene is run by DEM (or DIR/dem_trajectory.nc is reused),
2. its states are rendered as a photoelastic video (synthetic_data), once,
3. the video is processed by PIV exactly as an experiment (tracking included) for several
   window sequences / overlaps,
4. the trajectory is coarse-grained on each PIV grid for several kernel widths,
5. both are reduced the same way (compare.metrics) and compared: RMS of A_piv - A_dem over
   the co-moving box (units of v) and the four fit parameters for r >= 1.5 R.

Writes benchmarks/results/closure.md and closure.json.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np
from _common import WORK, load_text, machine_info, write_results

from compare.metrics import PARAMETERS, analyse, compare
from compare.netcdf import open_flowfield
from dem.coarse_grain import coarse_grain, matched_width
from dem.run import run_impact
from dem.scene import load_scene
from dem.trajectory import open_trajectory
from piv.run import run_piv
from piv.settings import PIVSettings
from synthetic_data.video import render_trajectory
from synthetic_data.workflows.demo import demo_camera

RADII = np.round(np.arange(1.5, 3.01, 0.25), 3)


def closure_row(piv, dem, *, label):
    a = analyse(piv, label="piv", r_over_R=RADII)
    b = analyse(dem, label="dem", r_over_R=RADII)
    comp = compare([a, b])
    row = {"case": label, "A_rms_diff": comp["A_rms_difference"][0]["rms"],
           "A_noise_rms": comp["A_rms_difference"][0]["noise_rms"]}
    for p in PARAMETERS:
        d = comp["curves"][p + "_diff"].sel(source="dem").values
        row[f"max_abs_d_{p}"] = float(np.nanmax(np.abs(d))) if np.isfinite(d).any() else None
        row[f"{p}_piv_2R"] = float(comp["curves"][p].sel(source="piv", r_over_R=2.0).values)
        row[f"{p}_dem_2R"] = float(comp["curves"][p].sel(source="dem", r_over_R=2.0).values)
    return row


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--work", default=str(WORK / "closure"))
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--quick", action="store_true", help="one PIV setting, two kernel widths")
    args = ap.parse_args(argv)
    work = Path(args.work)
    work.mkdir(parents=True, exist_ok=True)
    load0 = os.getloadavg()
    timing = {}
    scene = load_scene("demo")
    traj_path = work / "dem_trajectory.nc"
    t0 = time.perf_counter()
    if not traj_path.exists():
        run_impact(scene, traj_path)
    timing["dem run (s)"] = time.perf_counter() - t0
    traj = open_trajectory(traj_path, load=True)
    cam = demo_camera(traj)
    t0 = time.perf_counter()
    if not (work / "video" / "granflow.json").exists():
        render_trajectory(traj, cam, work / "video", seed=1)
    timing["render (s)"] = time.perf_counter() - t0
    d = 2 * float(np.mean(traj["radius"].values[traj["kind"].values == 0]))
    piv_cases = {"64-32-16, 50 %": PIVSettings(windows=(64, 32, 16), overlap=0.5)}
    if not args.quick:
        piv_cases["64-32, 50 %"] = PIVSettings(windows=(64, 32), overlap=0.5, iterations=(1, 2))
        piv_cases["64-32-16, 75 %"] = PIVSettings(windows=(64, 32, 16), overlap=0.75)
    rows = []
    for name, st in piv_cases.items():
        out = work / f"piv_{name.replace(' ', '').replace(',', '_').replace('%', '')}.nc"
        t0 = time.perf_counter()
        if out.exists() and open_flowfield(out).attrs.get("settings_json") != json.dumps(st.to_dict()):
            out.unlink()  # made with other PIV settings (new defaults): stale
        if not out.exists():
            run_piv(work / "video", out, settings=st, workers=args.workers)
        t_piv = time.perf_counter() - t0
        piv = open_flowfield(out)
        final = st.windows[-1]
        widths = {"matched box (W/sqrt12)": matched_width(piv), "0.5 d": 0.5 * d, "1 d (default)": d}
        if not args.quick:
            widths["0.25 d"] = 0.25 * d
            widths["2 x matched"] = 2 * matched_width(piv)
        for wname, w in widths.items():
            t0 = time.perf_counter()
            dem = coarse_grain(traj, like=piv, width=w)
            t_cg = time.perf_counter() - t0
            row = closure_row(piv, dem, label=f"PIV {name} | kernel {wname} = {w * 1e3:.2f} mm")
            row.update(piv_s=t_piv, coarse_grain_s=t_cg, pairs=int(piv.sizes["time"]), kernel_width_m=w,
                       final_window_px=final, overlap=st.overlap)
            rows.append(row)
            print(json.dumps(row))
    load1 = os.getloadavg()
    data = {"rows": rows, "timing": timing, "load": [load0, load1]}
    lines = ["# Closure: PIV of the rendered DEM video vs the coarse-grained DEM (demo scene)", "",
             f"`python benchmarks/closure.py` on the shipped demo scene ({int((traj['kind'].values == 0).sum())} grains, "
             f"R = {traj.attrs['intruder_radius'] * 100:.2f} cm, v0 = {scene.intruder.v0} m/s, {traj.sizes['time']} frames "
             f"at {traj.attrs.get('output_fps', 2333)} Hz); camera {cam.width_px}x{cam.height_px} px at "
             f"{cam.m_per_px * 1e3:.2f} mm/px; fits at r/R = {RADII[0]}..{RADII[-1]}. Machine: 2 cores; load average "
             f"before/after {load_text(load0)} / {load_text(load1)}.", "",
             "RMS of A_piv - A_dem over the co-moving box (units of v), and the largest |difference| of each fit "
             "parameter over r >= 1.5 R; values at r = 2R beside.", "",
             "| case | RMS A diff | noise RMS | max d a_r | max d b_r | max d a_theta | max d b_theta | "
             "a_r(2R) piv/dem | a_theta(2R) piv/dem | PIV s | CG s |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['case']} | {r['A_rms_diff']:.3f} | {r['A_noise_rms']:.3f} | " +
                     " | ".join(f"{r[f'max_abs_d_{p}']:.3f}" if r[f"max_abs_d_{p}"] is not None else "-"
                                for p in PARAMETERS) +
                     f" | {r['a_r_piv_2R']:.3f}/{r['a_r_dem_2R']:.3f} | {r['a_theta_piv_2R']:.3f}/{r['a_theta_dem_2R']:.3f}"
                     f" | {r['piv_s']:.0f} | {r['coarse_grain_s']:.1f} |")
    best = min(rows, key=lambda r: r["A_rms_diff"])
    lines += ["", f"Closest: **{best['case']}** (RMS {best['A_rms_diff']:.3f}).", "",
              "Stage times: " + ", ".join(f"{k} {v:.1f}" for k, v in timing.items()) +
              " (0 when reused from the work folder)."]
    print(write_results("closure", lines, data, machine=machine_info()))


if __name__ == "__main__":
    main()
