"""PIV on the real photoelastic photograph, moved by known shifts: valid share over the pack, error, triplet residual.

Run: ``python benchmarks/piv_real.py [--image PATH] [--quick]``.  The one real frame the project has
(``../shared/real/pegs_step09-0001.jpg`` beside the repository: 35 photoelastic disks, 80-120 px across, colour
JPEG, circular polariscope) is shifted by a known sub-pixel displacement per frame (an exact Fourier shift of
each colour channel: the real texture, fringes and JPEG history move rigidly), camera noise is added and every
frame is written as a JPEG again (quality 90) or as a PNG, then ``granflow piv``'s run (piv.run.run_piv) reads
the folder back: 4 frames, 3 pairs, the triplet residual on the one triplet.  Each case is run with the
shipped default and with the options the issue names (``--channel``, ``--mask auto``).

Fringes do not change here (one photograph): changing fringes are measured on the force-driven renders of
benchmarks/piv_photoelastic.py.  'pack' = the nodes whose centre lies inside the pack (not masked by
piv.masks.container_mask of the frame); valid = flag OK.  Writes ``benchmarks/results/piv_real.md`` / ``.json``.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
from _common import ROOT, machine_info, write_results

DEFAULT_IMAGE = ROOT.parent / "shared" / "real" / "pegs_step09-0001.jpg"
FPS, MPP = 1000.0, 1e-4  # Hz, m/px: any calibration; errors are reported in px


def fourier_shift(img, dcol, drow):
    """``img`` (H, W, C) moved by (dcol, drow) px, exactly for its band-limited periodic extension."""
    ny, nx = img.shape[:2]
    ky, kx = np.fft.fftfreq(ny)[:, None], np.fft.fftfreq(nx)[None, :]
    phase = np.exp(-2j * np.pi * (kx * dcol + ky * drow))
    return np.stack([np.real(np.fft.ifft2(np.fft.fft2(img[..., c]) * phase)) for c in range(img.shape[2])], -1)


def make_sequence(image, folder, *, shift, noise, fmt, seed, n=4):
    """``n`` frames of ``image`` moved by k * ``shift`` px, Gaussian noise of ``noise`` counts, as ``fmt``."""
    rng = np.random.default_rng(seed)
    folder.mkdir(parents=True)
    for k in range(n):
        f = fourier_shift(image, k * shift[0], k * shift[1]) + rng.normal(0.0, noise, image.shape)
        f = np.clip(np.rint(f), 0, 255).astype(np.uint8)
        name = folder / f"frame_{k:03d}.{fmt}"
        ok = cv2.imwrite(str(name), f, [cv2.IMWRITE_JPEG_QUALITY, 90] if fmt == "jpg" else [])
        assert ok, name
    (folder / "granflow.json").write_text(json.dumps({"fps": FPS, "m_per_px": MPP, "origin_px": [0.0, 0.0]}))


def measure(folder, out, *, shift, pack, **options):
    from compare.field import Flag
    from compare.netcdf import open_flowfield
    from piv.run import run_piv

    t0 = time.perf_counter()
    ds = open_flowfield(run_piv(folder, out, **options))
    seconds = time.perf_counter() - t0
    flag = ds["flag"].values
    cols = np.rint(ds["x"].values / MPP).astype(int)
    rows = np.rint(ds["z"].values / MPP).astype(int)
    in_pack = pack[np.clip(rows, 0, pack.shape[0] - 1)][:, np.clip(cols, 0, pack.shape[1] - 1)]
    f = flag[:, in_pack]
    scale = MPP * FPS
    err = np.hypot(ds["u_x"].values / scale - shift[0], ds["u_z"].values / scale - shift[1])[:, in_pack]
    ok = f == Flag.OK
    e = err[ok]
    return {
        "pack_nodes": int(in_pack.sum()),
        "valid_pct": 100.0 * ok.mean(),
        "replaced_pct": 100.0 * (f == Flag.REPLACED).mean(),
        "masked_pct": 100.0 * (f == Flag.MASKED).mean(),
        "outside_pct": 100.0 * (f == Flag.OUTSIDE).mean(),
        "rms_px": float(np.sqrt(np.mean(e ** 2))) if e.size else None,
        "median_px": float(np.median(e)) if e.size else None,
        "outliers_pct": float(100.0 * np.mean(e > 0.5)) if e.size else None,
        "triplet_rms_px": (float(ds.attrs["triplet_residual_rms"]) / scale if "triplet_residual_rms" in ds.attrs
                           else None),
        "seconds": seconds,
    }


def _preset(image):
    """PIVSettings.for_photoelastic of the disk diameter measured on the grey frame."""
    from piv.disk_scale import disk_diameter
    from piv.settings import PIVSettings

    return PIVSettings.for_photoelastic(disk_diameter(cv2.cvtColor(image.astype(np.uint8), cv2.COLOR_BGR2GRAY)))


def main(argv=None):
    from piv.masks import container_mask

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--image", type=Path, default=DEFAULT_IMAGE)
    p.add_argument("--quick", action="store_true", help="one shift, one noise level")
    p.add_argument("--configs", default="", help="only the configs whose name contains one of these (comma-separated)")
    p.add_argument("--stem", default="piv_real", help="results file stem")
    args = p.parse_args(argv)
    if not args.image.is_file():
        raise SystemExit(f"{args.image}: no such image; give --image PATH (a real photoelastic photograph).")
    image = cv2.imread(str(args.image)).astype(float)
    pack = ~container_mask([cv2.cvtColor(image.astype(np.uint8), cv2.COLOR_BGR2GRAY)])
    shifts = [(1.3, -0.7)] if args.quick else [(0.4, 0.25), (1.3, -0.7), (3.6, 2.2)]
    noises = [2.0] if args.quick else [1.0, 2.0, 5.0]
    configs = {
        "default (gray)": {},
        "green + mask auto": {"channel": "green", "mask": "auto"},
        "red + mask auto": {"channel": "red", "mask": "auto"},
        "gray, no high-pass": {"settings": {"highpass": 0.0}},
        # the photoelastic preset, sized by the disks measured on the grey frame (piv.disk_scale)
        "photoelastic preset (gray)": {"settings": _preset(image)},
    }
    if args.configs:
        keys = [k.strip() for k in args.configs.split(",")]
        configs = {n: c for n, c in configs.items() if any(k in n for k in keys)}
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for fmt in ("jpg", "png"):
            for shift in shifts:
                for noise in noises:
                    folder = Path(tmp) / f"{fmt}_{shift[0]}_{noise}"
                    make_sequence(image, folder, shift=shift, noise=noise, fmt=fmt, seed=7)
                    for name, opts in configs.items():
                        r = measure(folder, folder / f"{len(rows)}.nc", shift=shift, pack=pack, **opts)
                        rows.append({"format": fmt, "shift_px": shift, "noise_counts": noise, "config": name, **r})
                        print(rows[-1], flush=True)
    def f(v, d=3):
        return "-" if v is None else f"{v:.{d}f}"

    lines = ["# PIV on the real photoelastic photograph, known shifts", "",
             f"`python benchmarks/piv_real.py{' --quick' if args.quick else ''}"
             f"{' --configs ' + repr(args.configs) if args.configs else ''}`: {args.image.name} moved by known "
             "shifts (exact Fourier shift per channel), Gaussian noise (counts of 255), written as JPEG q90 or PNG and "
             "read back by piv.run.run_piv (4 frames, 3 pairs, one triplet); windows 64-32-16, 50 % overlap (the preset: "
             "its own, sized by the disks). "
             "Fringes do not change (one photograph). Statistics over the nodes inside the pack.", "",
             "| format | shift px | noise | config | valid % | replaced % | outside % | RMS px | median px | "
             "outliers % | triplet rms px | s |", "|" + "---|" * 12]
    for r in rows:
        lines.append(f"| {r['format']} | {r['shift_px'][0]}, {r['shift_px'][1]} | {r['noise_counts']:g} | {r['config']} | "
                     f"{r['valid_pct']:.1f} | {r['replaced_pct']:.1f} | {r['outside_pct']:.1f} | {f(r['rms_px'])} | "
                     f"{f(r['median_px'])} | {f(r['outliers_pct'], 1)} | {f(r['triplet_rms_px'])} | {r['seconds']:.1f} |")
    write_results(args.stem, lines, {"rows": rows, "image": args.image.name}, machine=machine_info())


if __name__ == "__main__":
    main()
