"""LAMMPS as a second DEM engine: a scene and its packing as a LAMMPS input (``pair granular``), run
through the ``lammps`` Python module, its states written as granflow's trajectory (docs/physics.md §2).

The ``lammps`` extra (``pip install "granflow[lammps]"``) brings the LAMMPS wheel and MPICH.  The
translation, in SI units (LAMMPS ``units si``), LAMMPS y pointing up (``y = -z``):

- atoms (:class:`AtomTypes`): one type per grain radius, then the wall particles (``fix freeze``:
  LAMMPS then takes the other body's mass as a wall contact's effective mass, as granflow does), then
  the intruder, one disk atom (a free rigid disk: ``fix nve/sphere disc`` gives ``I = M R^2 / 2``).
  Masses are granflow's exactly (set per atom after ``read_data``); wall-wall pairs are excluded.
- linear law: ``hooke k eta`` with ``damping velocity`` and, per pair of types (hence per effective
  mass), granflow's dashpot ``eta = c sqrt(k m_eff)``, ``c`` the coefficient that realises the pair's
  ``e_n`` exactly for the scene's ``ending`` (dem.damping; "force": ``limit_damping``, the contact
  ends when its force reaches zero).  LAMMPS's own ``damping coeff_restitution`` does the same for
  the overlap ending only, and cannot reach e < exp(-2) = 0.135 (the walls' 0.1) with the force
  ending.  Tangential: ``linear_history k_t gamma_t/gamma_n mu`` (its dashpot is that ratio times the
  normal one, as granflow's).  Pairs with a wall particle take ``[walls] e_n, mu``.
- Hertz: granflow's spring is the linear one times ``h = sqrt(2 R_eff x) / d`` (``R_eff = r_i r_j /
  (r_i + r_j)``) and its dashpot ``c sqrt(k h m_eff)``, the Tsuji form (docs/physics.md §2):
  ``hertz`` with ``sqrt(2) k / d`` (N/m^2) and ``damping coeff_restitution e'`` (dashpot ``sqrt(5)
  zeta(e') sqrt(m_eff F_ne / x)``, the same form) at the ``e'`` that gives ``c``
  (dem.damping.lammps_restitution; ``e' = e_n`` for the overlap ending), and ``tangential mindlin``
  with ``sqrt(2) k_t / d``.  That formula reaches ``c <= sqrt(5)`` only: a more damped pair (the
  walls' e_n = 0.1 with the force ending, c = 2.78) gets the strongest it can give, and a warning
  names the restitution LAMMPS then realises (:func:`hertz_damping`).
- gravity, the time step and the output frames of ``dem.run``; each disk's angle integrates its
  per-step angular velocity (``fix ave/atom``); a particle's ``force`` is the summed elastic normal
  force of its contacts, from the frame's overlaps (``compute pair/local`` gave zeros for
  ``pair granular`` in this build).

The ogive intruder has no LAMMPS counterpart here and is refused.
"""

from __future__ import annotations

import ctypes
import json
import logging
import math
import os
import shutil
import subprocess
import sys
import tempfile
import time as _time
from dataclasses import dataclass
from functools import cache
from pathlib import Path

import numpy as np

from compare.netcdf import atomic_path
from compare.outputs import check_output, output_lock
from dem.damping import damping_coefficient, hertz_restitution, lammps_restitution
from dem.prepare import Packing, free_surface, packing_fraction, prepare
from dem.scene import REST_FRAMES, G, Scene, load_scene, rest_count
from dem.trajectory import make_trajectory, write_trajectory

log = logging.getLogger(__name__)

MAX_GRAIN_TYPES = 16  # grain sizes, each its own atom type
INSTALL = 'pip install "granflow[lammps]"'
TITLE = "granflow packing "  # a data file's title line: this, then the packing's attributes as JSON


# ------------------------------------------------------------------------------ the library
def open_lammps(*args):
    """A ``lammps.lammps`` instance with no log or screen output; ImportError naming the install.

    The wheel links ``libmpi.so.12``, which pip's MPICH puts in ``<prefix>/lib``, outside the loader's
    path: it is loaded first, by its full name.
    """
    lib = Path(sys.prefix) / "lib" / "libmpi.so.12"
    if lib.exists():
        ctypes.CDLL(str(lib), ctypes.RTLD_GLOBAL)
    try:
        import lammps
    except ImportError:
        raise ImportError(f"the LAMMPS engine needs the lammps package: {INSTALL}") from None
    try:
        return lammps.lammps(cmdargs=["-log", "none", "-screen", "none", "-nocite", *args])
    except OSError as exc:
        raise ImportError(f"the lammps package does not load ({exc}): {INSTALL} (it brings MPICH)") from None


