"""Skip what the scene doesn't need: time per pair with and without ``--roi intruder``.

A 1024x1024 rendered impact with an intruder whose diameter is a fifth of the frame width
(R = 102.4 px = 4.1 cm at 2.5 px/mm), taken once it is fully in the bed.  Both runs track
and mask the intruder; with ``roi="intruder"`` only the nodes in the paper's box (+-3R
across, -1.5R..+4R along z) are correlated, on a crop of the frames.  Windows are counted
(``PairResult.n_correlated``, all passes) and the correlation of each pair timed on one core
(``taskset -c 0``), after a warm-up pair that absorbs the numba JIT / cache load; the
end-to-end ``run_piv`` time is reported too.

    python benchmarks/piv_roi.py

Writes benchmarks/results/piv_roi.md and piv_roi.json.
"""

from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path

import _common
import numpy as np
from _common import load_text, machine_info, run_pinned, write_results

WORK = _common.WORK / "piv_roi"
FRAMES = list(range(100, 109))  # 9 frames, 8 pairs, the intruder well inside the bed
RADIUS = 0.1 * 1024 * 4e-4  # diameter = 1/5 of the 1024 px frame, in m


def make_video() -> Path:
    from synthetic_data.camera import Camera
    from synthetic_data.scenes import demo_trajectory
    from synthetic_data.video import render_trajectory

    folder = WORK / "video"
    if not (folder / "granflow.json").exists() or len(list(folder.glob("frame_*"))) != len(FRAMES):
        cam = Camera()
        traj = demo_trajectory(FRAMES[-1] + 1, seed=5, camera=cam, v0=4.0, intruder_radius=RADIUS, deceleration=30.0)
        render_trajectory(traj, cam, folder, frames=FRAMES, seed=5)
    return folder


def measure(folder: Path) -> dict:
    from piv.run import _make_job, prepare, process_pair, run_piv
    from piv.settings import PIVSettings

    settings = PIVSettings()
    out = {}
    for roi in (None, "intruder"):
        plan = prepare(folder, settings=settings, roi=roi, all_frames=True)
        src = plan.source
        nodes_total = int(plan.cols.size)
        per_pair, cpu, n_corr, n_final, n_pix = [], [], [], [], []
        for k in [plan.pairs[0]] + list(plan.pairs):  # the first is a warm-up (JIT / cache load)
            job = _make_job(plan, k, src[k], src[k + 1])
            t0, c0 = time.perf_counter(), time.process_time()
            res = process_pair(job)
            per_pair.append(time.perf_counter() - t0)
            cpu.append(time.process_time() - c0)
            n_corr.append(res.n_correlated)
            n_final.append(0 if job.cols is None else int(job.cols.size))
            n_pix.append(0 if job.a is None else int(job.a.size))
        warm, per_pair, n_corr, n_final, n_pix = per_pair[0], per_pair[1:], n_corr[1:], n_final[1:], n_pix[1:]
        t0 = time.perf_counter()
        nc = run_piv(folder, WORK / f"roi_{roi}.nc", settings=settings, roi=roi, all_frames=True)
        e2e = time.perf_counter() - t0
        nc.unlink()
        out[str(roi)] = {
            "pairs": len(per_pair), "first_pair_s": warm, "correlate_s_per_pair": float(np.median(per_pair)),
            "correlate_cpu_s_per_pair": float(np.median(cpu[1:])),
            "correlate_s_per_pair_all": per_pair, "windows_correlated_per_pair": float(np.mean(n_corr)),
            "final_nodes_submitted_per_pair": float(np.mean(n_final)), "grid_nodes": nodes_total,
            "pixels_processed_per_pair": float(np.mean(n_pix)),
            "end_to_end_s": e2e, "end_to_end_s_per_pair": e2e / len(per_pair),
        }
    return out


def _settings_dict() -> dict:
    from piv.settings import PIVSettings

    return PIVSettings().to_dict()


