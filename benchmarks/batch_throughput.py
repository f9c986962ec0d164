"""Campaign throughput of `granflow batch` on 1 and 2 LocalCluster workers: frame pairs per second.

A campaign of 4 videos (``demo_trajectory`` rendered by ``render_trajectory`` at 1024 x 1024 px, 8 bit,
photon and read noise; R = 6.35 cm at 1 m/s decelerating at 2 m/s^2, a different seed each) is cached
under benchmarks/_work/.  Each is PIV'd (64 -> 32 -> 16, 50 %, intruder tracked and masked, 8 triplets)
in chunks of 8 pairs, by ``run_campaign`` with ``workers=1`` and then ``workers=2`` (a LocalCluster of
one-thread workers as `granflow batch` starts them, numba caches warm).  The throughput is the pairs
correlated (the triplets' included) over the wall time of the batch; the start and stop of the cluster
is timed apart and shown beside it, and the workers' CPU time gives the speed-up the split of the work
allows on cores of their own (the machine is shared).

    nice -n 10 python benchmarks/batch_throughput.py               # 4 videos of 40 frames (< 5 min quiet)
    python benchmarks/batch_throughput.py --frames 30 --videos 4   # a quicker look

Writes benchmarks/results/batch_throughput.md and batch_throughput.json.
"""

from __future__ import annotations

import argparse
import logging
import shutil
import sys
import time
from pathlib import Path

import _common
from _common import load_text, loadavg, machine_info, write_results

WORK = _common.WORK / "batch_throughput"


def make_videos(n_videos: int, n_frames: int) -> list[Path]:
    """The cached rendered videos (rendered once per frame count)."""
    from piv.sidecar import SIDECAR
    from synthetic_data.camera import Camera
    from synthetic_data.scenes import demo_trajectory
    from synthetic_data.video import render_trajectory

    cam = Camera()
    out = []
    for i in range(n_videos):
        folder = WORK / f"video{n_frames}_{i}"
        longer = WORK / f"video60_{i}"
        if n_frames < 60 and (longer / SIDECAR).exists():  # the first frames of the default video
            out.append(short_video(longer, n_frames))
            continue
        if not (folder / SIDECAR).exists():
            t0 = time.perf_counter()
            traj = demo_trajectory(n_frames, seed=20 + i, camera=cam, v0=1.0, intruder_radius=0.0635,
                                   deceleration=2.0)
            render_trajectory(traj, cam, folder, seed=20 + i, bit_depth=8, resume=True)
            print(f"rendered {folder.name} in {time.perf_counter() - t0:.0f} s", file=sys.stderr)
        out.append(folder)
    return out


def short_video(full: Path, n_frames: int) -> Path:
    """A folder of links to the first ``n_frames`` frames of ``full`` (the warm-up's video)."""
    from piv.sidecar import read_sidecar, write_sidecar

    sub = WORK / f"{full.name}_first{n_frames}"
    sub.mkdir(parents=True, exist_ok=True)
    meta = read_sidecar(full)
    meta["n_frames"] = n_frames
    meta.pop("truth", None)
    for f in sorted(full.glob("frame_*.tif"))[:n_frames]:
        if not (sub / f.name).exists():
            (sub / f.name).symlink_to(f)
    write_sidecar(sub, meta)
    return sub


def campaign_file(videos: list[Path], name: str = "campaign", chunk_pairs: int = 8) -> Path:
    text = ["[piv]", "windows = [64, 32, 16]", "overlap = 0.5", "intruder_radius = 0.0635",
            f"chunk_pairs = {chunk_pairs}", ""]
    for v in videos:
        text += ["[[video]]", f'path = "{v}"', ""]
    path = WORK / f"{name}.toml"
    path.write_text("\n".join(text))
    return path


def local_cluster(workers: int):
    """A LocalCluster as `granflow batch` starts one (one-thread workers, WORKER_ENV), and its client."""
    import distributed

    from synthetic_data.workflows.batch import WORKER_ENV

    cluster = distributed.LocalCluster(n_workers=workers, threads_per_worker=1, env=WORKER_ENV,
                                       dashboard_address=None, silence_logs=logging.CRITICAL)
    return cluster, distributed.Client(cluster)


def cluster_overhead(workers: int) -> float:
    """Seconds to start and stop an empty LocalCluster like the batch's."""
    t0 = time.perf_counter()
    cluster, client = local_cluster(workers)
    client.close()
    cluster.close()
    return time.perf_counter() - t0


def _cpu_seconds() -> float:
    """User + system CPU time of this (worker) process, all its threads (s)."""
    import resource

    ru = resource.getrusage(resource.RUSAGE_SELF)
    return ru.ru_utime + ru.ru_stime