def lammps_available() -> str | None:
    """None when LAMMPS with pair granular loads here, else the reason."""
    try:
        lmp = open_lammps()
    except ImportError as exc:
        return str(exc)
    ok = lmp.has_style("pair", "granular")
    lmp.close()
    return None if ok else "this LAMMPS build has no pair_style granular (GRANULAR package)"


def check_scene(scene: Scene) -> None:
    """Refuse what the LAMMPS engine does not model (one line naming the key and the fix)."""
    if scene.intruder.shape != "disk":
        raise ValueError(f"{scene.path or scene.name}: [intruder] shape = {scene.intruder.shape!r}: the LAMMPS "
                         "engine models a disk intruder only; use shape = 'disk' or --engine granflow.")


# ------------------------------------------------------------------------------ restitution
E_PRIME_MIN = 1e-12  # the smallest e' given to coeff_restitution (its strongest dashpot, c = 2.22 for Hertz)


@cache
def hertz_damping(e_n: float, ending: str) -> float:
    """The ``e'`` of LAMMPS ``damping coeff_restitution`` whose Hertz dashpot is granflow's for
    ``e_n`` and ``ending`` (dem.damping.lammps_restitution); beyond that formula's reach,
    :data:`E_PRIME_MIN`, with a warning naming the restitution LAMMPS then realises."""
    e = lammps_restitution(e_n, ending, True, "coeff_restitution")
    if not math.isnan(e):
        return e
    ln = math.log(E_PRIME_MIN)
    got = hertz_restitution(-math.sqrt(5.0) * ln / math.hypot(math.pi, ln), ending)
    log.warning("LAMMPS engine: the Hertz dashpot of e_n = %.3g with the %r ending (granflow's c = %.3f) is beyond "
                "LAMMPS' damping coeff_restitution (c < sqrt(5)): its strongest makes these contacts e = %.3f, "
                "not %.3g; ending = 'overlap' or e_n >= %.3f gives both engines the same law.",
                e_n, ending, damping_coefficient(e_n, ending, True), got, e_n, got)
    return E_PRIME_MIN


def pair_coeffs(scene: Scene, types: AtomTypes) -> list[str]:
    """``pair_coeff`` lines for every pair of atom types (SI units; module docstring)."""
    c, w = scene.contact, scene.walls
    k, kt, d = scene.k, scene.k * c.k_t_ratio, scene.d_mean
    out = []
    for a in range(1, types.n + 1):
        for b in range(a, types.n + 1):
            e, mu = (w.e_n, w.mu) if types.wall in (a, b) else (c.e_n, c.mu)
            if c.model == "linear":  # granflow's dashpot c sqrt(k m_eff) for this pair's own m_eff
                eta = damping_coefficient(e, c.ending, False) * math.sqrt(k * types.m_eff(a, b))
                law = f"hooke {k!r} {eta!r} damping velocity tangential linear_history {kt!r} {c.gamma_t_ratio!r}"
            else:  # the Tsuji form c sqrt(m_eff F_ne / x): LAMMPS scales it by each pair's own m_eff
                law = (f"hertz {math.sqrt(2.0) * k / d!r} {hertz_damping(e, c.ending)!r} damping coeff_restitution "
                       f"tangential mindlin {math.sqrt(2.0) * kt / d!r} {c.gamma_t_ratio!r}")
            out.append(f"pair_coeff {a} {b} {law} {mu!r}" + (" limit_damping" if c.ending == "force" else ""))
    return out


