"""Grain tracking (piv/grains) on realistic renders and a real photograph: detection, centre error, linking, speed.

    python benchmarks/grains_detect.py [detect] [crlb] [real] [link] [speed] [--work DIR]

- ``detect``: ``photoelastic_pair`` renders (dense bidisperse pack, 512 x 512, 2 % noise, 8 bit, contact forces
  changed by 30 % between the frames; frame a is measured), mean diameters 12, 20, 30 px, seeds 1 and 2; the
  dark-field green channel the PIV benchmarks use, and the red channel of the PeGS look (``PEGS_RGB[0]``: the
  disk bodies, near bright field).  Detected: a truth disk (centre 2 px inside the frame) with a detection
  within half its radius; false: a detection with no truth disk within half a radius.  Centre rms per axis with
  the edge-model fit (the default), with the edge-ring fit alone, and the edge model's own bound (the rms of
  its standard uncertainties, ``fit_edges(uncertainty=True)``: fringes unknown, light free per sector).
- ``crlb``: the Cramer-Rao bound of one disk's centre in those frames (Fisher information of its x shift,
  the renderer's noise variance): the full model (fringes known) and the silhouette alone (the disk unloaded).
- ``real``: the PeGS photograph (/work/shared/real, red channel), against a hand count.
- ``link``: ``test_small`` (v0 = 3 m/s, 0.06 s) run by the DEM, rendered with the photoelastic model (dark
  field, 352 x 288 px at 0.25 mm/px, 2333 frames/s, 2 % noise, 8 bit), tracked with ``granflow track``'s
  function over 100 frames; a link is a pair of consecutive detections of one track both within half a
  radius of a truth disk, an error when those truth disks differ.
- ``speed``: 1024 x 1024 frames (the dense pack, 20 px mean diameter, moving 0.5 px per frame): ``track_grains``
  with and without the edge-model fit, detecting every frame or following the disks in blocks of 16 frames;
  CPU time per frame in one process, and frames per second of wall time with 2 detection workers.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from _common import loadavg, machine_info, write_results  # noqa: E402

from piv.grains.detect import detect_disks  # noqa: E402
from piv.grains.profile_fit import fit_edges  # noqa: E402
from synthetic_data.flows import Uniform  # noqa: E402
from synthetic_data.pairs import moving_pack, photoelastic_pair  # noqa: E402

HAND_COUNT = {"pegs_step09-0001.jpg": {"small": 15, "large": 14, "total": 29,
              "note": "counted by eye on the full frame (29 disks: 15 of about 52 px radius, 14 of about 75 px)"}}


def score(det, tc, tr, trad, shape, margin=2.0):
    nr, nc = shape
    inside = (tc - trad > margin) & (tc + trad < nc - 1 - margin) & (tr - trad > margin) & (tr + trad < nr - 1 - margin)
    d, j = cKDTree(np.column_stack([tc, tr])).query(np.column_stack([det.col, det.row]))
    hit = d < 0.5 * trad[j]
    found = np.zeros(tc.size, bool)
    found[j[hit]] = True
    ok = hit & inside[j]
    e2 = (det.col - tc[j]) ** 2 + (det.row - tr[j]) ** 2
    big = trad[j] > trad.mean()
    return {"n": int(inside.sum()), "detected": float(found[inside].mean()), "false": float((~hit).sum() / inside.sum()),
            "rms_px": float(np.sqrt(e2[ok].mean() / 2)), "rms_small_px": float(np.sqrt(e2[ok & ~big].mean() / 2)),
            "rms_large_px": float(np.sqrt(e2[ok & big].mean() / 2)),
            "class_ok": float((det.size_class[ok] == big[ok]).mean())}


def run_detect():
    from synthetic_data.photoelastic import PEGS_RGB, PhotoelasticStyle

    rows, lines = [], ["| channel | mean d (px) | seed | disks | detected | false | centre rms (px) | small / large | "
                       "edge-ring fit alone (px) | the edge model's bound (px) | class ok | ms / 512² frame (CPU) |",
                       "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for chan in ("dark green", "red (bodies)"):
        for dd in (12.0, 20.0, 30.0):
            for seed in (1, 2):
                style = PhotoelasticStyle(texture_seed=seed) if chan == "dark green" else \
                    PhotoelasticStyle(channels=(PEGS_RGB[0],), texture_seed=seed)
                a, _, tr = photoelastic_pair(Uniform(0.3, 0.2), (512, 512), seed=seed, disk_diameter_px=dd,
                                             force_change=0.3, noise=0.02, bit_depth=8, style=style)
                radii = np.unique(np.round(tr.radius, 9))
                detect_disks(a, radii)
                t = time.process_time()
                det = detect_disks(a, radii)
                ms = 1e3 * (time.process_time() - t)
                s = score(det, tr.cols_a, tr.rows_a, tr.radius, a.shape)
                ring = score(detect_disks(a, radii, profile=False), tr.cols_a, tr.rows_a, tr.radius, a.shape)
                # the edge model's own bound at this noise: rms of the fit's standard uncertainties (per axis)
                sig = fit_edges(a, det.col, det.row, radii[det.size_class], uncertainty=True)[4]
                whole = ((det.col - det.radius > 2) & (det.col + det.radius < a.shape[1] - 3)
                         & (det.row - det.radius > 2) & (det.row + det.radius < a.shape[0] - 3))   # as score's
                bound = float(np.sqrt(np.nanmean(sig[whole] ** 2)))
                rows.append({"channel": chan, "d_px": dd, "seed": seed, "cpu_ms": ms, **s,
                             "edge_ring_rms_px": ring["rms_px"], "edge_model_bound_px": bound})
                lines.append(f"| {chan} | {dd:.0f} | {seed} | {s['n']} | {100 * s['detected']:.2f} % | "
                             f"{100 * s['false']:.2f} % | {s['rms_px']:.3f} | {s['rms_small_px']:.3f} / "
                             f"{s['rms_large_px']:.3f} | {ring['rms_px']:.3f} | {bound:.3f} | {100 * s['class_ok']:.1f} % | "
                             f"{ms:.0f} |")
                print(lines[-1], flush=True)
    return lines, rows


def run_crlb():
    import cv2

    from synthetic_data.photoelastic import Contacts, PhotoelasticStyle, render_disks
    from synthetic_data.sensor import Sensor

    lines = ["| mean d (px) | CRLB, fringes known (px) | CRLB, silhouette only (px) |", "|---|---|---|"]
    rows = []
    for dd in (12.0, 20.0, 30.0):
        _, _, tr = photoelastic_pair(Uniform(0.0, 0.0), (160, 160), seed=3, disk_diameter_px=dd, noise=0.02,
                                     bit_depth=8)
        n = tr.radius.size
        kw = dict(shape=(160, 160), m_per_px=4e-4, ids=np.arange(n), style=PhotoelasticStyle(texture_seed=3),
                  angle=tr.angle_mid, supersample=3)
        unloaded = Contacts(*(np.zeros(0),) * 5)

        def blur(im):
            return cv2.GaussianBlur(im.astype(np.float32), (0, 0), 0.7).astype(np.float64)

        base = {id(c): blur(render_disks(tr.cols_a, tr.rows_a, tr.radius, contacts=c, **kw)[0])
                for c in (tr.contacts_a, unloaded)}
        sensor = Sensor().with_noise(0.02, mean_signal=float(base[id(tr.contacts_a)].mean()))
        var = base[id(tr.contacts_a)] / sensor.full_well + (sensor.read_noise / sensor.full_well) ** 2
        inside = np.flatnonzero((tr.cols_a - tr.radius > 8) & (tr.cols_a + tr.radius < 151)
                                & (tr.rows_a - tr.radius > 8) & (tr.rows_a + tr.radius < 151))[:25]
        out = {"full": [], "silhouette": []}
        for i in inside:
            for name, con in (("full", tr.contacts_a), ("silhouette", unloaded)):
                c = tr.cols_a.copy()
                c[i] += 0.05
                d = (blur(render_disks(c, tr.rows_a, tr.radius, contacts=con, **kw)[0]) - base[id(con)]) / 0.05
                out[name].append(1.0 / np.sqrt(np.sum(d * d / var)))
        rows.append({"d_px": dd, "crlb_full_px": float(np.median(out["full"])),
                     "crlb_silhouette_px": float(np.median(out["silhouette"]))})
        lines.append(f"| {dd:.0f} | {rows[-1]['crlb_full_px']:.3f} | {rows[-1]['crlb_silhouette_px']:.3f} |")
        print(lines[-1], flush=True)
    return lines, rows


def run_real():
    import cv2

    path = Path("/work/shared/real/pegs_step09-0001.jpg")
    img = cv2.imread(str(path))[:, :, 2]          # OpenCV's BGR: the red channel, where the bodies are bright
    det = detect_disks(img, [52.0, 74.0])
    cls = np.bincount(det.size_class, minlength=2)
    hc = HAND_COUNT[path.name]
    line = (f"{path.name} (red channel, radii 52 and 74 px): {len(det)} disks detected ({cls[0]} small, {cls[1]} "
            f"large) against a hand count of {hc['total']} ({hc['small']} + {hc['large']}; {hc['note']}).")
    print(line)
    return [line], {"detected": int(len(det)), "small": int(cls[0]), "large": int(cls[1]), "hand_count": hc}


def _link_video(work: Path) -> Path:
    from compare.trajectory import open_trajectory
    from dem.run import run_impact
    from dem.scene import load_scene
    from synthetic_data.camera import Camera
    from synthetic_data.photoelastic import PhotoelasticStyle
    from synthetic_data.sensor import Sensor
    from synthetic_data.video import render_trajectory
    from synthetic_data.workflows.cli import scene_contact_law

    traj_path, folder = work / "small_v3.nc", work / "small_v3_dark"
    if not traj_path.exists():
        scene = load_scene("test_small").replace(intruder={"v0": 3.0}, run={"stop": "duration", "duration": 0.06})
        run_impact(scene, traj_path, cache_dir=work / "cache")
    if not (folder / "granflow.json").exists():
        traj = open_trajectory(traj_path)
        cam = Camera(width_px=352, height_px=288, m_per_px=2.5e-4, origin_px=(176.0, 64.0), fps=2333.0)
        render_trajectory(traj, cam, folder, bit_depth=8, fmt="png", seed=5, photoelastic=PhotoelasticStyle(),
                          contact_law=scene_contact_law(traj), sensor=Sensor().with_noise(0.02, mean_signal=0.2),
                          fresh=True)
    return folder


def run_link(work: Path):
    lines, out_rows = [], []
    for refresh in (None, 16):
        text, res = _link_one(work, refresh)
        lines += text
        out_rows.append(res)
    return lines, out_rows


def _link_one(work: Path, refresh):
    import xarray as xr

    from piv.grains.run import track_grains

    folder = _link_video(work)
    out = track_grains(folder, work / "grains.nc", diameters=[0.0043, 0.006], frames=100, refresh=refresh)
    tr, g = xr.open_dataset(folder / "truth.nc"), xr.open_dataset(out)
    mpp = float(tr.m_per_px)
    oc, orow = (float(v) for v in tr.origin_px)
    rad = tr.radius.values / mpp
    prev, n_links, n_err, n_false, n_det, n_truth, n_found, speed = None, 0, 0, 0, 0, 0, 0, []
    gx, gz = g.x.values / mpp + oc, g.z.values / mpp + orow
    for k in range(g.sizes["time"]):
        tc, trr = tr.x.values[k] / mpp + oc, tr.z.values[k] / mpp + orow
        inside = np.isfinite(tc) & (tc - rad > 2) & (tc + rad < 349) & (trr - rad > 2) & (trr + rad < 285)
        have = np.isfinite(gx[k])
        d, j = cKDTree(np.column_stack([np.nan_to_num(tc, nan=-1e6), np.nan_to_num(trr, nan=-1e6)])).query(
            np.column_stack([gx[k][have], gz[k][have]]))
        hit = d < 0.5 * rad[j]
        ids = np.full(gx.shape[1], -1)
        ids[np.flatnonzero(have)[hit]] = j[hit]
        found = np.zeros(tc.size, bool)
        found[j[hit]] = True
        n_truth += int(inside.sum())
        n_found += int((found & inside).sum())
        n_false += int((~hit).sum())
        n_det += int(have.sum())
        if k:
            speed.append(np.nanmax(np.hypot(tr.v_x.values[k], tr.v_z.values[k])[inside]) / mpp / 2333.0)
        if prev is not None:
            both = (ids >= 0) & (prev >= 0)
            n_links += int(both.sum())
            n_err += int((ids[both] != prev[both]).sum())
        prev = ids
    res = {"refresh": refresh, "frames": int(g.sizes["time"]), "tracks": int(g.sizes["particle"]), "detected": n_found / n_truth,
           "false": n_false / n_det, "links": n_links, "link_errors": n_err,
           "max_grain_speed_px_per_frame": float(np.max(speed))}
    how = "every frame detected" if refresh is None else f"followed in blocks of {refresh} frames"
    line = (f"test_small, v0 = 3 m/s, {res['frames']} frames, {how}: {res['links']} links, {res['link_errors']} linking errors; "
            f"{100 * res['detected']:.1f} % of the disks inside the frame detected, {100 * res['false']:.2f} % of the "
            f"detections false; {res['tracks']} tracks; fastest grain {res['max_grain_speed_px_per_frame']:.1f} px/frame.")
    print(line)
    return [line], res


def run_speed(work: Path, n_frames: int = 64, workers: int = 2):
    import xarray as xr

    from piv.grains.run import track_grains
    from synthetic_data.camera import Camera
    from synthetic_data.video import write_video_folder

    folder = work / f"speed1024_{n_frames}"         # 4 blocks of 16 frames: 2 for each of the 2 workers
    if not (folder / "granflow.json").exists():
        write_video_folder(folder, moving_pack(n_frames), camera=Camera(width_px=1024, height_px=1024, m_per_px=4e-4,
                                                                         origin_px=(512.0, 0.0), fps=2333.0),
                           bit_depth=8, fmt="png")
    d = [2 * 20.0 / 2.4 * 4e-4, 2 * 20.0 * 1.4 / 2.4 * 4e-4]
    lines, rows = ["| detection | edge-model fit | CPU per frame, one process (ms) | tracks | bound on 2 idle cores "
                   "(frames/s) | wall, 2 workers (frames/s) |", "|---|---|---|---|---|---|"], []
    for refresh, profile in ((None, True), (None, False), (16, True), (16, False)):
        kw = dict(diameters=d, refresh=refresh, profile=profile)
        track_grains(folder, work / "speed.nc", frames=4 if refresh is None else 12, **kw)    # compile, warm caches
        # CPU time of the whole command in one process (reading the PNGs, detection, linking, writing): on a
        # machine shared by many jobs wall time measures the queue, CPU time the work
        t = time.process_time()
        out = track_grains(folder, work / "speed.nc", workers=1, **kw)
        cpu = (time.process_time() - t) / n_frames
        wall = float("nan")
        if refresh is not None:
            load0 = loadavg()
            t = time.perf_counter()
            track_grains(folder, work / "speed.nc", workers=workers, **kw)
            wall = n_frames / (time.perf_counter() - t)
        n_tracks = int(xr.open_dataset(out).sizes["particle"])
        rows.append({"refresh": refresh, "profile": profile, "cpu_ms_per_frame": 1e3 * cpu, "tracks": n_tracks,
                     "fps_2_idle_cores_bound": 2.0 / cpu, "fps_wall_2_workers": wall,
                     "load": None if refresh is None else [load0, loadavg()]})
        lines.append(f"| {'every frame' if refresh is None else f'followed, blocks of {refresh}'} | "
                     f"{'yes' if profile else 'no'} | {1e3 * cpu:.0f} | {n_tracks} | {2.0 / cpu:.1f} | "
                     f"{'' if refresh is None else f'{wall:.1f} (load {load0[0]:.1f})'} |")
        print(lines[-1], flush=True)
    lines += ["", f"1024 x 1024 px, a dense pack of 20 px disks (~2600 in a frame) moving 0.5, 0.3 px per frame, "
              f"{n_frames} frames (PNG). The bound is 2 / (CPU per frame): both cores busy, detection split "
              "between them."]
    return lines, rows


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("parts", nargs="*", default=["detect", "crlb", "real", "link", "speed"])
    p.add_argument("--work", default=str(Path(__file__).resolve().parent / "_work_grains"))
    args = p.parse_args()
    work = Path(args.work)
    work.mkdir(parents=True, exist_ok=True)
    lines, data = ["# Grain tracking: detection, centre error, linking, speed", "",
                   "`python benchmarks/grains_detect.py` (see its docstring for the set-ups).", ""], {}
    for part in args.parts:
        fn = {"detect": run_detect, "crlb": run_crlb, "real": run_real, "link": lambda: run_link(work),
              "speed": lambda: run_speed(work)}[part]
        text, res = fn()
        lines += [f"## {part}", "", *text, ""]
        data[part] = res
    write_results("grains" if len(args.parts) == 5 else "grains_" + "_".join(args.parts), lines, data,
                  machine=machine_info())


if __name__ == "__main__":
    main()
