"""Before a DEM run: how many grains, how much memory, disk and time a scene will take, refused above a limit.

A scene whose units slipped (a 9 m x 7 m bed: 2.4 million grains) would otherwise prepare and run
for days without a word.  :func:`estimate` counts the grains the way ``dem.build.grain_count``
does (bed area x packing fraction / mean grain area), the time steps the way ``dem.prepare`` and
``dem.run`` take them (upper bounds: every settling phase lasting its ``max_settle_time``, the
run its whole ``duration``), and converts particle-steps to hours at :data:`PARTICLE_STEPS_PER_S`
(benchmarks/results/dem_speed.md: 1.9e7 on one core, 3.7e7 with two threads on an idle machine).
:func:`check_estimate` logs the estimate and raises :class:`EstimateError` above :data:`LIMITS`
unless forced, quoting the numbers and the likely unit slip.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

from dem.build import PACKING_GUESS
from dem.scene import Scene, SceneError
from dem.stability import stiffest_collision_time

__all__ = ["Estimate", "EstimateError", "estimate", "check_estimate", "LIMITS", "PARTICLE_STEPS_PER_S"]

log = logging.getLogger(__name__)

PARTICLE_STEPS_PER_S = 2.0e7  # this machine class, two threads (benchmarks/results/dem_speed.md)
BASE_BYTES = 400e6  # the interpreter, numba's compiled kernels, xarray and netCDF
ENGINE_BYTES = 1000.0  # per particle: state, forces, neighbour list, tangential history, copies (about 2x measured)
FRAME_BYTES = 7 * 4  # per particle and output frame: x, z, v_x, v_z, omega, angle, force as float32
CHUNK_COPIES = 3  # a chunk of frames is held as frames, stacked, and encoded while written
#: Above any of these a run is refused unless forced: grains, bytes of memory, hours.
LIMITS = {"grains": 2e5, "memory_bytes": 4e9, "hours": 12.0}


class EstimateError(SceneError):
    """A scene whose estimated size or run time is above :data:`LIMITS` (pass ``force`` to run it anyway)."""


@dataclass(frozen=True)
class Estimate:
    """What a scene will cost (upper bounds for the time): grains, particles, steps, bytes, seconds."""

    grains: float
    particles: float  # grains + wall particles
    prepare_steps: float  # time steps of the preparation (0 when the packing is cached)
    run_steps: float
    memory_bytes: float
    disk_bytes: float  # the trajectory file, uncompressed
    seconds: float

    @property
    def hours(self) -> float:
        return self.seconds / 3600.0

    def text(self) -> str:
        prep = f"{_count(self.prepare_steps)} preparation + " if self.prepare_steps else ""
        return (f"{_count(self.grains)} grains, {prep}{_count(self.run_steps)} run steps: about "
                f"{_bytes(self.memory_bytes)} of memory, {_bytes(self.disk_bytes)} of trajectory, up to "
                f"{_duration(self.seconds)} at {PARTICLE_STEPS_PER_S:.2g} particle-steps/s")


def _count(x: float) -> str:
    if not math.isfinite(x):
        return "inf"
    if x < 1e4:
        return f"{x:,.0f}"
    if x < 1e6:
        return f"{x / 1e3:.0f} thousand"
    if x < 1e9:
        return f"{x / 1e6:.3g} million"
    return f"{x:.2g}"


def _bytes(b: float) -> str:
    for unit, size in (("TB", 1e12), ("GB", 1e9), ("MB", 1e6)):
        if b >= size:
            return f"{b / size:.3g} {unit}"
    return f"{b / 1e3:.3g} kB"


def _duration(s: float) -> str:
    if not math.isfinite(s):
        return "forever"
    if s < 120:
        return f"{s:.0f} s"
    if s < 7200:
        return f"{s / 60:.0f} min"
    if s < 3 * 86400:
        return f"{s / 3600:.1f} h"
    return f"{s / 86400:.3g} days"


def estimate(scene: Scene, *, prepare: bool = True, run: bool = True) -> Estimate:
    """The cost of preparing (``prepare``: the packing is not cached) and running (``run``) ``scene``.

    Floats throughout, so an absurd scene gives huge numbers instead of an overflow.
    """
    b, r = scene.bed, scene.run
    d = [float(x) for x in b.diameters]
    grain_area = sum(math.pi * x * x / 4.0 * f for x, f in zip(d, b.fractions))
    grains = PACKING_GUESS * b.width * b.depth / grain_area if grain_area > 0 else math.inf
    grains = max(1.0, grains)
    dmax, dw = max(d), scene.wall_diameter
    # the lattice the grains start on (dem.build.lattice), and the walls around it (dem.build.walls)
    a = 1.05 * dmax
    height = (grains / max(1.0, math.floor(b.width / a)) + 1.0) * a + 3 * dmax
    particles = grains + 2 * (height / dw + 1) + (b.width + 2 * dw) / dw
    frames = math.floor(r.duration * r.output_fps + 1e-9) + 1
    try:
        prep_steps, run_steps = _steps(scene, frames, prepare=prepare, run=run)
    except (ArithmeticError, ValueError):  # a collision time that underflowed to 0: absurd sizes or masses
        prep_steps, run_steps = (math.inf if prepare else 0.0), (math.inf if run else 0.0)
    steps = prep_steps + run_steps
    memory = BASE_BYTES + particles * (ENGINE_BYTES + (CHUNK_COPIES * FRAME_BYTES * r.frames_per_chunk if run else 0))
    disk = particles * FRAME_BYTES * frames if run else 0.0
    return Estimate(grains=grains, particles=particles, prepare_steps=prep_steps, run_steps=run_steps,
                    memory_bytes=memory, disk_bytes=disk, seconds=particles * steps / PARTICLE_STEPS_PER_S)


def _steps(scene: Scene, frames: int, *, prepare: bool, run: bool) -> tuple[float, float]:
    """Time steps of the preparation (upper bound) and of the run, as ``dem.prepare`` and ``dem.run`` take them."""
    p, r = scene.preparation, scene.run
    dt_max = r.dt_fraction * stiffest_collision_time(scene)
    nper = max(1, math.ceil(1.0 / r.output_fps / dt_max - 1e-9))
    run_steps = float((frames - 1) * nper) if run else 0.0
    prep_steps = 0.0
    if prepare:
        k_prep = p.k_n if p.k_n is not None else scene.k_n
        dt_prep = dt_max / math.sqrt(k_prep / scene.k_n)
        vib = p.vibration_time if p.gamma > 0 and p.vibration_time > 0 else 0.0
        prep_steps = (2 * p.max_settle_time + vib) / dt_prep
        if not math.isclose(k_prep, scene.k_n):  # stiffened in stages of 10 %, then settled again
            stages = max(1, math.ceil(abs(math.log(scene.k_n / k_prep)) / math.log(1.1)))
            prep_steps += stages * int(20 / r.dt_fraction) + p.max_settle_time / dt_max
    return prep_steps, run_steps


def _slip(scene: Scene) -> str:
    """The likely unit slip behind a scene too large to run, as a question."""
    b = scene.bed
    if b.width >= 2 or b.depth >= 2:
        return (f" A {b.width:g} m x {b.depth:g} m bed: did you mean {b.width / 10:g} x {b.depth / 10:g} m "
                "(lengths are in metres)?")
    d = min(b.diameters)
    if d < 1e-3:
        return (f" Grains of {d * 1e3:.3g} mm make the bed {b.width / d:.3g} grains wide: are the diameters right "
                f"(in metres: {d * 1e4:.3g} mm is {d * 10:.3g})?")
    return ""


def check_estimate(scene: Scene, *, prepare: bool = True, run: bool = True, force: bool = False,
                   limits: dict | None = None, override: str = "pass --force to run it anyway") -> Estimate:
    """Log the :func:`estimate` of ``scene`` at INFO; raise :class:`EstimateError` above ``limits``
    (default :data:`LIMITS`) unless ``force``; ``override`` tells the user how to force it."""
    lim = {**LIMITS, **(limits or {})}
    est = estimate(scene, prepare=prepare, run=run)
    where = scene.path or f"scene {scene.name!r}"
    log.info("%s: %s", where, est.text())
    over = []
    if not est.grains <= lim["grains"]:
        over.append(f"{_count(est.grains)} grains > {_count(lim['grains'])}")
    if not est.memory_bytes <= lim["memory_bytes"]:
        over.append(f"{_bytes(est.memory_bytes)} of memory > {_bytes(lim['memory_bytes'])}")
    if not est.hours <= lim["hours"]:
        over.append(f"up to {_duration(est.seconds)} > {lim['hours']:g} h")
    if not over:
        return est
    if force:
        log.warning("%s: above the limits (%s); running anyway (--force)", where, "; ".join(over))
        return est
    raise EstimateError(f"{where}: refused, {'; '.join(over)} ({est.text()}).{_slip(scene)} Check [bed] width, "
                        f"depth and diameters (metres), or {override}.")
