"""LAMMPS engine on 1 against 2 MPI ranks on a >= 20k-grain bed during an impact (issue: LAMMPS as a second DEM
engine, acceptance "2 MPI ranks >= 1.7 x 1 rank on a >= 20k-grain bed").

    nice -n 10 python benchmarks/lammps_mpi_scaling.py [--tiles 9] [--duration 0.03] [--repeats 2]

The bed: the shipped demo packing (dem/packings/demo.nc, 2,299 grains settled by granflow's preparation)
tiled ``--tiles`` times side by side (9: 20,691 grains, 2.7 m wide, 0.2 m deep), its inner side walls dropped
and the walls rebuilt around the whole (dem.build.walls), then settled once in LAMMPS under gravity (the
demo scene's contact law, a viscous drag of 5 /s as dem.prepare's, ``--settle`` s) so the seams between tiles
relax; LAMMPS's ``write_data`` is read back by dem.lammps.read_data (the foreign-file path) and cached as a
granflow packing under benchmarks/_work/lammps_mpi_scaling.  Preparing a 20k bed in granflow would take
far longer; the tiles are granflow-prepared, so the bed is a settled one, and only its seams are LAMMPS's.

The impact: the demo scene on that bed (its width the tiled one), the intruder at 1.5 m/s in the middle,
``--duration`` s of it (0.03: the intruder inside the bed from about 0.5 ms on), through
``dem.lammps.run_lammps(..., ranks=N)`` -- the path of ``granflow dem run --engine lammps --ranks N``.  Timed:
the run's own ``wall_time_s`` (the stepping and the per-frame gathers on rank 0, as a user's run has them;
not the start of mpirun or the trajectory's conversion), the fastest of ``--repeats`` runs per rank count,
1 and 2 ranks alternated.  The speed-up needs two idle cores: on a loaded machine it measures the load.
Results: benchmarks/results/lammps_mpi_scaling.md and .json.
"""

from __future__ import annotations

import argparse
import ctypes
import dataclasses
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import _common  # noqa: E402  (this tree ahead of an installed granflow)
import numpy as np  # noqa: E402

from dem import lammps as lm  # noqa: E402
from dem.build import walls  # noqa: E402
from dem.prepare import Packing, prepare  # noqa: E402
from dem.run import frame_steps, place_intruder  # noqa: E402
from dem.scene import load_scene  # noqa: E402
from dem.trajectory import open_trajectory  # noqa: E402

WORK = _common.WORK / "lammps_mpi_scaling"
DRAG = 5.0  # 1/s, dem.prepare's settling drag


def tiled(pk: Packing, scene, tiles: int) -> tuple[Packing, float]:
    """``tiles`` copies of the packing ``pk`` side by side, walls rebuilt around them; (packing, width in m)."""
    w0 = float(pk.attrs["bed_width"])
    g = pk.kind == 0
    width = tiles * w0
    offs = (np.arange(tiles) - 0.5 * (tiles - 1)) * w0
    pos = np.vstack([pk.pos[g] + [o, 0.0] for o in offs])
    n = pos.shape[0]
    wide = scene.replace(bed={"width": width})
    wall_height = float(pk.attrs["bed_depth"] - pk.pos[pk.kind == 1, 1].min())
    wpos, wrad = walls(wide, height=wall_height)
    wpos = wpos + [0.0, float(pk.attrs["bed_depth"])]  # box (bottom face at z = 0) to the packing's frame
    rad = np.concatenate([np.tile(pk.radius[g], tiles), wrad])
    mass = np.concatenate([np.tile(pk.mass[g], tiles), np.zeros(wrad.size)])
    kind = np.concatenate([np.zeros(n, np.int64), np.ones(wrad.size, np.int64)])
    vel = np.vstack([np.tile(pk.vel[g], (tiles, 1)), np.zeros((wrad.size, 2))])
    omega = np.concatenate([np.tile(pk.omega[g], tiles), np.zeros(wrad.size)])
    attrs = dict(pk.attrs, bed_width=width, bed_x_min=-0.5 * width, bed_x_max=0.5 * width, n_grains=n)
    return Packing(pos=np.vstack([pos, wpos]), radius=rad, mass=mass, kind=kind, vel=vel, omega=omega,
                   attrs=attrs), width


