"""The whole pipeline on one scene: DEM run -> photoelastic video -> PIV -> coarse-graining on the PIV grid -> report.

:func:`run_demo` is what ``granflow demo`` runs; :func:`demo_camera` is the camera it films the bed with
(the benchmarks use it too).
"""

from __future__ import annotations

import json
import logging
import time
from pathlib import Path

from compare.netcdf import atomic_path, open_flowfield, write_flowfield
from compare.report import write_report
from dem.coarse_grain import coarse_grain, matched_width
from dem.run import run_impact
from dem.scene import load_scene
from dem.trajectory import open_trajectory
from piv.run import run_piv
from piv.sidecar import SIDECAR
from synthetic_data.camera import Camera
from synthetic_data.video import render_trajectory

log = logging.getLogger(__name__)

__all__ = ["demo_camera", "run_demo"]


def demo_camera(traj, *, m_per_px: float = 4e-4, above: float = 0.02):
    """A camera that sees the whole bed of a trajectory at 2.5 px/mm (docs/physics.md §1), and ``above`` (m) of air."""
    x_min, x_max = float(traj.attrs["bed_x_min"]), float(traj.attrs["bed_x_max"])
    depth = float(traj.attrs["bed_depth"])
    width = -(-int(round((x_max - x_min) / m_per_px)) // 16) * 16
    height = -(-int(round((depth + above) / m_per_px)) // 16) * 16
    origin = ((0.0 - x_min) / m_per_px, above / m_per_px)
    return Camera(width_px=width, height_px=height, m_per_px=m_per_px, origin_px=origin,
                  fps=float(traj.attrs.get("output_fps", 2333.0)))


def run_demo(output, *, scene="demo", workers: int = 2, resume: bool = False, progress: bool = False):
    """Run every stage into the folder ``output``; with ``resume`` keep the stages already finished there.

    Writes ``dem_trajectory.nc``, ``video/``, ``piv.nc``, ``dem.nc``, ``report/`` and ``timings.json``
    (seconds per stage).  Returns ``(report folder, timings)``.
    """
    out = Path(output)
    out.mkdir(parents=True, exist_ok=True)
    timings = {}
    scene = load_scene(scene)
    paths = {"traj": out / "dem_trajectory.nc", "video": out / "video", "piv": out / "piv.nc",
             "dem": out / "dem.nc", "report": out / "report"}

    def stage(name, done, work):
        t0 = time.perf_counter()
        if resume and done():
            log.info("%s: already done, kept", name)
        else:
            work()
        timings[name] = time.perf_counter() - t0
        log.info("%s: %.1f s", name, timings[name])

    stage("dem run", paths["traj"].exists,
          lambda: run_impact(scene, paths["traj"], progress=progress))
    traj = open_trajectory(paths["traj"])
    camera = demo_camera(traj)
    stage("render", lambda: (paths["video"] / SIDECAR).exists(),
          lambda: render_trajectory(traj, camera, paths["video"], progress=progress, seed=scene.preparation.seed))
    stage("piv", paths["piv"].exists,
          lambda: run_piv(paths["video"], paths["piv"], workers=workers, progress=progress))
    piv = open_flowfield(paths["piv"])
    stage("coarse-grain", paths["dem"].exists,
          lambda: write_flowfield(coarse_grain(traj, like=piv, width=matched_width(piv), progress=progress),
                                  paths["dem"]))
    dem = open_flowfield(paths["dem"])
    stage("compare", lambda: False,
          lambda: write_report([piv, dem], paths["report"], labels=["piv", "dem"], progress=progress))
    with atomic_path(out / "timings.json") as tmp:
        tmp.write_text(json.dumps(timings, indent=1))
    return paths["report"], timings
