"""Time-step selection, and the stability guard: what a large overlap or a runaway state means.

The time step is ``dt_fraction`` times the collision time of the stiffest contact, the pair of
the two lightest grains (``m_eff = m_small / 2``):  ``tau_s = pi sqrt(m_eff / k_eff)``, with
``k_eff = k`` for the linear law and, for Hertz, the tangent stiffness ``1.5 k h`` at the
calibration overlap of 1 % of d (``h`` the Hertz factor of a mean pair there).  Every other pair
type has a larger m_eff at the same k (grain–wall: the grain's mass; grain–intruder: about the
grain's; intruder–wall and a grain pinched under the intruder: the intruder's), so a longer
collision time: ``tau_s`` is the shortest.  Velocity Verlet on an undamped spring is stable for
``omega dt < 2``; with friction the tangential spring coupled to rotation (solid disks) is
``sqrt(3 k_t / k)`` times faster than the normal one, so the pair's bound is
``2 / (pi max(1, sqrt(3 k_t / k)))`` (0.40 for k_t / k = 6/7).  A dense bed's collective modes are
faster than one pair's: measured on the test_small beds (0.05 s of impact, energy growth), the
frictional bed went unstable at 0.27 (0.69 of the bound; 0.25 was stable), the frictionless one
(walls frictional) at 0.41.  So the engine refuses fractions above :data:`REFUSE_MARGIN` = 0.55 of
the bound (0.22) and warns above :data:`WARN_FRACTION`, where a collision is resolved by fewer
than 10 steps.

The guard (the engine calls :func:`overlap_tripped` when the stepper reports an overlap beyond its
current bound).  A large overlap alone is not an instability: a grain pinched between a heavy
intruder and the floor is compressed by the intruder's momentum, ``x ~ v sqrt(M / k)``, 17 times
the grain pair's ``v sqrt(m / k)`` for test_small's intruder, and that contact is integrated as
well as any (LAMMPS has no such guard).  So an overlap beyond :data:`OVERLAP_WARN` of the pair's
smaller diameter is logged once, naming the contact, and the run goes on; the run stops
(:class:`BlowUpError`) only on a real failure: a non-finite state, an overlap beyond
:data:`OVERLAP_MAX` (the contact geometry breaks: a centre inside the other body), a contact the
time step no longer resolves (Hertz stiffens with overlap), or energy growth (dem.run).  The error
names the contact type and pair and the fix that removes the cause: a smaller ``dt_fraction``
when the step is near its stability limit, else stiffer grains by the factor that brings the
contact's predicted peak overlap to half the bound.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np

log = logging.getLogger(__name__)

WARN_FRACTION = 0.1
REFUSE_MARGIN = 0.55  # of the pair bound; the test_small beds went unstable at 0.69 (frictional), stable at 0.64
HERTZ_REF_OVERLAP = 0.01  # of d: where the Hertz tangent stiffness is evaluated
OVERLAP_WARN = 0.1  # of the pair's smaller diameter: logged once, the run goes on
OVERLAP_MAX = 0.5  # of the pair's smaller diameter: a centre reaches the other surface, the run stops
SAFE_FRACTION = 0.1  # the dt_fraction a blow-up of the time step is told to use (stable: all test beds to 0.25)
TIME_STEP_SUSPECT = 0.5  # of the pair bound: above it a blow-up is put down to the time step


class StabilityError(ValueError):
    """A time step the integrator cannot take; the message gives the safe value."""


class BlowUpError(RuntimeError):
    """The integration went unstable; the message names the time, the contact and the fix.

    ``cause`` is "time step", "soft" (overlap too large for the grains' stiffness) or "unknown";
    ``fix`` is ``{"dt_fraction": f}`` or ``{"stiffness_factor": s}`` (empty when no fix is known);
    ``contact`` the :class:`Contact` it names, or None.
    """

    def __init__(self, message, *, cause="unknown", fix=None, contact=None):
        super().__init__(message)
        self.cause, self.fix, self.contact = cause, dict(fix or {}), contact


# ------------------------------------------------------------------------------ time step
def collision_time(m_eff: float, k_eff: float) -> float:
    """Undamped collision time pi sqrt(m_eff / k_eff) (s) of a contact of effective mass m_eff (kg)
    and (tangent) stiffness k_eff (N/m)."""
    return math.pi * math.sqrt(m_eff / k_eff)


def reference_stiffness(k: float, hertz: bool) -> float:
    """The stiffness (N/m) the time step is set from: k, or for Hertz the tangent 1.5 k h at 1 % of d."""
    return k * 1.5 * math.sqrt(0.5 * HERTZ_REF_OVERLAP) if hertz else k


def stiffest_collision_time(scene) -> float:
    """Undamped collision time (s) of the stiffest contact in the scene."""
    m_small = float(min(scene.grain_masses))
    return collision_time(0.5 * m_small, reference_stiffness(scene.k, scene.contact.model == "hertz"))


def pair_bound(friction: bool, k_t_ratio: float) -> float:
    """Largest dt / tau of one undamped pair for which velocity Verlet is stable."""
    ratio = math.sqrt(3.0 * k_t_ratio) if friction else 1.0
    return 2.0 / (math.pi * max(1.0, ratio))


def stable_fraction(scene) -> float:
    """Largest dt / tau_s for which velocity Verlet is stable (undamped pair bound)."""
    return pair_bound(scene.friction, scene.contact.k_t_ratio)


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
            f"{where}: [run] dt_fraction = {frac:.3g} is beyond the stability limit of a dense bed ({REFUSE_MARGIN} "
            f"of the stiffest pair's bound {bound:.3g}); use dt_fraction <= {REFUSE_MARGIN * bound:.2g} (0.02 is "
            "the accurate default).")
    if frac > WARN_FRACTION:
        log.warning("%s: dt_fraction = %.3g resolves a collision with fewer than %d steps: stable, but "
                    "restitution and collision time are off by more than 1 %%; 0.02 is accurate.",
                    where, frac, int(1 / frac))
    return frac * stiffest_collision_time(scene) / math.sqrt(k_scale)


# ------------------------------------------------------------------------------ the guard
@dataclass(frozen=True)
class Contact:
    """One contact as the guard names it (SI units; particle indices in the original order, -1
    the intruder)."""

    kind: str  # "grain-grain", "grain-wall", "grain-intruder" or "intruder-wall"
    i: int
    j: int
    overlap: float  # of the pair's smaller diameter
    x: float  # overlap (m)
    v_n: float  # normal relative velocity (m/s), negative approaching
    m_eff: float  # the pair's effective mass (kg)
    m_drive: float  # the mass that drives the overlap (kg): the intruder's when it is in the pair
    k_eff: float  # (tangent) stiffness at this overlap (N/m)
    where: tuple  # (x, z) of the grain (m)
    dt_fraction: float  # dt / this contact's collision time

    def name(self) -> str:
        a, b = self.kind.split("-")
        ia = "the intruder" if self.i < 0 else f"{a} {self.i}"
        jb = "the intruder" if self.j < 0 else f"{b} {self.j}"
        return (f"{self.kind} contact ({ia} and {jb}, at x = {self.where[0]:.4g} m, z = {self.where[1]:.4g} m) "
                f"overlapping {self.overlap:.3g} of the smaller diameter ({self.x * 1e3:.3g} mm)")


def _kind_name(ki: int, kj: int) -> str:
    names = {0: "grain", 1: "wall", 2: "intruder"}
    a, b = sorted((int(ki), int(kj)))
    return f"{names[a]}-{names[b]}" if a == 0 else f"{names[b]}-{names[a]}"


def _stiffness(eng, ri, rj, x):
    if not eng.hertz:
        return eng.k
    from dem.contact import hertz_factor
    from dem.stepper import P_INVD
    return 1.5 * eng.k * hertz_factor(ri, rj, max(x, 0.0), eng.prm[P_INVD])


def _describe(eng, a, b, x, nx, nz, dvx, dvz, im) -> Contact:
    """Contact between slot ``a`` and slot ``b`` (-1: the intruder)."""
    from dem.stepper import I_MINV, I_R
    intruder = b < 0
    ra = eng.rad[a]
    rb = eng.ip[I_R] if intruder else eng.rad[b]
    kind = _kind_name(eng.kind[a], 2 if intruder else eng.kind[b])
    m_eff = 1.0 / im if im > 0 else math.inf
    m_drive = eng.intruder_mass if intruder and eng.ip[I_MINV] > 0 else m_eff
    k_eff = _stiffness(eng, ra, rb, x)
    i, j = int(eng.pid[a]), -1 if intruder else int(eng.pid[b])
    if kind == "intruder-wall":
        i, j = -1, i
    elif kind == "grain-wall" and eng.kind[a] == 1:
        i, j = j, i
    g = a if eng.kind[a] == 0 or intruder else b
    return Contact(kind=kind, i=i, j=j, overlap=float(x / (2.0 * min(ra, rb))), x=float(x),
                   v_n=float(dvx * nx + dvz * nz), m_eff=float(m_eff), m_drive=float(m_drive), k_eff=float(k_eff),
                   where=(float(eng.pos[g, 0]), float(eng.pos[g, 1])),
                   dt_fraction=float(eng.dt / collision_time(m_eff, k_eff)) if math.isfinite(m_eff) else 0.0)


def _pair(eng, a, b) -> Contact:
    ex, ez = eng.pos[a] - eng.pos[b]
    dist = math.hypot(ex, ez)
    return _describe(eng, a, b, eng.rad[a] + eng.rad[b] - dist, ex / dist, ez / dist,
                     eng.vel[a, 0] - eng.vel[b, 0], eng.vel[a, 1] - eng.vel[b, 1], eng.minv[a] + eng.minv[b])


def _intruder_pair(eng, a) -> Contact:
    from dem.stepper import I_MINV, geometry_disk, geometry_ogive
    geom = geometry_ogive if eng.intruder_shape == "ogive" else geometry_disk
    nx, nz, dist, _, _ = geom(eng.pos[a, 0], eng.pos[a, 1], eng.q, eng.ip)
    return _describe(eng, a, -1, eng.rad[a] - dist, nx, nz, eng.vel[a, 0] - eng.u[0], eng.vel[a, 1] - eng.u[1],
                     eng.minv[a] + eng.ip[I_MINV])


def contact_of(eng, who: int) -> Contact:
    """The contact the stepper reported: half-list entry ``who``, or -(m + 1) for intruder-list entry m."""
    if who < 0:
        return _intruder_pair(eng, int(eng.inbr[-who - 1]))
    a = int(np.searchsorted(eng.start, who, side="right") - 1)
    return _pair(eng, a, int(eng.nbr[who]))


def largest_contact(eng) -> Contact | None:
    """The listed contact with the largest overlap (of the smaller diameter), or None."""
    best, who = 0.0, None
    if eng.nbr.size:
        i = np.repeat(np.arange(eng.pos.shape[0]), np.diff(eng.start))
        j = eng.nbr
        d = np.linalg.norm(eng.pos[i] - eng.pos[j], axis=1)
        ovl = (eng.rad[i] + eng.rad[j] - d) / (2.0 * np.minimum(eng.rad[i], eng.rad[j]))
        m = int(np.argmax(ovl))
        if ovl[m] > best:
            best, who = float(ovl[m]), m
    for m in range(eng.inbr.size):
        c = _intruder_pair(eng, int(eng.inbr[m]))
        if c.overlap > best:
            best, who = c.overlap, -(m + 1)
    return None if who is None else contact_of(eng, who)


def stiffest_fraction(eng) -> float:
    """dt over the collision time of the engine's stiffest contact (two of its lightest grains)."""
    m_small = float(eng.mass[eng.kind == 0].min())
    return eng.dt / collision_time(0.5 * m_small, reference_stiffness(eng.k, eng.hertz))


def _bound(eng) -> float:
    from dem.stepper import P_KT
    return pair_bound(eng.friction, float(eng.prm[P_KT]))


def advice(eng, c: Contact | None, *, overlap: bool = True) -> tuple[str, str, dict]:
    """(cause, fix text, fix) for a blow-up at contact ``c``: the time step when it is near its
    stability limit for the stiffest contact or for ``c``; else, for an ``overlap`` beyond the
    bound, the grains' softness; else (non-finite state, energy growth) unknown."""
    bound = _bound(eng)
    frac = stiffest_fraction(eng)
    worst = max(frac, c.dt_fraction if c is not None else 0.0)
    if worst > TIME_STEP_SUSPECT * bound:
        new = SAFE_FRACTION * min(1.0, frac / worst)
        return ("time step", f"the time step is near its stability limit (dt = {worst:.2g} of the "
                f"{'stiffest' if worst == frac else 'this'} contact's collision time; a dense bed's limit is "
                f"{REFUSE_MARGIN * bound:.2g}, one pair's {bound:.2g}); "
                f"lower dt_fraction to {new:.2g} (time step {eng.dt * new / frac:.3g} s)", {"dt_fraction": new})
    if c is None or not overlap:
        return ("unknown", f"the time step resolves every contact ({1 / frac:.0f} steps per stiffest collision), "
                "so this is not a time-step instability: check the scene's inputs", {})
    # the peak overlap the contact's approach will reach (its spring against the driving mass, undamped)
    approach = max(-c.v_n, 0.0)
    x_peak = math.sqrt(c.x ** 2 + c.m_drive * approach ** 2 / c.k_eff)
    target = 0.5 * OVERLAP_MAX * c.x / c.overlap  # half the bound, in m
    power = 2.5 if eng.hertz else 2.0  # overlap ~ k^(-1/2) (linear), k^(-2/5) (Hertz)
    factor = max(2.0, (x_peak / target) ** power)
    return ("soft", f"the time step resolves it ({1 / max(c.dt_fraction, 1e-300):.0f} steps per collision): the "
            f"grains are too soft for this impact (closing at {approach:.3g} m/s against {c.m_drive:.3g} kg, the "
            f"contact would reach {x_peak * 1e3:.3g} mm); raise the stiffness k at least {factor:.3g} times "
            f"(v_f {math.sqrt(factor):.3g} times)", {"stiffness_factor": factor})


def overlap_tripped(eng, who: int, overlap: float, t: float) -> None:
    """The stepper stopped after a step with an overlap beyond its bound: warn once and raise the
    bound (the run goes on), or raise :class:`BlowUpError` beyond :data:`OVERLAP_MAX` or when the
    time step no longer resolves the contact."""
    from dem.stepper import P_OVLMAX
    c = contact_of(eng, who)
    bound = _bound(eng)
    if overlap > eng.overlap_max or c.dt_fraction > REFUSE_MARGIN * bound:
        cause, text, fix = advice(eng, c)
        why = (f"beyond {eng.overlap_max:.3g}, where the contact geometry breaks" if overlap > eng.overlap_max
               else "a collision too short for the time step")
        raise BlowUpError(f"DEM blow-up at t = {t:.6g} s: {c.name()}, {why}; {text}.", cause=cause, fix=fix,
                          contact=c)
    if eng.max_overlap is None:
        log.warning("t = %.6g s: %s: large but resolved (%.0f steps per collision of this contact), so "
                    "the run goes on (it stops beyond %.3g). Grains this soft for the impact "
                    "make results depend on the stiffness: raise v_f or k_n if that matters.",
                    t, c.name(), 1.0 / max(c.dt_fraction, 1e-300), eng.overlap_max)
    if eng.max_overlap is None or overlap > eng.max_overlap[0]:
        eng.max_overlap = (float(overlap), c)
    eng.prm[P_OVLMAX] = min(eng.overlap_max, 1.25 * overlap)  # next report 25 % deeper (the largest, to 25 %)


def nonfinite_error(eng, slot: int, t: float) -> BlowUpError:
    """The error of a non-finite state at ``slot`` (-1: the intruder)."""
    where = "the intruder" if slot < 0 else f"particle {int(eng.pid[slot])}"
    cause, text, fix = advice(eng, largest_contact(eng), overlap=False)
    return BlowUpError(f"DEM blow-up at t = {t:.6g} s: non-finite state at {where}; {text}.", cause=cause, fix=fix)
