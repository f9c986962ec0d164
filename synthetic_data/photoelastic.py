"""The photoelastic image model: a disk's stress field from its contact forces, and what a polariscope shows.

Physics (docs/physics.md §8, "The photoelastic image model"):

- **Stress.** A 2D disk of radius R and thickness t loaded at boundary points by forces F_k (a normal,
  compressive-positive component and a tangential one) carries the superposition of the Flamant
  point-load fields, each purely radial from its load point P_k,
  ``sigma = -(2 / (pi t)) (F_k . r) r r^T / |r|^4`` with ``r = p - P_k``, plus the uniform tension
  ``(sum_k F_n,k) / (2 pi R t)`` that makes the rim traction-free.  The rim is exactly traction-free
  when the loads balance (net force and torque zero); otherwise the residual is the net load spread
  uniformly over the rim (what a disk that accelerates feels as its inertia).
- **Optics.** The isochromatic fringe order is ``N = t (sigma_1 - sigma_2) / f_sigma`` (stress-optic law,
  material fringe value f_sigma in N/m); a circular polariscope shows ``I0 sin^2(pi N)`` in dark field and
  ``I0 cos^2(pi N)`` in bright field.  In white light f_sigma grows with the wavelength
  (``f_sigma = lambda / C``), so each colour channel sees its own order ``N lambda_ref / lambda``.
  Thickness cancels in N: only the loads (N), f_sigma (N/m) and lengths enter.
- **Forces from a simulation.** :func:`contact_forces` finds contacts by overlap and returns the elastic
  normal force of each (linear ``k x`` or the DEM's Hertz form), with the contact angle on each disk.

Angles are positive counterclockwise as viewed (x right, z down; docs/design.md "Rotation sense"): the
contact at angle ``beta`` sits at ``centre + R (cos beta, -sin beta)`` in (x, z), and a positive tangential
force points along ``(-sin beta, -cos beta)`` (counterclockwise about the centre).

Rendering (:func:`render_disks`) evaluates the field at s x s sub-samples of every pixel inside each disk
(pixel integration), at a cost of (disk pixels) x s^2 x (contacts of that disk); edges keep the exact
area coverage of :mod:`synthetic_data.render`.  :mod:`synthetic_data.sensor` turns the irradiance into
camera counts.
"""

from __future__ import annotations

import logging

import numpy as np

from .render import PSM1_FRINGE_VALUE

__all__ = ["disk_stress", "fringe_order_field", "polariscope"]

log = logging.getLogger(__name__)

REFERENCE_WAVELENGTH = 546e-9  # m: the mercury green line, at which fringe values are usually quoted


# --------------------------------------------------------------------------- stress field
def _load_vectors(angle, normal, tangent):
    """Load points (unit circle) and force vectors on the disk, (x, z) components."""
    c, s = np.cos(angle), np.sin(angle)
    # outward normal (c, -s); counterclockwise tangent (-s, -c); force = -F_n n + F_t t
    return c, -s, -normal * c - tangent * s, normal * s - tangent * c


def disk_stress(x, z, radius, angle, normal, tangent=None, *, thickness):
    """Plane stress (Pa) at points of a disk loaded by boundary point forces.

    Parameters
    ----------
    x, z : arrays (any broadcastable shape)
        Points relative to the disk centre (m), x right, z down.
    radius : float
        Disk radius R (m).
    angle : array (m,)
        Contact angles (rad), counterclockwise as viewed from +x.
    normal : array (m,)
        Normal force of each contact (N), compressive positive.
    tangent : array (m,), optional
        Tangential force (N), counterclockwise positive; default 0.
    thickness : float
        Disk thickness t (m).

    Returns
    -------
    sxx, szz, sxz : arrays of the points' shape (Pa), tension positive.  Infinite at a load point.
    """
    angle = np.atleast_1d(np.asarray(angle, float))
    normal = np.broadcast_to(np.asarray(normal, float), angle.shape)
    tangent = np.zeros_like(angle) if tangent is None else np.broadcast_to(np.asarray(tangent, float), angle.shape)
    if not (np.isfinite(radius) and radius > 0 and np.isfinite(thickness) and thickness > 0):
        raise ValueError(f"radius={radius!r} and thickness={thickness!r} must be positive lengths (m).")
    x, z = np.broadcast_arrays(np.asarray(x, float), np.asarray(z, float))
    px, pz, fx, fz = _load_vectors(angle, normal, tangent)
    rx = x[..., None] - radius * px
    rz = z[..., None] - radius * pz
    r2 = rx * rx + rz * rz
    with np.errstate(divide="ignore", invalid="ignore"):
        w = (fx * rx + fz * rz) / (r2 * r2)
    k = -2.0 / (np.pi * thickness)
    p0 = normal.sum() / (2.0 * np.pi * radius * thickness)   # the uniform term: rim traction-free
    return (k * (w * rx * rx).sum(-1) + p0, k * (w * rz * rz).sum(-1) + p0, k * (w * rx * rz).sum(-1))


def fringe_order_field(sxx, szz, sxz, *, thickness, fringe_value=PSM1_FRINGE_VALUE):
    """Isochromatic fringe order ``N = t (sigma_1 - sigma_2) / f_sigma`` (1) of a plane stress (Pa)."""
    return thickness * np.sqrt((np.asarray(sxx) - szz) ** 2 + 4.0 * np.asarray(sxz) ** 2) / fringe_value


def polariscope(order, *, field="dark", i0=1.0):
    """Circular-polariscope intensity of a fringe order (1): ``I0 sin^2(pi N)`` (dark) or ``I0 cos^2`` (bright)."""
    if field not in ("dark", "bright"):
        raise ValueError(f"field={field!r}: use 'dark' or 'bright'.")
    s = np.sin(np.pi * np.asarray(order, float)) ** 2
    return i0 * (s if field == "dark" else 1.0 - s)