def _settings_text() -> str:
    from piv.settings import PIVSettings

    st = PIVSettings()
    return (f"windows {' -> '.join(map(str, st.windows))}, {100 * st.overlap:.0f} % overlap, "
            f"iterations {', '.join(map(str, st.iterations))}")


def main():
    if "--child" in sys.argv:
        res = measure(make_video())
        Path(sys.argv[-1]).write_text(json.dumps(res))
        return
    WORK.mkdir(parents=True, exist_ok=True)
    make_video()
    tmp = WORK / "child.json"
    load0 = os.getloadavg()
    run_pinned([sys.executable, __file__, "--child", tmp], 0, check=True)
    load1 = os.getloadavg()
    res = json.loads(tmp.read_text())
    tmp.unlink()
    full, roi = res["None"], res["intruder"]
    window_ratio = roi["windows_correlated_per_pair"] / full["windows_correlated_per_pair"]
    time_ratio = roi["correlate_s_per_pair"] / full["correlate_s_per_pair"]
    cpu_ratio = roi["correlate_cpu_s_per_pair"] / full["correlate_cpu_s_per_pair"]
    e2e_ratio = roi["end_to_end_s_per_pair"] / full["end_to_end_s_per_pair"]
    pixel_ratio = roi["pixels_processed_per_pair"] / full["pixels_processed_per_pair"]
    out = {"full": full, "roi": roi, "window_ratio": window_ratio, "time_ratio": time_ratio, "cpu_ratio": cpu_ratio, "pixel_ratio": pixel_ratio,
           "end_to_end_ratio": e2e_ratio, "loadavg_start": load0, "loadavg_end": load1,
           "intruder_radius_m": RADIUS, "intruder_radius_px": RADIUS / 4e-4, "settings": _settings_dict()}
    lines = [
        "# ROI: correlate only the paper's box about the intruder",
        "",
        "`python benchmarks/piv_roi.py` — 1024x1024 rendered impact, intruder diameter = 1/5 of the frame width "
        f"(R = {RADIUS / 4e-4:.1f} px), frames {FRAMES[0]}..{FRAMES[-1]} (intruder fully in the bed), PIVSettings() "
        f"defaults ({_settings_text()}), intruder tracked and masked in both runs; "
        "one core (`taskset -c 0`), median over the pairs after a warm-up pair.",
        "",
        f"Load average (1, 5, 15 min): start {load_text(load0)}, end {load_text(load1)}.",
        "",
        "| run | grid nodes | final nodes submitted / pair | windows correlated / pair (all passes) | "
        "pixels processed / pair | correlation s / pair | end-to-end s / pair (incl. tracking, I/O) | "
        "first pair s (JIT / cache load) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for name, r in (("full frame", full), ("--roi intruder", roi)):
        lines.append(f"| {name} | {r['grid_nodes']} | {r['final_nodes_submitted_per_pair']:.0f} | "
                     f"{r['windows_correlated_per_pair']:.0f} | {r['pixels_processed_per_pair']:.0f} | "
                     f"{r['correlate_s_per_pair']:.3f} | "
                     f"{r['end_to_end_s_per_pair']:.3f} | {r['first_pair_s']:.2f} |")
    lines += ["", f"ROI / full: windows correlated **{window_ratio:.3f}**, pixels processed (the crop given to "
              f"correlate_pair) **{pixel_ratio:.3f}**, correlation time per pair **{time_ratio:.3f}** (CPU time {cpu_ratio:.3f}), end to end "
              f"{e2e_ratio:.3f}.", "",
              "correlate_pair's image deformation and prefiltering run over the whole image it is given, so its "
              "time scales between the window count and the pixel count; the ROI crops the frames to the box "
              "plus half the first window and a 16 px displacement margin.", ""]
    print(write_results("piv_roi", lines, out, indent=2, machine=machine_info()))


if __name__ == "__main__":
    main()
