"""The DEM engine: the particle state, its neighbour-list rebuilds and the public API (:class:`Engine`)
around the compiled stepper of dem.stepper.

Integration is velocity Verlet (kick, drift, forces from the new positions and the half-step
velocities, kick).  Grains and fixed wall particles live in one set of arrays that is
re-sorted by cell at every neighbour-list rebuild (memory locality); the intruder, tens of grain
diameters across, is kept out of the cell grid and has its own list of nearby grains.
Grain–grain forces use a half list: each thread owns a contiguous block of rows and
accumulates into its own force buffer, the buffers are summed in the kick, so there are no
races.  Tangential history is stored per list entry and carried over at every rebuild.

Contact-ending rule: ``ending = "force"`` (default) floors the normal force at zero, so a
contact ends in effect when its normal force reaches zero; ``"overlap"`` lets the damped force
turn attractive until the overlap is zero.  The dashpots are set for the rule (dem.damping), so
either realises the pair's e_n.
A contact's start and end between two steps get the impulse of the force's ramp (and dashpot jump)
from dem.contact.edge_force, with no history: sampled as is, those kinks cost ~2e-4 of the energy
over 1e5 steps and up to 1 % in restitution, depending on where between steps the contact began.
"""

from __future__ import annotations

import logging
import math

import numba
import numpy as np

from dem.contact import KIND_GRAIN, KIND_INTRUDER
from dem.damping import damping_table
from dem.neighbours import cell_sort, half_list, intruder_list, remap_history
from dem.sleep import ASLEEP, AWAKE, frozen_force_magnitudes, sleep_check, transpose, work_weights
from dem.stability import (  # noqa: F401  (BlowUpError: raised here, imported from here by callers)
    OVERLAP_MAX,
    OVERLAP_WARN,
    BlowUpError,
    nonfinite_error,
    overlap_tripped,
)
from dem.stepper import (
    I_ACTIVE,
    I_RB,
    NONFINITE,
    NPRM,
    OK,
    OVERLAP,
    P_DRAG,
    P_DT,
    P_FLOOR,
    P_GTR,
    P_GX,
    P_GZ,
    P_HALFSKIN2,
    P_IHALFSKIN,
    P_INVD,
    P_K,
    P_KT,
    P_OVLMAX,
    P_WAKEA,
    P_WAKEV2,
    REBUILD,
    contact_energy,
    make_stepper,
)

log = logging.getLogger(__name__)

# Threading layer: numba's default (OpenMP where present).  On a free 2-core machine OpenMP
# gives 1.9x on two threads and workqueue 0.94x (benchmarks/dem_speed.py, load < 1); but
# OpenMP threads spin at the three barriers of every step, so on a machine shared with other
# busy jobs two threads ran up to 10x slower than one: there, set NUMBA_THREADING_LAYER=workqueue
# or NUMBA_NUM_THREADS=1.  The user's environment always wins.

PARALLEL_MIN = 4000  # particles: below this the serial stepper is faster (unless threads is given)


