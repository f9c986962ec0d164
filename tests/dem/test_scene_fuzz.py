"""Property-based: any TOML a user can write gives a Scene or a one-line SceneError, never another exception."""

import datetime as dt
import json
import math

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from dem.estimate import estimate
from dem.scene import SCHEMA, SECTIONS, SceneError, load_scene, make_scene

FUZZ = settings(max_examples=80, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])

scalars = st.one_of(
    st.booleans(), st.integers(-2**63, 2**63 - 1), st.floats(allow_nan=True, allow_infinity=True),
    st.floats(min_value=1e-6, max_value=10.0), st.text(max_size=12), st.sampled_from(["0.5", "4.3mm", "disk", "hertz"]),
    st.dates(min_value=dt.date(1, 1, 1)), st.times(),
)
values = st.recursive(scalars, lambda inner: st.lists(inner, max_size=4), max_leaves=6)
known_key = st.sampled_from([(sec, key) for sec in SCHEMA for key in SCHEMA[sec]])


@st.composite
def raw_scenes(draw):
    raw = {}
    for _ in range(draw(st.integers(1, 4))):
        sec, key = draw(known_key)
        if draw(st.integers(0, 9)) == 0:  # now and then an unknown table or key
            sec, key = draw(st.sampled_from([(sec, "widht"), ("beds", key)]))
        raw.setdefault(sec, {})[key] = draw(values)
    return raw


def _check(scene):
    for name in ("d_mean", "m_mean", "k_n", "k", "tau_c", "intruder_mass", "intruder_inertia", "wall_diameter"):
        assert math.isfinite(getattr(scene, name)) or name == "k_n", name
    est = estimate(scene)
    assert est.grains >= 1 and est.memory_bytes > 0 and scene.hash()


@FUZZ
@given(raw=raw_scenes())
def test_make_scene_gives_a_scene_or_a_scene_error(raw):
    try:
        scene = make_scene(raw, name="fuzz")
    except SceneError as exc:
        assert "\n" not in str(exc) and str(exc).startswith("scene 'fuzz': ")
        return
    _check(scene)


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return str(v).lower()
    if isinstance(v, float):
        return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf") if math.isinf(v) else repr(v)
    if isinstance(v, (int, dt.date, dt.time)):
        return v.isoformat() if isinstance(v, (dt.date, dt.time)) else str(v)
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)
    return "[" + ", ".join(_toml_value(x) for x in v) + "]"


@FUZZ
@given(raw=raw_scenes())
def test_load_scene_of_any_toml_file(tmp_path_factory, raw):
    path = tmp_path_factory.mktemp("fuzz") / "scene.toml"
    path.write_text("".join(f"[{sec}]\n" + "".join(f"{k} = {_toml_value(v)}\n" for k, v in keys.items())
                            for sec, keys in raw.items()), encoding="utf-8")
    try:
        scene = load_scene(path)
    except SceneError as exc:
        assert "\n" not in str(exc) and str(path) in str(exc)
        return
    _check(scene)


@settings(max_examples=60, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.one_of(st.binary(max_size=200), st.text(alphabet='[]{}=." \n#abe_n0.5,', max_size=200).map(str.encode)))
def test_any_bytes_as_a_scene_file(tmp_path_factory, data):
    path = tmp_path_factory.mktemp("bytes") / "scene.toml"
    path.write_bytes(data)
    try:
        _check(load_scene(path))
    except SceneError as exc:
        assert "\n" not in str(exc)


def test_the_fuzz_reaches_every_section():
    assert set(SCHEMA) == set(SECTIONS)
    path_bits = []
    for sec in SCHEMA:
        try:
            make_scene({sec: {next(iter(SCHEMA[sec])): "x"}})
        except SceneError as exc:
            path_bits.append(f"[{sec}]" in str(exc))
    assert all(path_bits) and len(path_bits) == len(SCHEMA)


def _in_range(spec):
    if spec.kind == "choice":
        return st.sampled_from(spec.choices)
    lo = 0.0 if spec.lo is None else float(spec.lo)
    hi = 1e6 if spec.hi is None else float(spec.hi)
    if spec.kind == "integer":
        return st.integers(int(lo), int(min(hi, 2**63 - 1)))
    num = st.floats(lo, hi, exclude_min=spec.lo_open, exclude_max=spec.hi_open)
    edge = st.sampled_from([x for x in (lo, hi, lo * 1.000001 + 1e-300, hi * 0.999999) if spec.accepts(x)] or [hi])
    one = st.one_of(num, edge)
    return st.lists(one, min_size=1, max_size=3) if spec.kind == "numbers" else one


@st.composite
def in_range_scenes(draw):
    raw = {}
    for _ in range(draw(st.integers(1, 6))):
        sec, key = draw(known_key)
        raw.setdefault(sec, {})[key] = draw(_in_range(SCHEMA[sec][key]))
    return raw


@FUZZ
@given(raw=in_range_scenes())
def test_values_in_range_give_a_scene_or_a_cross_check_error(raw):
    """Each value within its range: the cross-checks (fractions sum to 1, grains fit the box, one stiffness,
    ...) may still refuse the scene, with a SceneError; a scene they pass has finite derived quantities."""
    try:
        scene = make_scene(raw, name="fuzz")
    except SceneError as exc:
        assert "\n" not in str(exc)
        return
    _check(scene)
