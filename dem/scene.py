"""Scene files: the TOML description of one DEM impact experiment, validated, in SI units.

A scene has six tables; every key is optional (defaults are docs/physics.md's experiment-matched
scene) and an unknown key is an error naming the key and the file.  Every value is checked
against :data:`SCHEMA` (TOML type, unit, range) before anything else: a wrong one is a one-line
:class:`SceneError` naming the file, ``[table] key``, the value and what is expected.

``[bed]``
    ``width`` (m, inner width between the wall faces, 0.90), ``depth`` (m, target settled depth,
    0.70), ``diameters`` (m, [0.0043, 0.0060]), ``fractions`` (number fractions, [0.5, 0.5]),
    ``thickness`` (m, 0.00318), ``density`` (kg m-3, 1200).
``[contact]``
    ``model`` ("linear" | "hertz"), ``e_n`` (0.5), ``mu`` (0.8; 0 makes the scene frictionless:
    no tangential history, no rotation), stiffness as exactly one of ``k_n`` (nondimensional,
    docs/physics.md §2), ``force_1pct`` (N, the normal force of two mean grains at 1 % compression)
    or ``v_f`` (m/s, target force speed: the mean-pair collision time is d / v_f); default
    ``v_f = 300``.  ``k_t_ratio`` (k_t / k, 6/7), ``gamma_t_ratio`` (gamma_t / gamma_n, 0.5),
    ``ending`` ("force": the normal force is never attractive, so a contact ends in effect when
    it reaches zero; or "overlap": ends at zero overlap; either realises e_n, docs/physics.md §2).
``[walls]``
    ``e_n`` (0.1), ``mu`` (0.9), ``diameter`` (m, of the fixed wall particles; default the mean
    grain diameter).
``[intruder]``
    ``shape`` ("disk" | "ogive" = circular nose with a rectangular tail of ``tail_length``),
    ``radius`` (m, 0.0635), ``density`` (kg m-3, 8800), ``thickness`` (m, 0.00318, as the grains:
    with 6.35 mm the paper-scale frictional intruder stopped 27 cm deeper than the paper's 42 cm,
    benchmarks/results/dem_penetration_*), ``v0`` (m/s, downward, 4.0), ``tail_length`` (m, ogive
    only, default 2 radius), ``gap`` (m, initial gap between the intruder's lowest point and the
    highest grain beneath it, default 0.5 d).
``[preparation]``
    ``seed`` (0), ``gamma`` (vibration Γ = a ω² / g, 2.0), ``frequency`` (Hz, 30), ``vibration_time``
    (s, 0.3), ``initial_speed`` (m/s, RMS of the random lattice velocities, 0.1), ``settle_speed``
    (m/s, settled when the RMS grain speed is below it, 0.005), ``max_settle_time`` (s, 5.0),
    ``k_n`` (nondimensional stiffness used while preparing, default the contact's; softer is
    faster, the bed is re-equilibrated at the run stiffness afterwards), ``drag`` (1/s, viscous
    drag while settling, 5.0).
``[run]``
    ``dt_fraction`` (time step / collision time of the stiffest contact, 1/50: chosen by
    benchmarks/dem_dt_convergence.py, see docs/physics.md §2 "Time-step convergence": on the three
    test_small beds 0.04 and 0.02 show no bias in final depth or stop time beyond the noise of 5
    seeds (|Δ| <= 1.6 mm against seed spreads of 1.7-5.9 mm), so the bed does not decide; 1/50 is
    kept because a binary collision's restitution and duration err to first order, 0.36-0.52 % and
    0.72 % at 1/50 but 0.71-1.04 % and 1.5 % at 1/25, beyond 1 %), ``output_fps`` (Hz,
    2333), ``stop`` ("rest" | "duration"), ``duration`` (s: the run length, or the longest a
    "rest" run may take, 1.0), ``rest_speed`` (m/s, the intruder is at rest below it, 0.02),
    ``skin`` (neighbour-list skin as a fraction of the mean diameter, 0.3), ``frames_per_chunk``
    (output frames per written chunk and checkpoint, 50), ``energy`` ("on": the energy budget per
    frame, the dissipation booked contact by contact, +33 % per step; "off": the dissipated energy is
    NaN in the trajectory).  Sleeping grains (docs/physics.md §2, "Sleeping grains"): ``sleep``
    ("off" | "on": grains at rest far from the intruder are frozen until a contact wakes them),
    ``sleep_speed`` (m/s, a grain and its listed neighbours slower than it, 0.002), ``sleep_frames``
    (output frames in a row at rest before it sleeps, 3), ``sleep_force`` (fraction of the grain's
    weight: its net force must be below half of it to sleep, and a frozen grain wakes when it exceeds
    it, 0.5), ``sleep_reach`` (intruder bounding radii from its centre within which no grain
    sleeps, 3), ``wake_speed`` (m/s, a listed awake neighbour faster than it wakes a frozen grain,
    0.02; above ``sleep_speed``).

Derived quantities (mean diameter and mass, k, tau_c, time step) are properties of
:class:`Scene`; all are in SI units.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import numbers
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from compare.provenance import config_hash

log = logging.getLogger(__name__)

G = 9.81  # m s-2, gravity along +z (z downward)
SCENE_DIR = Path(__file__).parent / "scenes"


class SceneError(ValueError):
    """A scene file or value that cannot be used; the message says which key and how to fix it."""


@dataclass(frozen=True)
class Bed:
    width: float = 0.90
    depth: float = 0.70
    diameters: tuple = (0.0043, 0.0060)
    fractions: tuple = (0.5, 0.5)
    thickness: float = 0.00318
    density: float = 1200.0


@dataclass(frozen=True)
class Contact:
    model: str = "linear"
    e_n: float = 0.5
    mu: float = 0.8
    k_n: float | None = None
    force_1pct: float | None = None
    v_f: float | None = None
    k_t_ratio: float = 6.0 / 7.0
    gamma_t_ratio: float = 0.5
    ending: str = "force"


@dataclass(frozen=True)
class Walls:
    e_n: float = 0.1
    mu: float = 0.9
    diameter: float | None = None


@dataclass(frozen=True)
class Intruder:
    shape: str = "disk"
    radius: float = 0.0635
    density: float = 8800.0
    thickness: float = 0.00318
    v0: float = 4.0
    tail_length: float | None = None
    gap: float | None = None


@dataclass(frozen=True)
class Preparation:
    seed: int = 0
    gamma: float = 2.0
    frequency: float = 30.0
    vibration_time: float = 0.3
    initial_speed: float = 0.1
    settle_speed: float = 0.005
    max_settle_time: float = 5.0
    k_n: float | None = None
    drag: float = 5.0


@dataclass(frozen=True)
class Run:
    dt_fraction: float = 1.0 / 50.0
    output_fps: float = 2333.0
    stop: str = "rest"
    duration: float = 1.0
    rest_speed: float = 0.02
    skin: float = 0.3
    frames_per_chunk: int = 50
    energy: str = "on"
    sleep: str = "off"
    sleep_speed: float = 0.002
    sleep_frames: int = 3
    sleep_force: float = 0.5
    sleep_reach: float = 3.0
    wake_speed: float = 0.02


REST_FRAMES = 10  # consecutive output frames below rest_speed that end a `stop = "rest"` run


def rest_count(count: int, touched: bool, speed: float, rest_speed: float) -> int:
    """Consecutive output frames the intruder has been at rest after ``count`` of them: one more if
    it has touched the bed and moves slower than ``rest_speed`` (m/s), else none (both engines)."""
    return count + 1 if touched and speed < rest_speed else 0


SECTIONS = {"bed": Bed, "contact": Contact, "walls": Walls, "intruder": Intruder,
            "preparation": Preparation, "run": Run}


# ------------------------------------------------------------------------------ schema
@dataclass(frozen=True)
class Key:
    """The schema of one scene key: its TOML type, unit and allowed range.

    ``kind`` is ``"number"``, ``"integer"``, ``"numbers"`` (a non-empty list of numbers, each in
    the range) or ``"choice"`` (one of ``choices``); ``lo``/``hi`` bound the value (``None``: no
    bound), open or closed; ``optional`` keys may be left out and have no single default.
    """

    kind: str
    unit: str = ""
    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    hi_open: bool = False
    choices: tuple = ()
    optional: bool = False
    example: str = ""

    def range_text(self) -> str:
        lo, hi = _num_text(self.lo), _num_text(self.hi)
        if lo and hi:
            return f"in {'(' if self.lo_open else '['}{lo}, {hi}{')' if self.hi_open else ']'}"
        if lo:
            return f"{'>' if self.lo_open else '>='} {lo}"
        if hi:
            return f"{'<' if self.hi_open else '<='} {hi}"
        return ""

    def expected(self) -> str:
        if self.kind == "choice":
            return "one of " + ", ".join(repr(c) for c in self.choices)
        unit = f" in {_UNIT_NAMES.get(self.unit, self.unit)}" if self.unit else ""
        rng = self.range_text()
        if self.kind == "numbers":
            text = f"a list of numbers{unit}" + (f", each {rng}" if rng else "")
        else:
            text = f"{'a whole number' if self.kind == 'integer' else 'a number'}{unit}" + \
                (f"{',' if unit else ''} {rng}" if rng else "")
        return text + (f", e.g. {self.example}" if self.example else "")

    def accepts(self, v) -> bool:
        x = float(v)
        if not math.isfinite(x):
            return False
        if self.lo is not None and not (x > self.lo if self.lo_open else x >= self.lo):
            return False
        return self.hi is None or (x < self.hi if self.hi_open else x <= self.hi)


def _num_text(x) -> str:
    if x is None:
        return ""
    return str(int(x)) if float(x).is_integer() and abs(x) < 1e6 else f"{x:g}"


_UNIT_NAMES = {"m": "metres", "s": "seconds", "kg m-3": "kg m-3", "m/s": "m/s", "Hz": "Hz", "N": "newtons",
               "1/s": "1/s"}
_LENGTH = dict(unit="m", lo=0.0, hi=100.0, lo_open=True)       # no bed, grain or intruder is 100 m
_TIME = dict(unit="s", lo=0.0, hi=1e4, lo_open=True)
_DENSITY = dict(unit="kg m-3", lo=0.0, hi=1e5, lo_open=True)   # osmium is 22,590 kg m-3
_FRACTION_E = dict(lo=0.0, hi=1.0, lo_open=True)              # restitution in (0, 1]
_MU = dict(lo=0.0, hi=10.0, hi_open=True)

#: Every key of every table: type, unit and range (checked before anything else, one line per error).
SCHEMA: dict[str, dict[str, Key]] = {
    "bed": {
        "width": Key("number", **_LENGTH, example="0.9"),
        "depth": Key("number", **_LENGTH, example="0.7"),
        "diameters": Key("numbers", **_LENGTH, example="[0.0043, 0.006]"),
        "fractions": Key("numbers", lo=0.0, hi=1.0, example="[0.5, 0.5]"),
        "thickness": Key("number", **_LENGTH, example="0.00318"),
        "density": Key("number", **_DENSITY, example="1200.0"),
    },
    "contact": {
        "model": Key("choice", choices=("linear", "hertz")),
        "e_n": Key("number", **_FRACTION_E),
        "mu": Key("number", **_MU),
        "k_n": Key("number", lo=0.0, hi=1e20, lo_open=True, optional=True),
        "force_1pct": Key("number", unit="N", lo=0.0, hi=1e12, lo_open=True, optional=True),
        "v_f": Key("number", unit="m/s", lo=0.0, hi=1e5, lo_open=True, optional=True),
        "k_t_ratio": Key("number", lo=0.0, hi=100.0, lo_open=True),
        "gamma_t_ratio": Key("number", lo=0.0, hi=100.0),
        "ending": Key("choice", choices=("force", "overlap")),
    },
    "walls": {
        "e_n": Key("number", **_FRACTION_E),
        "mu": Key("number", **_MU),
        "diameter": Key("number", **_LENGTH, optional=True),
    },
    "intruder": {
        "shape": Key("choice", choices=("disk", "ogive")),
        "radius": Key("number", **_LENGTH, example="0.0635"),
        "density": Key("number", **_DENSITY, example="8800.0"),
        "thickness": Key("number", **_LENGTH, example="0.00318"),
        "v0": Key("number", unit="m/s", lo=0.0, hi=1e3),
        "tail_length": Key("number", **_LENGTH, optional=True),
        "gap": Key("number", unit="m", lo=0.0, hi=100.0, optional=True),
    },
    "preparation": {
        "seed": Key("integer", lo=0),
        "gamma": Key("number", lo=0.0, hi=10.0),
        "frequency": Key("number", unit="Hz", lo=0.0, hi=1e6, lo_open=True),
        "vibration_time": Key("number", unit="s", lo=0.0, hi=1e4),
        "initial_speed": Key("number", unit="m/s", lo=0.0, hi=1e3),
        "settle_speed": Key("number", unit="m/s", lo=0.0, hi=1e3, lo_open=True),
        "max_settle_time": Key("number", **_TIME),
        "k_n": Key("number", lo=0.0, hi=1e20, lo_open=True, optional=True),
        "drag": Key("number", unit="1/s", lo=0.0, hi=1e9),
    },
    "run": {
        "dt_fraction": Key("number", lo=0.0, hi=1.0, lo_open=True, example="0.02"),
        "output_fps": Key("number", unit="Hz", lo=0.0, hi=1e9, lo_open=True, example="2333.0"),
        "stop": Key("choice", choices=("rest", "duration")),
        "duration": Key("number", **_TIME),
        "rest_speed": Key("number", unit="m/s", lo=0.0, hi=1e3, lo_open=True),
        "skin": Key("number", lo=0.0, hi=10.0, lo_open=True),
        "frames_per_chunk": Key("integer", lo=1),
        "energy": Key("choice", choices=("on", "off")),
        "sleep": Key("choice", choices=("off", "on")),
        "sleep_speed": Key("number", unit="m/s", lo=0.0, hi=1e3, lo_open=True, example="0.002"),
        "sleep_frames": Key("integer", lo=1, example="3"),
        "sleep_force": Key("number", lo=0.0, hi=1e6, lo_open=True, example="0.5"),
        "sleep_reach": Key("number", lo=1.0, hi=1e3, example="3.0"),
        "wake_speed": Key("number", unit="m/s", lo=0.0, hi=1e3, lo_open=True, example="0.02"),
    },
}

_LENGTH_UNITS = {"nm": 1e-9, "um": 1e-6, "µm": 1e-6, "mm": 1e-3, "cm": 1e-2, "dm": 0.1, "m": 1.0, "km": 1e3,
                 "in": 0.0254, "inch": 0.0254, "ft": 0.3048}
_QUANTITY = re.compile(r"^\s*([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)\s*([a-zA-Zµ/]*)\s*$")


def _is_number(v) -> bool:
    return isinstance(v, numbers.Real) and not isinstance(v, (bool, np.bool_))


def _describe(v) -> str:
    """A TOML value as a user sees it: its TOML type and its value."""
    if isinstance(v, (bool, np.bool_)):
        return f"the boolean {str(bool(v)).lower()}"
    if isinstance(v, str):
        return f"the string {v!r}"
    if isinstance(v, (list, tuple)):
        text = repr(list(v))
        return f"the list {text if len(text) <= 60 else text[:57] + '...'}"
    if isinstance(v, dict):
        return "a table"
    if _is_number(v):
        return f"{v!r}" if math.isfinite(float(v)) else f"{float(v)}"
    if v is None:
        return "nothing (None)"
    return f"the {type(v).__name__} {v}"


def _hint(spec: Key, v) -> str:
    """How to write a value that was almost right (a quoted number, a number with a unit, a list)."""
    if isinstance(v, str):
        m = _QUANTITY.match(v)
        if m and not m.group(2):
            return f" (write the number without quotes: {m.group(1)})"
        if m and spec.unit == "m" and m.group(2) in _LENGTH_UNITS:
            si = float(m.group(1)) * _LENGTH_UNITS[m.group(2)]
            return f" (lengths are plain numbers in metres: write {v.strip()!r} as {si:.6g})"
        if m:
            unit = _UNIT_NAMES.get(spec.unit, spec.unit) if spec.unit else "SI units"
            return f" (numbers carry no unit here: write the value in {unit} without quotes)"
    if spec.kind == "numbers" and _is_number(v):
        return f" (write [{v!r}] for a single value)"
    if spec.kind in ("number", "integer") and isinstance(v, (list, tuple)) and len(v) == 1 and _is_number(v[0]):
        return f" (write {v[0]!r} without the brackets)"
    if spec.kind == "integer" and _is_number(v) and not isinstance(v, numbers.Integral) \
            and math.isfinite(v) and float(v).is_integer():
        return f" (write {int(v)} without a decimal point)"
    return ""


def check_key(sec: str, key: str, v, *, where: str) -> None:
    """Check one value against :data:`SCHEMA`; raise a one-line :class:`SceneError` naming file, key and value."""
    spec = SCHEMA[sec][key]
    if v is None and spec.optional:
        return
    ok = True
    bad = v
    if spec.kind == "choice":
        ok = isinstance(v, str) and v in spec.choices
    elif spec.kind == "numbers":
        ok = isinstance(v, (list, tuple)) and len(v) > 0
        if ok:
            for k, x in enumerate(v):
                if not (_is_number(x) and spec.accepts(x)):
                    raise SceneError(f"{where}: [{sec}] {key} must be {spec.expected()}, got {_describe(x)} "
                                     f"at position {k + 1} of {_describe(v)}{_hint(spec, x)}.")
    elif spec.kind == "integer":
        ok = isinstance(v, numbers.Integral) and not isinstance(v, (bool, np.bool_)) and spec.accepts(v)
    else:
        ok = _is_number(v) and spec.accepts(v)
    if not ok:
        raise SceneError(f"{where}: [{sec}] {key} must be {spec.expected()}, got {_describe(bad)}{_hint(spec, bad)}.")


@dataclass(frozen=True)
class Scene:
    """One validated scene (SI units).  Build with :func:`load_scene` or :func:`make_scene`."""

    bed: Bed = field(default_factory=Bed)
    contact: Contact = field(default_factory=Contact)
    walls: Walls = field(default_factory=Walls)
    intruder: Intruder = field(default_factory=Intruder)
    preparation: Preparation = field(default_factory=Preparation)
    run: Run = field(default_factory=Run)
    name: str = "scene"
    path: str | None = None

    # ---- derived (SI) ------------------------------------------------------------------
    @property
    def d_mean(self) -> float:
        """Number-mean grain diameter d (m), the paper's length unit."""
        return float(np.dot(self.bed.diameters, self.bed.fractions))

    @property
    def grain_masses(self) -> np.ndarray:
        """Mass of each grain species (kg)."""
        d = np.asarray(self.bed.diameters, float)
        return self.bed.density * self.bed.thickness * np.pi * d ** 2 / 4.0

    @property
    def m_mean(self) -> float:
        """Number-mean grain mass m (kg), the paper's mass unit."""
        return float(np.dot(self.grain_masses, self.bed.fractions))

    @property
    def k_n(self) -> float:
        """Nondimensional normal stiffness k_n of the run (from k_n, force_1pct or v_f)."""
        return stiffness_k_n(self.contact, d=self.d_mean, m=self.m_mean)

    @property
    def k(self) -> float:
        """Dimensional stiffness k = k_n m g / d (N/m; for Hertz the prefactor of the nondimensional law)."""
        return self.k_n * self.m_mean * G / self.d_mean

    @property
    def tau_c(self) -> float:
        """Paper's binary collision time tau_c = pi sqrt(d / (2 g k_n)) (s)."""
        return math.pi * math.sqrt(self.d_mean / (2.0 * G * self.k_n))

    @property
    def wall_diameter(self) -> float:
        """Diameter of the fixed wall particles (m)."""
        return float(self.walls.diameter or self.d_mean)

    @property
    def friction(self) -> bool:
        """True when any pair has friction (grains or walls)."""
        return self.contact.mu > 0 or self.walls.mu > 0

    @property
    def tail_length(self) -> float:
        """Ogive tail length (m); 0 for a disk."""
        if self.intruder.shape != "ogive":
            return 0.0
        return float(self.intruder.tail_length if self.intruder.tail_length is not None else 2 * self.intruder.radius)

    @property
    def intruder_area(self) -> float:
        """Intruder area in the plane (m^2): disk, or half disk nose + rectangular tail for the ogive."""
        r = self.intruder.radius
        if self.intruder.shape == "disk":
            return math.pi * r * r
        return 0.5 * math.pi * r * r + 2 * r * self.tail_length

    @property
    def intruder_mass(self) -> float:
        """Intruder mass (kg)."""
        return self.intruder.density * self.intruder.thickness * self.intruder_area

    @property
    def intruder_inertia(self) -> float:
        """Intruder moment of inertia about its nose centre (kg m^2)."""
        r, rho_t = self.intruder.radius, self.intruder.density * self.intruder.thickness
        if self.intruder.shape == "disk":
            return 0.5 * self.intruder_mass * r * r
        L = self.tail_length
        half = rho_t * math.pi * r ** 4 / 4.0  # half disk about the centre of its flat side
        rect = rho_t * 2 * r * L * ((2 * r) ** 2 + L ** 2) / 12.0 + rho_t * 2 * r * L * (L / 2) ** 2
        return half + rect

    def config(self) -> dict:
        """Everything that defines the scene, as plain JSON-able data (for hashes and provenance)."""
        return {k: dataclasses.asdict(getattr(self, k)) for k in SECTIONS}

    def hash(self) -> str:
        return config_hash(self.config())

    def replace(self, **sections) -> Scene:
        """A new scene with some keys changed: ``scene.replace(contact={"mu": 0.0})``."""
        raw = self.config()
        for sec, vals in sections.items():
            if sec not in SECTIONS:
                raise SceneError(f"unknown scene section [{sec}]; known: {sorted(SECTIONS)}.")
            raw[sec].update(vals)
        return make_scene(raw, name=self.name, path=self.path)


