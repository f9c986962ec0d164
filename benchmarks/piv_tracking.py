"""Intruder tracking accuracy on rendered impacts: centre error, v(t) error, impact and rest frames.

Renders seeded kinematic impacts (``synthetic_data.scenes.demo_trajectory`` through
``synthetic_data.video.render_trajectory``: photoelastic-like disks, the bronze intruder,
sensor noise) on the default 1024x1024 camera (2.5 px/mm, 2333 Hz) for the paper's three
disk radii, tracks them with ``piv.track.track_intruder`` and compares with the exact
trajectory.  "Away from the ends" for v(t) means at least one Savitzky-Golay half-window
from the first frame and from the stop (21-frame cubic filter: 10 frames), and v >= 15 % of v0 (docs/physics.md §4's
threshold below which u / v is not used).

    python benchmarks/piv_tracking.py            # full table (3 radii, 160-170 frames each)
    python benchmarks/piv_tracking.py --quick    # 1 radius, 40 frames

Writes benchmarks/results/piv_tracking.md and piv_tracking.json.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import _common
import numpy as np
from _common import RESULTS, load_text, machine_info, write_json, write_results

from piv.frames import open_frames
from piv.track import track_intruder
from synthetic_data.camera import Camera
from synthetic_data.scenes import demo_trajectory
from synthetic_data.video import render_trajectory

WORK = _common.WORK / "piv_tracking"


def run_case(radius, *, n_frames, v0, deceleration, seed, sg_window=21):
    cam = Camera()
    folder = WORK / f"R{radius * 100:.2f}cm_n{n_frames}_s{seed}"
    traj = demo_trajectory(n_frames, seed=seed, camera=cam, v0=v0, intruder_radius=radius, deceleration=deceleration)
    if not (folder / "granflow.json").exists() or len(list(folder.glob("frame_*"))) != n_frames:
        t0 = time.perf_counter()
        render_trajectory(traj, cam, folder, seed=seed)
        print(f"  rendered {n_frames} frames in {time.perf_counter() - t0:.1f} s", file=sys.stderr)
    src = open_frames(folder)
    r_px = radius / cam.m_per_px
    t0 = time.perf_counter()
    tr = track_intruder(src, radius_px=r_px, surface_row=cam.origin_px[1], sg_window=sg_window)
    secs = time.perf_counter() - t0
    col = traj["intruder_x"].values / cam.m_per_px + cam.origin_px[0]
    row = traj["intruder_z"].values / cam.m_per_px + cam.origin_px[1]
    v = traj["intruder_v_z"].values  # m/s
    v_est = tr.v_row * cam.m_per_px * cam.fps
    err = np.hypot(tr.col - col, tr.row - row)
    found = np.isfinite(err)
    half = sg_window // 2
    moving = np.flatnonzero(v > 0)
    stop = int(moving[-1]) + 1 if moving.size else 0
    k = np.arange(n_frames)
    inner = (k >= half) & (k < stop - half) & (v >= 0.15 * v0)
    rel = np.abs(v_est[inner] - v[inner]) / v[inner]
    bottom = row + r_px
    true_impact = int(np.flatnonzero(bottom >= cam.origin_px[1])[0])
    true_rest = stop
    return {
        "radius_m": radius, "radius_px": r_px, "n_frames": n_frames, "v0_m_s": v0, "deceleration_m_s2": deceleration,
        "found_fraction": float(found.mean()),
        "centre_rms_px": float(np.sqrt(np.nanmean(err ** 2))), "centre_max_px": float(np.nanmax(err)),
        "centre_bias_col_px": float(np.nanmean(tr.col - col)), "centre_bias_row_px": float(np.nanmean(tr.row - row)),
        "v_frames_compared": int(inner.sum()),
        "v_rel_err_max": float(rel.max()) if rel.size else None,
        "v_rel_err_rms": float(np.sqrt(np.mean(rel ** 2))) if rel.size else None,
        "v_abs_err_max_m_s": float(np.abs(v_est[inner] - v[inner]).max()) if rel.size else None,
        "impact_frame": tr.impact_frame, "impact_frame_true": true_impact,
        "rest_frame": tr.rest_frame, "rest_frame_true": true_rest,
        "seconds_per_frame": secs / n_frames,
    }


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="one radius, 40 frames")
    ap.add_argument("--markdown-only", action="store_true", help="rewrite the .md from the saved .json")
    args = ap.parse_args(argv)
    if args.markdown_only:
        write_markdown(json.loads((RESULTS / "piv_tracking.json").read_text()))
        return
    WORK.mkdir(parents=True, exist_ok=True)
    load0 = os.getloadavg()
    # v0 = 4 m/s (PHYSICS default); the deceleration stops each intruder inside the 1024 px frame
    cases = [(0.0635, 40, 4.0, 60.0)] if args.quick else [
        (0.0318, 170, 4.0, 60.0), (0.0635, 170, 4.0, 60.0), (0.1015, 160, 4.0, 80.0)]
    rows = []
    for radius, n, v0, dec in cases:
        print(f"R = {radius} m ...", file=sys.stderr)
        rows.append(run_case(radius, n_frames=n, v0=v0, deceleration=dec, seed=7))
    load1 = os.getloadavg()
    out = {"cases": rows, "loadavg_start": load0, "loadavg_end": load1, "camera": "1024x1024, 4e-4 m/px, 2333 Hz",
           "machine": machine_info()}
    write_json(RESULTS / "piv_tracking.json", out, indent=2)
    write_markdown(out)


def write_markdown(out) -> None:
    rows, load0, load1 = out["cases"], out["loadavg_start"], out["loadavg_end"]
    lines = [
        "# Intruder tracking on rendered impacts",
        "",
        "`python benchmarks/piv_tracking.py` — demo_trajectory + render_trajectory (photoelastic-like disks, bronze "
        "intruder, sensor noise), default camera 1024x1024 px, 2.5 px/mm, 2333 Hz, v0 = 4 m/s; "
        "v(t) (Savitzky-Golay, 21 frames, cubic) compared at least one half-window (10 frames) from the start and "
        "the stop, where v >= 0.15 v0.",
        "",
        f"Load average (1, 5, 15 min): start {load_text(load0)}, end {load_text(load1)}.",
        "",
        "| R (cm) | R (px) | frames | found | centre RMS (px) | centre max (px) | bias col, row (px) | v frames | "
        "v rel. err. max | v rel. err. RMS | impact (est/true) | rest (est/true) | s/frame |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {100 * r['radius_m']:.2f} | {r['radius_px']:.1f} | {r['n_frames']} | {100 * r['found_fraction']:.0f} % | "
            f"{r['centre_rms_px']:.3f} | {r['centre_max_px']:.3f} | {r['centre_bias_col_px']:+.3f}, "
            f"{r['centre_bias_row_px']:+.3f} | {r['v_frames_compared']} | "
            f"{100 * r['v_rel_err_max']:.2f} % | {100 * r['v_rel_err_rms']:.2f} % | "
            f"{r['impact_frame']}/{r['impact_frame_true']} | {r['rest_frame']}/{r['rest_frame_true']} | "
            f"{r['seconds_per_frame']:.3f} |")
    lines += ["", "Impact: first frame whose lowest point reaches z = 0 (the intruder starts touching the surface). "
              "Rest, estimated: first frame after which the centre stays within 0.25 px of its final position "
              "(the last few frames of a constant deceleration move less than that); true: first frame with v = 0. "
              "s/frame: reading, detection and sub-pixel fit, one process, on a shared machine.", "",
              "Acceptance (issue 3): centre error <= 0.1 px, v(t) within 1 % of truth away from the ends.", ""]
    ok = all(r["centre_max_px"] <= 0.1 and r["v_rel_err_max"] <= 0.01 for r in rows)
    lines.append(f"Met on every case: **{'yes' if ok else 'no'}**.")
    print(write_results("piv_tracking", lines, machine=out.get("machine")))


if __name__ == "__main__":
    main()