@dataclass(frozen=True)
class AtomTypes:
    """LAMMPS atom types: one per grain radius (so that every pair of types has one effective mass),
    then the wall particles, then the intruder.  Radii (m), masses (kg)."""

    grain_radii: tuple
    grain_masses: tuple
    intruder_mass: float = 1.0

    @property
    def wall(self) -> int:
        return len(self.grain_radii) + 1

    @property
    def intruder(self) -> int:
        return len(self.grain_radii) + 2

    @property
    def n(self) -> int:
        return len(self.grain_radii) + 2

    def mass(self, t: int) -> float:
        """Mass (kg) of a body of type ``t``; inf for a wall particle (fixed)."""
        if t == self.wall:
            return math.inf
        return self.intruder_mass if t == self.intruder else float(self.grain_masses[t - 1])

    def m_eff(self, a: int, b: int) -> float:
        """Effective mass (kg) of a contact between types ``a`` and ``b`` (a wall's is the other body's)."""
        ma, mb = self.mass(a), self.mass(b)
        if math.isinf(ma) and math.isinf(mb):
            return 1.0  # wall-wall pairs are excluded
        return mb if math.isinf(ma) else ma if math.isinf(mb) else ma * mb / (ma + mb)

    def of(self, radius, kind) -> np.ndarray:
        """The type of each particle (kind 0 grain, 1 wall, 2 intruder)."""
        radius, kind = np.asarray(radius, float), np.asarray(kind)
        idx = np.searchsorted(np.asarray(self.grain_radii), radius)
        return np.where(kind == 1, self.wall, np.where(kind == 2, self.intruder, idx + 1)).astype(np.int64)

    @classmethod
    def for_packing(cls, pk: Packing, intruder_mass: float = 1.0) -> AtomTypes:
        g = pk.kind == 0
        radii, first = np.unique(pk.radius[g], return_index=True)
        if radii.size > MAX_GRAIN_TYPES:
            raise ValueError(f"the bed has {radii.size} grain sizes; the LAMMPS engine gives each its own atom "
                             f"type (exact per-pair damping) and takes at most {MAX_GRAIN_TYPES}.")
        return cls(tuple(map(float, radii)), tuple(map(float, pk.mass[g][first])), float(intruder_mass))


# ------------------------------------------------------------------------------ data files
def data_text(pk: Packing, intruder: dict | None = None) -> str:
    """A LAMMPS data file (atom_style sphere, y up) of the packing and, if given, the intruder atom.

    Atom types as :class:`AtomTypes` (one per grain radius, then walls, then the intruder: the last two
    types).  Atom ids follow the packing's order (id = index + 1, the intruder last); the title line carries
    the packing's attributes as JSON and numbers are written exactly (repr), so :func:`read_data`
    gives back the packing bit for bit.  The density column is LAMMPS's (mass over 4/3 pi r^3).
    """
    pos, rad, kind = pk.pos, pk.radius, pk.kind
    mass = np.asarray(pk.mass, float).copy()
    grains = kind == 0
    areal = float(np.median(mass[grains] / (np.pi * rad[grains] ** 2))) if grains.any() else 1.0
    mass[~grains] = areal * np.pi * rad[~grains] ** 2  # frozen atoms still need a positive mass
    x, y = pos[:, 0].astype(float), -pos[:, 1].astype(float)
    at = AtomTypes.for_packing(pk)
    ids, types = np.arange(1, len(rad) + 1), at.of(rad, kind)
    vx, vy, wz = pk.vel[:, 0], -pk.vel[:, 1], -np.asarray(pk.omega, float)  # omega: internal sense
    rows = [(int(i), int(t), 2.0 * float(r), float(m) / (4.0 / 3.0 * math.pi * float(r) ** 3), float(a), float(b))
            for i, t, r, m, a, b in zip(ids, types, rad, mass, x, y)]
    vels = [(int(i), float(a), float(b), float(w)) for i, a, b, w in zip(ids, vx, vy, wz)]
    if intruder is not None:
        n1, R, M = len(rad) + 1, float(intruder["radius"]), float(intruder["mass"])
        rows.append((n1, at.intruder, 2 * R, M / (4.0 / 3.0 * math.pi * R ** 3), float(intruder["x"]),
                     -float(intruder["z"])))
        vels.append((n1, float(intruder["v_x"]), -float(intruder["v_z"]), 0.0))
    xs = [r[4] for r in rows]
    ys = [r[5] for r in rows]
    rmax = max(r[2] for r in rows) / 2
    attrs = {key: (v.item() if isinstance(v, np.generic) else v) for key, v in pk.attrs.items()}
    attrs["areal_density"] = areal  # kg m-2: the grains' masses are this x pi r^2
    lines = [TITLE + json.dumps(attrs, default=str), "", f"{len(rows)} atoms", f"{at.n} atom types", "",
             f"{min(xs) - 2 * rmax!r} {max(xs) + 2 * rmax!r} xlo xhi",
             f"{min(ys) - 2 * rmax!r} {max(ys) + 2 * rmax!r} ylo yhi", f"{-rmax!r} {rmax!r} zlo zhi", "",
             "Atoms # sphere", ""]
    lines += [f"{i} {t} {dd!r} {rho!r} {a!r} {b!r} 0.0" for i, t, dd, rho, a, b in rows]
    lines += ["", "Velocities", ""]
    lines += [f"{i} {a!r} {b!r} 0.0 0.0 0.0 {w!r}" for i, a, b, w in vels]
    return "\n".join(lines) + "\n"


