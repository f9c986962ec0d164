"""Fingerprint of what the platform computes on fixed cases, to prove a refactor changes nothing.

Runs, through the ``granflow`` command only (the one interface a refactor must not move):

- the demo (DEM of the demo scene -> rendered video -> PIV with tracking -> coarse-graining -> report);
- ``dem run`` of the four small test scenes (linear, Hertz, frictionless, ogive);
- PIV of a rendered kinematic scene (``demo-scene``, 8-bit) with two window settings;
- coarse-graining and compare of a small DEM run.

``--record FILE`` stores every data variable of every output (netCDF and JSON) in an ``.npz``;
``--check FILE`` runs the same cases again and prints, per output and variable, whether it is
bit-identical, and if not its largest absolute difference. Attributes are not compared (provenance
such as the version and the config hash may legitimately change); the config hash is printed.

    python benchmarks/behaviour_fingerprint.py --record /tmp/before.npz
    ... refactor ...
    python benchmarks/behaviour_fingerprint.py --check /tmp/before.npz
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import xarray as xr

CASES = [
    ("demo", ["demo", "-o", "{w}/demo", "--workers", "1"]),
    ("dem_linear", ["dem", "run", "test_small", "-o", "{w}/linear.nc"]),
    ("dem_hertz", ["dem", "run", "test_small_hertz", "-o", "{w}/hertz.nc"]),
    ("dem_frictionless", ["dem", "run", "test_small_frictionless", "-o", "{w}/frictionless.nc"]),
    ("dem_ogive", ["dem", "run", "test_small_ogive", "-o", "{w}/ogive.nc"]),
    ("render", ["render", "demo-scene", "-o", "{w}/scene", "--frames", "5", "--bit-depth", "8"]),
    ("piv_default", ["piv", "{w}/scene", "-o", "{w}/piv_default.nc", "--intruder-radius", "0.0635"]),
    ("piv_two_pass", ["piv", "{w}/scene", "-o", "{w}/piv_two_pass.nc", "--windows", "48,24",
                      "--overlap", "0.75", "--intruder-radius", "0.0635"]),
    ("coarse_grain", ["coarse-grain", "{w}/linear.nc", "-o", "{w}/cg.nc"]),
    ("compare", ["compare", "{w}/cg.nc", "-o", "{w}/report_small"]),
]

OUTPUTS = ["demo/dem_trajectory.nc", "demo/piv.nc", "demo/dem.nc", "demo/report/fits.nc",
           "demo/report/summary.json", "linear.nc", "hertz.nc", "frictionless.nc", "ogive.nc",
           "piv_default.nc", "piv_two_pass.nc", "cg.nc", "report_small/fits.nc", "report_small/summary.json"]


def _arrays(path: Path) -> dict[str, np.ndarray]:
    if path.suffix == ".json":
        flat = {}

        def walk(prefix, obj):
            if isinstance(obj, dict):
                for k, v in obj.items():
                    walk(f"{prefix}.{k}", v)
            else:
                flat[prefix] = np.asarray(np.nan if obj is None else obj, dtype=float)

        walk("", json.loads(path.read_text()))
        return flat
    with xr.open_dataset(path, decode_times=False) as ds:
        out = {name: np.asarray(ds[name].values) for name in list(ds.data_vars) + list(ds.coords)}
        out["@config_hash"] = np.asarray(str(ds.attrs.get("config_hash", "")))
    return out


def run_cases(work: Path) -> tuple[dict[str, float], dict[str, str]]:
    """Seconds per case, and the error (last line of stderr) of each case that failed: a case that
    now fails is a change of behaviour to report, not a reason to stop comparing the others."""
    seconds, errors = {}, {}
    env = dict(os.environ, GRANFLOW_CACHE=str(work / "cache"))
    for name, argv in CASES:
        t0 = time.perf_counter()
        cmd = ["granflow", *[a.format(w=work) for a in argv], "--quiet"]
        done = subprocess.run(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        seconds[name] = time.perf_counter() - t0
        if done.returncode:
            errors[name] = (done.stderr.strip().splitlines() or [f"exit {done.returncode}"])[-1]
        print(f"{name}: {seconds[name]:.1f} s" + (f"  FAILED: {errors[name]}" if name in errors else ""), flush=True)
    return seconds, errors


def fingerprint(work: Path) -> dict[str, np.ndarray]:
    flat = {}
    for rel in OUTPUTS:
        if (work / rel).exists():                   # a failed case left none: "only before" in the check
            for var, arr in _arrays(work / rel).items():
                flat[f"{rel}::{var}"] = arr
    return flat


def check(before: dict, after: dict) -> int:
    changed = 0
    for key in sorted(set(before) | set(after)):
        if key not in after or key not in before:
            print(f"{key}: only {'before' if key in before else 'after'}")
            changed += 1
            continue
        a, b = before[key], after[key]
        if a.shape != b.shape or a.dtype.kind != b.dtype.kind:
            print(f"{key}: shape/dtype {a.shape} {a.dtype} -> {b.shape} {b.dtype}")
            changed += 1
        elif a.dtype.kind in "fc":
            if not np.array_equal(a, b, equal_nan=True):
                d = np.nanmax(np.abs(a.astype(float) - b.astype(float))) if a.size else 0.0
                print(f"{key}: max |diff| {d:.3g} (max |value| {np.nanmax(np.abs(a)) if a.size else 0:.3g})")
                changed += 1
        elif not np.array_equal(a, b):
            print(f"{key}: differs" + (f" ({a} -> {b})" if a.ndim == 0 else ""))
            changed += 1
    print(f"{len(set(before) | set(after))} variables, {changed} changed")
    return changed


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    g = ap.add_mutually_exclusive_group(required=True)
    g.add_argument("--record", metavar="FILE.npz")
    g.add_argument("--check", metavar="FILE.npz")
    ap.add_argument("--keep", metavar="DIR", help="work in DIR and keep it (default: a temporary folder)")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(args.keep or tmp)
        work.mkdir(parents=True, exist_ok=True)
        seconds, errors = run_cases(work)
        flat = fingerprint(work)
    flat["@seconds"] = np.asarray(json.dumps(seconds))
    for name, message in errors.items():
        flat[f"@error:{name}"] = np.asarray(message)
    if args.record:
        np.savez_compressed(args.record, **flat)
        print(f"recorded {len(flat)} variables in {args.record}")
        return 0
    before = dict(np.load(args.check))
    for key in sorted(k for k in set(before) | set(flat) if k.startswith("@error:")):
        was, now = before.pop(key, None), flat.pop(key, None)
        print(f"{key[7:]}: {'failed' if was is not None else 'ran'} before, {'fails' if now is not None else 'runs'} now"
              + (f": {now}" if now is not None and now != was else ""))
    print("seconds before:", before.pop("@seconds"), "\nseconds now:", flat.pop("@seconds"))
    return 1 if check(before, flat) else 0


if __name__ == "__main__":
    sys.exit(main())