def settle(pk: Packing, scene, seconds: float) -> Packing:
    """``pk`` run ``seconds`` in LAMMPS (one rank) under gravity with a 5 /s drag, read back as a packing."""
    dt, _ = frame_steps(scene)
    types = lm.AtomTypes.for_packing(pk)
    with tempfile.TemporaryDirectory(prefix="granflow_settle_") as tmp:
        data = lm.write_data(Path(tmp) / "bed.data", pk)
        out = Path(tmp) / "settled.data"
        lmp = lm.open_lammps()
        try:
            lmp.commands_string(lm.input_script(scene, types, data=data, dt=dt, nper=1))
            n = lmp.get_natoms()
            masses = np.where(pk.kind == 0, pk.mass, 1.0)
            lmp.scatter_atoms("rmass", 1, 1, (ctypes.c_double * n)(*masses))
            # drag DRAG x m on every grain type: fix viscous gamma 1 scaled per type by its mass
            scale = " ".join(f"scale {t} {DRAG * m!r}" for t, m in enumerate(types.grain_masses, start=1))
            lmp.commands_string(f"fix drag mobile viscous 1.0 {scale}\n"
                                f"run {int(round(seconds / dt))}\nwrite_data {out} nocoeff")
        finally:
            lmp.close()
        back = lm.read_data(out, bed_width=float(pk.attrs["bed_width"]))
    areal = scene.bed.density * scene.bed.thickness  # granflow's masses (LAMMPS's data file holds 3D densities)
    mass = np.where(back.kind == 0, areal * np.pi * back.radius ** 2, 0.0)
    if back.n_grains != pk.n_grains:
        raise RuntimeError(f"settling lost grains: {pk.n_grains} in, {back.n_grains} back")
    attrs = dict(back.attrs, rho_bar=float(mass.sum() / (back.attrs["bed_width"] * back.attrs["bed_depth"])),
                 hash="demo-tiled-settled-lammps", settle_time_s=seconds)
    return dataclasses.replace(back, mass=mass, attrs=attrs)


def bed(tiles: int, settle_s: float):
    """The cached settled tiled bed and its scene (demo, the tiled width)."""
    base = load_scene("demo")
    pk0 = prepare(base)
    pk, width = tiled(pk0, base, tiles)
    scene = base.replace(bed={"width": width})
    path = WORK / f"demo_x{tiles}_settled_{settle_s:g}s.nc"
    if path.exists():
        return Packing.load(path), scene, True
    WORK.mkdir(parents=True, exist_ok=True)
    t = time.perf_counter()
    out = settle(pk, scene, settle_s)
    out.attrs["settle_wall_s"] = time.perf_counter() - t
    out.save(path)
    return out, scene, False


SECTIONS = ("Pair", "Neigh", "Comm", "Modify", "Other")


def breakdown(pk: Packing, scene, ranks: int, steps: int) -> dict:
    """LAMMPS's own timing of one ``run STEPS`` of the impact's first steps on ``ranks`` ranks: the average
    time per rank (s) of each section of its "MPI task timing breakdown" and its CPU use (%), from its log."""
    dt, nper = frame_steps(scene)
    intr = place_intruder(scene, pk.pos, pk.radius, pk.kind)
    types = lm.AtomTypes.for_packing(pk, intr["mass"])
    with tempfile.TemporaryDirectory(prefix="granflow_mpi_") as tmp:
        data = lm.write_data(Path(tmp) / "bed.data", pk, intr)
        job = Path(tmp) / "job.json"
        job.write_text(json.dumps({"script": lm.input_script(scene, types, data=data, dt=dt, nper=nper),
                                   "masses": np.append(np.where(pk.kind == 0, pk.mass, 1.0), intr["mass"]).tolist(),
                                   "steps": steps}))
        log = Path(tmp) / "log.lammps"
        cmd = [sys.executable, __file__, "--child", str(job), str(log)]
        if ranks > 1:
            cmd = [*lm._mpirun(ranks), *cmd]
        env = dict(os.environ, PYTHONPATH=os.pathsep.join(filter(None, [str(_common.ROOT),
                                                                        os.environ.get("PYTHONPATH")])))
        subprocess.run(cmd, env=env, check=True, capture_output=True)
        text = log.read_text().splitlines()
    out = {}
    for line in text:
        words = [w.strip() for w in line.split("|")]
        if words[0] in SECTIONS and len(words) >= 3:
            out[words[0]] = float(words[2])  # the avg column
        if "% CPU use with" in line:
            out["cpu_use_pct"] = float(line.split("%")[0])
    return out