def write_data(path, pk: Packing, intruder: dict | None = None) -> Path:
    """Write :func:`data_text` to ``path`` (atomically)."""
    from compare.netcdf import atomic_path

    with atomic_path(path) as tmp:
        Path(tmp).write_text(data_text(pk, intruder))
    return Path(path)


def _sections(text: str) -> tuple[str, dict]:
    lines = text.splitlines()
    title, body, current = lines[0] if lines else "", {"types": 3}, None
    for line in lines[1:]:
        words = line.split("#", 1)[0].split()
        if not words:
            continue
        if words[1:] == ["atom", "types"]:
            body["types"] = int(words[0])
        elif words[0] in ("Atoms", "Velocities", "Masses", "Bonds", "Angles", "Ellipsoids"):
            current = body.setdefault(words[0], [])
        elif current is not None and words[0][0].isdigit():
            current.append(words)
        else:
            current = None
    return title, body


def read_data(path, *, bed_width: float | None = None) -> Packing:
    """A granflow packing from a LAMMPS data file (atom_style sphere; of its N atom types, N - 1 are
    the wall particles and N the intruder, which is dropped; the others are grains).

    A file :func:`write_data` wrote gives the packing back exactly.  Any other (e.g. LAMMPS's own
    ``write_data`` after a preparation in LAMMPS) is put in granflow's lab frame: z = -y shifted to
    the free surface, x centred between the walls' inner faces, and its attributes computed as
    :func:`dem.prepare.build_packing` does.
    """
    path = Path(path)
    title, sec = _sections(path.read_text())
    if "Atoms" not in sec:
        raise ValueError(f"{path}: no Atoms section: not a LAMMPS data file of atom_style sphere.")
    at = np.array([[float(w) for w in row[:7]] for row in sec["Atoms"]])
    at = at[np.argsort(at[:, 0])]
    ntypes = sec["types"]
    keep = at[:, 1] != ntypes
    ids = at[keep, 0].astype(np.int64)
    types = at[keep, 1].astype(np.int64)
    rad = at[keep, 2] / 2.0
    kind = np.where(types == ntypes - 1, 1, 0).astype(np.int64)
    mass3 = at[keep, 3] * (4.0 / 3.0 * math.pi * rad ** 3)
    pos = np.column_stack([at[keep, 4], -at[keep, 5]])
    vel, omega = np.zeros((ids.size, 2)), np.zeros(ids.size)
    if "Velocities" in sec:
        vv = {int(row[0]): [float(w) for w in row[1:7]] for row in sec["Velocities"]}
        for n, i in enumerate(ids):
            if int(i) in vv:
                v = vv[int(i)]
                vel[n] = (v[0], -v[1])
                omega[n] = -v[5]
    ours = title.startswith(TITLE)
    attrs = json.loads(title[len(TITLE):]) if ours else {}
    areal = attrs.pop("areal_density", None)
    mass = mass3
    if areal is not None:  # granflow's masses, density x thickness x pi r^2, in its order of operations
        exact = float(areal) * np.pi * rad ** 2
        mass = np.where(np.isclose(exact, mass3, rtol=1e-12, atol=0.0), exact, mass3)
    mass = np.where(kind == 0, mass, 0.0)
    if not ours:
        pos, attrs = _lab_frame(pos, rad, kind, mass, bed_width=bed_width, source=str(path))
    return Packing(pos=pos, radius=rad, mass=mass, kind=kind, vel=vel, omega=omega, attrs=attrs)


def _lab_frame(pos, rad, kind, mass, *, bed_width, source):
    """Shift a foreign bed into the lab frame and compute its packing attributes."""
    w = kind == 1
    if not w.any():
        raise ValueError(f"{source}: no wall particles (the next-to-last atom type): cannot find the bed's walls.")
    x_in = (pos[w, 0].min() + rad[w][np.argmin(pos[w, 0])], pos[w, 0].max() - rad[w][np.argmax(pos[w, 0])])
    width = float(bed_width or (x_in[1] - x_in[0]))
    bottom = float((pos[w, 1] - rad[w]).max())  # z grows downward: the bottom row's inner face
    pos = pos - [0.5 * (x_in[0] + x_in[1]), 0.0]
    z_s = free_surface(pos, rad, kind, width=width, bin_width=3 * float(rad[kind == 0].max() * 2))
    pos[:, 1] -= z_s
    depth = bottom - z_s
    dm = float(np.mean(2 * rad[kind == 0]))
    phi = packing_fraction(pos, rad, kind, x_min=-0.5 * width + 4 * dm, x_max=0.5 * width - 4 * dm, z_min=4 * dm,
                           z_max=depth - 4 * dm)
    attrs = {"hash": "", "scene": Path(source).stem, "rho_bar": float(mass.sum() / (width * depth)),
             "rho_bar_units": "kg m-2", "bed_depth": depth, "bed_width": width, "bed_x_min": -0.5 * width,
             "bed_x_max": 0.5 * width, "packing_fraction": phi, "n_grains": int((kind == 0).sum()),
             "source": source}
    return pos, attrs


