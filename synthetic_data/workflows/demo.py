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
from compare.outputs import (
    OutputError,
    ResumeError,
    check_output,
    code_digest,
    config_changes,
    output_lock,
    read_record,
    write_record,
)
from compare.provenance import granflow_version
from compare.report import write_report
from dem.coarse_grain import coarse_grain, matched_width
from dem.estimate import check_estimate
from dem.prepare import cached_packing_path
from dem.run import run_impact
from dem.scene import load_scene
from dem.trajectory import open_trajectory
from piv.run import run_piv
from piv.sidecar import SIDECAR
from synthetic_data.camera import Camera
from synthetic_data.video import render_trajectory

log = logging.getLogger(__name__)

__all__ = ["demo_camera", "run_demo", "demo_inputs"]


def demo_camera(traj, *, m_per_px: float = 4e-4, above: float = 0.02):
    """A camera that sees the whole bed of a trajectory at 2.5 px/mm (docs/physics.md §1), and ``above`` (m) of air."""
    x_min, x_max = float(traj.attrs["bed_x_min"]), float(traj.attrs["bed_x_max"])
    depth = float(traj.attrs["bed_depth"])
    width = -(-int(round((x_max - x_min) / m_per_px)) // 16) * 16
    height = -(-int(round((depth + above) / m_per_px)) // 16) * 16
    origin = ((0.0 - x_min) / m_per_px, above / m_per_px)
    return Camera(width_px=width, height_px=height, m_per_px=m_per_px, origin_px=origin,
                  fps=float(traj.attrs.get("output_fps", 2333.0)))


STAGES = ("dem run", "render", "piv", "coarse-grain", "compare")
RECORD = ".granflow-demo.json"  # the demo's inputs (scene, code) and the stages it finished


def run_demo(output, *, scene="demo", workers: int = 2, resume: bool = False, progress: bool = False,
             fresh: bool = False):
    """Run every stage into the folder ``output``; with ``resume`` keep the stages already finished there.

    Writes ``dem_trajectory.nc``, ``video/``, ``piv.nc``, ``dem.nc``, ``report/`` and ``timings.json``
    (seconds per stage), and ``.granflow-demo.json`` (the scene and code, and the stages done).
    ``resume`` is refused, naming the change, when the scene or code differ from the run being
    resumed; an interrupted demo is not started over unless ``fresh``.  The folder is locked
    (``OUTPUT.lock``) while the demo runs.  Returns ``(report folder, timings)``.
    """
    if resume and fresh:
        raise ValueError("give --resume (continue the interrupted demo) or --fresh (discard it), not both.")
    out = check_output(output, kind="folder")
    timings = {}
    scene = load_scene(scene)
    check_estimate(scene, prepare=cached_packing_path(scene) is None,
                   override="run it with `granflow dem run SCENE --force` instead of the demo")
    inputs = demo_inputs(scene)
    paths = {"traj": out / "dem_trajectory.nc", "video": out / "video", "piv": out / "piv.nc",
             "dem": out / "dem.nc", "report": out / "report"}
    with output_lock(out):
        out.mkdir(parents=True, exist_ok=True)
        old = read_record(out / RECORD)
        if resume:
            if old is None and any(p.exists() for p in paths.values()):
                raise OutputError(f"{out} has no record of the demo that wrote it ({RECORD}), so --resume cannot "
                                  "check it: run without --resume to start over.")
            changes = config_changes(old.get("inputs", {}), inputs) if old else []
            if changes:
                raise ResumeError(f"cannot resume the demo in {out}: {'; '.join(changes)}. Resume with the scene "
                                  "and code it started with, or pass --fresh to start over.")
        elif old is not None and set(old.get("done", [])) != set(STAGES) and not fresh:
            raise OutputError(f"{out} holds an interrupted demo (done: {', '.join(old.get('done', [])) or 'nothing'}): "
                              "pass --resume to continue it, or --fresh to start over.")
        done = [s for s in (old or {}).get("done", []) if s in STAGES] if resume else []
        record = {"inputs": inputs, "done": done}
        write_record(out / RECORD, record)
        redo = [False]  # once a stage runs, every later one runs fresh

        def stage(name, exists, work):
            t0 = time.perf_counter()
            if resume and not redo[0] and name in done and exists():
                log.info("%s: already done, kept", name)
            else:
                work(resume and not redo[0])
                redo[0] = True
                record["done"] = [s for s in record["done"] if s != name] + [name]
                write_record(out / RECORD, record)
            timings[name] = time.perf_counter() - t0
            log.info("%s: %.1f s", name, timings[name])

        ckpt = paths["traj"].with_name(paths["traj"].name + ".parts") / "checkpoint.npz"
        stage("dem run", paths["traj"].exists,
              lambda go_on: run_impact(scene, paths["traj"], progress=progress, resume=go_on and ckpt.exists(),
                                       fresh=not go_on))
        traj = open_trajectory(paths["traj"])
        camera = demo_camera(traj)
        stage("render", lambda: (paths["video"] / SIDECAR).exists(),
              lambda go_on: render_trajectory(traj, camera, paths["video"], progress=progress,
                                              seed=scene.preparation.seed, resume=go_on, fresh=not go_on))
        stage("piv", paths["piv"].exists,
              lambda go_on: run_piv(paths["video"], paths["piv"], workers=workers, progress=progress, resume=go_on,
                                    fresh=not go_on))
        piv = open_flowfield(paths["piv"])
        stage("coarse-grain", paths["dem"].exists,
              lambda go_on: write_flowfield(coarse_grain(traj, like=piv, width=matched_width(piv), progress=progress),
                                            paths["dem"]))
        dem = open_flowfield(paths["dem"])
        stage("compare", lambda: False,
              lambda go_on: write_report([piv, dem], paths["report"], labels=["piv", "dem"], progress=progress))
        with atomic_path(out / "timings.json") as tmp:
            tmp.write_text(json.dumps(timings, indent=1))
    return paths["report"], timings


def demo_inputs(scene) -> dict:
    """What a demo's stages depend on: the scene and the code (version and each package's source digest)."""
    import compare
    import dem
    import piv
    import synthetic_data

    code = {pkg.__name__: code_digest(Path(pkg.__file__).parent) for pkg in (compare, dem, piv, synthetic_data)}
    return {"scene": scene.config(), "code": {"granflow": granflow_version(), **code}}
