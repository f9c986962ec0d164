"""Geometry of a scene: wall particles, the initial lattice, and the Engine a scene describes."""

from __future__ import annotations

import math

import numpy as np

from dem.contact import pair_tables
from dem.engine import Engine
from dem.scene import G, Scene
from dem.stability import choose_dt

PACKING_GUESS = 0.82  # 2D random packing of bidisperse disks: sets the grain count for a target depth


def grain_count(scene: Scene) -> int:
    """Number of grains that fill the bed to ``[bed] depth`` at a packing fraction of 0.82."""
    d = np.asarray(scene.bed.diameters)
    area = float(np.dot(np.pi * d ** 2 / 4.0, scene.bed.fractions))
    return max(1, int(round(PACKING_GUESS * scene.bed.width * scene.bed.depth / area)))


def walls(scene: Scene, *, height: float) -> tuple[np.ndarray, np.ndarray]:
    """Centres (m) and radii (m) of the fixed particles of the left, right and bottom walls.

    Box coordinates: inner wall faces at x = +-width/2, the bottom's inner face at z = 0, the
    walls rising to z = -height.  Touching particles, so no grain slips through.
    """
    dw = scene.wall_diameter
    r = 0.5 * dw
    half = 0.5 * scene.bed.width
    nz = int(math.ceil(height / dw)) + 1
    zs = -np.arange(nz) * dw + r  # from the bottom row up
    nxb = int(math.ceil((2 * half + 2 * dw) / dw)) + 1
    xb = np.linspace(-half - r, half + r, nxb)
    left = np.column_stack([np.full(nz, -half - r), zs])
    right = np.column_stack([np.full(nz, half + r), zs])
    bottom = np.column_stack([xb[1:-1], np.full(nxb - 2, r)])
    pos = np.vstack([left, right, bottom])
    return pos, np.full(pos.shape[0], r)


def lattice(scene: Scene, *, n: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Grains on a rectangular lattice with random sizes and random velocities.

    Returns centres (m, box coordinates as in :func:`walls`), radii (m) and velocities (m/s,
    Gaussian with RMS speed ``[preparation] initial_speed``), from ``np.random.default_rng(seed)``.
    """
    rng = np.random.default_rng(seed)
    dmax = max(scene.bed.diameters)
    a = 1.05 * dmax
    ncol = max(1, int(scene.bed.width / a))
    x0 = -0.5 * (ncol - 1) * a
    idx = np.arange(n)
    pos = np.column_stack([x0 + (idx % ncol) * a, -(0.5 * a + (idx // ncol) * a)])
    species = rng.choice(len(scene.bed.diameters), size=n, p=np.asarray(scene.bed.fractions) / sum(scene.bed.fractions))
    rad = 0.5 * np.asarray(scene.bed.diameters)[species]
    vel = rng.normal(scale=scene.preparation.initial_speed / math.sqrt(2), size=(n, 2))
    return pos, rad, vel


def grain_mass(scene: Scene, rad) -> np.ndarray:
    """Mass (kg) of disks of radius ``rad`` (m): density x area x thickness."""
    return scene.bed.density * scene.bed.thickness * np.pi * np.asarray(rad) ** 2


def engine_for(scene: Scene, pos, vel, rad, kind, *, k_n: float | None = None, dt_fraction=None,
               drag: float = 0.0, intruder: dict | None = None, omega=None, angle=None, box=None,
               threads=None, energy: bool | None = None, sleep_every: int | None = None,
               friction: bool | None = None, grain_friction: bool | None = None) -> Engine:
    """The Engine of ``scene`` for these particles (SI units).

    ``k_n`` overrides the scene's stiffness (preparation); the time step follows it.  ``energy``
    (default ``[run] energy``) books the dissipated energy.  ``sleep_every`` (steps per output
    frame: the impact run's) turns on the scene's sleeping grains when ``[run] sleep = "on"``.
    ``friction`` overrides the scene's tangential-history switch (benchmarks: True at mu = 0), and
    ``grain_friction`` whether grain–grain and grain–intruder pairs take the tangential law when the
    scene's grains are frictionless (benchmarks: True, the history on every pair as before).
    """
    k_n = scene.k_n if k_n is None else float(k_n)
    k_scale = k_n / scene.k_n
    dt = choose_dt(scene, fraction=dt_fraction, k_scale=k_scale)
    en, mu = pair_tables(e_n=scene.contact.e_n, mu=scene.contact.mu, wall_e_n=scene.walls.e_n,
                         wall_mu=scene.walls.mu)
    mass = np.where(np.asarray(kind) == 0, grain_mass(scene, rad), 1.0)
    r = scene.run
    sleep = None
    if sleep_every is not None and r.sleep == "on":
        sleep = dict(speed=r.sleep_speed, force=r.sleep_force, frames=r.sleep_frames, every=int(sleep_every),
                     reach=r.sleep_reach, wake_speed=r.wake_speed)
    return Engine(pos, vel, rad, mass, kind, k=k_n * scene.m_mean * G / scene.d_mean, dt=dt, e_n=en, mu=mu,
                  d_mean=scene.d_mean, hertz=scene.contact.model == "hertz",
                  friction=scene.friction if friction is None else friction,
                  k_t_ratio=scene.contact.k_t_ratio, gamma_t_ratio=scene.contact.gamma_t_ratio,
                  ending=scene.contact.ending, gravity=(0.0, G), skin=scene.run.skin * scene.d_mean,
                  intruder=intruder, omega=omega, angle=angle, drag=drag, box=box, threads=threads,
                  energy=scene.run.energy == "on" if energy is None else energy, sleep=sleep,
                  grain_friction=grain_friction)
