"""Known displacement fields (pixels per frame pair) with the exact displacement at any point.

Convention (what every test and benchmark compares PIV against): ``displacement(col, row)``
is the displacement, from frame a to frame b, of the material point that sits at ``(col, row)``
at the **middle** of the pair.  :meth:`Flow.positions` gives that point's positions in frame a
and in frame b; the image generators in :mod:`synthetic_data.pairs` place particles with it,
so the truth holds exactly (central-difference semantics, what PIV window centres measure).

Coordinates are pixel columns (rightward) and rows (downward); rotation angles are
counterclockwise as the picture is viewed, like the trajectory's ``angle``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Flow", "Uniform", "SimpleShear", "SolidRotation", "CylinderFlow"]


def _rotate(dc, dr, angle):
    """Rotate offsets (dc, dr) (px) counterclockwise as viewed (rows down) by ``angle`` (rad)."""
    c, s = np.cos(angle), np.sin(angle)
    return dc * c + dr * s, -dc * s + dr * c


def _finite(name, *vals):
    for v in vals:
        if not np.all(np.isfinite(np.asarray(v, float))):
            raise ValueError(f"{name} needs finite parameters, got {vals!r}.")


class Flow:
    """Base class: subclasses define :meth:`positions` (and :meth:`advance` when they are steady)."""

    steady = True

    def positions(self, col, row):
        """Frame-a and frame-b positions (px) of the material points at ``(col, row)`` at mid-pair.

        Returns ``(col_a, row_a, col_b, row_b)``; NaN where the flow is undefined (masked).
        """
        col, row = np.asarray(col, float), np.asarray(row, float)
        ca, ra = self.advance(col, row, -0.5)
        cb, rb = self.advance(col, row, 0.5)
        return ca, ra, cb, rb

    def advance(self, col, row, t):
        """Exact flow map: where the material point at ``(col, row)`` is after ``t`` frames (px)."""
        raise ValueError(f"{type(self).__name__} has no exact flow map over several frames; "
                         "use it for image pairs only, or pick Uniform, SimpleShear or SolidRotation.")

    def displacement(self, col, row):
        """Exact displacement (dcol, drow) in px from frame a to frame b of the point at mid-pair."""
        ca, ra, cb, rb = self.positions(col, row)
        return cb - ca, rb - ra

    def rotation(self, col, row, *, h=0.5):
        """Local rigid rotation (rad per frame pair, counterclockwise as viewed) at ``(col, row)``.

        Half the vorticity of the displacement field, ``(d dcol/d row - d drow/d col) / 2``, by central
        differences over ``h`` px; exact for linear fields.
        """
        col, row = np.asarray(col, float), np.asarray(row, float)
        dc_up, _ = self.displacement(col, row + h)
        dc_dn, _ = self.displacement(col, row - h)
        _, dr_rt = self.displacement(col + h, row)
        _, dr_lf = self.displacement(col - h, row)
        return 0.5 * ((dc_up - dc_dn) - (dr_rt - dr_lf)) / (2 * h)

    def mask(self, shape):
        """Boolean image (rows, columns): True where the flow is undefined (e.g. inside a cylinder)."""
        return np.zeros(tuple(shape), dtype=bool)

    def max_displacement(self, shape) -> float:
        """Largest displacement magnitude (px) on a 9 x 9 lattice covering ``shape``, for margins."""
        r, c = np.meshgrid(np.linspace(0, shape[0] - 1, 9), np.linspace(0, shape[1] - 1, 9), indexing="ij")
        dc, dr = self.displacement(c, r)
        m = np.hypot(dc, dr)
        return float(np.nanmax(m)) if np.isfinite(m).any() else 0.0


@dataclass(frozen=True)
class Uniform(Flow):
    """Uniform translation by ``(dcol, drow)`` px per frame (sub-pixel values welcome)."""

    dcol: float = 0.0
    drow: float = 0.0

    def __post_init__(self):
        _finite("Uniform", self.dcol, self.drow)

    def advance(self, col, row, t):
        return np.asarray(col, float) + t * self.dcol, np.asarray(row, float) + t * self.drow

    def displacement(self, col, row):
        shape = np.broadcast(np.asarray(col), np.asarray(row)).shape
        return np.full(shape, float(self.dcol)), np.full(shape, float(self.drow))

    def rotation(self, col, row, *, h=0.5):
        return np.zeros(np.broadcast(np.asarray(col), np.asarray(row)).shape)


@dataclass(frozen=True)
class SimpleShear(Flow):
    """Simple shear: ``dcol = rate (row - center_row)``, ``drow = 0`` (rate in px per px per frame).

    Rows below the centre (larger rows) move right for ``rate > 0``: a counterclockwise local
    rotation of ``rate / 2`` per frame, as viewed.
    """

    rate: float = 0.02
    center_row: float = 511.5

    def __post_init__(self):
        _finite("SimpleShear", self.rate, self.center_row)

    def advance(self, col, row, t):
        row = np.asarray(row, float)
        return np.asarray(col, float) + t * self.rate * (row - self.center_row), row.copy()

    def rotation(self, col, row, *, h=0.5):
        return np.full(np.broadcast(np.asarray(col), np.asarray(row)).shape, 0.5 * self.rate)


@dataclass(frozen=True)
class SolidRotation(Flow):
    """Rigid rotation by ``omega`` rad per frame (counterclockwise as viewed) about ``center`` (col, row) px."""

    omega: float = 0.005
    center: tuple = (511.5, 511.5)

    def __post_init__(self):
        _finite("SolidRotation", self.omega, *self.center)

    def advance(self, col, row, t):
        dc, dr = _rotate(np.asarray(col, float) - self.center[0], np.asarray(row, float) - self.center[1],
                         self.omega * t)
        return self.center[0] + dc, self.center[1] + dr

    def rotation(self, col, row, *, h=0.5):
        return np.full(np.broadcast(np.asarray(col), np.asarray(row)).shape, float(self.omega))


@dataclass(frozen=True)
class CylinderFlow(Flow):
    """Potential flow of a fluid around a cylinder moving through it, in the lab frame.

    The cylinder (radius ``radius`` px, centre ``center`` (col, row) px at mid-pair) moves by
    ``speed`` px per frame along the unit vector ``direction`` (col, row; default straight down,
    like the intruder).  The fluid moves with the dipole field of the moving cylinder: in axes turned so
    that the motion is along +col, ``dcol - i drow = U a^2 / q^2`` with ``q`` the complex offset from the
    centre (the lab-frame potential ``-U a^2 / q``).  The displacement has magnitude ``speed`` at the cylinder
    surface and decays as ``(a / r)^2``.
    Inside the cylinder the flow is undefined: NaN displacement, True in :meth:`mask`.
    """

    radius: float = 80.0
    speed: float = 4.0
    center: tuple = (511.5, 511.5)
    direction: tuple = (0.0, 1.0)
    steady = False

    def __post_init__(self):
        _finite("CylinderFlow", self.radius, self.speed, *self.center, *self.direction)
        if self.radius <= 0:
            raise ValueError(f"CylinderFlow radius={self.radius!r} px must be > 0.")
        n = float(np.hypot(*self.direction))
        if n == 0:
            raise ValueError("CylinderFlow direction must be a non-zero (col, row) vector.")
        object.__setattr__(self, "direction", (self.direction[0] / n, self.direction[1] / n))

    def velocity(self, col, row):
        """Fluid displacement per frame (dcol, drow) px at ``(col, row)`` with the cylinder at ``center``."""
        q = (np.asarray(col, float) - self.center[0]) + 1j * (np.asarray(row, float) - self.center[1])
        e = self.direction[0] + 1j * self.direction[1]
        qp = q / e                                  # coordinates with the motion along +real
        with np.errstate(divide="ignore", invalid="ignore"):
            w = np.conj(self.speed * self.radius ** 2 / qp ** 2) * e   # u + i v in the lab axes
        inside = np.abs(q) < self.radius
        w = np.where(inside, np.nan + 0j, w)
        return w.real, w.imag

    def positions(self, col, row):
        col, row = np.asarray(col, float), np.asarray(row, float)
        dc, dr = self.velocity(col, row)
        return col - 0.5 * dc, row - 0.5 * dr, col + 0.5 * dc, row + 0.5 * dr

    def displacement(self, col, row):
        return self.velocity(col, row)

    def cylinder_positions(self):
        """Cylinder centre (col, row) px in frame a and in frame b."""
        hc, hr = 0.5 * self.speed * self.direction[0], 0.5 * self.speed * self.direction[1]
        return (self.center[0] - hc, self.center[1] - hr), (self.center[0] + hc, self.center[1] + hr)

    def mask(self, shape):
        r, c = np.indices(tuple(shape))
        return np.hypot(c - self.center[0], r - self.center[1]) < self.radius