def stiffness_k_n(contact: Contact, *, d: float, m: float) -> float:
    """Nondimensional k_n from whichever of k_n, force_1pct (N) or v_f (m/s) the contact gives.

    For ``force_1pct`` the Hertz prefactor carries the nondimensional factor
    sqrt(d_i d_j/(d_i + d_j)) sqrt(x) = sqrt(0.5 * 0.01) of a mean pair at 1 % compression (so it
    is ~14 times the linear one, docs/physics.md).  For ``v_f`` the linear k_n gives a mean-pair
    collision time d / v_f; the Hertz k_n gives the same force at 1 % compression as that
    linear law.
    """
    given = [key for key in ("k_n", "force_1pct", "v_f") if getattr(contact, key) is not None]
    if len(given) > 1:
        raise SceneError(f"[contact] gives {given}: give only one of k_n, force_1pct, v_f.")
    hertz = contact.model == "hertz"
    if contact.k_n is not None:
        return float(contact.k_n)
    if contact.force_1pct is not None:
        k = contact.force_1pct / (0.01 * d)  # N/m for the linear law
        if hertz:
            k /= math.sqrt(0.5 * 0.01)
        return k * d / (m * G)
    v_f = contact.v_f if contact.v_f is not None else 300.0
    k_n = math.pi ** 2 * v_f ** 2 / (2.0 * G * d)
    if hertz:
        k_n /= math.sqrt(0.5 * 0.01)
    return k_n


