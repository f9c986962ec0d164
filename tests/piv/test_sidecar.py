"""The granflow.json schema: one-line errors naming the file and the key; the writer needs a complete folder."""

import json

import pytest

from piv.frames import FrameError, open_frames
from piv.sidecar import SCHEMA, WRITTEN, SidecarError, read_sidecar, validate_sidecar, write_sidecar

GOOD = {"fps": 2333.0, "m_per_px": 4e-4, "origin_px": [512.0, 100.0], "bit_depth": 16, "n_frames": 3,
        "frame_pattern": "frame_{:05d}.tif", "generator": "test", "notes": "unknown keys are kept"}


def test_round_trip_and_every_written_key_is_in_the_schema(tmp_path):
    assert set(WRITTEN) <= set(SCHEMA)
    path = write_sidecar(tmp_path, GOOD)
    assert path.read_text() == json.dumps(GOOD, indent=1)
    assert read_sidecar(tmp_path) == GOOD == read_sidecar(path, require=WRITTEN)


@pytest.mark.parametrize("key, value", [("fps", "2333"), ("origin_px", [1.0]), ("n_frames", 3.0),
                                        ("bit_depth", True), ("frame_pattern", 5)])
def test_bad_types_name_the_file_and_key(tmp_path, key, value):
    (tmp_path / "granflow.json").write_text(json.dumps({**GOOD, key: value}))
    with pytest.raises(SidecarError, match=rf"granflow.json: key '{key}' must be") as info:
        read_sidecar(tmp_path)
    assert "\n" not in str(info.value)


def test_missing_keys_bad_json_and_no_file(tmp_path):
    with pytest.raises(SidecarError, match=r"missing keys \['n_frames'\]"):
        write_sidecar(tmp_path, {k: v for k, v in GOOD.items() if k != "n_frames"})
    assert not (tmp_path / "granflow.json").exists()
    with pytest.raises(FileNotFoundError, match="no sidecar"):
        read_sidecar(tmp_path)
    (tmp_path / "granflow.json").write_text("[1, 2]")
    with pytest.raises(SidecarError, match="must be a JSON object"):
        validate_sidecar(json.loads("[1, 2]"), path=tmp_path / "granflow.json")
    (tmp_path / "granflow.json").write_text("{not json")
    with pytest.raises(FrameError, match="granflow.json: sidecar is not valid JSON"):  # piv's reader names it too
        open_frames(tmp_path)
