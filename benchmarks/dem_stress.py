"""Stress: time steps up to and past the stability limit, fast impacts, very stiff and very soft grains.

Scene: dem/scenes/test_small.toml on its settled packing (the same bed for every case).  Each case
runs the impact for 0.05 s and reports one of: ok (with the intruder depth and speed at the end; the
run checks every frame that kinetic + potential + elastic energy has not grown by more than 2 %),
refused (StabilityError, with the safe value it names), or a blow-up (BlowUpError naming time and
particle: overlap beyond 10 % of a diameter, a non-finite state, or energy growth).

    python benchmarks/dem_stress.py

Writes benchmarks/results/dem_stress.md and dem_stress.json.
"""

from __future__ import annotations

import os
import sys
import tempfile
from pathlib import Path

from _common import machine_info, write_results


def case(base, pk, tmp, label, *, contact=None, run=None, intruder=None, force_dt_fraction=None):
    from dem.engine import BlowUpError
    from dem.run import run_impact
    from dem.stability import StabilityError, stable_fraction
    from dem.trajectory import open_trajectory

    row = {"case": label}
    try:
        sc = base.replace(contact=contact or {}, run={"stop": "duration", "duration": 0.05, **(run or {})},
                          intruder=intruder or {})
        if force_dt_fraction is not None:  # past the refusal: bypass choose_dt to show what happens
            import dem.run as dr

            bound = stable_fraction(sc)
            orig = dr.choose_dt
            dr.choose_dt = lambda s, **k: force_dt_fraction * orig(s, fraction=0.02) / 0.02
            row["note"] = f"dt_fraction {force_dt_fraction} forced (bound {bound:.3f})"
        try:
            out = run_impact(sc, tmp / f"{label}.nc", packing=pk)
        finally:
            if force_dt_fraction is not None:
                dr.choose_dt = orig
        ds = open_trajectory(out, load=True)
        row.update(status="ok", depth_m=float(ds.attrs["penetration_depth_m"]),
                   v_end=float(ds["intruder_v_z"].values[-1]))
    except StabilityError as exc:
        row.update(status="refused", message=str(exc).split(": ", 1)[-1][:160])
    except BlowUpError as exc:
        row.update(status="blow-up error", message=str(exc).split(": ", 1)[-1][:160])
    return row


def main():
    from dem.prepare import prepare
    from dem.scene import load_scene

    base = load_scene("test_small")
    pk = prepare(base)
    tmp = Path(tempfile.mkdtemp(prefix="stress_"))
    rows = []
    for frac in (0.02, 0.05, 0.1, 0.2, 0.3, 0.35, 0.5):
        rows.append(case(base, pk, tmp, f"dt_fraction {frac}", run={"dt_fraction": frac}))
    for frac in (0.4, 0.6):
        rows.append(case(base, pk, tmp, f"dt_fraction {frac} (forced past the refusal)", force_dt_fraction=frac))
    for v0 in (1.0, 3.0, 6.0, 10.0):  # v_f = 30 m/s in this scene
        rows.append(case(base, pk, tmp, f"v0 {v0} m/s (v_f 30 m/s)", intruder={"v0": v0}))
    rows.append(case(base, pk, tmp, "v0 10 m/s, v_f 300 m/s", intruder={"v0": 10.0}, contact={"v_f": 300.0}))
    for vf in (3.0, 10.0, 1000.0):
        rows.append(case(base, pk, tmp, f"v_f {vf} m/s (v0 1 m/s)", contact={"v_f": vf}))
    data = {"rows": rows, "load": os.getloadavg()[0]}
    md = ["# DEM stress cases (scene test_small, 0.05 s of impact)", "",
          f"Load average {os.getloadavg()[0]:.2f}. Command: `python benchmarks/dem_stress.py`.", "",
          "| case | status | depth at 0.05 s (m) | v_z at 0.05 s (m/s) | message |", "|---|---|---|---|---|"]
    for r in rows:
        md.append(f"| {r['case']} | {r['status']} | {r.get('depth_m', float('nan')):.4g} | "
                  f"{r.get('v_end', float('nan')):.3g} | {r.get('message', r.get('note', ''))} |")
    print(write_results("dem_stress", md, data, indent=2, machine=machine_info()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