# -------------------------------------------------------------------------- validation
def _check(cond, msg):
    if not cond:
        raise SceneError(msg)


def _validate(scene: Scene, where: str) -> None:
    b, c, w, i, p, r = scene.bed, scene.contact, scene.walls, scene.intruder, scene.preparation, scene.run
    pos = {"[bed] width": b.width, "[bed] depth": b.depth, "[bed] thickness": b.thickness,
           "[bed] density": b.density, "[intruder] radius": i.radius, "[intruder] density": i.density,
           "[intruder] thickness": i.thickness, "[preparation] frequency": p.frequency,
           "[run] output_fps": r.output_fps, "[run] duration": r.duration, "[run] skin": r.skin,
           "[run] dt_fraction": r.dt_fraction, "[preparation] max_settle_time": p.max_settle_time,
           "[preparation] settle_speed": p.settle_speed}
    for key, val in pos.items():
        _check(isinstance(val, (int, float)) and math.isfinite(val) and val > 0,
               f"{where}: {key} = {val!r} must be a positive number (SI units).")
    _check(len(b.diameters) >= 1 and len(b.diameters) == len(b.fractions),
           f"{where}: [bed] diameters and fractions must be lists of the same length.")
    _check(all(dd > 0 for dd in b.diameters), f"{where}: [bed] diameters (m) must be positive.")
    _check(all(f >= 0 for f in b.fractions) and abs(sum(b.fractions) - 1) < 1e-6,
           f"{where}: [bed] fractions must be non-negative number fractions summing to 1, got {list(b.fractions)}.")
    _check(max(b.diameters) < 0.2 * min(b.width, b.depth),
           f"{where}: [bed] grains of {max(b.diameters)} m do not fit a {b.width} m x {b.depth} m box; "
           "diameters are in metres.")
    _check(c.model in ("linear", "hertz"), f"{where}: [contact] model = {c.model!r}: use 'linear' or 'hertz'.")
    _check(c.ending in ("force", "overlap"), f"{where}: [contact] ending = {c.ending!r}: use 'force' or 'overlap'.")
    for key, e in (("[contact] e_n", c.e_n), ("[walls] e_n", w.e_n)):
        _check(0 < e <= 1, f"{where}: {key} = {e!r} must be in (0, 1].")
    for key, mu in (("[contact] mu", c.mu), ("[walls] mu", w.mu)):
        _check(0 <= mu < 10, f"{where}: {key} = {mu!r} must be in [0, 10).")
    for key in ("k_n", "force_1pct", "v_f"):
        val = getattr(c, key)
        _check(val is None or (math.isfinite(val) and val > 0), f"{where}: [contact] {key} = {val!r} must be positive.")
    try:
        stiffness_k_n(c, d=scene.d_mean, m=scene.m_mean)
    except SceneError as exc:
        raise SceneError(f"{where}: {exc}") from None
    _check(c.k_t_ratio > 0 and c.gamma_t_ratio >= 0,
           f"{where}: [contact] k_t_ratio must be > 0 and gamma_t_ratio >= 0.")
    _check(w.diameter is None or w.diameter > 0, f"{where}: [walls] diameter (m) must be positive.")
    _check(i.shape in ("disk", "ogive"), f"{where}: [intruder] shape = {i.shape!r}: use 'disk' or 'ogive'.")
    _check(i.tail_length is None or (i.shape == "ogive" and i.tail_length > 0),
           f"{where}: [intruder] tail_length (m) is for shape = 'ogive' only and must be positive.")
    _check(i.v0 >= 0 and math.isfinite(i.v0), f"{where}: [intruder] v0 (m/s, downward) must be >= 0.")
    _check(i.gap is None or i.gap >= 0, f"{where}: [intruder] gap (m) must be >= 0.")
    _check(2 * i.radius < b.width, f"{where}: [intruder] radius {i.radius} m does not fit the {b.width} m bed.")
    _check(0 <= p.gamma <= 10,
           f"{where}: [preparation] gamma = {p.gamma!r}: use 0 (no vibration) to 10; the paper uses [1, 5].")
    _check(p.vibration_time >= 0 and p.initial_speed >= 0 and p.drag >= 0,
           f"{where}: [preparation] vibration_time, initial_speed, drag must be >= 0.")
    _check(p.k_n is None or p.k_n > 0, f"{where}: [preparation] k_n must be positive.")
    _check(isinstance(p.seed, int), f"{where}: [preparation] seed must be an integer.")
    _check(r.stop in ("rest", "duration"), f"{where}: [run] stop = {r.stop!r}: use 'rest' or 'duration'.")
    _check(r.rest_speed > 0, f"{where}: [run] rest_speed (m/s) must be positive.")
    _check(isinstance(r.frames_per_chunk, int) and r.frames_per_chunk >= 1,
           f"{where}: [run] frames_per_chunk must be a positive integer.")
    _check(r.wake_speed > r.sleep_speed,
           f"{where}: [run] wake_speed = {r.wake_speed!r} m/s must exceed sleep_speed = {r.sleep_speed!r} m/s "
           "(else a grain just asleep would wake its neighbours); raise wake_speed.")
    # every value in range can still combine into a degenerate scene (a v_f of 1e-266 m/s: k_n = 0)
    for name, what in (("d_mean", "mean grain diameter (m)"), ("m_mean", "mean grain mass (kg)"),
                       ("k_n", "stiffness k_n from [contact] k_n, force_1pct or v_f"), ("k", "stiffness k (N/m)"),
                       ("tau_c", "collision time (s)"), ("intruder_mass", "intruder mass (kg)"),
                       ("intruder_inertia", "intruder moment of inertia (kg m2)")):
        val = getattr(scene, name)
        _check(math.isfinite(val) and val > 0,
               f"{where}: the scene's {what} comes out as {val!r}: check the sizes, densities and stiffness "
               "(SI units).")


