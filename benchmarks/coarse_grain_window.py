"""Coarse-graining only where and when the analysis reads, against the whole bed: time and results.

    python benchmarks/coarse_grain_window.py TRAJECTORY.nc [TRAJECTORY.nc ...]

For each DEM trajectory: (off) the whole bed grid (dem.coarse_grain.bed_grid) over every frame up
to the last one faster than 0.1 v0, as benchmarks/paper.py's reduced table did; (on) the frames and
nodes the steady state reads (dem.coarse_grain.analysis_window).  Both at d/2 with kernel width d,
each reduced by compare.metrics.analyse.  Reports wall and CPU time of each, nodes x frames, the
largest difference of u on the nodes and frames both have, and every summary value of both.  The
output frames are already the camera's (the run writes at [run] output_fps = 2333 Hz).  Writes
benchmarks/results/coarse_grain_window.md and .json.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import _common  # noqa: F401 - this tree first on sys.path
import numpy as np
from _common import machine_info, write_results

KEYS = ("A_prime_rms_beneath", "A_prime_rms_max", "correlation_time_s", "divergence_rms_over_shear_rms",
        "max_shear_rate_over_v", "inertial_number", "xi_ar_over_R", "xi_br_over_R")
R_OVER_R = np.round(np.arange(1.25, 3.01, 0.25), 3)


def one(path: Path) -> dict:
    from compare.metrics import analyse
    from dem.coarse_grain import analysis_window, bed_grid, coarse_grain
    from dem.trajectory import open_trajectory

    traj = open_trajectory(path, load=True)
    d = float(2 * np.mean(traj["radius"].values[traj["kind"].values == 0]))
    v0 = float(traj.attrs["v0"])
    vz = traj["intruder_v_z"].values
    fast = np.flatnonzero(vz >= 0.1 * v0)
    off_frames = np.arange(0, min(int(fast[-1]) + 2, vz.size))
    row = {"trajectory": str(path), "n_grains": int((traj["kind"].values == 0).sum()), "frames": int(vz.size)}
    fields = {}
    for mode in ("off", "on"):
        t0, c0 = time.perf_counter(), time.process_time()
        if mode == "off":
            grid, frames = bed_grid(traj, dx=0.5 * d), off_frames
        else:
            grid, frames = analysis_window(traj, dx=0.5 * d)
        f = coarse_grain(traj, grid=grid, frames=frames)
        t_cg, c_cg = time.perf_counter() - t0, time.process_time() - c0
        t0 = time.perf_counter()
        an = analyse(f, label=f"{path.stem}_{mode}", r_over_R=R_OVER_R)
        row[mode] = {"cg_wall_s": t_cg, "cg_cpu_s": c_cg, "analyse_s": time.perf_counter() - t0,
                     "nodes": grid.nx * grid.nz, "n_frames": int(frames.size),
                     "summary": {k: an.summary.get(k) for k in KEYS}, "grid": grid, "frames_idx": frames}
        fields[mode] = f
    on, off = row["on"], row["off"]
    full = off["grid"]
    j0 = int(round((on["grid"].x0 - full.x0) / full.dx))
    i0 = int(round((on["grid"].z0 - full.z0) / full.dx))
    pos = np.searchsorted(off["frames_idx"], on["frames_idx"])
    sub = fields["off"].isel(time=pos, z=slice(i0, i0 + on["grid"].nz), x=slice(j0, j0 + on["grid"].nx))
    diff = [np.nanmax(np.abs(fields["on"][k].values - sub[k].values)) for k in ("u_x", "u_z")]
    row["max_abs_du_overlap_m_s"] = float(max(diff))
    for m in ("on", "off"):
        row[m].pop("grid")
        row[m].pop("frames_idx")
    return row


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("trajectories", nargs="+", type=Path)
    a = ap.parse_args(argv)
    rows = [one(p) for p in a.trajectories]
    md = ["# Coarse-graining only the analysis window (frames and nodes the steady state reads)", "",
          "Command: `python benchmarks/coarse_grain_window.py " + " ".join(str(p) for p in a.trajectories) + "`. "
          "off: the whole bed grid, every frame up to the last faster than 0.1 v0 (benchmarks/paper.py's reduced "
          "table); on: dem.coarse_grain.analysis_window. d/2 nodes, kernel width d. Timings on a loaded machine "
          "(2 cores shared by several jobs): CPU beside wall.", "",
          "| trajectory | grains | off: nodes x frames, wall / CPU (s) | on: nodes x frames, wall / CPU (s) | "
          "CPU on/off | max abs(u_on - u_off) on shared nodes (m/s) |", "|---|---|---|---|---|---|"]
    for r in rows:
        on, off = r["on"], r["off"]
        md.append(f"| {Path(r['trajectory']).name} | {r['n_grains']} | {off['nodes']} x {off['n_frames']}, "
                  f"{off['cg_wall_s']:.1f} / {off['cg_cpu_s']:.1f} | {on['nodes']} x {on['n_frames']}, "
                  f"{on['cg_wall_s']:.1f} / {on['cg_cpu_s']:.1f} | {on['cg_cpu_s'] / off['cg_cpu_s']:.2f} | "
                  f"{r['max_abs_du_overlap_m_s']:.2g} |")
    md += ["", "Summary values (off / on):", "", "| trajectory | " + " | ".join(KEYS) + " |",
           "|---|" + "---|" * len(KEYS)]
    for r in rows:
        md.append(f"| {Path(r['trajectory']).name} | " + " | ".join(
            f"{_common.fmt_value(r['off']['summary'][k], '{:.4g}')} / {_common.fmt_value(r['on']['summary'][k], '{:.4g}')}"
            for k in KEYS) + " |")
    print(write_results("coarse_grain_window", md, rows, indent=1, default=float, machine=machine_info()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
