"""Property-based: any JSON as granflow.json or mask.json gives a result or the reader's one-line error."""

import json

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from piv.masks import MaskError, load_static_mask, parse_polygons
from piv.sidecar import SCHEMA, SidecarError, read_sidecar, validate_sidecar

FUZZ = settings(max_examples=100, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])

scalars = st.one_of(st.none(), st.booleans(), st.integers(-10**30, 10**30), st.floats(allow_nan=True),
                    st.floats(-1.0, 1.0), st.text(max_size=10))
json_values = st.recursive(scalars, lambda inner: st.one_of(st.lists(inner, max_size=5),
                                                            st.dictionaries(st.text(max_size=8), inner, max_size=4)),
                           max_leaves=12)
schema_objects = st.dictionaries(st.sampled_from(sorted(SCHEMA) + ["notes"]), json_values, max_size=5)


@FUZZ
@given(meta=st.one_of(json_values, schema_objects))
def test_sidecar_schema_or_a_sidecar_error(meta):
    try:
        out = validate_sidecar(meta, path="v/granflow.json")
    except SidecarError as exc:
        assert "\n" not in str(exc) and str(exc).startswith("v/granflow.json: ")
        return
    assert out is meta and isinstance(meta, dict)
    for key in ("fps", "m_per_px", "intruder_radius_m"):
        if key in meta:
            assert 0 < float(meta[key]) < float("inf")


@FUZZ
@given(data=st.one_of(st.binary(max_size=100), schema_objects.map(lambda m: json.dumps(m).encode())))
def test_sidecar_file_of_any_bytes(tmp_path_factory, data):
    path = tmp_path_factory.mktemp("sc") / "granflow.json"
    path.write_bytes(data)
    try:
        assert isinstance(read_sidecar(path), dict)
    except SidecarError as exc:
        assert "\n" not in str(exc) and str(path) in str(exc)


coords = st.one_of(st.floats(-0.05, 0.05), st.integers(-1, 1), st.floats(allow_nan=True), st.booleans(),
                   st.text(max_size=2), st.floats(-1e12, 1e12))
vertices = st.lists(st.one_of(st.lists(coords, min_size=2, max_size=2), st.lists(coords, max_size=3), coords),
                    max_size=6)
masks = st.one_of(json_values, vertices, st.lists(vertices, max_size=3), vertices.map(lambda v: {"polygon": v}),
                  st.lists(vertices, max_size=3).map(lambda v: {"polygons": v}))


@FUZZ
@given(data=masks)
def test_mask_json_polygons_or_a_mask_error(tmp_path_factory, data):
    try:
        polys = parse_polygons(data, name="mask m.json")
    except MaskError as exc:
        assert "\n" not in str(exc) and str(exc).startswith("mask m.json: ")
        return
    assert polys and all(p.ndim == 2 and p.shape[1] == 2 and p.shape[0] >= 3 for p in polys)
    path = tmp_path_factory.mktemp("mask") / "m.json"
    path.write_text(json.dumps(data))
    try:
        m = load_static_mask(path, shape=(32, 40), m_per_px=1e-3, origin_px=(20.0, 0.0))
    except MaskError as exc:  # a vertex far outside the frames (a unit slip)
        assert "\n" not in str(exc) and "far outside" in str(exc)
        return
    assert m.shape == (32, 40) and m.dtype == bool


@FUZZ
@given(data=st.binary(max_size=100))
def test_mask_file_of_any_bytes(tmp_path_factory, data):
    path = tmp_path_factory.mktemp("mb") / "m.json"
    path.write_bytes(data)
    try:
        m = load_static_mask(path, shape=(8, 8), m_per_px=1e-3, origin_px=(4.0, 0.0))
    except MaskError as exc:
        assert "\n" not in str(exc) and "m.json" in str(exc)
    else:
        assert m.shape == (8, 8) and np.asarray(m).dtype == bool