# ------------------------------------------------------------------------------ the input
def input_script(scene: Scene, types: AtomTypes, *, data: Path, dt: float, nper: int, gravity: bool = True) -> str:
    """The LAMMPS input of ``scene`` read from ``data`` (module docstring), up to the first run;
    ``nper`` steps a frame (the angles' averaging window)."""
    check_scene(scene)
    return "\n".join([
        "units si", "dimension 2", "atom_style sphere", "atom_modify map array",
        # shrink-wrapped in x and y (the data file's box the least extent): an ejected grain may fly over a
        # wall and fall outside it, as in granflow, where nothing bounds the bed
        "boundary m m p", f"read_data {data}",
        f"group walls type {types.wall}", f"group intruder type {types.intruder}", "group mobile subtract all walls",
        "pair_style granular", *pair_coeffs(scene, types),
        # multi: the intruder is tens of grains across (one bin size for all made LAMMPS ~3x slower)
        f"neighbor {scene.run.skin * scene.d_mean!r} multi", "comm_modify mode multi vel yes",
        f"neigh_modify delay 0 every 1 check yes exclude type {types.wall} {types.wall}",
        "fix integrate mobile nve/sphere disc",
        f"fix gravity mobile gravity {G!r} vector 0 -1 0" if gravity else "# gravity off",
        "fix walls walls freeze", "fix plane all enforce2d", f"timestep {dt!r}",
        "compute wz all property/atom omegaz", f"fix wmean all ave/atom 1 {nper} {nper} c_wz",
        "thermo_modify lost error", ""])


def contact_force_sum(pos, rad, kind, intruder, scene: Scene) -> np.ndarray:
    """Per particle, the summed elastic normal force (N) of its contacts with grains, walls and the
    intruder (``(x, z, R)``, m); wall particles do not touch one another."""
    from scipy.spatial import cKDTree

    out = np.zeros(len(rad))
    tree = cKDTree(pos)
    pairs = tree.query_pairs(2.0 * float(rad.max()), output_type="ndarray")
    pairs = pairs[(kind[pairs[:, 0]] == 0) | (kind[pairs[:, 1]] == 0)]
    i, j = pairs[:, 0], pairs[:, 1]
    ri, rj = rad[i], rad[j]
    x = ri + rj - np.hypot(*(pos[i] - pos[j]).T)
    if intruder is not None:
        near = np.array(tree.query_ball_point(intruder[:2], float(rad.max()) + intruder[2]), dtype=np.int64)
        xi = rad[near] + intruder[2] - np.hypot(*(pos[near] - intruder[:2]).T)
        i, j = np.concatenate([i, near]), np.concatenate([j, np.full(near.size, -1)])
        ri, rj = np.concatenate([ri, rad[near]]), np.concatenate([rj, np.full(near.size, intruder[2])])
        x = np.concatenate([x, xi])
    on = x > 0
    f = scene.k * x[on]
    if scene.contact.model == "hertz":
        f *= np.sqrt(2.0 * ri[on] * rj[on] / (ri[on] + rj[on]) * x[on]) / scene.d_mean
    np.add.at(out, i[on], f)
    jj = j[on]
    np.add.at(out, jj[jj >= 0], f[jj >= 0])
    return out


