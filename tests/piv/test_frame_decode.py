"""Frames verified fully decoded: truncated JPEG/PNG/TIFF, empty, 8-bit among 16-bit, wrong size, in both modes."""

import json
import logging

import cv2
import numpy as np
import pytest

from compare.field import Flag
from compare.netcdf import open_flowfield
from piv.frames import FrameError, open_frames
from piv.run import run_piv
from piv.settings import PIVSettings
from synthetic_data.flows import Uniform
from synthetic_data.pairs import sequence

SETTINGS = PIVSettings(windows=(32, 16), iterations=(1, 1))
CAL = {"fps": 1000.0, "m_per_px": 1e-4, "origin_px": [48.0, 0.0]}
BAD = 4  # the frame spoiled in each case


def _folder(path, ext, n=7):
    frames, _ = sequence(Uniform(1.25, -0.5), n, (96, 96), seed=4, kind="particles", bit_depth=16)
    path.mkdir()
    for k, f in enumerate(frames):
        img = (f >> 8).astype(np.uint8) if ext == ".jpg" else f
        cv2.imwrite(str(path / f"frame_{k:05d}{ext}"), img, [cv2.IMWRITE_JPEG_QUALITY, 95] if ext == ".jpg" else [])
    (path / "granflow.json").write_text(json.dumps(CAL))
    return path


def _truncate(p):
    data = p.read_bytes()
    p.write_bytes(data[: len(data) // 2])


CASES = {  # name: (frame suffix, how the frame is spoiled, what the error says)
    "truncated jpeg": (".jpg", _truncate, r"is a truncated JPEG \(no end-of-image marker FF D9: the file stops after"),
    "truncated png": (".png", _truncate, r"is corrupt, truncated or not an image \(\d+ bytes the .png decoder"),
    "truncated tiff": (".tif", _truncate, r"is corrupt, truncated or not an image"),
    "empty": (".tif", lambda p: p.write_bytes(b""), r"is an empty file \(0 bytes\)"),
    "empty jpeg": (".jpg", lambda p: p.write_bytes(b""), r"is an empty file \(0 bytes\)"),
    "8-bit among 16-bit": (".tif", lambda p: cv2.imwrite(str(p), np.zeros((96, 96), np.uint8)),
                           r"is 96x96 px 8-bit \(uint8\) but frame 0 .* is 96x96 px 16-bit"),
    "wrong size": (".tif", lambda p: cv2.imwrite(str(p), np.zeros((80, 96), np.uint16)),
                   r"is 96x80 px 16-bit .* one size and bit depth"),
}


@pytest.mark.parametrize("case", list(CASES))
def test_bad_frame_named_strict_and_skipped(tmp_path, case, caplog):
    ext, spoil, says = CASES[case]
    folder = _folder(tmp_path / "f", ext)
    name = f"frame_{BAD:05d}{ext}"
    spoil(folder / name)
    src = open_frames(folder)
    with pytest.raises(FrameError, match=rf"frame {BAD} \({name}\) " + says) as info:
        src[BAD]
    assert info.value.index == BAD and info.value.name == name and "\n" not in str(info.value)
    with pytest.raises(FrameError, match=rf"frame {BAD} \({name}\).*stopped at pair \({BAD - 1}, {BAD}\)"):
        run_piv(folder, tmp_path / "strict.nc", settings=SETTINGS, chunk_pairs=2)
    with caplog.at_level(logging.WARNING, logger="piv.run"):
        out = run_piv(folder, tmp_path / "skip.nc", settings=SETTINGS, chunk_pairs=2, skip_bad_frames=True)
    skipped = [r.getMessage() for r in caplog.records if r.name == "piv.run" and "skipping pair" in r.getMessage()]
    assert len(skipped) == 2 and all(name in m for m in skipped)  # pairs (3, 4) and (4, 5), each reported
    flag = open_flowfield(out)["flag"].values
    assert np.all(flag[BAD - 1] == Flag.OUTSIDE) and np.all(flag[BAD] == Flag.OUTSIDE)
    assert (flag[BAD + 1] == Flag.OK).mean() > 0.5 and (flag[BAD - 2] == Flag.OK).mean() > 0.5


def test_complete_jpegs_read_as_before(tmp_path):
    folder = _folder(tmp_path / "f", ".jpg", n=3)
    src = open_frames(folder)
    for k in range(3):
        np.testing.assert_array_equal(src[k], cv2.imread(str(folder / f"frame_{k:05d}.jpg"), cv2.IMREAD_UNCHANGED))
    p = folder / "frame_00001.jpg"
    ref = src[1]
    p.write_bytes(p.read_bytes() + b"\0" * 100 + b"\r\n")  # padding after the end marker: still complete
    np.testing.assert_array_equal(open_frames(folder)[1], ref)
    ok, png = cv2.imencode(".png", ref)
    p.write_bytes(png.tobytes())  # a PNG named .jpg: the decoder reads it by content, as before
    np.testing.assert_array_equal(open_frames(folder)[1], ref)


@pytest.mark.parametrize("cut", [1, 2, 100, 5000])
def test_jpeg_truncated_anywhere(tmp_path, cut):
    folder = _folder(tmp_path / "f", ".jpg", n=3)
    p = folder / "frame_00002.jpg"
    p.write_bytes(p.read_bytes()[:-cut])
    with pytest.raises(FrameError, match=r"frame 2 \(frame_00002.jpg\) is a truncated JPEG"):
        open_frames(folder)  # the last frame is read at open
