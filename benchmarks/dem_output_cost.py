"""What a DEM run's output costs against its steps: is writing only the analysis region worth a switch?

    python benchmarks/dem_output_cost.py

On the shipped demo packing (dem/packings/demo.nc) with the intruder placed: CPU time per particle of
one output frame's state (dem.run._frame: positions, velocities, spins, forces, the energy budget), of
writing it (dem.run._write_part, zlib-compressed netCDF, per frame of a 50-frame part), and of one
step; then the share of the output in a paper-scene frame (1516 steps per output frame at v_f =
300 m/s, docs/physics.md §2), where both costs are per particle.  Every call is warmed first (numba
kernels and netCDF load on first use).  Writes benchmarks/results/dem_output_cost.md and .json.
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

import _common  # noqa: F401 - this tree first on sys.path
from _common import machine_info, write_results

PAPER_STEPS_PER_FRAME = 1516


def main(argv=None):
    from dem.build import engine_for
    from dem.prepare import PACKING_DIR, Packing
    from dem.run import _frame, _write_part, frame_steps, place_intruder
    from dem.scene import load_scene

    sc = load_scene("demo")
    pk = Packing.load(PACKING_DIR / "demo.nc")
    eng = engine_for(sc, pk.pos, pk.vel, pk.radius, pk.kind, intruder=place_intruder(sc, pk.pos, pk.radius, pk.kind),
                     omega=pk.omega)
    dt, nper = frame_steps(sc)
    eng.step(nper, record=True)  # warm
    n = pk.pos.shape[0]
    c0 = time.process_time()
    eng.step(nper, record=True)
    c_step = (time.process_time() - c0) / (nper * n)
    st = _frame(eng)
    with tempfile.TemporaryDirectory() as tmp:
        _write_part(Path(tmp) / "warm.nc", [dict(st, time=0.0), dict(st, time=dt)], sc, pk, eng, dt)
        buf, c0 = [], time.process_time()
        for k in range(50):
            buf.append(dict(_frame(eng), time=eng.time + k * dt))
        c_frame = (time.process_time() - c0) / 50 / n
        c0 = time.process_time()
        _write_part(Path(tmp) / "p.nc", buf, sc, pk, eng, dt)
        c_write = (time.process_time() - c0) / 50 / n
        size = (Path(tmp) / "p.nc").stat().st_size / 50 / n
    share = (c_frame + c_write) / (c_frame + c_write + PAPER_STEPS_PER_FRAME * c_step)
    row = {"particles": n, "step_cpu_per_particle_us": c_step * 1e6, "frame_state_cpu_per_particle_us": c_frame * 1e6,
           "write_cpu_per_particle_us": c_write * 1e6, "bytes_per_particle_frame": size,
           "output_share_paper_frame": share}
    md = ["# The DEM run's output against its steps", "",
          "Command: `python benchmarks/dem_output_cost.py` (demo packing, one thread; CPU times, on a loaded machine).", "",
          "| particles | step (us / particle) | frame state (us / particle) | write (us / particle) | bytes / particle / frame "
          "| output share of a paper-scene frame (1516 steps) |", "|---|---|---|---|---|---|",
          f"| {n} | {c_step * 1e6:.3f} | {c_frame * 1e6:.3f} | {c_write * 1e6:.3f} | {size:.1f} | {share:.1%} |", "",
          "The output is about 1 % of a paper-scene run: writing only a region around the intruder's path would save "
          "at most that, so the run writes every particle at the camera's frame rate and the saving is made where it "
          "is large, in the coarse-graining (benchmarks/results/coarse_grain_window.md)."]
    print(write_results("dem_output_cost", md, row, indent=1, machine=machine_info()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
