"""Bed preparation (docs/physics.md §2): lattice, settle, vibrate gently, settle again; cached by hash.

The paper's protocol: grains on a rectangular lattice with random sizes and velocities settle
under gravity, the box is vibrated (Γ = a ω² / g in [1, 5]) and the grains settle again.  The
vibration is applied in the frame of the box, where it is an oscillating gravity
``g (1 + Γ sin ω t)`` (exact for a rigidly shaken box).  Settling uses a temporary viscous drag
(``[preparation] drag``) that is off during the vibration.  A softer preparation stiffness
(``[preparation] k_n``) is raised to the run's in a few geometric stages, each relaxed quasi-statically
(dem.relax: a coarse step and a drag matched to the bed's slowest mode), because a stiffening at fixed
overlaps injects energy (:func:`stiffen_quasistatic`; prep-6's dynamic stiffening is kept to compare).

The settled packing is stored as netCDF under a cache directory and in ``dem/packings`` for
shipped scenes, named by the hash of everything that made it; a second call skips the work.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import xarray as xr

from compare.netcdf import atomic_path
from compare.provenance import config_hash, granflow_version
from dem.build import engine_for, grain_count, grain_mass, lattice, walls
from dem.relax import damped_relax, fire_relax
from dem.scene import G, Scene
from dem.stability import choose_dt
from dem.stepper import P_DRAG, P_DT, P_K, P_VACC, P_VOMEGA

log = logging.getLogger(__name__)

PACKING_DIR = Path(__file__).parent / "packings"
PREP_VERSION = "prep-6"  # bump when the protocol or a contact law changes: invalidates cached packings
# (prep-6: every contact damped to realise its e_n for its own m_eff, dem.damping)
STIFFEN_VERSION = "stiffen-qs-1"  # the stiff end (stiffen_quasistatic): in the hash only of scenes that stiffen,
# the only packings it changes (stiffen-qs-1: 3 damped quasi-static stages in place of 10 % stages and a settle)


def default_cache_dir() -> Path:
    """``$GRANFLOW_CACHE/packings`` or ``~/.cache/granflow/packings``."""
    root = os.environ.get("GRANFLOW_CACHE")
    return Path(root) / "packings" if root else Path.home() / ".cache" / "granflow" / "packings"


@dataclass
class Packing:
    """A settled bed in lab coordinates (x right, z down, z = 0 at the free surface), SI units."""

    pos: np.ndarray  # (n, 2) m
    radius: np.ndarray  # (n,) m
    mass: np.ndarray  # (n,) kg (wall particles: 0)
    kind: np.ndarray  # (n,) 0 grain, 1 wall
    vel: np.ndarray  # (n, 2) m/s
    omega: np.ndarray  # (n,) rad/s, internal sense (+x towards +z)
    attrs: dict  # hash, rho_bar (kg m-2), bed_depth (m), bed_x_min/max (m), packing_fraction, ...

    @property
    def n_grains(self) -> int:
        return int((self.kind == 0).sum())

    def save(self, path) -> Path:
        ds = xr.Dataset(
            {"x": ("particle", self.pos[:, 0], {"units": "m"}), "z": ("particle", self.pos[:, 1], {"units": "m"}),
             "v_x": ("particle", self.vel[:, 0], {"units": "m s-1"}),
             "v_z": ("particle", self.vel[:, 1], {"units": "m s-1"}),
             "omega": ("particle", self.omega, {"units": "rad s-1", "long_name": "internal sense, +x towards +z"}),
             "radius": ("particle", self.radius, {"units": "m"}), "mass": ("particle", self.mass, {"units": "kg"}),
             "kind": ("particle", self.kind.astype(np.int8), {"units": "1", "flag_meanings": "grain wall"})},
            attrs={k: v for k, v in self.attrs.items() if v is not None})
        with atomic_path(path) as tmp:
            ds.to_netcdf(tmp, engine="netcdf4")
        return Path(path)

    @classmethod
    def load(cls, path) -> Packing:
        with xr.open_dataset(path, engine="netcdf4") as ds:
            ds = ds.load()
        return cls(pos=np.column_stack([ds["x"].values, ds["z"].values]), radius=ds["radius"].values,
                   mass=ds["mass"].values, kind=ds["kind"].values.astype(np.int64),
                   vel=np.column_stack([ds["v_x"].values, ds["v_z"].values]), omega=ds["omega"].values,
                   attrs=dict(ds.attrs))


def packing_hash(scene: Scene) -> str:
    """Hash of everything that makes the packing: bed, contact, walls, preparation, time step.

    Not the intruder, the scene's name or the rest of ``[run]``: the paper's scenes of one bed and
    contact law (every intruder, every run) share one packing (:func:`packing_file`).
    """
    cfg = {k: dataclasses.asdict(getattr(scene, k)) for k in ("bed", "contact", "walls", "preparation")}
    cfg["dt_fraction"] = scene.run.dt_fraction
    cfg["skin"] = scene.run.skin
    cfg["version"] = PREP_VERSION + ("+" + STIFFEN_VERSION if stiffens(scene) else "")
    return config_hash(cfg)


def packing_file(scene: Scene, folder) -> Path:
    """Where the packing of ``scene`` is cached in ``folder``: named by its hash alone, so every scene
    with the same bed, contact and preparation finds it."""
    return Path(folder) / f"packing-{packing_hash(scene)}.nc"


def free_surface(pos, radius, kind, *, width: float, bin_width: float) -> float:
    """Depth (m) of the free surface: the median over columns of the top of the highest grain."""
    g = kind == 0
    x, top = pos[g, 0], pos[g, 1] - radius[g]
    edges = np.arange(-0.4 * width, 0.4 * width + bin_width, bin_width)
    tops = [top[(x >= a) & (x < b)].min() for a, b in zip(edges[:-1], edges[1:]) if np.any((x >= a) & (x < b))]
    if not tops:
        raise ValueError("free_surface: no grains in the central 80 % of the bed.")
    return float(np.median(tops))


def packing_fraction(pos, radius, kind, *, x_min, x_max, z_min, z_max) -> float:
    """Area fraction of grains whose centres lie in the window (m); the window should stay a few
    diameters from walls and surface."""
    g = kind == 0
    inside = g & (pos[:, 0] >= x_min) & (pos[:, 0] < x_max) & (pos[:, 1] >= z_min) & (pos[:, 1] < z_max)
    return float(np.sum(np.pi * radius[inside] ** 2) / ((x_max - x_min) * (z_max - z_min)))


STIFFEN_FACTOR = 1.1  # stiffness ratio of one stage of prep-6's dynamic stiffening (stiffen_dynamic)
QS_STAGES = 3  # geometric stages of the quasi-static stiffening (k_n 2e4 -> 8.8e6: x 7.6 a stage)
QS_DT_FRACTION = 0.1  # its step, of the stiffest collision time: no collision is resolved, only the rest state
QS_DRAG = 1.0  # its drag, of the bed's slowest angular frequency (slowest_frequency)
QS_STAGE_TOL = (0.05, 1.0)  # net force (of the weight) and RMS speed (of settle_speed) ending a stage
QS_FINAL_TOL = (0.01, 0.1)  # ... ending the last one: the bed at rest
QS_MAX_STEPS = 200_000
FIRE_DT_MAX = 2.0  # with how="fire": FIRE's largest step, of the stage's step
RATTLER_SHARE = 0.002  # fastest share of the grains left out of the settling speed


class _StageClock:
    """Wall and CPU time (s) and simulated time (s) of each preparation stage, for the packing's attrs."""

    def __init__(self):
        self.stages, self._wall, self._cpu, self._t = [], time.perf_counter(), time.process_time(), 0.0
        self.attrs_extra = {}

    def lap(self, name, eng, *, sim=None):
        """End stage ``name`` at ``eng``'s time (or after ``sim`` s simulated on engines since rebuilt)."""
        w, c = time.perf_counter(), time.process_time()
        self.stages.append((name, w - self._wall, c - self._cpu, eng.time - self._t if sim is None else sim))
        self._wall, self._cpu, self._t = w, c, eng.time

    def attrs(self) -> dict:
        out = {}
        for name, w, c, sim in self.stages:
            out[f"prep_{name}_wall_s"], out[f"prep_{name}_cpu_s"], out[f"prep_{name}_sim_s"] = w, c, sim
        out["prep_wall_s"] = sum(s[1] for s in self.stages)
        out["prep_cpu_s"] = sum(s[2] for s in self.stages)
        return {**out, **self.attrs_extra}

    def summary(self) -> str:
        return ", ".join(f"{n} {w:.0f} s wall / {c:.0f} s CPU / {sim:.3g} s simulated" for n, w, c, sim in self.stages)