# ------------------------------------------------------------------------------ the run
def drive(job: dict, *, result=None) -> dict | None:
    """Run one job (on every MPI rank alike); rank 0 returns the frames, the others None.

    ``job``: ``script`` (the input), ``masses`` (kg, by atom id), ``nper``, ``n_total``, ``dt``,
    ``stop``, ``rest_speed``, ``radius`` (the intruder's, m), ``max_frames``, ``progress``.
    ``result`` (under mpirun): the .npz rank 0 writes the frames to, after which every rank ends MPI
    together (MPI_Finalize is collective): a rank that exits first makes mpirun end the job, and it
    killed rank 0 in the middle of a 75 MB write.
    """
    lmp = open_lammps()
    try:
        lmp.commands_string(job["script"])
        rank = lmp.extract_setting("world_rank")
        natoms = lmp.get_natoms()
        masses = np.asarray(job["masses"], float)
        if masses.size != natoms:
            raise ValueError(f"LAMMPS read {natoms} atoms, the job has {masses.size} masses.")
        lmp.scatter_atoms("rmass", 1, 1, (ctypes.c_double * natoms)(*masses))
        lmp.command("run 0 post no")
        nper, dt, R = int(job["nper"]), float(job["dt"]), float(job["radius"])
        keep = {k: [] for k in ("x", "y", "vx", "vy", "wz", "fx", "fy")}
        times, angle, angles, touched, rest, stop = [], np.zeros(natoms), [], False, 0, "duration"
        bar = None
        if rank == 0 and job.get("progress"):
            from tqdm.auto import tqdm

            bar = tqdm(total=int(job["n_total"]), desc="dem run (LAMMPS)", unit="frame")
        t_wall = _time.perf_counter()
        limit = min(int(job["n_total"]), int(job.get("max_frames") or job["n_total"]))
        for frame in range(limit):
            if frame > 0:
                lmp.command(f"run {nper} pre no post no")
                angle = angle + np.ctypeslib.as_array(lmp.gather("f_wmean", 1, 1)) * (nper * dt)
            x = np.ctypeslib.as_array(lmp.gather_atoms("x", 1, 3)).reshape(-1, 3)
            v = np.ctypeslib.as_array(lmp.gather_atoms("v", 1, 3)).reshape(-1, 3)
            w = np.ctypeslib.as_array(lmp.gather_atoms("omega", 1, 3)).reshape(-1, 3)
            f = np.ctypeslib.as_array(lmp.gather_atoms("f", 1, 3)).reshape(-1, 3)
            if rank == 0:
                for key, val in (("x", x[:, 0]), ("y", x[:, 1]), ("vx", v[:, 0]), ("vy", v[:, 1]),
                                 ("wz", w[:, 2]), ("fx", f[:, 0]), ("fy", f[:, 1])):
                    keep[key].append(val.copy())
                angles.append(angle.copy())
                times.append(frame * nper * dt)
            if bar is not None:
                bar.update()
            depth = -x[-1, 1] + R  # the intruder's lowest point below the surface (m)
            touched = touched or depth > 0
            rest = rest_count(rest, touched, math.hypot(v[-1, 0], v[-1, 1]), job["rest_speed"])
            if job["stop"] == "rest" and rest >= REST_FRAMES:
                stop = "rest"
                break
        wall = _time.perf_counter() - t_wall
        if bar is not None:
            bar.close()
        if rank != 0:
            return None
        out = {k: np.array(val) for k, val in keep.items()}
        out.update(time=np.array(times), angle=np.array(angles), stop=stop, wall=wall,
                   steps=(len(times) - 1) * nper, version=lmp.version(), ranks=lmp.extract_setting("world_size"))
        if result is not None:
            with atomic_path(result) as tmp:
                with open(tmp, "wb") as fh:
                    np.savez(fh, **{k: np.asarray(v) for k, v in out.items()})
        return out
    finally:
        if result is None:
            lmp.close()
        else:
            lmp.finalize()  # close, then MPI_Finalize on every rank together


def _mpirun(ranks: int) -> list[str] | None:
    """The mpirun of the MPICH that LAMMPS links (pip's, beside this Python), else one on PATH."""
    own = Path(sys.executable).parent / "mpirun"
    exe = str(own) if own.exists() else shutil.which("mpirun")
    return [exe, "-np", str(ranks)] if exe else None


def _run_job(job: dict, ranks: int) -> dict:
    """``drive(job)`` here (one rank) or under ``mpirun -np RANKS`` in child processes."""
    if ranks <= 1:
        return drive(job)
    cmd = _mpirun(ranks)
    if cmd is None:
        raise RuntimeError(f"--ranks {ranks} needs mpirun (it comes with {INSTALL}); run with --ranks 1.")
    with tempfile.TemporaryDirectory(prefix="granflow_lammps_") as tmp:
        spec, res = Path(tmp) / "job.json", Path(tmp) / "frames.npz"
        spec.write_text(json.dumps({**job, "masses": list(map(float, job["masses"])), "result": str(res)}))
        # the children import this very granflow (an editable or a source tree, not another install)
        here = str(Path(__file__).resolve().parents[1])
        env = dict(os.environ, OMP_NUM_THREADS=os.environ.get("OMP_NUM_THREADS", "1"),
                   PYTHONPATH=os.pathsep.join(filter(None, [here, os.environ.get("PYTHONPATH")])))
        p = subprocess.run([*cmd, sys.executable, "-m", "dem.lammps", str(spec)], env=env, capture_output=True,
                           text=True)
        if p.returncode != 0 or not res.exists():
            raise RuntimeError(f"LAMMPS on {ranks} ranks failed ({' '.join(cmd)}): {p.stderr.strip()[-800:]}")
        with np.load(res, allow_pickle=False) as z:
            out = {k: z[k] for k in z.files}
        for key in ("stop", "version"):
            out[key] = out[key].item()
        for key in ("wall", "steps", "ranks"):
            out[key] = out[key].item()
        return out