def make_scene(raw: dict, *, name: str = "scene", path=None) -> Scene:
    """Build and validate a Scene from a dict of tables (the parsed TOML)."""
    where = str(path) if path else f"scene {name!r}"
    if not isinstance(raw, dict):
        raise SceneError(f"{where}: a scene is a table of tables ([bed], [contact], ...).")
    sections = {}
    for sec, val in raw.items():
        if sec not in SECTIONS:
            raise SceneError(f"{where}: unknown table [{sec}]; known tables: {', '.join(SECTIONS)}.")
        if not isinstance(val, dict):
            raise SceneError(f"{where}: [{sec}] must be a table of keys.")
        cls = SECTIONS[sec]
        known = {f.name: f for f in dataclasses.fields(cls)}
        kw = {}
        for key, v in val.items():
            if key not in known:
                raise SceneError(f"{where}: unknown key {key!r} in [{sec}]; known keys: {', '.join(known)}.")
            check_key(sec, key, v, where=where)
            if isinstance(v, list):
                v = tuple(float(x) for x in v)
            elif isinstance(v, bool) or v is None:
                pass
            elif isinstance(v, int) and key not in ("seed", "frames_per_chunk", "sleep_frames"):
                v = float(v)
            kw[key] = v
        try:
            sections[sec] = cls(**kw)
        except TypeError as exc:
            raise SceneError(f"{where}: [{sec}]: {exc}") from None
    scene = Scene(**sections, name=name, path=str(path) if path else None)
    try:
        _validate(scene, where)
    except TypeError as exc:
        raise SceneError(f"{where}: a value has the wrong type ({exc}); numbers are plain TOML numbers.") from None
    except ArithmeticError as exc:  # e.g. an overflow of the derived stiffness
        raise SceneError(f"{where}: the values give an out-of-range derived quantity ({exc}); check the "
                         "[contact] stiffness and the sizes (SI units).") from None
    return scene