def _rms_speed(eng) -> float:
    """RMS grain speed (m/s) without the fastest 0.2 % of the grains.

    A few rattlers (a grain caged between wall particles, bouncing) would otherwise decide when a
    bed of thousands is settled: one grain at 10 m/s holds a 24,000-grain bed at an RMS of 0.06 m/s.
    """
    mob = eng.kind == 0
    if not mob.any():
        return 0.0
    v2 = np.sum(eng.vel[mob] ** 2, axis=1)
    keep = v2.size - int(RATTLER_SHARE * v2.size)
    if keep < v2.size:
        v2 = np.partition(v2, keep - 1)[:keep]
    return float(np.sqrt(np.mean(v2)))


def _settle(eng, scene, *, max_time, label, bar=None):
    """Run until the RMS grain speed drops below the settling criterion; returns the time taken (s)."""
    t0 = eng.time
    check = max(1, int(2e-3 / eng.dt))  # look every 2 ms of simulated time
    while eng.time - t0 < max_time:
        eng.step(check)
        v = _rms_speed(eng)
        if bar is not None:
            vmax = float(np.sqrt(np.max(np.sum(eng.vel[eng.kind == 0] ** 2, axis=1))))
            bar.set_postfix_str(f"{label}: t={eng.time:.3f} s rms v={v:.2e} m/s (max {vmax:.2e})")
        if v < scene.preparation.settle_speed and eng.time - t0 > 0.02:
            return eng.time - t0
    log.warning("%s: %s did not reach rms speed %.3g m/s in %.3g s (now %.3g m/s); continuing",
                   scene.name, label, scene.preparation.settle_speed, max_time, _rms_speed(eng))
    return eng.time - t0


