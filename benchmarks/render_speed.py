"""Renderer speed: frames/s for 1024 x 1024 frames with 5,000 disks on one core.

Run: ``python benchmarks/render_speed.py [--repeats 20]``.  Pins itself to CPU 0 (like
``taskset -c 0``) with one numba thread, measures the JIT (cold-cache compile) time in a
fresh subprocess with an empty numba cache, then the steady-state render time per frame for
each case.  Writes ``benchmarks/results/render_speed.md`` (table) and ``render_speed.json`` (raw).
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import numpy as np
from _common import fresh_numba_process, machine_info, pin_to_core, time_calls, write_results

N_DISKS = 5000
SHAPE = (1024, 1024)

_COLD = r"""
import time, numpy as np
t0 = time.perf_counter()
from synthetic_data.render import render_pixels
t1 = time.perf_counter()
rng = np.random.default_rng(0)
c = rng.uniform(0, 1024, 5000); r = rng.uniform(0, 1024, 5000)
render_pixels(c, r, 10.0, shape=(1024, 1024), angle=rng.uniform(0, 6.3, 5000), fringe_order=np.full(5000, 0.5),
              intruder={"col": 512.0, "row": 300.0, "radius": 150.0}, bit_depth=16)
t2 = time.perf_counter()
render_pixels(c, r, 10.0, shape=(1024, 1024), angle=rng.uniform(0, 6.3, 5000), fringe_order=np.full(5000, 0.5),
              intruder={"col": 512.0, "row": 300.0, "radius": 150.0}, bit_depth=16)
t3 = time.perf_counter()
print(t1 - t0, t2 - t1, t3 - t2)
"""


def cold_start():
    """(import s, first call s, second call s) in a fresh process with an empty numba cache, on CPU 0."""
    return fresh_numba_process(_COLD, pin=0)[0]


def timeit(fn, repeats):
    """Wall-clock and CPU (thread) seconds per call after a warm-up call (compiled, caches hot); CPU
    time is what contention for the core does not inflate."""
    t = time_calls(fn, repeats, cpu_clock=time.thread_time)
    return t.wall, t.cpu


def cases():
    from synthetic_data.camera import Camera
    from synthetic_data.flows import Uniform
    from synthetic_data.pairs import particle_image_pair
    from synthetic_data.render import render_frame, render_pixels
    from synthetic_data.scenes import demo_trajectory

    rng = np.random.default_rng(0)
    c = rng.uniform(0, SHAPE[1], N_DISKS)
    r = rng.uniform(0, SHAPE[0], N_DISKS)
    ang = rng.uniform(-np.pi, np.pi, N_DISKS)
    order = np.full(N_DISKS, 0.5)
    intr = {"col": 512.0, "row": 300.0, "radius": 150.0}
    spec = dict(shape=SHAPE, angle=ang, fringe_order=order, intruder=intr, bit_depth=16)

    cam = Camera()
    traj = demo_trajectory(2, seed=0, camera=cam)
    x, z = traj["x"].values[1].astype(float), traj["z"].values[1].astype(float)
    col, row = cam.px_from_m(x, z)
    rad = traj["radius"].values
    vis = (col > -20) & (col < 1044) & (row > -20) & (row < 1044)
    sel = np.flatnonzero(vis)[:N_DISKS]
    kw_scene = dict(camera=cam, angle=traj["angle"].values[1][sel], load=traj["force"].values[1][sel],
                    intruder={"x": float(traj["intruder_x"][1]), "z": float(traj["intruder_z"][1]), "radius": 0.0635},
                    ids=sel, bit_depth=16)

    seeds = iter(range(10 ** 6))
    return {
        "5000 disks, 20 px, random positions, texture + fringes + intruder + noise, 16-bit":
            (lambda: render_pixels(c, r, 10.0, seed=next(seeds), **spec)),
        "same, no sensor noise":
            (lambda: render_pixels(c, r, 10.0, noise=False, **spec)),
        "same, no fringes (load 0)":
            (lambda: render_pixels(c, r, 10.0, seed=next(seeds), **{**spec, "fringe_order": None})),
        f"demo scene: {sel.size} disks of 10.75/15 px (4.3/6 mm at 2.5 px/mm), render_frame from metres":
            (lambda: render_frame(x[sel], z[sel], rad[sel], seed=next(seeds), **kw_scene)),
        "5000 disks, 20 px, motion blur (5 sub-exposures)":
            (lambda: render_pixels(c, r, 10.0, seed=next(seeds), end_state={"cols": c + 3.0, "rows": r + 2.0},
                                   blur_samples=5, **spec)),
        "Gaussian-particle pair (0.05 ppp, 3 px), both frames":
            (lambda: particle_image_pair(Uniform(2.3, 1.1), SHAPE, seed=next(seeds))),
    }


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=20, help="timed frames per case (default 20)")
    args = ap.parse_args(argv)
    pin_to_core()  # one core, as `taskset -c 0`, one numba thread
    load_before = os.getloadavg()
    cold = cold_start()
    rows = []
    for name, fn in cases().items():
        ts, cs = timeit(fn, args.repeats)
        rows.append({"case": name, "median_s": float(np.median(ts)), "min_s": float(ts.min()),
                     "max_s": float(ts.max()), "fps_median": float(1 / np.median(ts)),
                     "cpu_median_s": float(np.median(cs)), "fps_cpu": float(1 / np.median(cs)),
                     "wall_s": ts.tolist(), "cpu_s": cs.tolist(), "repeats": args.repeats})
    load_after = os.getloadavg()
    info = {"date_utc": time.strftime("%Y-%m-%d %H:%M:%S", time.gmtime()), "python": platform.python_version(),
            "machine": platform.machine(), "cpu_affinity": sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None,
            "numba_threads": os.environ.get("NUMBA_NUM_THREADS"), "loadavg_before": load_before,
            "loadavg_after": load_after, "cold_import_s": cold[0], "cold_first_call_s": cold[1],
            "warm_second_call_s": cold[2], "jit_s": cold[1] - cold[2], "cases": rows}
    lines = [
        "# Renderer speed (1024 x 1024 frames, one core)",
        "",
        f"Run {info['date_utc']} UTC with `python benchmarks/render_speed.py --repeats {args.repeats}` "
        f"(pinned to CPU {info['cpu_affinity']}, NUMBA_NUM_THREADS={info['numba_threads']}). "
        f"Load average (1, 5, 15 min) before: {', '.join(f'{v:.2f}' for v in load_before)}; "
        f"after: {', '.join(f'{v:.2f}' for v in load_after)} (2-core machine shared with other jobs).",
        "",
        f"JIT (cold numba cache, fresh process): first frame {cold[1]:.2f} s, second {cold[2]:.3f} s, "
        f"so compile ~ {cold[1] - cold[2]:.2f} s (import {cold[0]:.2f} s). Not included below.",
        "",
        "Wall-clock figures are inflated when other jobs share CPU 0; the CPU-time column (thread time of the",
        "rendering thread) is not, apart from cache effects.",
        "",
        "| case | median wall s/frame | min wall s | max wall s | frames/s (median wall) | median CPU s/frame | frames/s (CPU) |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(f"| {r['case']} | {r['median_s']:.4f} | {r['min_s']:.4f} | {r['max_s']:.4f} | "
                     f"{r['fps_median']:.1f} | {r['cpu_median_s']:.4f} | {r['fps_cpu']:.1f} |")
    lines += ["", "Target (issue 2): >= 20 frames/s for 1024 x 1024 frames with 5,000 disks on one core.", ""]
    print(write_results("render_speed", lines, info, machine=machine_info()))


if __name__ == "__main__":
    main()