def pairs_done(out: Path) -> int:
    import numpy as np
    import xarray as xr

    n = 0
    for f in sorted((out / "piv").glob("*.nc")):
        with xr.open_dataset(f) as ds:
            n += ds.sizes["time"] + np.atleast_1d(ds.attrs.get("triplet_first_frames", [])).size  # pairs + triplets
    return n


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--videos", type=int, default=4, help="videos in the campaign (default 4)")
    ap.add_argument("--frames", type=int, default=40, help="frames per video (default 40)")
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2], help="LocalCluster sizes (default 1 2)")
    ap.add_argument("--chunk-pairs", type=int, default=8, help="frame pairs per task (default 8, the batch's)")
    ap.add_argument("--stem", default="batch_throughput", help="results file stem (default batch_throughput)")
    args = ap.parse_args(argv)

    from synthetic_data.workflows.batch import run_campaign

    logging.getLogger("distributed").setLevel(logging.CRITICAL)
    videos = make_videos(args.videos, args.frames)
    camp = campaign_file(videos, chunk_pairs=args.chunk_pairs)
    # warm the numba caches on 6 frames (a first compile would be timed in the first configuration only)
    shutil.rmtree(WORK / "warm", ignore_errors=True)
    run_campaign(campaign_file([short_video(videos[0], 6)], "warm"), output=WORK / "warm", workers=1)
    rows = []
    for n in args.workers:
        out = WORK / f"out_{n}"
        shutil.rmtree(out, ignore_errors=True)
        start = cluster_overhead(n)
        cluster, client = local_cluster(n)
        try:  # the batch on this cluster (--scheduler), so the workers' CPU time can be read
            cpu0 = client.run(_cpu_seconds)
            load0 = loadavg()
            t0 = time.perf_counter()
            run_campaign(camp, output=out, scheduler=cluster.scheduler_address)
            wall = time.perf_counter() - t0
            cpu = [client.run(_cpu_seconds)[w] - c for w, c in cpu0.items()]
        finally:
            client.close()
            cluster.close()
        pairs = pairs_done(out)
        rows.append({"workers": n, "videos": len(videos), "frames": args.frames, "pairs": pairs, "wall_s": wall,
                     "pairs_per_s": pairs / wall, "cluster_start_stop_s": start,
                     "pairs_per_s_with_start": pairs / (wall + start), "worker_cpu_s": cpu,
                     "load_before": load0, "load_after": loadavg()})
        print(f"{n} worker(s): {pairs} pairs in {wall:.1f} s = {pairs / wall:.2f} pairs/s, worker CPU "
              f"{', '.join(f'{c:.0f}' for c in cpu)} s (cluster start+stop {start:.1f} s; load {load_text(load0)})",
              file=sys.stderr)
    base, base_start, cpu1 = rows[0]["pairs_per_s"], rows[0]["pairs_per_s_with_start"], sum(rows[0]["worker_cpu_s"])
    for r in rows:
        r["speedup"] = r["pairs_per_s"] / base
        r["speedup_with_start"] = r["pairs_per_s_with_start"] / base_start
        r["cpu_bound"] = cpu1 / max(r["worker_cpu_s"])  # the speed-up if each worker had its core to itself
    lines = ["# granflow batch: campaign throughput on LocalCluster workers", "",
             f"{len(videos)} videos of {args.frames} frames, 1024 x 1024 px, 8 bit with photon and read noise; PIV "
             f"64 -> 32 -> 16 at 50 %, intruder tracked and masked, 8 triplets, chunks of {args.chunk_pairs} pairs; numba caches "
             "warm. Wall time of `run_campaign` on a LocalCluster of one-thread workers as `granflow batch` starts "
             "one (already up); its start and stop is timed apart and added in the next column. The CPU bound is "
             "the 1-worker CPU time over the busiest worker's: the speed-up when every worker has a core to "
             "itself, whatever the machine's load.", "",
             "| workers | pairs | wall (s) | pairs/s | × 1 worker | cluster start+stop (s) | × 1 worker, start+stop "
             "included | worker CPU (s) | CPU bound | load average before → after |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['workers']} | {r['pairs']} | {r['wall_s']:.1f} | {r['pairs_per_s']:.2f} | "
                     f"{r['speedup']:.2f} | {r['cluster_start_stop_s']:.1f} | {r['speedup_with_start']:.2f} | "
                     f"{', '.join(f'{c:.0f}' for c in r['worker_cpu_s'])} | {r['cpu_bound']:.2f} | "
                     f"{load_text(r['load_before'])} → {load_text(r['load_after'])} |")
    lines += ["", "Command: `nice -n 10 python benchmarks/batch_throughput.py` "
              f"(--videos {args.videos} --frames {args.frames} --chunk-pairs {args.chunk_pairs}). Target: 2 workers "
              "≥ 1.8 × 1 worker."]
    print(write_results(args.stem, lines, {"rows": rows}, machine=machine_info()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