def soft_bed(scene: Scene, clock: _StageClock, bar=None):
    """The paper's protocol at the preparation stiffness: lattice, settle, vibrate, settle again.

    Returns the engine (at ``[preparation] k_n``, drag on) and the two settling times (s)."""
    p = scene.preparation
    n = grain_count(scene)
    gpos, grad, gvel = lattice(scene, n=n, seed=p.seed)
    height = -gpos[:, 1].min() + 3 * max(scene.bed.diameters)
    wpos, wrad = walls(scene, height=height)
    pos = np.vstack([gpos, wpos])
    rad = np.concatenate([grad, wrad])
    kind = np.concatenate([np.zeros(n, np.int64), np.ones(wpos.shape[0], np.int64)])
    vel = np.vstack([gvel, np.zeros_like(wpos)])
    eng = engine_for(scene, pos, vel, rad, kind, k_n=prep_stiffness(scene), drag=p.drag, energy=False)
    t_settle = _settle(eng, scene, max_time=p.max_settle_time, label="settle", bar=bar)
    clock.lap("settle", eng)
    if bar is not None:
        bar.update()
    if p.gamma > 0 and p.vibration_time > 0:
        eng.prm[P_DRAG] = 0.0  # the vibration is not damped
        omega = 2 * math.pi * p.frequency
        eng.prm[P_VACC], eng.prm[P_VOMEGA] = p.gamma * 9.81, omega
        t0 = eng.time
        chunk = max(1, int(2e-3 / eng.dt))
        while eng.time - t0 < p.vibration_time:
            eng.step(chunk)
            if bar is not None:
                bar.set_postfix_str(f"vibrate: t={eng.time:.3f} s")
        eng.prm[P_VACC] = 0.0
        eng.prm[P_DRAG] = p.drag
    clock.lap("vibrate", eng)
    if bar is not None:
        bar.update()
    t_settle2 = _settle(eng, scene, max_time=p.max_settle_time, label="settle again", bar=bar)
    clock.lap("settle_again", eng)
    if bar is not None:
        bar.update()
    return eng, t_settle, t_settle2


