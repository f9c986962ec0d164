"""Coarse-graining speed: frames/s for 20,000 particles onto a 256 x 256 grid.

Run: ``python benchmarks/coarse_grain_speed.py`` (one-core figures: ``taskset -c 0 python ...``).
Writes ``benchmarks/results/coarse_grain_speed.md`` (table) and ``.json`` (raw numbers).  The
numba JIT (or cache load) time of the first call is reported apart from the steady run time.
The load average is recorded beside the figures: the machine is shared.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np
from _common import fresh_numba_process, machine_info, time_calls, write_results

from compare.field import Grid
from dem.coarse_grain import coarse_grain, deposit_frame
from dem.trajectory import make_trajectory

_COLD = """
import time
t0 = time.perf_counter()
import numpy as np
from compare.field import Grid
from dem.coarse_grain import deposit_frame
t1 = time.perf_counter()
deposit_frame(np.zeros(1), np.zeros(1), np.zeros(1), np.zeros(1), np.ones(1), Grid(0, 0, 1e-3, 8, 8), width=1e-3)
t2 = time.perf_counter()
print(t1 - t0, t2 - t1)
"""


def cold_jit_seconds():
    """Import and first-call time of the kernel in a fresh process with an empty numba cache (s)."""
    imp, jit = fresh_numba_process(_COLD)[0]
    return imp, jit


def scene(n=20_000, nt=10, seed=0):
    """A bidisperse bed (4.3 / 6.0 mm disks, equal numbers) of n grains, 0.9 m wide, moving randomly."""
    rng = np.random.default_rng(seed)
    d = np.where(rng.random(n) < 0.5, 4.3e-3, 6.0e-3)
    mass = 1200 * np.pi * (d / 2) ** 2 * 3.18e-3
    width = 0.9
    depth = (np.pi * np.sum((d / 2) ** 2) / 0.82) / width  # packing fraction ~0.82
    x = rng.uniform(-width / 2, width / 2, n)
    z = rng.uniform(0, depth, n)
    xs = x + rng.normal(0, 1e-4, (nt, n)).cumsum(axis=0)
    zs = z + rng.normal(0, 1e-4, (nt, n)).cumsum(axis=0)
    v = rng.normal(0, 0.5, (2, nt, n))
    traj = make_trajectory(np.arange(nt) / 2333.0, radius=d / 2, mass=mass, kind=np.zeros(n), x=xs, z=zs,
                           v_x=v[0], v_z=v[1],
                           intruder={"intruder_x": np.zeros(nt), "intruder_z": np.linspace(0.1, 0.12, nt),
                                     "intruder_v_z": np.linspace(4.0, 3.9, nt)},
                           attrs={"intruder_radius": 0.0635, "rho_bar": mass.sum() / (width * depth),
                                  "thickness": 3.18e-3})
    return traj, width, depth


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--particles", type=int, default=20_000)
    ap.add_argument("--frames", type=int, default=20)
    ap.add_argument("--nodes", type=int, default=256)
    args = ap.parse_args(argv)
    load0 = os.getloadavg()
    import_s, jit_s = cold_jit_seconds()
    traj, width, depth = scene(args.particles, args.frames)
    grid = Grid.covering(x_min=-width / 2, x_max=width / 2, z_min=-0.1, z_max=-0.1 + width, dx=width / (args.nodes - 1))
    assert grid.shape == (args.nodes, args.nodes), grid.shape
    dmean = float(2 * traj.radius.mean())
    fr = traj.isel(time=0)
    args_k = (fr.x.values, fr.z.values, fr.v_x.values, fr.v_z.values, traj.mass.values, grid)

    reps = max(5, args.frames)
    t = time_calls(lambda: deposit_frame(*args_k, width=dmean), reps)
    first_call = t.first  # JIT compile or cache load, plus one run
    kernel = float(np.mean(t.wall))

    t0 = time.perf_counter()
    ff = coarse_grain(traj, grid, width=dmean)
    full = (time.perf_counter() - t0) / args.frames
    # the cost depends on the kernel footprint: also the half-width kernel
    kernel_half = float(np.mean(time_calls(lambda: deposit_frame(*args_k, width=dmean / 2), reps, warm=False).wall))
    load1 = os.getloadavg()
    nodes_per_particle = np.pi * (3 * dmean / grid.dx) ** 2
    res = {
        "particles": args.particles, "grid": list(grid.shape), "dx_m": grid.dx, "width_m": dmean, "cutoff": 3.0,
        "nodes_within_cutoff_per_particle": nodes_per_particle,
        "first_call_s_jit_or_cache_load": first_call, "kernel_s_per_frame": kernel,
        "kernel_frames_per_s": 1 / kernel, "coarse_grain_s_per_frame": full, "coarse_grain_frames_per_s": 1 / full,
        "kernel_half_width_frames_per_s": 1 / kernel_half, "frames_timed": args.frames,
        "valid_fraction": float(ff.valid.values.mean()),
        "loadavg_before": load0, "loadavg_after": load1,
        "affinity": sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None,
        "cold_import_s": import_s, "cold_jit_first_call_s": jit_s,
    }
    md = [
        "# Coarse-graining speed", "",
        f"{args.particles} bidisperse grains (4.3/6.0 mm) onto a {grid.nx} x {grid.nz} grid "
        f"(dx = {grid.dx * 1e3:.2f} mm), Gaussian width = mean diameter {dmean * 1e3:.2f} mm, cutoff 3 widths "
        f"(~{nodes_per_particle:.0f} nodes per particle). CPUs allowed: {res['affinity']}.", "",
        "| quantity | value |", "|---|---|",
        f"| numba JIT, cold cache (fresh process, 1-particle call) | {jit_s:.2f} s (import {import_s:.2f} s) |",
        f"| first call in this process (cache load + one frame) | {first_call:.3f} s |",
        f"| kernel (deposit_frame) | {kernel * 1e3:.1f} ms/frame = **{1 / kernel:.1f} frames/s** |",
        f"| full coarse_grain (flags, intruder mask, FlowField) | {full * 1e3:.1f} ms/frame = "
        f"**{1 / full:.1f} frames/s** |",
        f"| kernel, half width (1/4 of the footprint) | {1 / kernel_half:.1f} frames/s |",
        f"| load average before / after (1, 5, 15 min) | {', '.join(f'{v:.2f}' for v in load0)} / "
        f"{', '.join(f'{v:.2f}' for v in load1)} |", "",
        "Re-run: `python benchmarks/coarse_grain_speed.py` (one core: `taskset -c 0 python benchmarks/coarse_grain_speed.py`).",
    ]
    print(write_results("coarse_grain_speed", md, res, indent=2, machine=machine_info()))


if __name__ == "__main__":
    main()
