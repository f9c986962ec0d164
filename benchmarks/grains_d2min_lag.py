"""The lag of D²_min: how much tracking noise changes it, lag by lag, on a DEM impact.

The shipped ``test_small`` scene (1 m/s impact; run once into benchmarks/_work/grains, shared with
benchmarks/grains_force_proxy.py), frames 2-40 (during the penetration): the median D²_min (Falk & Langer,
per neighbour, 2.5 mean diameters, :func:`dem.grain_fields.d2min_frames`) of the true positions and of the
positions with a tracking error of 0.05 px at 0.4 mm/px (the tracker's acceptance figure) per coordinate and
frame, against the noise floor 8 sigma^2 (both frames, both ends of each neighbour vector).

    nice -n 10 python benchmarks/grains_d2min_lag.py        # under a minute (the DEM run: about one more)
"""

from __future__ import annotations

import _common
import numpy as np

from dem.grain_fields import D2MIN_CUTOFF_D, d2min_frames
from dem.run import run_impact
from dem.scene import load_scene
from dem.trajectory import open_trajectory

LAGS = (1, 2, 4, 8, 16)
SIGMA = 0.05 * 4e-4  # m


def main():
    work = _common.WORK / "grains"
    work.mkdir(parents=True, exist_ok=True)
    path = work / "test_small.nc"
    if not path.exists():
        run_impact(load_scene("test_small"), path, cache_dir=work / "cache")
    t = open_trajectory(path, load=True).isel(time=slice(0, 60))
    g = t["kind"].values == 0
    x, z = t["x"].values[:, g].astype(float), t["z"].values[:, g].astype(float)
    rc = D2MIN_CUTOFF_D * 2 * float(np.mean(t["radius"].values[g]))
    rng = np.random.default_rng(0)
    xn, zn = x + SIGMA * rng.standard_normal(x.shape), z + SIGMA * rng.standard_normal(z.shape)
    rows = []
    for lag in LAGS:
        a = np.nanmedian(d2min_frames(x, z, cutoff=rc, lag=lag)[2:41])
        b = np.nanmedian(d2min_frames(xn, zn, cutoff=rc, lag=lag)[2:41])
        rows.append({"lag_frames": lag, "lag_s": lag / float(t.attrs["output_fps"]), "median_clean_m2": float(a),
                     "median_noisy_m2": float(b), "floor_m2": 8 * SIGMA**2, "change": float(abs(b - a) / a)})
    lines = ["# D²_min against its lag, with and without tracking noise", "",
             "`nice -n 10 python benchmarks/grains_d2min_lag.py`: test_small (1 m/s), frames 2-40, neighbours within "
             f"{D2MIN_CUTOFF_D} mean diameters; noise 0.05 px x 0.4 mm/px per coordinate and frame.", "",
             "| lag (frames) | lag (ms) | median D²_min (m²) | with noise (m²) | clean / floor 8σ² | change by noise |",
             "|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['lag_frames']} | {1e3 * r['lag_s']:.2f} | {r['median_clean_m2']:.3g} | "
                     f"{r['median_noisy_m2']:.3g} | {r['median_clean_m2'] / r['floor_m2']:.3g} | "
                     f"{100 * r['change']:.0f} % |")
    print(_common.write_results("grains_d2min_lag", lines, {"rows": rows}, machine=_common.machine_info()))


if __name__ == "__main__":
    main()