def prep_stiffness(scene: Scene) -> float:
    """The nondimensional stiffness the bed is prepared at (``[preparation] k_n``, else the run's)."""
    return scene.preparation.k_n if scene.preparation.k_n is not None else scene.k_n


def stiffens(scene: Scene) -> bool:
    """Whether the preparation raises the stiffness to the run's at its end."""
    return not math.isclose(prep_stiffness(scene), scene.k_n)


def stiffen_dynamic(eng, scene: Scene, clock: _StageClock, bar=None):
    """The stiff end of prep-6 (kept to compare against): 10 % stages of ~20 collision times each
    with drag, each a new engine (tangential history dropped), then a settle at the run's stiffness."""
    p = scene.preparation
    k_prep = prep_stiffness(scene)
    rad, kind = eng.ordered("rad"), eng.ordered("kind")
    # each stage raises the elastic energy at fixed overlaps by its factor; with a factor 2 a 0.7 m bed
    # blew up into a fluidised column (2,900 of 3,800 grains above 0.1 m/s) that took longer to
    # resettle than the whole preparation
    stages = max(1, int(math.ceil(abs(math.log(scene.k_n / k_prep)) / math.log(STIFFEN_FACTOR))))
    st = dict(pos=eng.ordered("pos"), vel=eng.ordered("vel"), w=eng.ordered("w"))
    t_stiff = 0.0
    for s in range(1, stages + 1):
        k_s = k_prep * (scene.k_n / k_prep) ** (s / stages)
        eng = engine_for(scene, st["pos"], st["vel"], rad, kind, k_n=k_s, drag=p.drag, omega=st["w"], energy=False)
        eng.step(int(20 / scene.run.dt_fraction))  # ~20 collision times at this stiffness
        st = dict(pos=eng.ordered("pos"), vel=eng.ordered("vel"), w=eng.ordered("w"))
        t_stiff += eng.time
    clock.lap("stiffen", eng, sim=t_stiff)
    _settle(eng, scene, max_time=p.max_settle_time, label="settle stiff", bar=bar)
    clock.lap("settle_stiff", eng)
    return eng


def set_stiffness(eng, scene: Scene, k_n: float) -> None:
    """Give ``eng`` (built by engine_for for ``scene``) the nondimensional stiffness ``k_n`` and its time
    step, in place: lists and tangential history are kept, the dashpots follow (dem.contact.dashpot)."""
    eng.k = eng.prm[P_K] = k_n * scene.m_mean * G / scene.d_mean
    eng.dt = eng.prm[P_DT] = choose_dt(scene, k_scale=k_n / scene.k_n)


def slowest_frequency(scene: Scene, k_n: float) -> float:
    """Angular frequency (rad/s) of the bed's slowest mode at the nondimensional stiffness ``k_n``: the
    column's quarter wave, pi c / (2 depth), with the sound speed of a chain of mean grains
    c = d sqrt(k / m) (m/s).  An estimate (a disordered 2D pack is slower), which sets the drag of
    :func:`stiffen_quasistatic` to damp that mode about critically."""
    c = scene.d_mean * math.sqrt(k_n * G / scene.d_mean)  # sqrt(k / m) with k = k_n m g / d
    return math.pi * c / (2.0 * scene.bed.depth)


