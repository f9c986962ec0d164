"""DEM speed side by side with LAMMPS gran/hooke/history on the same bed, intruder and time step.

The bed: the shipped settled demo packing (dem/packings/demo.nc, with its walls) tiled side by
side (default 8 tiles, ~18,400 bidisperse disks 4.3/6.0 mm, ~2.6 half-list entries per grain), with the demo's contact law (linear, e_n 0.5, mu 0.8, k_t = 6/7 k, gamma_t = gamma_n/2)
and a bronze disk intruder (R = 1.25 cm) starting at the surface at 1.5 m/s.  Same time step in
both codes, no output.  Figures: particle-steps per second (grains x steps / wall time of the
stepping alone), one core (``taskset -c 0``) and two; granflow's JIT compile time (cold numba
cache) is measured separately.  ``os.getloadavg()`` is recorded beside every figure: the machine
is shared.

    python benchmarks/dem_speed.py [--tiles 8] [--steps 3000] [--no-lammps]

Writes benchmarks/results/dem_speed.md and dem_speed.json.  LAMMPS is installed by
``pip install "lammps[mpi]==2025.7.22.4.0"`` into benchmarks/_venv_lammps (docs/design.md, "Peers").
"""

from __future__ import annotations

import argparse
import json
import os
import re
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from _common import BENCH, ROOT, machine_info, run_pinned, write_results

VENV = BENCH / "_venv_lammps"


def build_bed(tiles: int):
    """Positions (m), radii (m), kinds of the tiled demo bed, plus the scene and intruder."""
    from dem.prepare import prepare
    from dem.run import place_intruder
    from dem.scene import load_scene

    sc = load_scene("demo")
    pk = prepare(sc)
    width = sc.bed.width + 2 * sc.wall_diameter  # tile pitch: each tile keeps its own walls
    shift = 0.5 * (tiles - 1) * width
    pos = np.vstack([pk.pos + [t * width - shift, 0.0] for t in range(tiles)])
    rad = np.tile(pk.radius, tiles)
    kind = np.tile(pk.kind, tiles)
    intr = place_intruder(sc, pos, rad, kind)
    return sc, pos, rad, kind, intr


def granflow_worker(tiles: int, steps: int, threads: int) -> dict:
    """Run inside a subprocess (NUMBA_NUM_THREADS set by the parent)."""
    from dem.build import engine_for

    sc, pos, rad, kind, intr = build_bed(tiles)
    t0 = time.perf_counter()
    eng = engine_for(sc, pos, np.zeros_like(pos), rad, kind, intruder=intr, threads=threads)
    eng.step(1)
    first = time.perf_counter() - t0
    eng.step(50)  # warm
    t1 = time.perf_counter()
    eng.step(steps)
    wall = time.perf_counter() - t1
    n = int((kind == 0).sum())
    return {"n_grains": n, "steps": steps, "wall_s": wall, "particle_steps_per_s": n * steps / wall,
            "first_call_s": first, "dt_s": eng.dt, "k_N_per_m": eng.k, "rebuilds": eng.nrebuild,
            "half_list_per_grain": eng.nbr.size / n, "threads": threads, "load": os.getloadavg()[0],
            "intruder_depth_m": float(eng.q[1] + sc.intruder.radius)}


