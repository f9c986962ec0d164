"""PIV accuracy on ground truth: 1024 x 1024 pairs, particles and photoelastic disks.

Run: ``python benchmarks/piv_accuracy.py [--size 1024] [--seeds 1]``. Cases: uniform sub-pixel
shift, simple shear 0.02 px/px, potential flow around a cylinder (radius 80 px, 8 px at its
surface, masked). Error = measured - flow at the window centre (px), over vectors flagged ok or
replaced. Writes ``benchmarks/results/piv_accuracy.md`` and ``piv_accuracy.json``.

The helpers here (cases, nodes, error statistics) are shared by the other piv_* benchmarks.
"""

from __future__ import annotations

import argparse
import os
import warnings

import numpy as np
from _common import load_text, machine_info, pin_to_core, time_calls, write_results

CASES = ("uniform", "shear", "cylinder")
KINDS = ("particles", "disks")


def make_flow(case, shape):
    from synthetic_data.flows import CylinderFlow, SimpleShear, Uniform

    nr, nc = shape
    centre = ((nc - 1) / 2.0, (nr - 1) / 2.0)
    if case == "uniform":
        return Uniform(dcol=2.37, drow=-1.62)
    if case == "shear":
        return SimpleShear(rate=0.02, center_row=centre[1])
    if case == "cylinder":
        return CylinderFlow(radius=80.0 * nr / 1024, speed=8.0, center=centre)
    if case.startswith("uniform:"):
        d = float(case.split(":")[1])
        return Uniform(dcol=d, drow=0.6 * d)
    raise ValueError(case)


NOISE = 0.01  # sensor noise (fraction of full scale): read noise, and shot noise at full scale
BIT_DEPTH = 8  # the frames are integer counts of this depth, written to image files and read back


def sensor_style(noise, **kw):
    """DiskStyle of a sensor whose read noise is ``noise`` of full scale and whose full well
    (1 / noise^2 e-) gives shot noise of ``noise`` at full scale: sd ``noise sqrt(1 + s)`` at
    signal ``s`` (fraction of full scale)."""
    from synthetic_data.render import DiskStyle

    full_well = 1.0 / noise ** 2
    return DiskStyle(full_well=full_well, read_noise=noise * full_well, **kw)


def through_files(a, b, bit_depth):
    """Write two integer frames as the camera would (8 bit: PNG; 12/16 bit: 16-bit TIFF) and read
    them back with the pipeline's reader (piv.frames.open_frames), in the files' own dtype."""
    import tempfile
    from pathlib import Path

    import cv2

    from piv.frames import open_frames

    ext = "png" if bit_depth == 8 else "tif"
    with tempfile.TemporaryDirectory() as folder:
        for k, img in enumerate((a, b)):
            if not cv2.imwrite(str(Path(folder) / f"frame_{k:05d}.{ext}"), img):
                raise OSError(f"could not write a {bit_depth}-bit .{ext} frame to {folder}")
        src = open_frames(folder)
        return src[0], src[1]


def make_pair(kind, flow, shape, seed, *, noise=NOISE, bit_depth=BIT_DEPTH, **kw):
    """(a, b, mask) for one case; the mask covers the cylinder in both frames (+1 px).

    Realistic frames by default: photon and read noise (``noise``, fraction of full scale, see
    :func:`sensor_style`), quantised to ``bit_depth`` counts, written to image files and read back
    as the pipeline reads them (uint8 / uint16 arrays). ``bit_depth=None`` keeps float32 frames
    (fraction of full scale), ``noise=0`` drops the noise: neither is for accuracy figures."""
    from synthetic_data.pairs import disk_image_pair, particle_image_pair
    from synthetic_data.render import DiskStyle, to_bit_depth

    if kind == "particles":
        a, b = particle_image_pair(flow, shape, seed=seed, **kw)  # noise-free floats, then the sensor
        if noise or bit_depth is not None:
            style = sensor_style(noise) if noise else DiskStyle()
            seeds = np.random.default_rng([seed, 7]).integers(0, 2 ** 31, 2)
            a, b = (to_bit_depth(np.clip(x, 0.0, 1.0), bit_depth=bit_depth, seed=int(s), noise=bool(noise),
                                 style=style) for x, s in zip((a, b), seeds))
    else:
        style = sensor_style(noise, texture_seed=int(seed)) if noise else None
        a, b = disk_image_pair(flow, shape, seed=seed, noise=bool(noise), bit_depth=bit_depth, style=style, **kw)
    if bit_depth is not None:
        a, b = through_files(a, b, bit_depth)
    if bit_depth is None:
        a, b = np.asarray(a, np.float32), np.asarray(b, np.float32)
    return a, b, cylinder_mask(flow, shape)