def child(job_path: str, log: str) -> None:
    """``--child JOB LOG`` (under mpirun): the job's script, the masses, ``run STEPS`` with LAMMPS's timing."""
    job = json.loads(Path(job_path).read_text())
    lmp = lm.open_lammps()
    try:
        lmp.command(f"log {log}")
        lmp.commands_string(job["script"])
        n = lmp.get_natoms()
        lmp.scatter_atoms("rmass", 1, 1, (ctypes.c_double * n)(*job["masses"]))
        lmp.command(f"run {int(job['steps'])}")
    finally:
        lmp.close()


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["--child"]:
        return child(*argv[1:3])
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tiles", type=int, default=9, help="copies of the demo bed side by side (9: 20,691 grains)")
    ap.add_argument("--settle", type=float, default=0.05, help="LAMMPS settling of the tiled bed (s)")
    ap.add_argument("--duration", type=float, default=0.03, help="impact time run (s)")
    ap.add_argument("--repeats", type=int, default=2, help="runs per rank count (fastest kept)")
    ap.add_argument("--ranks", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--stem", default="lammps_mpi_scaling")
    a = ap.parse_args(argv)
    reason = lm.lammps_available()
    if reason:
        raise SystemExit(f"lammps_mpi_scaling: {reason}")
    load_before = _common.loadavg()
    t = time.perf_counter()
    pk, scene, cached = bed(a.tiles, a.settle)
    print(f"bed: {pk.n_grains} grains, {'cached' if cached else 'settled'} in {time.perf_counter() - t:.1f} s",
          flush=True)
    scene = scene.replace(run={"duration": a.duration, "stop": "duration"})
    dt, nper = frame_steps(scene)
    walls_s = {r: [] for r in a.ranks}
    out = WORK / "run.nc"
    for rep in range(a.repeats):
        for r in a.ranks:
            out.unlink(missing_ok=True)
            lm.run_lammps(scene, out, packing=pk, ranks=r)
            ds = open_trajectory(out)
            walls_s[r].append(float(ds.attrs["wall_time_s"]))
            depth = float(ds.intruder_z.values[-1]) + scene.intruder.radius
            print(f"  {r} rank(s), run {rep + 1}: {walls_s[r][-1]:.1f} s, intruder depth {depth * 1e3:.1f} mm at "
                  f"{a.duration * 1e3:g} ms", flush=True)
    steps = int(round(a.duration / dt))
    best = {r: min(v) for r, v in walls_s.items()}
    nb = min(steps, 2000)
    parts = {r: breakdown(pk, scene, r, nb) for r in a.ranks}
    r0 = a.ranks[0]
    cmd = (f"nice -n 10 python benchmarks/lammps_mpi_scaling.py --tiles {a.tiles} --duration {a.duration:g} "
           f"--repeats {a.repeats}")
    md = ["# LAMMPS engine: 1 against 2 MPI ranks during an impact", "",
          f"`{cmd}`: the demo packing tiled {a.tiles} times ({pk.n_grains} grains, "
          f"{scene.bed.width:g} m wide), settled {a.settle:g} s in LAMMPS (module docstring), struck at "
          f"{scene.intruder.v0:g} m/s; {a.duration * 1e3:g} ms of impact = {steps} steps of {dt * 1e6:.3f} us "
          f"({int(round(a.duration * scene.run.output_fps))} frames) through dem.lammps.run_lammps(ranks=N), "
          "the path of `granflow dem run --engine lammps --ranks N`. Wall time: the run's stepping and per-frame "
          f"gathers (its `wall_time_s`), fastest of {a.repeats}.", "",
          "| MPI ranks | wall time (s) | all runs (s) | grain-steps/s | speed-up |", "|---|---|---|---|---|"]
    for r in a.ranks:
        md.append(f"| {r} | {best[r]:.1f} | {', '.join(f'{w:.1f}' for w in walls_s[r])} | "
                  f"{pk.n_grains * steps / best[r]:.3g} | {best[r0] / best[r]:.2f} |")
    md += ["", f"LAMMPS's own timing of the first {nb} steps (`run {nb}`, its log's breakdown; average s per rank):",
           "", "| MPI ranks | " + " | ".join(SECTIONS) + " | CPU use (%) |", "|---|" + "---|" * (len(SECTIONS) + 1)]
    for r in a.ranks:
        md.append(f"| {r} | " + " | ".join(f"{parts[r].get(k, math.nan):.3g}" for k in SECTIONS) +
                  f" | {parts[r].get('cpu_use_pct', math.nan):g} |")
    md += ["", "Pair (the contact forces) is the work the ranks share; on 2 ranks Comm and Other are the time a rank "
           "waits for the other (MPICH polls: on a loaded machine a rank that has lost its core makes the other wait).",
           "", f"Load average before the runs: {load_before}; a speed-up on 2 ranks needs 2 idle cores "
           "(the acceptance asks >= 1.7)."]
    data = {"n_grains": pk.n_grains, "tiles": a.tiles, "duration_s": a.duration, "steps": steps, "dt_s": dt,
            "wall_s": walls_s, "best_s": best, "speedup": {r: best[r0] / best[r] for r in a.ranks},
            "load_before": load_before, "lammps_breakdown_s": parts, "breakdown_steps": nb}
    _common.write_results(a.stem, md, data, machine=_common.machine_info(), default=str)
    print("\n".join(md))


if __name__ == "__main__":
    main()