def stiffen_quasistatic(eng, scene: Scene, clock: _StageClock, bar=None, *, how: str = "damped"):
    """The stiff end (STIFFEN_VERSION): the stiffness raised in place in ``QS_STAGES`` geometric stages
    (lists and tangential history kept), each relaxed to rest at a step of ``QS_DT_FRACTION`` of the
    stiffest collision time: by a drag of ``QS_DRAG`` times the bed's slowest frequency
    (:func:`slowest_frequency`, dem.relax.damped_relax), or with ``how="fire"`` by FIRE
    (dem.relax.fire_relax).  An intermediate stage ends at ``QS_STAGE_TOL`` (net force of the weight,
    RMS speed of ``[preparation] settle_speed``), the last at ``QS_FINAL_TOL``.  Returns the engine at
    the run's stiffness and step, drag off."""
    p = scene.preparation
    k_prep = prep_stiffness(scene)
    eng.prm[P_DRAG] = 0.0
    steps = 0
    for s in range(1, QS_STAGES + 1):
        k_s = k_prep * (scene.k_n / k_prep) ** (s / QS_STAGES)
        set_stiffness(eng, scene, k_s)
        dt_run = eng.dt
        eng.dt = eng.prm[P_DT] = choose_dt(scene, fraction=QS_DT_FRACTION, k_scale=k_s / scene.k_n)
        ftol, vtol = QS_FINAL_TOL if s == QS_STAGES else QS_STAGE_TOL
        kw = dict(force_tol=ftol, speed_tol=vtol * p.settle_speed, max_steps=QS_MAX_STEPS, share=RATTLER_SHARE)
        if how == "fire":
            res = fire_relax(eng, dt_max=FIRE_DT_MAX * eng.dt, **kw)
        else:
            res = damped_relax(eng, drag=QS_DRAG * slowest_frequency(scene, k_s), **kw)
        eng.dt = eng.prm[P_DT] = dt_run
        steps += res["steps"]
        log.info("%s: stiffening stage %d/%d (%s) at k_n = %.3g: %s", scene.name, s, QS_STAGES, how, k_s, res)
        if bar is not None:
            bar.set_postfix_str(f"stiffen {s}/{QS_STAGES}: {res['steps']} steps, net force {res['force']:.2e}")
        if s == QS_STAGES and not res["converged"]:
            log.warning("%s: the stiffened bed did not come to rest (%s)", scene.name, res)
    clock.lap("stiffen", eng)
    clock.attrs_extra["prep_stiffen_steps"] = steps
    return eng


def build_packing(scene: Scene, *, progress: bool = False, stiffen: str = "quasistatic") -> Packing:
    """Prepare the settled bed of ``scene`` (no cache; see :func:`prepare`).

    ``stiffen`` is the stiff end of a scene prepared softer than it runs: "quasistatic" (the protocol,
    :func:`stiffen_quasistatic`) or "dynamic" (prep-6's, :func:`stiffen_dynamic`; benchmarks only: its
    packing is not what the hash names)."""
    from tqdm.auto import tqdm

    if stiffen not in ("quasistatic", "dynamic"):
        raise ValueError(f"build_packing: stiffen={stiffen!r}; use 'quasistatic' or 'dynamic'.")
    clock = _StageClock()
    n = grain_count(scene)
    bar = tqdm(total=4, desc=f"prepare {scene.name} ({n} grains)", disable=not progress, leave=False)
    eng, t_settle, t_settle2 = soft_bed(scene, clock, bar)
    if stiffens(scene):
        eng = (stiffen_quasistatic if stiffen == "quasistatic" else stiffen_dynamic)(eng, scene, clock, bar)
    bar.update()
    bar.close()
    return finish(eng, scene, clock, t_settle=t_settle, t_settle2=t_settle2)


