"""The stiff end of a preparation: prep-6's dynamic stiffening against the quasi-static one (damped or FIRE), on one soft bed.

The soft stages (settle, vibrate, settle again at ``[preparation] k_n``) run once per bed and seed and
are kept as an engine state; every variant of the stiff end starts from that same state, so the
comparison is of the stiff end alone.  Each row: CPU and wall time of the stiff end, steps, the packing
fraction (dem.prepare's window), the settled depth, the largest overlap (of the pair's smaller
diameter), the RMS speed (rattlers aside) and RMS net force at its end, and the same after
``--release`` s of free dynamics at the run's stiffness without drag (at rest stays at rest):

    python benchmarks/dem_prepare_stiff.py --width 0.10 --variant dynamic --variant damped --variant fire
    python benchmarks/dem_prepare_stiff.py --width 0.10 --variant damped:stages=1 --variant damped:drag=0.5
    python benchmarks/dem_prepare_stiff.py --scene demo --k-prep 2e4 --seed 2 --variant dynamic --variant damped --impact 200
    python benchmarks/dem_prepare_stiff.py --table

Rows are kept in benchmarks/_work/prepare_stiff/*.json; --table writes benchmarks/results/dem_prepare_stiff.md.
Soft states are kept in $GRANFLOW_CACHE/soft (default benchmarks/_work/prepare_stiff/soft).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import _common
import numpy as np
from _common import machine_info, write_results

WORK = _common.WORK / "prepare_stiff"


def scene_of(name, width, seed, k_prep=None):
    from dem.scene import load_scene

    sc = load_scene(name)
    over = {"seed": seed} if k_prep is None else {"seed": seed, "k_n": k_prep}
    if width is None:
        return sc.replace(preparation=over)
    return sc.replace(bed={"width": width}, intruder={"radius": 0.2 * width}, preparation=over)


def soft_state(sc, folder: Path):
    """The engine after the soft stages of ``sc`` (from ``folder`` when made before) and their clock."""
    import dem.prepare as prep
    from dem.build import engine_for

    path = folder / f"soft-{prep.packing_hash(sc)}.npz"
    if path.exists():
        z = np.load(path, allow_pickle=True)
        st = {k: z[k] for k in z.files if k not in ("clock", "t_settle")}
        eng = engine_for(sc, st["pos"], st["vel"], st["rad"], st["kind"], k_n=prep.prep_stiffness(sc),
                         drag=sc.preparation.drag, energy=False)
        eng.load_state(st)
        return eng, list(z["clock"]), tuple(z["t_settle"])
    clock = prep._StageClock()
    eng, t1, t2 = prep.soft_bed(sc, clock)
    folder.mkdir(parents=True, exist_ok=True)
    np.savez(path, **eng.state_dict(), clock=np.array(clock.stages, dtype=object), t_settle=np.array([t1, t2]))
    return eng, clock.stages, (t1, t2)


def resoftened_state(sc, path: Path):
    """A soft state made from a packing prepared before (``path``, at the run's stiffness): its grains at
    rest under the preparation's stiffness, relaxed there by the damped quasi-static stage.  Without the
    soft stages (35-45 % of a full-size preparation), the stiff end on the full bed; its fraction is to be
    compared with the packing's own."""
    import dem.prepare as prep
    from dem.build import engine_for
    from dem.prepare import Packing
    from dem.relax import damped_relax
    from dem.stability import choose_dt

    pk = Packing.load(path)
    k_prep = prep.prep_stiffness(sc)
    box = pk.pos - [0.0, pk.attrs["bed_depth"]]  # the preparation's coordinates: the floor's face at z = 0
    eng = engine_for(sc, box, np.zeros_like(pk.vel), pk.radius, pk.kind, k_n=k_prep, drag=0.0, energy=False)
    dt = eng.dt
    eng.dt = eng.prm[0] = choose_dt(sc, fraction=prep.QS_DT_FRACTION, k_scale=k_prep / sc.k_n)
    c0 = time.process_time()
    res = damped_relax(eng, drag=prep.QS_DRAG * prep.slowest_frequency(sc, k_prep), force_tol=0.05,
                       speed_tol=sc.preparation.settle_speed, max_steps=prep.QS_MAX_STEPS, share=prep.RATTLER_SHARE)
    eng.dt = eng.prm[0] = dt
    print("resoftened:", res, "CPU", time.process_time() - c0, flush=True)
    return eng, pk


def max_overlap(pos, rad, kind):
    """Largest overlap (of the pair's smaller diameter) of a grain with a grain or a wall particle."""
    from scipy.spatial import cKDTree

    pairs = cKDTree(pos).query_pairs(2 * rad.max(), output_type="ndarray")
    pairs = pairs[(kind[pairs[:, 0]] == 0) | (kind[pairs[:, 1]] == 0)]  # (wall particles overlap each other)
    i, j = pairs[:, 0], pairs[:, 1]
    x = rad[i] + rad[j] - np.hypot(*(pos[i] - pos[j]).T)
    return float(np.max(x / (2 * np.minimum(rad[i], rad[j]))))


def run_variant(sc, eng, spec, release):
    import dem.prepare as prep
    from dem.relax import residual
    from dem.stepper import P_DRAG

    name, _, opts = spec.partition(":")
    saved = {}
    for kv in filter(None, opts.split(",")):
        k, v = kv.split("=")
        key = {"stages": "QS_STAGES", "dt_max": "FIRE_DT_MAX", "drag": "QS_DRAG", "dt": "QS_DT_FRACTION",
               "factor": "STIFFEN_FACTOR"}[k]
        saved[key] = getattr(prep, key)
        setattr(prep, key, type(saved[key])(float(v)))
    try:
        clock = prep._StageClock()
        clock._t = eng.time
        w0, c0 = time.perf_counter(), time.process_time()
        if name == "dynamic":
            eng = prep.stiffen_dynamic(eng, sc, clock)
        else:
            eng = prep.stiffen_quasistatic(eng, sc, clock, how="fire" if name == "fire" else "damped")
        wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    finally:
        for k, v in saved.items():
            setattr(prep, k, v)
    pk = prep.finish(eng, sc, clock, t_settle=0.0, t_settle2=0.0)
    force, speed = residual(eng, share=prep.RATTLER_SHARE)
    row = {"variant": spec, "n_grains": pk.n_grains, "width_m": sc.bed.width, "seed": sc.preparation.seed,
           "cpu_s": cpu, "wall_s": wall, "steps": int(pk.attrs.get("prep_stiffen_steps", 0)),
           "sim_s": float(sum(s[3] for s in clock.stages)),
           "packing_fraction": pk.attrs["packing_fraction"], "bed_depth_m": pk.attrs["bed_depth"],
           "max_overlap": max_overlap(pk.pos, pk.radius, pk.kind), "rms_speed": speed, "rms_force": force,
           "load": os.getloadavg()[0], "threads": eng.threads}
    if release > 0:  # free dynamics at the run's stiffness, no drag: a bed at rest stays at rest
        eng.prm[P_DRAG] = 0.0
        eng.step(int(round(release / eng.dt)))
        f2, s2 = residual(eng, share=prep.RATTLER_SHARE)
        g = eng.kind == 0
        row.update(release_s=release, release_rms_speed=s2, release_rms_force=f2,
                   release_max_speed=float(np.sqrt(np.max(np.sum(eng.vel[g] ** 2, axis=1)))))
    return row, pk


def impact(sc, pk, ms):
    """Strike ``pk`` with the scene's intruder for ``ms`` ms on one thread: depth (m) and speed (m/s) every
    output frame, and the CPU time (s)."""
    import math

    from dem.build import engine_for
    from dem.run import frame_steps, place_intruder

    dt, nper = frame_steps(sc)
    eng = engine_for(sc, pk.pos, pk.vel, pk.radius, pk.kind, intruder=place_intruder(sc, pk.pos, pk.radius, pk.kind),
                     omega=pk.omega, threads=1)
    eng.dt = eng.prm[0] = dt
    c0 = time.process_time()
    depth, speed = [], []
    for _ in range(int(round(ms * 1e-3 * sc.run.output_fps))):
        eng.step(nper)
        depth.append(float(eng.q[1] + sc.intruder.radius))
        speed.append(float(math.hypot(eng.u[0], eng.u[1])))
    return {"impact_ms": ms, "impact_depth_m": depth, "impact_speed_m_s": speed,
            "impact_cpu_s": time.process_time() - c0}


def _sd(a) -> str:
    """" ± s.d." of an array of more than one value, else ""."""
    return f" ± {a.std(ddof=1):.4g}" if a.size > 1 else ""


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default="paper_R635_linear")
    ap.add_argument("--width", type=float, default=None, help="bed width (m; the scene's depth); default the scene's bed")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--k-prep", type=float, default=None, help="[preparation] k_n (default the scene's)")
    ap.add_argument("--variant", action="append", default=[], help="dynamic | damped[:stages=N,drag=F,dt=F] | fire[:stages=N,dt_max=F]")
    ap.add_argument("--release", type=float, default=0.005, help="s of free dynamics after the stiff end")
    ap.add_argument("--save", action="store_true", help="keep each variant's packing beside its row")
    ap.add_argument("--impact", type=float, default=0.0, help="ms of the scene's impact on each variant's packing")
    ap.add_argument("--from-packing", type=Path, default=None,
                    help="the soft state from this packing of the scene (at its run's stiffness), re-softened")
    ap.add_argument("--table", action="store_true")
    a = ap.parse_args(argv)
    import logging

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    WORK.mkdir(parents=True, exist_ok=True)
    cache = Path(os.environ["GRANFLOW_CACHE"]) / "soft" if os.environ.get("GRANFLOW_CACHE") else WORK / "soft"
    for spec in a.variant:
        sc = scene_of(a.scene, a.width, a.seed, a.k_prep)
        if a.from_packing:
            eng, old = resoftened_state(sc, a.from_packing)
            stages = []
        else:
            eng, stages, _ = soft_state(sc, cache)
        row, pk = run_variant(sc, eng, spec, a.release)
        if a.from_packing:
            row.update(from_packing=str(a.from_packing), from_packing_fraction=float(old.attrs["packing_fraction"]),
                       from_bed_depth_m=float(old.attrs["bed_depth"]),
                       from_max_overlap=max_overlap(old.pos, old.radius, old.kind))
        if a.impact > 0:
            row.update(impact(sc, pk, a.impact))
        row.update(scene=a.scene, soft_cpu_s=float(sum(s[2] for s in stages)), soft_stages=[list(s) for s in stages])
        tag = f"{a.scene}_{sc.bed.width:g}m_s{a.seed}{'_resoft' if a.from_packing else ''}_{spec.replace(':', '_').replace(',', '_').replace('=', '')}"
        _common.write_json(WORK / f"{tag}.json", row, indent=2)
        if a.save:
            pk.save(WORK / f"{tag}.nc")
        print(json.dumps({k: v for k, v in row.items() if k != "soft_stages"}, indent=1), flush=True)
    if not a.table:
        return 0
    rows = [json.loads(p.read_text()) for p in sorted(WORK.glob("*.json"))]
    md = ["# The stiff end of a preparation: prep-6's dynamic stiffening against the quasi-static one", "",
          "Every variant of a bed starts from one soft state (settled, vibrated, settled again at the scene's "
          "`[preparation] k_n`); columns: CPU / wall time (s) of the stiff end alone, FIRE steps, the packing "
          "fraction (dem.prepare's window) and depth, the largest overlap (of the pair's smaller diameter), RMS "
          "speed (rattlers aside, mm/s) and RMS net force (of the weight) at its end and after the release (free "
          "dynamics at the run's stiffness, no drag). Loaded machine (2 cores, other jobs): compare CPU times. "
          "`python benchmarks/dem_prepare_stiff.py --width W --variant V`, then `--table`.", "",
          "| scene | width (m) | grains | seed | variant | CPU / wall (s) | steps | packing fraction | depth (m) | "
          "max overlap | RMS speed (mm/s) | RMS force | release (ms) | RMS speed after (mm/s) | max speed after (mm/s) "
          "| soft stages CPU (s) | load |",
          "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        md.append(f"| {r['scene']} | {r['width_m']:g} | {r['n_grains']} | {r['seed']} | {r['variant']} | "
                  f"{r['cpu_s']:.1f} / {r['wall_s']:.1f} | {r['steps']} | {r['packing_fraction']:.4f} | "
                  f"{r['bed_depth_m']:.4f} | {r['max_overlap']:.2e} | {1e3 * r['rms_speed']:.3f} | {r['rms_force']:.2e} | "
                  f"{1e3 * r.get('release_s', 0):g} | {1e3 * r.get('release_rms_speed', np.nan):.3f} | "
                  f"{1e3 * r.get('release_max_speed', np.nan):.2f} | {r['soft_cpu_s']:.0f} | {r['load']:.1f} |")
    for scene in sorted({r["scene"] for r in rows}):  # per scene and variant: mean +- s.d. over seeds
        for v in sorted({r["variant"] for r in rows if r["scene"] == scene}):
            rs = [r for r in rows if r["scene"] == scene and r["variant"] == v]
            phi = np.array([r["packing_fraction"] for r in rs])
            dep = np.array([r["impact_depth_m"][-1] for r in rs if "impact_depth_m" in r]) * 1e3
            md += ["", f"{scene}, {v}: {len(rs)} seed(s), stiff end {np.mean([r['cpu_s'] for r in rs]):.1f} s CPU, "
                   f"packing fraction {phi.mean():.4f}{_sd(phi)}"
                   + (f", intruder depth after {rs[0]['impact_ms']:g} ms {dep.mean():.1f}{_sd(dep)} mm" if dep.size else "")
                   + (f"; the packing it was re-softened from: fraction {rs[0]['from_packing_fraction']:.4f}, depth "
                      f"{rs[0]['from_bed_depth_m']:.4f} m, max overlap {rs[0]['from_max_overlap']:.2e}"
                      if "from_packing" in rs[0] else "") + "."]
    md += ["", "The `fire` row is FIRE's first version (dem.relax.fire_relax: 3 stages, largest step 5 engine steps, "
           "RMS net force 1e-3 of the weight); `damped` is the shipped stiff end (dem.prepare.stiffen_quasistatic)."]
    print(write_results("dem_prepare_stiff", md, rows, indent=2, machine=machine_info()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