def run_granflow(tiles, steps, threads, *, cold=False, pin=None, layer=None):
    env = dict(os.environ, NUMBA_NUM_THREADS=str(threads), PYTHONPATH=str(ROOT))
    if layer:
        env["NUMBA_THREADING_LAYER"] = layer
    tmp = None
    if cold:
        tmp = tempfile.mkdtemp(prefix="numba_cold_")
        env["NUMBA_CACHE_DIR"] = tmp
    cmd = [sys.executable, __file__, "--worker", "--tiles", str(tiles), "--steps", str(steps), "--threads", str(threads)]
    out = run_pinned(cmd, pin, env=env, capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


LAMMPS_IN = """
units si
dimension 2
atom_style sphere
boundary f f p
comm_modify vel yes
read_data {data}
set type 1 density/disc {rho_g}
set type 2 density/disc {rho_g}
set type 3 density/disc {rho_i}
group grains type 1
group walls type 2
group intruder type 3
group mobile union grains intruder
velocity intruder set 0.0 {mv0} 0.0
pair_style gran/hooke/history {kn} {kt} {gn} {gt} {mu} 1
pair_coeff * *
neighbor {skin} multi
neigh_modify delay 0 every 1 check yes exclude type 2 2
fix 1 mobile nve/sphere disc
fix 2 mobile gravity 9.81 vector 0 -1 0
fix 3 all enforce2d
timestep {dt}
thermo {steps}
thermo_modify lost ignore
run 50
run {steps}
"""


def run_lammps(pos, rad, kind, intr, sc, dt, k, steps, ranks, pin=None):
    lmp = VENV / "bin" / "lmp"
    if not lmp.exists():
        raise FileNotFoundError(f"{lmp}: install with `python -m venv {VENV} && {VENV}/bin/pip install "
                                '"lammps[mpi]==2025.7.22.4.0"`')
    work = Path(tempfile.mkdtemp(prefix="lammps_"))
    n = pos.shape[0]
    xs = np.append(pos[:, 0], intr["x"])
    ys = np.append(-pos[:, 1], -intr["z"])  # LAMMPS y up
    ds = np.append(2 * rad, 2 * intr["radius"])
    ts = np.append(np.where(kind == 0, 1, 2), 3)
    pad = 0.1
    lines = ["granflow bench", "", f"{n + 1} atoms", "3 atom types",
             f"{xs.min() - pad} {xs.max() + pad} xlo xhi", f"{ys.min() - pad} {ys.max() + 0.5} ylo yhi",
             "-0.01 0.01 zlo zhi", "", "Atoms # sphere", ""]
    lines += [f"{i + 1} {ts[i]} {ds[i]:.9g} 1000.0 {xs[i]:.9g} {ys[i]:.9g} 0.0" for i in range(n + 1)]
    (work / "bed.data").write_text("\n".join(lines) + "\n")
    import math

    gn = -2 * math.log(sc.contact.e_n) / sc.tau_c
    script = LAMMPS_IN.format(data=work / "bed.data", rho_g=sc.bed.density * sc.bed.thickness,
                              rho_i=sc.intruder.density * sc.intruder.thickness, mv0=-sc.intruder.v0, kn=k,
                              kt=k * sc.contact.k_t_ratio, gn=gn, gt=gn * sc.contact.gamma_t_ratio, mu=sc.contact.mu,
                              skin=sc.run.skin * sc.d_mean, dt=dt, steps=steps)
    (work / "in.bench").write_text(script)
    env = dict(os.environ, LD_LIBRARY_PATH=str(VENV / "lib"), OMP_NUM_THREADS="1", PATH=f"{VENV / 'bin'}:{os.environ['PATH']}")
    cmd = [str(lmp), "-in", str(work / "in.bench"), "-log", str(work / "log.lammps")]
    if ranks > 1:
        mpirun = VENV / "bin" / "mpirun"
        cmd = [str(mpirun if mpirun.exists() else "mpirun"), "-np", str(ranks)] + cmd
    out = run_pinned(cmd, pin, env=env, capture_output=True, text=True, cwd=work)
    if out.returncode != 0:
        raise RuntimeError(f"LAMMPS failed ({' '.join(cmd)}):\n{out.stdout[-2000:]}\n{out.stderr[-2000:]}")
    loops = re.findall(r"Loop time of ([0-9.eE+-]+) on (\d+) procs for (\d+) steps with (\d+) atoms", out.stdout)
    wall, procs, nst, natoms = loops[-1]
    grains = int((kind == 0).sum())
    return {"n_grains": grains, "steps": int(nst), "wall_s": float(wall), "ranks": int(procs),
            "particle_steps_per_s": grains * int(nst) / float(wall), "load": os.getloadavg()[0],
            "atoms_end": int(natoms)}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tiles", type=int, default=8)
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--no-lammps", action="store_true")
    a = ap.parse_args(argv)
    if a.worker:
        print(json.dumps(granflow_worker(a.tiles, a.steps, a.threads)))
        return 0
    res = {"tiles": a.tiles, "steps": a.steps}
    res["granflow_cold_1"] = run_granflow(a.tiles, 20, 1, cold=True, pin=0)
    run_granflow(a.tiles, 20, 1, pin=0)  # fills the normal numba cache if the sources changed
    run_granflow(a.tiles, 20, 2)
    res["granflow_1"] = run_granflow(a.tiles, a.steps, 1, pin=0)
    res["granflow_2"] = run_granflow(a.tiles, a.steps, 2)  # workqueue threading layer (dem.engine default)
    res["granflow_2_omp"] = run_granflow(a.tiles, a.steps, 2, layer="omp")
    warm_first = res["granflow_1"]["first_call_s"]
    res["jit_compile_s"] = res["granflow_cold_1"]["first_call_s"] - warm_first
    if not a.no_lammps:
        from dem.build import engine_for

        sc, pos, rad, kind, intr = build_bed(a.tiles)
        eng = engine_for(sc, pos, np.zeros_like(pos), rad, kind, intruder=intr, threads=1)
        res["lammps_1"] = run_lammps(pos, rad, kind, intr, sc, eng.dt, eng.k, a.steps, 1, pin=0)
        res["lammps_2"] = run_lammps(pos, rad, kind, intr, sc, eng.dt, eng.k, a.steps, 2)
    machine = machine_info()
    g1, g2 = res["granflow_1"], res["granflow_2"]
    rows = [("granflow, 1 thread (taskset -c 0)", g1), ("granflow, 2 threads (workqueue layer)", g2),
            ("granflow, 2 threads (OpenMP layer)", res["granflow_2_omp"])]
    if "lammps_1" in res:
        rows += [("LAMMPS gran/hooke/history, 1 rank (taskset -c 0)", res["lammps_1"]),
                 ("LAMMPS gran/hooke/history, 2 MPI ranks", res["lammps_2"])]
    md = ["# DEM speed: granflow vs LAMMPS", "",
          f"Bed: {g1['n_grains']} grains (demo packing x {a.tiles}), {a.steps} steps of dt = {g1['dt_s']:.3g} s, "
          f"k = {g1['k_N_per_m']:.4g} N/m, intruder impact at 1.5 m/s, no output. Command: "
          "`python benchmarks/dem_speed.py`.", "",
          "| run | particle-steps/s | wall (s) | load avg (1 min) |", "|---|---|---|---|"]
    for name, r in rows:
        md.append(f"| {name} | {r['particle_steps_per_s']:.3g} | {r['wall_s']:.3g} | {r['load']:.2f} |")
    md += ["", f"granflow 2-thread / 1-thread: {g2['particle_steps_per_s'] / g1['particle_steps_per_s']:.2f}x",
           f"granflow JIT compile (cold numba cache, first step minus a warm first step): {res['jit_compile_s']:.1f} s",
           f"granflow half-list entries per grain: {g1['half_list_per_grain']:.2f}; rebuilds in the run: {g1['rebuilds']}"]
    if "lammps_1" in res:
        md.append(f"granflow / LAMMPS, one core: {g1['particle_steps_per_s'] / res['lammps_1']['particle_steps_per_s']:.2f}x")
    print(write_results("dem_speed", md, res, indent=2, machine=machine))
    return 0


if __name__ == "__main__":
    sys.exit(main())