def finish(eng, scene: Scene, clock: _StageClock, *, t_settle: float, t_settle2: float) -> Packing:
    """The Packing of a prepared engine: lab coordinates (z = 0 at the free surface), fraction, attrs."""
    n = grain_count(scene)
    pos = eng.ordered("pos")
    rad_o = eng.ordered("rad")
    kind_o = eng.ordered("kind")
    z_s = free_surface(pos, rad_o, kind_o, width=scene.bed.width, bin_width=3 * max(scene.bed.diameters))
    pos[:, 1] -= z_s
    depth = -z_s  # the bottom's inner face was at z = 0 in box coordinates
    dm = scene.d_mean
    phi = packing_fraction(pos, rad_o, kind_o, x_min=-0.5 * scene.bed.width + 4 * dm,
                           x_max=0.5 * scene.bed.width - 4 * dm, z_min=4 * dm, z_max=depth - 4 * dm)
    mass = np.where(kind_o == 0, grain_mass(scene, rad_o), 0.0)
    rho_bar = float(mass.sum() / (scene.bed.width * depth))
    attrs = {"hash": packing_hash(scene), "scene": scene.name, "rho_bar": rho_bar, "rho_bar_units": "kg m-2",
             "bed_depth": depth, "bed_width": scene.bed.width, "bed_x_min": -0.5 * scene.bed.width,
             "bed_x_max": 0.5 * scene.bed.width, "packing_fraction": phi, "n_grains": n,
             "settle_time_s": t_settle, "settle_again_time_s": t_settle2, "k_n_prep": prep_stiffness(scene),
             "granflow_version": granflow_version(), **clock.attrs()}
    log.info("%s: prepared %d grains, depth %.4g m, packing fraction %.3f; stages %s", scene.name, n, depth, phi,
             clock.summary())
    return Packing(pos=pos, radius=rad_o, mass=mass, kind=kind_o, vel=eng.ordered("vel"),
                   omega=eng.ordered("w"), attrs=attrs)


def cached_packing_path(scene: Scene, *, cache_dir=None) -> Path | None:
    """The path of the cached packing of ``scene`` if one exists (shipped first, then the cache)."""
    h = packing_hash(scene)
    for folder in (PACKING_DIR, Path(cache_dir) if cache_dir else default_cache_dir()):
        # by hash (shared); by scene name and hash, or shipped by name, as older granflow saved them
        for cand in (packing_file(scene, folder), folder / f"{scene.name}-{h}.nc", folder / f"{scene.name}.nc"):
            if cand.exists():
                try:
                    with xr.open_dataset(cand, engine="netcdf4") as ds:
                        if ds.attrs.get("hash") == h:
                            return cand
                except OSError:
                    log.warning("%s: unreadable cached packing, ignoring it", cand)
    return None


def prepare(scene: Scene, *, cache_dir=None, progress: bool = False, force: bool = False) -> Packing:
    """The settled packing of ``scene``, from the cache when the same inputs made one before.

    Parameters
    ----------
    scene : Scene
    cache_dir : path, optional
        Where packings are cached (default :func:`default_cache_dir`); shipped packings in
        ``dem/packings`` are looked up first.
    progress : bool
        Draw a tqdm bar.
    force : bool
        Rebuild even if a cached packing exists.
    """
    if not force:
        hit = cached_packing_path(scene, cache_dir=cache_dir)
        if hit is not None:
            log.info("%s: using cached packing %s", scene.name, hit)
            pk = Packing.load(hit)
            pk.attrs["cache_hit"] = 1
            return pk
    pk = build_packing(scene, progress=progress)
    folder = Path(cache_dir) if cache_dir else default_cache_dir()
    path = packing_file(scene, folder)
    pk.save(path)
    log.info("%s: packing cached at %s", scene.name, path)
    pk.attrs["cache_hit"] = 0
    pk.attrs["path"] = str(path)
    return pk
