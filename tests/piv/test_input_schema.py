"""mask.json, granflow.json ranges and the intruder's size: one-line errors naming the file, key or value."""

import json

import numpy as np
import pytest

from piv.masks import MaskError, check_intruder_radius, load_static_mask, parse_polygons, read_mask_json
from piv.sidecar import SidecarError, validate_sidecar

CAL = dict(shape=(64, 64), m_per_px=1e-3, origin_px=(32.0, 0.0))
TRI = [[-0.01, 0.01], [0.01, 0.01], [0.0, 0.03]]


@pytest.mark.parametrize("text, match", [
    ("5", r"expected a list of \(x, z\) vertices in metres.*got the number 5\."),
    ('"tri"', r"got the string 'tri'"),
    ("null", r"got null"),
    ("[]", r"got the list \[\]"),
    ('{"poly": []}', r"a JSON object needs a \"polygon\" key, got an object with keys \['poly'\]"),
    ('{"polygon": 3}', r"got the number 3"),
    ("[[1, 2], [3, 4]]", r"polygon needs at least 3 \(x, z\) vertices in metres, got 2 vertices"),
    ('[[1, 2], [3, 4], [5, "a"]]', r"polygon, vertex 3 must be two finite numbers \[x, z\] in metres, got the list"),
    ("[[1, 2], [3, 4], [5, 6, 7]]", r"vertex 3 must be two finite numbers"),
    ("[[1, 2], [3, true], [5, 6]]", r"vertex 2 must be two finite numbers"),
    ("[[1, 2], [3, NaN], [5, 6]]", r"vertex 2 must be two finite numbers"),
    ("[[[0, 0], [1, 0], [0, 1]], [[0, 0], [1, 0]]]", r"polygon 2 needs at least 3"),
    ("[1, 2", r"not valid JSON"),
    ("[" * 100000, r"not valid JSON"),
])
def test_bad_mask_json_is_one_line(tmp_path, text, match):
    p = tmp_path / "mask.json"
    p.write_text(text)
    with pytest.raises(MaskError, match=match) as info:
        load_static_mask(p, **CAL)
    assert "\n" not in str(info.value) and "mask.json" in str(info.value)


def test_good_mask_json_forms_agree(tmp_path):
    p = tmp_path / "mask.json"
    ref = None
    for data in (TRI, {"polygon": TRI}, {"polygons": [TRI]}, [TRI]):
        p.write_text(json.dumps(data))
        m = load_static_mask(p, **CAL)
        assert m.any()
        ref = m if ref is None else ref
        np.testing.assert_array_equal(m, ref)
    two = parse_polygons([TRI, [[0.0, 0.0], [0.005, 0.0], [0.0, 0.005]]])
    assert len(two) == 2 and two[0].dtype == float and two[0].shape == (3, 2)
    assert len(read_mask_json(p)) == 1
    (tmp_path / "bin.json").write_bytes(b"\xff\xfe\x00")
    with pytest.raises(MaskError, match="not valid JSON"):
        read_mask_json(tmp_path / "bin.json")


@pytest.mark.parametrize("key, value, match", [
    ("fps", 0, r"key 'fps' must be a positive number up to 1e\+09 \(Hz\), got 0; fix it in the file"),
    ("fps", float("nan"), r"key 'fps' must be a positive number"),
    ("m_per_px", -1e-4, r"key 'm_per_px' must be a positive number"),
    ("intruder_radius_m", 0.0, r"key 'intruder_radius_m' must be a positive number"),
    ("origin_px", [float("inf"), 1.0], r"key 'origin_px' must be two numbers \[column, row\]"),
    ("bit_depth", 0, r"key 'bit_depth' must be a whole number from 1 to 32"),
    ("n_frames", -3, r"key 'n_frames' must be a whole number from 0"),
    ("fps", 10 ** 400, r"key 'fps' must be a positive number"),
])
def test_sidecar_ranges(key, value, match):
    with pytest.raises(SidecarError, match=match) as info:
        validate_sidecar({key: value}, path="v/granflow.json")
    assert "\n" not in str(info.value) and str(info.value).startswith("v/granflow.json: ")


def test_intruder_radius_larger_than_the_frame():
    assert check_intruder_radius(0.0635, m_per_px=4e-4, shape=(1024, 1024)) == 0.0635 / 4e-4
    with pytest.raises(MaskError, match=r"vid: the intruder radius 5 m is 1.25e\+04 px at 0.0004 m/px, but the "
                                        r"frames are 1024x1024 px.*in metres, e.g. 0.0635"):
        check_intruder_radius(5.0, m_per_px=4e-4, shape=(1024, 1024), where="vid")


def test_run_piv_refuses_an_intruder_larger_than_the_frames(tmp_path):
    import cv2

    from piv.run import run_piv

    folder = tmp_path / "f"
    folder.mkdir()
    rng = np.random.default_rng(0)
    for k in range(3):
        cv2.imwrite(str(folder / f"frame_{k:05d}.png"), rng.integers(0, 200, (64, 64)).astype(np.uint8))
    (folder / "granflow.json").write_text(json.dumps({"fps": 1000.0, "m_per_px": 1e-4, "origin_px": [32.0, 0.0],
                                                      "intruder_radius_m": 5.0}))
    with pytest.raises(MaskError, match=r"intruder radius 5 m is 5e\+04 px.*64x64 px"):
        run_piv(folder, tmp_path / "o.nc", settings={"windows": (32, 16)})
    assert not (tmp_path / "o.nc").exists()
