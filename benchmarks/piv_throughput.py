"""End-to-end PIV throughput and memory: read, track, correlate, write a 1024^2 synthetic video.

A 500-frame 1024x1024 impact video (``demo_trajectory`` rendered by ``render_trajectory``,
R = 6.35 cm, v0 = 1 m/s decelerating at 2 m/s^2 so the intruder stays in view and moving)
is cached under benchmarks/_work/.  Each configuration runs ``run_piv`` (64 -> 32 -> 16,
50 % overlap, default settings, intruder tracked and masked) in a fresh subprocess so its
peak RSS (``resource.getrusage``: the main process and, separately, the largest worker)
is its own.  The numba JIT / cache load is timed apart, on a small pair, before the run.

    python benchmarks/piv_throughput.py                 # 100 and 500 frames, 1 and 2 workers
    python benchmarks/piv_throughput.py --frames 100    # a quick subset

Writes benchmarks/results/piv_throughput.md and piv_throughput.json.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import sys
import time
from pathlib import Path

import _common
from _common import RESULTS, machine_info, run_pinned, write_json, write_results

WORK = _common.WORK / "piv_throughput"


def make_video(n_frames: int) -> Path:
    """The cached 500-frame video, and a folder of links to its first ``n_frames`` frames."""
    from piv.sidecar import read_sidecar, write_sidecar
    from synthetic_data.camera import Camera
    from synthetic_data.scenes import demo_trajectory
    from synthetic_data.video import render_trajectory

    full = WORK / "video500"
    if not (full / "granflow.json").exists() or len(list(full.glob("frame_*.tif"))) < 500:
        cam = Camera()
        t0 = time.perf_counter()
        traj = demo_trajectory(500, seed=11, camera=cam, v0=1.0, intruder_radius=0.0635, deceleration=2.0)
        render_trajectory(traj, cam, full, seed=11, progress=sys.stderr.isatty())
        print(f"rendered 500 frames in {time.perf_counter() - t0:.0f} s", file=sys.stderr)
    if n_frames >= 500:
        return full
    sub = WORK / f"video{n_frames}"
    sub.mkdir(parents=True, exist_ok=True)
    meta = read_sidecar(full)
    meta["n_frames"] = n_frames
    meta.pop("truth", None)
    write_sidecar(sub, meta)
    for p in sorted(full.glob("frame_*.tif"))[:n_frames]:
        link = sub / p.name
        if not link.exists():
            link.symlink_to(p)
    return sub


def one(folder: str, workers: int, out_json: str) -> None:
    """Run one configuration (in a fresh process) and write its figures."""
    import numpy as np

    from piv.pair import correlate_pair
    from piv.run import run_piv
    from piv.settings import PIVSettings

    settings = PIVSettings()
    rng = np.random.default_rng(0)
    a = rng.random((128, 128)).astype(np.float32)
    rows, cols = np.meshgrid(np.arange(16.0, 112.0, 8.0), np.arange(16.0, 112.0, 8.0), indexing="ij")
    t0 = time.perf_counter()
    correlate_pair(a, np.roll(a, 1, axis=1), cols=cols, rows=rows, settings=settings)
    jit = time.perf_counter() - t0
    out = Path(out_json).with_suffix(".nc")
    t0 = time.perf_counter()
    run_piv(folder, out, settings=settings, workers=workers, progress=False)
    wall = time.perf_counter() - t0
    import xarray as xr

    with xr.open_dataset(out) as ds:
        n_pairs = int(ds.sizes["time"])
        n_frames = int(ds.sizes["frame_time"])
    out.unlink()
    self_kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    child_kb = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    Path(out_json).write_text(json.dumps({
        "folder": folder, "workers": workers, "frames": n_frames, "pairs": n_pairs, "wall_s": wall,
        "pairs_per_s": n_pairs / wall, "jit_or_cache_load_s": jit, "settings": settings.to_dict(),
        "peak_rss_main_MB": self_kb / 1024, "peak_rss_worker_MB": child_kb / 1024 if workers > 1 else None,
    }))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--frames", type=int, nargs="+", default=[100, 500])
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--markdown-only", action="store_true", help="rewrite the .md from the saved .json")
    ap.add_argument("--one", nargs=3, metavar=("FOLDER", "WORKERS", "OUT_JSON"), help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.one:
        one(args.one[0], int(args.one[1]), args.one[2])
        return
    if args.markdown_only:
        write_markdown(json.loads((RESULTS / "piv_throughput.json").read_text()))
        return
    WORK.mkdir(parents=True, exist_ok=True)
    rows = []
    for n in args.frames:
        folder = make_video(n)
        for w in args.workers:
            tmp = WORK / f"run_{n}_{w}.json"
            load0 = os.getloadavg()
            # one worker: pin to core 0 (the lead reruns on a quiet machine); two workers: both cores
            cmd = [sys.executable, __file__, "--one", str(folder), str(w), str(tmp)]
            print(f"{n} frames, {w} worker(s) ...", file=sys.stderr)
            run_pinned(cmd, 0 if w == 1 else None, check=True)
            r = json.loads(tmp.read_text())
            r["loadavg_before"] = load0
            r["loadavg_after"] = os.getloadavg()
            rows.append(r)
            tmp.unlink()
    write_json(RESULTS / "piv_throughput.json", rows, indent=2)
    write_markdown(rows, machine_info())


def write_markdown(rows, machine=None) -> None:
    settings = rows[0].get("settings") if rows else None
    text = (f"windows {' -> '.join(map(str, settings['windows']))}, {100 * settings['overlap']:.0f} % overlap, "
            f"iterations {', '.join(map(str, settings['iterations']))}") if settings else "not recorded"
    lines = [
        "# PIV throughput, end to end (read, track, correlate, write)",
        "",
        "`python benchmarks/piv_throughput.py` — 1024x1024 16-bit TIFF frames of a rendered impact "
        f"(R = 6.35 cm, tracked and masked), PIVSettings() defaults ({text}), appended to the .nc "
        "in chunks (32 pairs, growing to a quarter of what is written). One worker runs pinned to core 0 (`taskset -c 0`). "
        "Each row is a fresh process; the JIT / cache load is timed before the run and not included.",
        "",
        "| frames | pairs | workers | wall (s) | pairs/s | JIT or cache load (s) | peak RSS main (MB) | "
        "peak RSS worker (MB) | load avg before -> after (1 min) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        worker = f"{r['peak_rss_worker_MB']:.0f}" if r["peak_rss_worker_MB"] else "-"
        lines.append(f"| {r['frames']} | {r['pairs']} | {r['workers']} | {r['wall_s']:.1f} | {r['pairs_per_s']:.2f} | "
                     f"{r['jit_or_cache_load_s']:.2f} | {r['peak_rss_main_MB']:.0f} | {worker} | "
                     f"{r['loadavg_before'][0]:.2f} -> {r['loadavg_after'][0]:.2f} |")
    lines += ["", "Peak RSS is the process's maximum resident set (`getrusage`), main process and largest worker; "
              "flat from 100 to 500 frames means frames are read one pair at a time.", ""]
    print(write_results("piv_throughput", lines, machine=machine))


if __name__ == "__main__":
    main()