# ---------------------------------------------------------------------------------- engine
class Engine:
    """A DEM system: particle arrays, neighbour lists and the compiled stepper.

    Parameters
    ----------
    pos : array (n, 2)
        Centres (m), columns x and z (z downward).
    vel : array (n, 2)
        Velocities (m/s).
    radius : array (n,)
        Radii (m).
    mass : array (n,)
        Masses (kg); ignored for fixed particles.
    kind : int array (n,)
        0 grain, 1 fixed wall particle.
    k : float
        Normal stiffness (N/m; for Hertz the prefactor of the nondimensional law).
    dt : float
        Time step (s).
    e_n, mu : arrays (3, 3)
        Restitution and friction coefficient of each pair of kinds (see dem.contact.pair_tables):
        every contact is damped to realise its e_n exactly for its own m_eff (dem.damping).
    d_mean : float
        Mean diameter d (m), the Hertz law's length unit.
    hertz, friction : bool
        Force model switches (compile-time).
    grain_friction : bool, optional
        With ``friction``, whether the pairs without a wall particle (grain–grain, grain–intruder) take
        the tangential law too (compile-time); default: whether ``mu`` gives any of them friction.
        False keeps the history only for wall contacts (frictionless grains in frictional walls).
    k_t_ratio, gamma_t_ratio : float
        k_t / k and gamma_t / gamma_n.
    ending : {"force", "overlap"}
        Contact-ending rule (module docstring).
    gravity : (float, float)
        Acceleration (m/s^2) along x and z.
    skin : float
        Verlet skin (m).
    intruder : dict, optional
        ``x, z, v_x, v_z, radius, mass, inertia, shape ("disk"|"ogive"), tail_length`` (SI).
    overlap_max, overlap_warn : float
        Of the pair's smaller diameter: an overlap beyond ``overlap_warn`` is logged once (naming the
        contact) and the run goes on; beyond ``overlap_max`` the contact geometry breaks and the
        engine stops with :class:`BlowUpError` naming the contact and the fix (dem.stability).
    omega, angle : arrays (n,), optional
        Angular velocity (rad/s) and angle (rad), internal sense (+x towards +z).
    energy : bool
        Book the energy each contact dissipates (:meth:`energies`; a compile-time switch).
    sleep : dict, optional
        Freeze grains at rest far from the intruder (dem.sleep): ``speed`` (m/s: it and its listed
        neighbours slower), ``force`` (net force below half this fraction of its weight to fall
        asleep; a frozen grain wakes when its net force exceeds this fraction), ``frames`` (checks
        in a row), ``every`` (steps between checks), ``reach`` (in intruder bounding radii from its
        centre: never asleep nearer), ``wake_speed`` (m/s: a listed neighbour faster wakes it).
    """

    SLEEP_KEYS = ("speed", "force", "frames", "every", "reach", "wake_speed")

    def __init__(self, pos, vel, radius, mass, kind, *, k, dt, e_n, mu, d_mean, hertz=False,
                 friction=True, k_t_ratio=6 / 7, gamma_t_ratio=0.5, ending="force", gravity=(0.0, 9.81),
                 skin=None, intruder=None, overlap_max=OVERLAP_MAX, overlap_warn=OVERLAP_WARN, omega=None,
                 angle=None, drag=0.0, box=None, threads=None, energy=True, sleep=None, grain_friction=None):
        pos = np.ascontiguousarray(pos, float).reshape(-1, 2).copy()
        n = pos.shape[0]
        radius = np.asarray(radius, float).reshape(-1)
        mass = np.asarray(mass, float).reshape(-1)
        kind = np.asarray(kind, np.int64).reshape(-1)
        for name, a in (("vel", np.asarray(vel).reshape(-1, 2)), ("radius", radius), ("mass", mass), ("kind", kind)):
            if a.shape[0] != n:
                raise ValueError(f"Engine: {name} has {a.shape[0]} rows but pos has {n}; give one per particle.")
        if not np.all(radius > 0):
            raise ValueError("Engine: every radius (m) must be positive.")
        if not np.all((kind == 0) | (kind == 1)):
            raise ValueError("Engine: kind must be 0 (grain) or 1 (fixed wall particle).")
        if not (np.all(mass[kind == 0] > 0)):
            raise ValueError("Engine: every grain mass (kg) must be positive.")
        if not (dt > 0 and k > 0 and d_mean > 0):
            raise ValueError("Engine: dt (s), k (N/m) and d_mean (m) must be positive.")
        if ending not in ("force", "overlap"):
            raise ValueError(f"Engine: ending={ending!r}; use 'force' or 'overlap'.")
        self.hertz, self.friction, self.energy = bool(hertz), bool(friction), bool(energy)
        self.vel = np.ascontiguousarray(vel, float).reshape(-1, 2).copy()
        self.pos = pos
        self.rad = radius.copy()
        self.kind = kind.copy()
        mobile = kind == 0
        self.mass = np.where(mobile, mass, np.inf)
        self.minv = np.where(mobile, 1.0 / np.where(mobile, mass, 1.0), 0.0)
        self.iinv = np.where(mobile, 8.0 / (np.where(mobile, mass, 1.0) * (2 * radius) ** 2), 0.0)  # I = m d^2 / 8
        self.w = np.zeros(n) if omega is None else np.asarray(omega, float).copy()
        self.ang = np.zeros(n) if angle is None else np.asarray(angle, float).copy()
        self.vel[~mobile] = 0.0
        self.w[~mobile] = 0.0
        self.pid = np.arange(n)  # slot -> original particle index
        self.frc = np.zeros((n, 2))
        self.trq = np.zeros(n)
        self.fmag = np.zeros(n)
        self.skin = float(skin if skin is not None else 0.3 * d_mean)
        self.dt = float(dt)
        self.time = 0.0
        self.en_tab = np.ascontiguousarray(e_n, float)
        self.c_tab = damping_table(self.en_tab, ending, self.hertz)  # dimensionless, dem.contact.dashpot
        self.mu_tab = np.ascontiguousarray(mu, float)
        free = [(KIND_GRAIN, KIND_GRAIN), (KIND_GRAIN, KIND_INTRUDER), (KIND_INTRUDER, KIND_GRAIN)]
        self.grain_friction = (any(self.mu_tab[a, b] != 0.0 for a, b in free) if grain_friction is None
                               else bool(grain_friction))
        prm = np.zeros(NPRM)
        prm[P_DT], prm[P_K], prm[P_KT], prm[P_GTR] = dt, k, k_t_ratio, gamma_t_ratio
        prm[P_FLOOR] = 0.0 if ending == "force" else -np.inf
        prm[P_GX], prm[P_GZ] = gravity
        prm[P_DRAG] = drag
        prm[P_INVD] = 1.0 / d_mean
        prm[P_HALFSKIN2] = (0.5 * self.skin) ** 2
        prm[P_OVLMAX] = min(overlap_warn, overlap_max)  # the stepper's current bound (dem.stability raises it)
        self.overlap_max = float(overlap_max)
        self.max_overlap = None  # (largest overlap reported, its dem.stability.Contact), once one was
        prm[P_IHALFSKIN] = 0.5 * self.skin
        self.prm = prm
        self.k = float(k)
        self.sleep = self._sleep_params(sleep)
        self.awake = np.where(mobile, AWAKE, ASLEEP).astype(np.int8)  # dem.sleep states; walls never wake
        self.fnet = np.zeros((n, 3))  # a frozen grain's net force (N) and torque (N m)
        self.calm = np.zeros(n, np.int64)  # checks in a row at rest
        self.nstep = 0  # steps since t = 0 (sleep checks every ``sleep["every"]``)
        self.nfrozen = 0
        # intruder
        self.q = np.zeros(3)
        self.u = np.zeros(3)
        self.ip = np.zeros(6)
        self.ifrc = np.zeros(3)
        self.q0 = np.zeros(3)
        self.intruder_shape = "disk"
        if intruder is not None:
            self.set_intruder(**intruder)
        self.threads = int(threads or numba.get_num_threads())
        if threads is None and n < PARALLEL_MIN:
            self.threads = 1
        self.box = box
        self._advance = self._stepper()
        self.start = np.zeros(n + 1, np.int64)
        self.nbr = np.zeros(0, np.int64)
        self.hist = np.zeros(0)
        self.dfp = np.zeros((0, 2))  # per list entry: last dissipative forces (N; along n, t)
        self.inbr = np.zeros(0, np.int64)
        self.ihist = np.zeros(0)
        self.idfp = np.zeros((0, 2))
        self.ediss = np.zeros(3)  # energy dissipated since t = 0 (J): normal, tangential, wall contacts
        self.nrebuild = 0
        self._need_forces = True
        self.rebuild()

    # ---- intruder ------------------------------------------------------------------------
    def set_intruder(self, *, x, z, v_x=0.0, v_z=0.0, radius, mass, inertia=None, shape="disk",
                     tail_length=0.0, angle=0.0, omega=0.0, fixed=False):
        """Place the free intruder (SI units); ``shape`` "disk" or "ogive" (nose disk + rectangular tail).

        ``fixed=True`` makes it an immovable obstacle (contacts take the grains' e_n and mu and a
        grain's own mass as the reduced mass): a flat floor for tests when the radius is large.
        """
        if shape not in ("disk", "ogive"):
            raise ValueError(f"intruder shape={shape!r}; use 'disk' or 'ogive'.")
        if not (radius > 0 and mass > 0):
            raise ValueError("intruder radius (m) and mass (kg) must be positive.")
        if shape == "ogive" and not tail_length > 0:
            raise ValueError("an ogive intruder needs tail_length > 0 (m).")
        changed = shape != self.intruder_shape
        self.intruder_shape = shape
        if getattr(self, "_advance", None) is not None and changed:
            self._advance = self._stepper()
        inertia = inertia if inertia is not None else 0.5 * mass * radius ** 2
        self.q[:] = (x, z, angle)
        self.u[:] = (v_x, v_z, omega if self.friction else 0.0)
        rb = math.hypot(radius, tail_length) if shape == "ogive" else radius
        if fixed:
            self.ip[:] = (radius, 0.0, 0.0, tail_length, rb, 2.0)
            self.u[:] = 0.0
        else:
            self.ip[:] = (radius, 1.0 / mass, 1.0 / inertia if self.friction else 0.0, tail_length, rb, 1.0)
        self.intruder_mass = float(mass)
        self.intruder_inertia = float(inertia)
        self.ifrc[:] = 0.0
        if getattr(self, "nbr", None) is not None and hasattr(self, "start"):
            self._rebuild_intruder()
            self._need_forces = True

    def _stepper(self):
        return make_stepper(hertz=self.hertz, friction=self.friction, ogive=self.intruder_shape == "ogive",
                            parallel=self.threads > 1, energy=self.energy, sleep=self.sleep is not None,
                            grain_friction=self.grain_friction)

    def _sleep_params(self, sleep):
        """The sleep switches checked (``ValueError`` naming the key); the wake thresholds into ``prm``."""
        if sleep is None:
            return None
        sleep = dict(sleep)
        unknown = set(sleep) ^ set(self.SLEEP_KEYS)
        if unknown:
            raise ValueError(f"Engine: sleep needs exactly the keys {', '.join(self.SLEEP_KEYS)}; "
                             f"got {', '.join(sorted(sleep))}.")
        for key in self.SLEEP_KEYS:
            v = sleep[key]
            if not (isinstance(v, (int, float, np.number)) and math.isfinite(v) and v > 0):
                raise ValueError(f"Engine: sleep {key} = {v!r} must be a positive number.")
        for key in ("frames", "every"):
            if int(sleep[key]) != sleep[key]:
                raise ValueError(f"Engine: sleep {key} = {sleep[key]!r} must be a whole number.")
        if not sleep["wake_speed"] > sleep["speed"]:
            raise ValueError(f"Engine: sleep wake_speed = {sleep['wake_speed']!r} m/s must exceed speed = "
                             f"{sleep['speed']!r} m/s (a grain just asleep would wake its neighbours).")
        g = math.hypot(*self.prm[[P_GX, P_GZ]])
        self.prm[P_WAKEA] = sleep["force"] * g
        self.prm[P_WAKEV2] = -1.0  # the wake speed squared once a grain is frozen (a check sets it)
        return sleep

    @property
    def has_intruder(self) -> bool:
        return bool(self.ip[I_ACTIVE] > 0)

    # ---- lists ---------------------------------------------------------------------------
    def _grid(self):
        # cells span the fixed walls (or all particles without walls); grains outside are
        # clamped into the edge cells, which costs speed, never correctness
        rmax = float(self.rad.max())
        cell = 2.0 * rmax + self.skin
        if self.box is not None:
            lo, hi = np.array([self.box[0], self.box[2]]), np.array([self.box[1], self.box[3]])
        else:
            ref = self.pos[self.kind == 1] if (self.kind == 1).sum() > 2 else self.pos
            lo, hi = ref.min(axis=0) - cell, ref.max(axis=0) + cell
        ncx = max(1, min(int((hi[0] - lo[0]) / cell) + 1, 4096))
        ncz = max(1, min(int((hi[1] - lo[1]) / cell) + 1, 4096))
        return cell, ncx, ncz, float(lo[0]), float(lo[1])

    def rebuild(self):
        """Re-sort particles by cell and rebuild the neighbour lists, keeping contact history."""
        cell, ncx, ncz, x0, z0 = self._grid()
        perm, cstart = cell_sort(self.pos, cell, ncx, ncz, x0, z0)
        for name in ("pos", "vel", "rad", "kind", "mass", "minv", "iinv", "w", "ang", "pid", "frc", "trq", "fmag",
                     "awake", "fnet", "calm"):
            setattr(self, name, np.ascontiguousarray(getattr(self, name)[perm]))
        start, nbr = half_list(self.pos, self.rad, self.minv, cstart, ncx, ncz, cell, x0, z0, self.skin)
        if self.friction:
            self.hist = remap_history(perm, start, nbr, self.start, self.nbr, self.hist)
        if self.energy and self.dfp.shape[0]:
            self.dfp = np.column_stack([remap_history(perm, start, nbr, self.start, self.nbr,
                                                      np.ascontiguousarray(self.dfp[:, a])) for a in range(2)])
        else:
            self.dfp = np.zeros((nbr.size, 2))
        self.start, self.nbr = start, nbr
        self.rstart, self.rnbr = transpose(start, nbr) if self.sleep is not None else (self.start, self.nbr)
        self.pos0 = self.pos.copy()
        self._perm_last = perm
        self._balance()
        nch, n = self.bounds.size - 1, self.pos.shape[0]
        if getattr(self, "buf", None) is None or self.buf.shape[:2] != (nch, n):
            self.buf = np.zeros((nch, n, 4))
        self._rebuild_intruder(perm)
        self.nrebuild += 1

    def _rebuild_intruder(self, perm=None):
        n = self.pos.shape[0]
        if perm is None:
            perm = np.arange(n)
        if not self.has_intruder:
            self.inbr, self.ihist = np.zeros(0, np.int64), np.zeros(0)
            self.idfp = np.zeros((0, 2))
            return
        old_slots = self.pid.size
        # the old intruder list refers to slots before this sort: map through perm
        hist = self.ihist if self.friction else np.zeros(0)
        walls = bool(self.ip[I_ACTIVE] == 1.0)  # a free intruder meets the wall particles too
        old = self.inbr
        self.inbr, self.ihist = intruder_list(self.pos, self.rad, self.minv, self.q, float(self.ip[I_RB]),
                                              self.skin, perm, self.inbr, hist, old_slots, walls)
        where = np.full(old_slots, -1, np.int64)  # old slot -> old list entry
        where[old] = np.arange(old.size)
        m = where[perm[self.inbr]]
        keep = m >= 0
        idfp = np.zeros((self.inbr.size, 2))
        if self.idfp.shape[0] == old.size:
            idfp[keep] = self.idfp[m[keep]]
        self.idfp = idfp
        self.q0 = self.q.copy()

    # ---- stepping ------------------------------------------------------------------------
    def step(self, nsteps: int, *, record: bool = False):
        """Advance ``nsteps`` time steps.

        With ``record`` the summed contact-force magnitude of each particle at the last step is
        stored in ``fmag`` (N).  Raises :class:`BlowUpError` on an overlap beyond the bound or a
        non-finite state, naming the time and particle.
        """
        if self._need_forces:  # forces of the initial state, no time advance
            self._call(1, 2, self.time - self.dt, record and nsteps == 0)
            self._need_forces = False
            if record and nsteps == 0:
                self._record_frozen()
        left = int(nsteps)
        every = int(self.sleep["every"]) if self.sleep is not None else left
        while left > 0:  # in pieces that end at the sleep checks
            piece = min(left, every - self.nstep % every) if self.sleep is not None else left
            self._advance_by(piece, record and piece == left)
            left -= piece
            self.nstep += piece
            if record and left == 0:
                self._record_frozen()
            if self.sleep is not None and self.nstep % every == 0:
                self._sleep_check()
        if not (np.isfinite(self.pos).all() and np.isfinite(self.vel).all() and np.isfinite(self.q).all()):
            bad = np.flatnonzero(~(np.isfinite(self.pos).all(axis=1) & np.isfinite(self.vel).all(axis=1)))
            raise nonfinite_error(self, int(bad[0]) if bad.size else -1, self.time)

    def _advance_by(self, nsteps, record):
        left, mode = int(nsteps), 0
        while left > 0:
            status, done = self._call(left, mode, self.time, record)
            self.time += done * self.dt
            left -= done
            if status == OK:
                break
            if status == OVERLAP:  # logged by the guard; the step is finished
                mode = 0
                continue
            # the drift of the next step happened; its force half is pending after the rebuild
            self.rebuild() if status == REBUILD else self._rebuild_intruder()
            mode = 1

    def _sleep_check(self):
        """Who falls asleep and who wakes near the intruder (dem.sleep.sleep_check); thread blocks
        re-balanced on the work left."""
        sp = self.sleep
        reach = sp["reach"] * float(self.ip[I_RB]) if self.has_intruder else 0.0
        g = self.prm[[P_GX, P_GZ]]
        self.nfrozen, fell, woke = sleep_check(
            self.pos, self.vel, self.w, self.rad, self.minv, self.iinv, self.frc, self.trq, self.start, self.nbr,
            self.dfp, self.awake, self.fnet, self.calm, self.q, reach, float(g[0]), float(g[1]), float(sp["speed"]),
            float(sp["wake_speed"]), 0.5 * self.prm[P_WAKEA], int(sp["frames"]), self.friction, self.ediss)
        if fell or woke:
            self._balance()
        self.prm[P_WAKEV2] = sp["wake_speed"] ** 2 if self.nfrozen else -1.0  # (no frozen grain: no wake phase)

    def _record_frozen(self):
        """The recorded forces ``fmag`` completed with the skipped contacts between frozen bodies."""
        if self.sleep is None or self.nfrozen == 0:
            return
        p = self.prm
        law = (p[P_K], p[P_KT] * p[P_K], p[P_GTR], p[P_FLOOR], p[P_DT])
        frozen_force_magnitudes(self.pos, self.rad, self.minv, self.kind, self.start, self.nbr, self.hist,
                                self.awake, self.fmag, self.c_tab, self.mu_tab, law, p[P_INVD], self.hertz,
                                self.friction)

    def _call(self, nsteps, mode, t0, record):
        status, done, who, ovl = self._advance(
            self.pos, self.vel, self.w, self.ang, self.rad, self.minv, self.iinv, self.kind, self.frc,
            self.trq, self.fmag, self.pos0, self.start, self.nbr, self.hist, self.dfp, self.bounds,
            self.buf, self.awake, self.fnet, self.rstart, self.rnbr, self.q, self.u, self.ip, self.ifrc, self.q0,
            self.inbr, self.ihist, self.idfp, self.prm, self.c_tab, self.mu_tab, self.ediss, t0, nsteps, mode, record)
        if status == NONFINITE:
            self.buf[:] = 0.0
            raise nonfinite_error(self, int(who), t0 + (done + 1) * self.dt)
        if status == OVERLAP:  # after a finished step: warns once, or raises naming the contact
            overlap_tripped(self, int(who), float(ovl), t0 + done * self.dt)
        return status, done

    # ---- checkpoints ---------------------------------------------------------------------
    _STATE = ("pos", "vel", "w", "ang", "rad", "kind", "mass", "minv", "iinv", "pid", "frc", "trq", "fmag",
              "pos0", "start", "nbr", "hist", "dfp", "q", "u", "ip", "ifrc", "q0", "inbr", "ihist", "idfp",
              "ediss", "prm", "awake", "fnet", "calm")

    def state_dict(self) -> dict:
        """Every array the stepper reads (copies), so a run restored by :meth:`load_state`
        continues bit for bit."""
        st = {name: np.array(getattr(self, name), copy=True) for name in self._STATE}
        st["time"] = np.array(self.time)
        st["need_forces"] = np.array(self._need_forces)
        st["nstep"] = np.array(self.nstep)
        st["nfrozen"] = np.array(self.nfrozen)
        return st

    def load_state(self, st: dict) -> None:
        """Restore a :meth:`state_dict` of an engine built from the same scene."""
        if st["pos"].shape != self.pos.shape:
            raise ValueError(f"checkpoint has {st['pos'].shape[0]} particles, this engine {self.pos.shape[0]}: "
                             "it belongs to another scene; delete it or run without --resume.")
        for name in self._STATE:
            setattr(self, name, np.ascontiguousarray(st[name]))
        self.time = float(st["time"])
        self._need_forces = bool(st["need_forces"])
        self.nstep, self.nfrozen = int(st["nstep"]), int(st["nfrozen"])
        self._balance()
        self.buf = np.zeros((self.bounds.size - 1, self.pos.shape[0], 4))
        self.rstart, self.rnbr = transpose(self.start, self.nbr) if self.sleep is not None else (self.start, self.nbr)

    def _balance(self):
        """Thread blocks of rows with equal work (list entries + particles; with frozen grains, the
        pairs and grains still computed)."""
        n = self.pos.shape[0]
        nch = max(1, min(self.threads, n))
        if self.sleep is not None and self.nfrozen and nch > 1:
            wts = work_weights(self.start, self.nbr, self.awake)
            cum = np.cumsum(wts) - wts
            target = np.linspace(0, float(wts.sum()), nch + 1)
        else:
            target = np.linspace(0, self.start[-1] + n, nch + 1)
            cum = self.start[:-1] + np.arange(n)
        b = np.searchsorted(cum, target[1:-1])
        self.bounds = np.concatenate([[0], b, [n]]).astype(np.int64)

    # ---- observables (in the original particle order) ----------------------------------------
    def ordered(self, name):
        """A per-particle array in the original particle order."""
        arr = getattr(self, name)
        out = np.empty_like(arr)
        out[self.pid] = arr
        return out

    def kinetic_energy(self) -> float:
        """Translational plus rotational kinetic energy of grains and intruder (J)."""
        mob = self.kind == 0
        m = self.mass[mob]
        e = 0.5 * np.sum(m * np.sum(self.vel[mob] ** 2, axis=1))
        if self.friction:
            e += 0.5 * np.sum(self.w[mob] ** 2 / self.iinv[mob])
        if self.has_intruder:
            e += 0.5 * self.intruder_mass * (self.u[0] ** 2 + self.u[1] ** 2)
            if self.friction:
                e += 0.5 * self.intruder_inertia * self.u[2] ** 2
        return float(e)

    def potential_energy(self) -> float:
        """Gravitational potential energy (J) relative to the origin, gravity along +z and +x."""
        mob = self.kind == 0
        g = self.prm[[P_GX, P_GZ]]
        e = -np.sum(self.mass[mob] * (self.pos[mob] @ g))
        if self.has_intruder:
            e -= self.intruder_mass * (self.q[:2] @ g)
        return float(e)

    def elastic_energy(self) -> float:
        """Energy stored in the normal and tangential springs of the current contacts, the intruder's
        included (J; linear and Hertz)."""
        return float(sum(self._elastic()))

    def _elastic(self):
        return contact_energy(self.pos, self.rad, self.start, self.nbr, self.hist, self.q, self.ip, self.inbr,
                              self.ihist, self.prm, self.hertz, self.friction, self.intruder_shape == "ogive")

    def energies(self) -> dict:
        """The energy budget now (J: masses are per disk, of the scene's thickness): kinetic energy
        of translation and rotation of the grains and of the intruder, elastic energy of the normal
        and tangential springs, gravitational energy (zero at the origin), and the energy dissipated
        since t = 0 by the normal dashpots, by the tangential dashpots and Coulomb sliding (grain and
        intruder contacts) and by every contact with a wall particle (NaN unless ``energy``).  Their
        sum stays at its value at t = 0 but for the integrator's error (the drag of a preparation is
        not counted)."""
        mob = self.kind == 0
        ke = 0.5 * float(np.sum(self.mass[mob] * np.sum(self.vel[mob] ** 2, axis=1)))
        kr = 0.5 * float(np.sum(self.w[mob] ** 2 / self.iinv[mob])) if self.friction else 0.0
        ki = kri = 0.0
        if self.has_intruder and self.ip[I_ACTIVE] == 1.0:
            ki = 0.5 * self.intruder_mass * float(self.u[0] ** 2 + self.u[1] ** 2)
            kri = 0.5 * self.intruder_inertia * float(self.u[2] ** 2) if self.friction else 0.0
        en, et = self._elastic()
        diss = self.ediss if self.energy else np.full(3, np.nan)
        return {"kinetic_grains": ke, "rotational_grains": kr, "kinetic_intruder": ki, "rotational_intruder": kri,
                "elastic_normal": float(en), "elastic_tangential": float(et),
                "gravitational": self.potential_energy(), "dissipated_normal": float(diss[0]),
                "dissipated_tangential": float(diss[1]), "dissipated_wall": float(diss[2])}