def cylinder_mask(flow, shape):
    """The cylinder in both frames (+1 px) of a CylinderFlow, None for the other flows."""
    from synthetic_data.flows import CylinderFlow

    if not isinstance(flow, CylinderFlow):
        return None
    r, c = np.indices(shape)
    (c0, r0), (c1, r1) = flow.cylinder_positions()
    return (np.hypot(c - c0, r - r0) < flow.radius + 1) | (np.hypot(c - c1, r - r1) < flow.radius + 1)


def nodes(shape, window=16, step=8):
    """Window centres of OpenPIV's final pass (window 16, step 8): 7.5 + 8k px (pixel-centre convention)."""
    nr, nc = shape
    r = (window - 1) / 2.0 + step * np.arange((nr - window) // step + 1)
    c = (window - 1) / 2.0 + step * np.arange((nc - window) // step + 1)
    rows, cols = np.meshgrid(r, c, indexing="ij")
    return cols, rows


def error_stats(dcol, drow, flow, cols, rows, use=None, mask_clear=None):
    """RMS |error|, bias per component, outlier fraction (|error| > 0.5 px), over ``use`` nodes."""
    tc, tr = flow.displacement(cols, rows)
    ec, er = dcol - tc, drow - tr
    sel = np.isfinite(ec) & np.isfinite(er) & np.isfinite(tc)
    if use is not None:
        sel &= use
    if mask_clear is not None:
        sel &= mask_clear
    e = np.hypot(ec[sel], er[sel])
    return {
        "n": int(sel.sum()),
        "rms_px": float(np.sqrt(np.mean(e ** 2))) if e.size else float("nan"),
        "bias_col_px": float(np.mean(ec[sel])) if e.size else float("nan"),
        "bias_row_px": float(np.mean(er[sel])) if e.size else float("nan"),
        "outliers_pct": float(100.0 * np.mean(e > 0.5)) if e.size else float("nan"),
        "max_px": float(e.max()) if e.size else float("nan"),
    }


def disk_window_truth(flow, shape, seed, cols, rows, window=16, truth=None):
    """What a window on disk images can measure: the mean rigid displacement of the disk pixels
    inside its window (DiskTruth, gaps excluded), per node (px; NaN where no disk). Near the
    intruder the disks, 20 px across, move rigidly with the flow at their own centres, so the
    continuum flow at the window centre is not what the window holds. ``truth``: the DiskTruth
    of the images (e.g. a photoelastic_pair's); None renders disk_image_pair's for ``seed``."""
    if truth is None:
        from synthetic_data.pairs import disk_image_pair

        _, _, truth = disk_image_pair(flow, shape, seed=seed, return_truth=True)
    k = np.arange(window) - (window - 1) / 2.0
    tc = np.full(cols.shape, np.nan)
    tr = np.full(cols.shape, np.nan)
    for i in range(cols.shape[0]):  # one lattice row at a time: bounded memory
        R = rows[i][:, None, None] + k[None, :, None] + 0 * k[None, None, :]
        C = cols[i][:, None, None] + 0 * k[None, :, None] + k[None, None, :]
        dc, dr = truth.displacement(C, R)
        with np.errstate(invalid="ignore"), warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # windows over gaps only: NaN
            tc[i] = np.nanmean(dc.reshape(cols.shape[1], -1), axis=1)
            tr[i] = np.nanmean(dr.reshape(cols.shape[1], -1), axis=1)
    return tc, tr


class FixedTruth:
    """A 'flow' whose displacement is a precomputed per-node field (for error_stats)."""

    def __init__(self, tc, tr):
        self.tc, self.tr = tc, tr

    def displacement(self, cols, rows):
        return self.tc, self.tr


def clear_of_mask(flow, cols, rows, window=16):
    """Nodes whose final window does not touch the cylinder (for the 'clear' statistics)."""
    from synthetic_data.flows import CylinderFlow

    if not isinstance(flow, CylinderFlow):
        return np.ones(cols.shape, bool)
    d = np.hypot(cols - flow.center[0], rows - flow.center[1])
    return d > flow.radius + 0.5 * flow.speed + window / np.sqrt(2)


def run_granflow(a, b, cols, rows, settings, mask, repeats=3):
    from piv.pair import correlate_pair

    t = time_calls(lambda: correlate_pair(a, b, cols=cols, rows=rows, settings=settings, mask=mask), repeats)
    if not t.wall.size:  # repeats=0: the result only
        return t.result, float("nan"), float("nan")
    return t.result, t.fastest, t.cpu_fastest  # fastest call: other tenants only add time


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=1024, help="image side (px)")
    ap.add_argument("--seeds", type=int, default=1, help="image pairs per case")
    ap.add_argument("--repeats", type=int, default=3, help="timed repeats per pair")
    args = ap.parse_args(argv)
    pin_to_core()
    from compare.field import Flag
    from piv.settings import PIVSettings

    shape = (args.size, args.size)
    cols, rows = nodes(shape)
    configs = {"default": PIVSettings(), "first pass 0 % overlap": PIVSettings(first_overlap=0.0),
               "no peak-height tests": PIVSettings(min_peak_height=0.0, peak_height_drop=0.0)}
    out = {"shape": shape, "load_before": os.getloadavg(), "rows": []}
    for kind in KINDS:
        for case in CASES:
            flow = make_flow(case, shape)
            for seed in range(args.seeds):
                a, b, mask = make_pair(kind, flow, shape, seed=100 + seed)
                dtruth = None
                for name, s in configs.items():
                    res, t, tc = run_granflow(a, b, cols, rows, s, mask, repeats=args.repeats)
                    use = (res.flag == Flag.OK) | (res.flag == Flag.REPLACED)
                    row = {"kind": kind, "case": case, "seed": seed, "config": name, "seconds": t, "cpu_seconds": tc,
                           "n_correlated": res.n_correlated,
                           "n_ok": int((res.flag == Flag.OK).sum()), "n_replaced": int((res.flag == Flag.REPLACED).sum()),
                           "n_masked": int((res.flag == Flag.MASKED).sum()), "n_nodes": int(res.flag.size),
                           "all": error_stats(res.dcol, res.drow, flow, cols, rows, use),
                           "clear": error_stats(res.dcol, res.drow, flow, cols, rows, use,
                                                clear_of_mask(flow, cols, rows))}
                    row["n_dropped"] = int((res.flag == Flag.OUTSIDE).sum())
                    if kind == "disks":
                        if dtruth is None:
                            dtruth = FixedTruth(*disk_window_truth(flow, shape, 100 + seed, cols, rows))
                        row["disk_truth"] = error_stats(res.dcol, res.drow, dtruth, cols, rows, use)
                    out["rows"].append(row)
                    print(f"{kind:9s} {case:8s} {name:15s} rms {row['all']['rms_px']:.4f} px  "
                          f"out {row['all']['outliers_pct']:.2f} %  {t * 1e3:.0f} ms", flush=True)
    out["load_after"] = os.getloadavg()
    lines = [
        "# PIV accuracy on ground truth",
        "",
        f"`python benchmarks/piv_accuracy.py --size {args.size} --seeds {args.seeds}`; images {shape[0]}x{shape[1]} px, "
        "final windows 16 px every 8 px (64->32->16, 50 % overlap), one core.",
        f"Load average before/after: {load_text(out['load_before'])} / {load_text(out['load_after'])}.",
        "Error = measured - flow at the window centre; statistics over vectors flagged ok or replaced. "
        "'clear' = cylinder case without the windows that touch the intruder (centre farther than "
        "R + 4 px + 11.3 px from its axis). 'disk truth' (disks only) = error against the mean rigid displacement "
        "of the disk pixels inside each window (synthetic_data DiskTruth), what a window on 20 px disks can "
        "measure. 'dropped' = vectors flagged OUTSIDE by validation (weak-peak clusters, no texture); "
        f"there are {cols.size} nodes.",
        "",
        "| images | case | settings | RMS px | bias col px | bias row px | outliers % | RMS clear px | outliers clear % "
        "| RMS disk truth px | outliers disk truth % | replaced | dropped | masked | windows correlated | ms/pair (CPU ms) |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in out["rows"]:
        A, C = r["all"], r["clear"]
        lines.append(f"| {r['kind']} | {r['case']} | {r['config']} | {A['rms_px']:.4f} | {A['bias_col_px']:+.4f} | "
                     f"{A['bias_row_px']:+.4f} | {A['outliers_pct']:.2f} | {C['rms_px']:.4f} | {C['outliers_pct']:.2f} | "
                     + (f"{r['disk_truth']['rms_px']:.4f} | {r['disk_truth']['outliers_pct']:.2f} | " if "disk_truth" in r
                        else "| | ")
                     + f"{r['n_replaced']} | {r.get('n_dropped', 0)} | {r['n_masked']} | {r['n_correlated']} | {r['seconds'] * 1e3:.0f} "
                     f"({r['cpu_seconds'] * 1e3:.0f}) |")
    write_results("piv_accuracy", lines, out, machine=machine_info())
    return out


if __name__ == "__main__":
    main()
