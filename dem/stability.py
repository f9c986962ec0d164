"""Time-step selection and the stability check of the stiffest contact.

The time step is ``dt_fraction`` times the collision time of the stiffest contact, the pair of
the two lightest grains (``m_eff = m_small / 2``):  ``tau_s = pi sqrt(m_eff / k_eff)``, with
``k_eff = k`` for the linear law and, for Hertz, the tangent stiffness ``1.5 k h`` at the
calibration overlap of 1 % of d (``h`` the Hertz factor of a mean pair there).  Velocity Verlet
on an undamped spring is stable for ``omega dt < 2``; with friction the tangential spring
coupled to rotation (solid disks) is ``sqrt(3 k_t / k)`` times faster than the normal one, so the
largest stable fraction is ``2 / (pi max(1, sqrt(3 k_t / k)))`` (0.40 for k_t / k = 6/7).
The engine refuses fractions above :data:`REFUSE_MARGIN` of that bound and warns above
:data:`WARN_FRACTION`, where a collision is resolved by fewer than 10 steps.
"""

from __future__ import annotations

import logging
import math

log = logging.getLogger(__name__)

WARN_FRACTION = 0.1
REFUSE_MARGIN = 0.75  # measured: 0.35 of the stiffest time (0.88 of the bound) blew up, 0.3 did not
HERTZ_REF_OVERLAP = 0.01  # of d: where the Hertz tangent stiffness is evaluated


class StabilityError(ValueError):
    """A time step the integrator cannot take; the message gives the safe value."""


def stiffest_collision_time(scene) -> float:
    """Undamped collision time (s) of the stiffest contact in the scene."""
    m_small = float(min(scene.grain_masses))
    k_eff = scene.k
    if scene.contact.model == "hertz":
        k_eff *= 1.5 * math.sqrt(0.5 * HERTZ_REF_OVERLAP)
    return math.pi * math.sqrt(0.5 * m_small / k_eff)


def stable_fraction(scene) -> float:
    """Largest dt / tau_s for which velocity Verlet is stable (undamped bound)."""
    ratio = math.sqrt(3.0 * scene.contact.k_t_ratio) if scene.friction else 1.0
    return 2.0 / (math.pi * max(1.0, ratio))


def choose_dt(scene, *, fraction: float | None = None, k_scale: float = 1.0) -> float:
    """Time step (s) for ``scene`` (``fraction`` defaults to ``[run] dt_fraction``).

    ``k_scale`` rescales the stiffness (preparation at a softer k_n).  Raises
    :class:`StabilityError` naming the safe fraction when the step would be unstable; logs a
    warning in the marginal range.
    """
    frac = scene.run.dt_fraction if fraction is None else float(fraction)
    bound = stable_fraction(scene)
    where = scene.path or scene.name
    if not frac > 0:
        raise StabilityError(f"{where}: [run] dt_fraction = {frac!r} must be positive (default 0.02).")
    if frac > REFUSE_MARGIN * bound:
        raise StabilityError(
            f"{where}: [run] dt_fraction = {frac:.3g} is beyond the stability bound {bound:.3g} of the "
            f"stiffest contact; use dt_fraction <= {REFUSE_MARGIN * bound:.3g} (0.02 is the accurate default).")
    if frac > WARN_FRACTION:
        log.warning("%s: dt_fraction = %.3g resolves a collision with fewer than %d steps: stable, but "
                       "restitution and collision time are off by more than 1 %%; 0.02 is accurate.",
                       where, frac, int(1 / frac))
    return frac * stiffest_collision_time(scene) / math.sqrt(k_scale)