def run_lammps(scene, output, *, packing: Packing | None = None, cache_dir=None, ranks: int = 1,
               progress: bool = False, max_frames: int | None = None) -> Path:
    """Run the impact of ``scene`` in LAMMPS and write its trajectory to ``output`` (atomically), in
    the schema and lab frame of :func:`dem.run.run_impact`.

    Parameters
    ----------
    scene : Scene or path
    output : path
        Trajectory netCDF to write; locked (``OUTPUT.lock``) while the run lasts.
    packing : Packing, optional
        The settled bed (default: :func:`dem.prepare.prepare` of the scene, granflow's preparation).
    cache_dir : path, optional
        Packing cache.
    ranks : int
        MPI ranks (``mpirun -np RANKS``; 1 runs in this process).
    progress : bool
        tqdm bar.
    max_frames : int, optional
        Stop after this many frames (tests).
    """
    from dem.run import frame_steps, place_intruder, trajectory_attrs

    if not isinstance(scene, Scene):
        scene = load_scene(scene)
    check_scene(scene)
    if int(ranks) != ranks or ranks < 1:
        raise ValueError(f"ranks = {ranks!r}: give a whole number of MPI ranks, 1 or more.")
    output = Path(output)
    check_output(output, kind="file", inputs=[("scene file", scene.path)])
    with output_lock(output):
        pk = packing if packing is not None else prepare(scene, cache_dir=cache_dir, progress=progress)
        dt, nper = frame_steps(scene)
        intr = place_intruder(scene, pk.pos, pk.radius, pk.kind)
        n_total = int(math.floor(scene.run.duration * scene.run.output_fps + 1e-9)) + 1
        with tempfile.TemporaryDirectory(prefix="granflow_lammps_") as tmp:
            data = write_data(Path(tmp) / "bed.data", pk, intr)
            masses = np.append(np.where(pk.kind == 0, pk.mass, 1.0), intr["mass"])
            types = AtomTypes.for_packing(pk, intr["mass"])
            job = {"script": input_script(scene, types, data=data, dt=dt, nper=nper), "masses": masses.tolist(),
                   "nper": nper, "n_total": n_total, "dt": dt, "stop": scene.run.stop,
                   "rest_speed": scene.run.rest_speed, "radius": scene.intruder.radius, "max_frames": max_frames,
                   "progress": progress}
            res = _run_job(job, ranks)
        n = len(pk.radius)
        force = np.stack([contact_force_sum(np.column_stack([fx, -fy])[:n], pk.radius, pk.kind,
                                            np.array([fx[n], -fy[n], scene.intruder.radius]), scene)
                          for fx, fy in zip(res["x"], res["y"])])
        M = scene.intruder_mass
        intruder = {"intruder_x": res["x"][:, n], "intruder_z": -res["y"][:, n], "intruder_v_x": res["vx"][:, n],
                    "intruder_v_z": -res["vy"][:, n], "intruder_angle": res["angle"][:, n],
                    # f holds gravity too (fix gravity adds it): the contact force is f - M g
                    "intruder_force_x": res["fx"][:, n], "intruder_force_z": -(res["fy"][:, n] + M * G)}
        per = {"x": res["x"][:, :n], "z": -res["y"][:, :n], "v_x": res["vx"][:, :n], "v_z": -res["vy"][:, :n],
               "omega": res["wz"][:, :n], "angle": res["angle"][:, :n], "force": force}
        per = {k: np.asarray(v, np.float32) for k, v in per.items()}
        attrs = trajectory_attrs(scene, pk, dt)
        penetration = float(intruder["intruder_z"][-1] + scene.intruder.radius)
        grains = int((pk.kind == 0).sum())
        attrs.update(engine="lammps", lammps_version=str(res["version"]), mpi_ranks=int(res["ranks"]),
                     penetration_depth_m=penetration, stop_reason=str(res["stop"]), wall_time_s=float(res["wall"]),
                     particle_steps_per_s=float(res["steps"]) * grains / max(float(res["wall"]), 1e-9))
        ds = make_trajectory(res["time"], radius=pk.radius, mass=pk.mass, kind=pk.kind, intruder=intruder,
                             attrs=attrs, **per)
        write_trajectory(ds, output)
    log.info("%s (LAMMPS, %d rank(s)): %d frames, penetration %.4g m, %.3g s wall", scene.name, int(res["ranks"]),
             len(res["time"]), penetration, float(res["wall"]))
    return output