def load_scene(path) -> Scene:
    """Read and validate a TOML scene file.

    ``path`` may also be the stem of a shipped scene in ``dem/scenes`` (e.g. ``"demo"``).
    """
    p = Path(path)
    # a bare name is a shipped scene unless a file of that name is here (a folder called "demo",
    # such as the demo's own output, must not hide the shipped demo scene)
    if not p.is_file() and len(p.parts) == 1 and not p.suffix and (SCENE_DIR / f"{p.name}.toml").exists():
        p = SCENE_DIR / f"{p.name}.toml"
    if not p.is_file():
        what = "a folder, not a scene file" if p.is_dir() else "no such scene file"
        raise FileNotFoundError(f"{p}: {what} (shipped scenes: {', '.join(list_scenes())}).")
    try:
        raw = tomllib.loads(p.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise SceneError(f"{p}: not valid TOML ({exc}).") from None
    except RecursionError:
        raise SceneError(f"{p}: not a scene (arrays or tables nested too deeply to read).") from None
    except UnicodeDecodeError as exc:
        raise SceneError(f"{p}: not a text file in UTF-8 ({exc.reason} at byte {exc.start}); a scene is a TOML "
                         "file, e.g. dem/scenes/demo.toml.") from None
    except OSError as exc:
        raise SceneError(f"{p}: cannot be read ({exc.strerror or exc}).") from None
    return make_scene(raw, name=p.stem, path=p)


def list_scenes() -> list[str]:
    """Stems of the scene files shipped in dem/scenes."""
    return sorted(q.stem for q in SCENE_DIR.glob("*.toml"))
