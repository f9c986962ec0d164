"""Head-on binary collisions of every pair type on the Engine: the restitution it realises (docs/physics.md §2).

Gravity and friction off, one body moving along +x into another at rest; the restitution is read
after the contact has ended.  Pair types: grain–grain of each size combination of a bidisperse bed,
grain–wall (a fixed wall particle: m_eff the grain's mass), grain–intruder (m_eff = m M / (m + M))
and intruder–wall (m_eff the intruder's).  Used by tests/dem/test_restitution.py and
benchmarks/dem_restitution.py, so both measure the same collision.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from dem.contact import pair_tables
from dem.engine import Engine

PAIRS = ("small-small", "small-large", "large-large", "small-wall", "large-wall", "small-intruder",
         "large-intruder", "intruder-wall")


@dataclass(frozen=True)
class Bodies:
    """The colliding bodies (SI): the shipped scenes' grain sizes 4.3 / 6.0 mm, disks of 1200 kg m-3
    and 3.18 mm thickness, wall particles of the mean diameter, an intruder of twice the mean diameter
    and 10 mean grain masses (a scene's, 200 times heavier, overlaps a wall particle by 20 % of its
    diameter at 3 m/s with this k), k_n = 1e6 (linear; the Hertz prefactor 14.1 times it, as
    docs/physics.md §2 gives for the same force at 1 % compression)."""

    d_small: float = 0.0043
    d_large: float = 0.0060
    areal_density: float = 1200.0 * 0.00318  # kg m-2
    intruder_radius: float = 0.00515
    intruder_mass: float = 10 * 1200.0 * 0.00318 * math.pi * 0.00515 ** 2 / 4
    k_n: float = 1.0e6

    @property
    def d_mean(self) -> float:
        return 0.5 * (self.d_small + self.d_large)

    def mass(self, d: float) -> float:
        return self.areal_density * math.pi * d * d / 4.0

    def k(self, hertz: bool) -> float:
        """The law's k (N/m) from k_n with the mean grain's mass and diameter."""
        k = self.k_n * self.mass(self.d_mean) * 9.81 / self.d_mean
        return k / math.sqrt(0.005) if hertz else k

    def dt(self, hertz: bool, fraction: float = 1 / 50) -> float:
        """``fraction`` of the stiffest contact's collision time (two small grains; Hertz at 3 m/s)."""
        meff = 0.5 * self.mass(self.d_small)
        if not hertz:
            return fraction * math.pi * math.sqrt(meff / self.k(False))
        kh = self.k(True) * math.sqrt(0.5 * self.d_small) / self.d_mean  # F = kh x^1.5
        return fraction * 2.9432 * (1.25 * meff / kh) ** 0.4 * 3.0 ** -0.2


def collide(pair: str, e_n: float, v0: float, *, ending: str = "force", hertz: bool = False,
            bodies: Bodies = Bodies(), fraction: float = 1 / 50) -> tuple[float, int]:
    """Restitution of ``pair`` (one of :data:`PAIRS`) at approach speed ``v0`` (m/s) with the
    scene's ``e_n`` for every pair type, and the steps the contact lasted."""
    if pair not in PAIRS:
        raise ValueError(f"pair={pair!r}; use one of {', '.join(PAIRS)}.")
    b = bodies
    dt = b.dt(hertz, fraction)
    en, mu = pair_tables(e_n=e_n, mu=0.0, wall_e_n=e_n, wall_mu=0.0)
    left, right = pair.split("-")
    size = {"small": b.d_small, "large": b.d_large, "wall": b.d_mean}
    gap = 1.37 * v0 * dt  # the contact begins within two steps, between two samples
    intruder = None
    if right == "intruder":
        d = size[left]
        pos, vel, rad, kind = [[0.0, 0.0]], [[v0, 0.0]], [d / 2], [0]
        intruder = dict(x=d / 2 + b.intruder_radius + gap, z=0.0, radius=b.intruder_radius, mass=b.intruder_mass)
    elif left == "intruder":
        pos, vel, rad, kind = [[0.0, 0.0]], [[0.0, 0.0]], [b.d_mean / 2], [1]
        intruder = dict(x=-(b.d_mean / 2 + b.intruder_radius + gap), z=0.0, v_x=v0, radius=b.intruder_radius,
                        mass=b.intruder_mass)
    else:
        d0, d1 = size[left], size[right]
        pos, vel = [[0.0, 0.0], [(d0 + d1) / 2 + gap, 0.0]], [[v0, 0.0], [0.0, 0.0]]
        rad, kind = [d0 / 2, d1 / 2], [0, 1 if right == "wall" else 0]
    mass = [b.mass(2 * r) for r in rad]
    eng = Engine(pos, vel, rad, mass, kind, k=b.k(hertz), dt=dt, e_n=en, mu=mu, d_mean=b.d_mean, hertz=hertz,
                 friction=False, gravity=(0.0, 0.0), ending=ending, intruder=intruder)

    def speeds():  # (left body, right body) along x
        v = eng.ordered("vel")[:, 0]
        if right == "intruder":
            return v[0], eng.u[0]
        if left == "intruder":
            return eng.u[0], 0.0
        return v[0], v[1]

    def touching():
        return bool(np.any(eng.frc[eng.kind == 0] != 0.0) or np.any(eng.ifrc != 0.0))

    a, c = speeds()
    before = c - a
    steps = 0
    for _ in range(int(50 / fraction)):
        eng.step(1)
        steps += touching()
        if steps and not touching():
            break
    else:
        raise RuntimeError(f"{pair}: the contact never ended")
    a, c = speeds()
    return (c - a) / -before, steps