# ------------------------------------------------------------------------------ binary collisions
PAIRS = ("grain-grain", "grain-wall", "grain-intruder", "intruder-wall")


def binary_restitution(scene: Scene, pair: str, speed: float, *, sizes=None, dt: float | None = None) -> float:
    """Restitution of one head-on collision in LAMMPS, gravity off, between the two bodies of
    ``pair`` (:data:`PAIRS`) approaching at ``speed`` (m/s); grains of diameters ``sizes`` (m, default
    the scene's first and last: small and large; a grain against a wall or the intruder takes the
    first).  ``dt`` (s) defaults to dem.run's step.
    """
    from dem.run import frame_steps

    check_scene(scene)
    if pair not in PAIRS:
        raise ValueError(f"pair = {pair!r}: use one of {', '.join(PAIRS)}.")
    d = list(sizes or scene.bed.diameters)
    dt = frame_steps(scene)[0] if dt is None else float(dt)
    kinds = {"grain": 0, "wall": 1, "intruder": 2}
    ka, kb = (kinds[w] for w in pair.split("-"))
    rad = np.array([d[0] / 2 if ka == 0 else scene.intruder.radius,
                    (d[-1] / 2 if ka == 0 else d[0] / 2) if kb == 0 else
                    scene.wall_diameter / 2 if kb == 1 else scene.intruder.radius])
    kind = np.array([ka, kb])
    areal = scene.bed.density * scene.bed.thickness
    mass = np.where(kind == 0, areal * np.pi * rad ** 2, np.where(kind == 2, scene.intruder_mass, 0.0))
    gap = 1e-4 * rad.sum()
    x = np.array([-rad[0] - gap, rad[1] + gap])
    v = np.array([0.5 * speed, -0.5 * speed]) if kb != 1 else np.array([speed, 0.0])
    # the packing form: grains and walls; an intruder is the data file's intruder atom
    grains = kind != 2
    pk = Packing(pos=np.column_stack([x, np.zeros(2)])[grains], radius=rad[grains], mass=mass[grains],
                 kind=kind[grains], vel=np.column_stack([v, np.zeros(2)])[grains], omega=np.zeros(int(grains.sum())),
                 attrs={})
    intr = None
    if not grains.all():
        intr = {"x": float(x[~grains][0]), "z": 0.0, "v_x": float(v[~grains][0]), "v_z": 0.0,
                "radius": float(rad[~grains][0]), "mass": float(scene.intruder_mass)}
    types = AtomTypes.for_packing(pk, scene.intruder_mass)
    ia, ib = (1, 0) if ka == 2 else (0, 1)  # atom slots of bodies a and b: the intruder atom comes last
    masses = np.append(np.where(pk.kind == 0, pk.mass, 1.0), [scene.intruder_mass] if intr else [])
    with tempfile.TemporaryDirectory(prefix="granflow_lammps_") as tmp:
        path = write_data(Path(tmp) / "pair.data", pk, intr)
        lmp = open_lammps()
        try:
            lmp.commands_string(input_script(scene, types, data=path, dt=dt, nper=1, gravity=False))
            lmp.scatter_atoms("rmass", 1, 1, (ctypes.c_double * 2)(*masses))
            chunk = max(1, int(0.05 * rad.sum() / speed / dt))  # 5 % of the pair's size at the approach speed
            for _ in range(100000):
                lmp.command(f"run {chunk} pre no post no")
                xs = np.ctypeslib.as_array(lmp.gather_atoms("x", 1, 3)).reshape(-1, 3)
                vs = np.ctypeslib.as_array(lmp.gather_atoms("v", 1, 3)).reshape(-1, 3)
                if xs[ib, 0] - xs[ia, 0] > rad.sum() and vs[ib, 0] - vs[ia, 0] > 0:  # apart and separating
                    break
        finally:
            lmp.close()
    return float((vs[ib, 0] - vs[ia, 0]) / speed)


def _main(argv=None) -> int:
    """``python -m dem.lammps JOB.json`` (under mpirun): run the job, rank 0 saves the frames."""
    spec = json.loads(Path((argv or sys.argv[1:])[0]).read_text())
    drive(spec, result=spec["result"])
    return 0


if __name__ == "__main__":
    sys.exit(_main())
