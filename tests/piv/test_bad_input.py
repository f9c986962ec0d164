"""Bad input: each gives a clear error naming the file or frame and the fix."""

import json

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


def _write(folder, n=3, shape=(16, 16), dtype=np.uint8, sidecar=True):
    folder.mkdir(exist_ok=True)
    rng = np.random.default_rng(0)
    for k in range(n):
        cv2.imwrite(str(folder / f"frame_{k:05d}.png"), rng.integers(0, 200, shape).astype(dtype))
    if sidecar:
        (folder / "granflow.json").write_text(json.dumps(CAL))
    return folder


def _particles(folder, n=8):
    frames, _ = sequence(Uniform(1.25, -0.5), n, (96, 96), seed=4, kind="particles", bit_depth=16)
    folder.mkdir(exist_ok=True)
    for k, f in enumerate(frames):
        cv2.imwrite(str(folder / f"frame_{k:05d}.tif"), f)
    (folder / "granflow.json").write_text(json.dumps(CAL))
    return folder


def test_empty_folder(tmp_path):
    with pytest.raises(FrameError, match=r"no image frames .* point INPUT"):
        open_frames(tmp_path)


def test_one_frame(tmp_path):
    _write(tmp_path, n=1)
    with pytest.raises(FrameError, match="1 frame.*at least 2"):
        open_frames(tmp_path)


def test_mixed_sizes_named(tmp_path):
    _write(tmp_path, n=3)
    cv2.imwrite(str(tmp_path / "frame_00003.png"), np.zeros((20, 16), np.uint8))
    with pytest.raises(FrameError, match=r"frame 3 \(frame_00003.png\) is 16x20 px.*one size and bit depth"):
        open_frames(tmp_path)
    (tmp_path / "frame_00003.png").unlink()
    cv2.imwrite(str(tmp_path / "frame_00001.png"), np.zeros((20, 16), np.uint8))  # mid-sequence: caught on read
    src = open_frames(tmp_path)
    with pytest.raises(FrameError, match=r"frame_00001.png"):
        src[1]


def test_mixed_bit_depths_named(tmp_path):
    _write(tmp_path, n=2)
    cv2.imwrite(str(tmp_path / "frame_00002.png"), np.zeros((16, 16), np.uint16))
    with pytest.raises(FrameError, match=r"frame_00002.png\) is 16x16 px 16-bit.*8-bit"):
        open_frames(tmp_path)


def test_truncated_frame_named(tmp_path):
    _write(tmp_path, n=4, shape=(64, 64))
    path = tmp_path / "frame_00002.png"
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    src = open_frames(tmp_path)
    with pytest.raises(FrameError, match=r"frame 2 \(frame_00002.png\) is corrupt, truncated.*--skip-bad-frames"):
        src[2]


def test_non_image_among_frames(tmp_path):
    _write(tmp_path, n=3)
    (tmp_path / "frame_00001.png").write_text("this is not a PNG")
    src = open_frames(tmp_path)
    with pytest.raises(FrameError, match="frame_00001.png"):
        src[1]
    (tmp_path / "frame_00003.raw").write_bytes(b"\0" * 256)  # named like a frame, not an image format
    with pytest.raises(FrameError, match=r"frame_00003.raw: a file named like the frames but not an image"):
        open_frames(tmp_path)


def test_undecodable_video(tmp_path):
    path = tmp_path / "broken.avi"
    path.write_bytes(b"RIFF" + bytes(4096))
    with pytest.raises(FrameError, match=r"broken.avi: OpenCV cannot (open|decode).*ffmpeg"):
        open_frames(path)


def test_mask_of_the_wrong_size(tmp_path):
    _write(tmp_path / "f", n=3, shape=(96, 96))
    cv2.imwrite(str(tmp_path / "mask.png"), np.ones((50, 40), np.uint8))
    with pytest.raises(ValueError, match=r"mask .*mask.png is 40x50 px but the frames are 96x96 px"):
        run_piv(tmp_path / "f", tmp_path / "o.nc", settings=SETTINGS, mask=tmp_path / "mask.png")


def test_calibration_missing(tmp_path):
    _write(tmp_path / "f", n=3, shape=(96, 96), sidecar=False)
    with pytest.raises(ValueError, match=r"calibration missing.*no granflow.json sidecar.*--fps HZ --m-per-px M"):
        run_piv(tmp_path / "f", tmp_path / "o.nc", settings=SETTINGS)
    # the sidecar may lack some: named too
    (tmp_path / "f" / "granflow.json").write_text(json.dumps({"fps": 100.0}))
    with pytest.raises(ValueError, match=r"m_per_px, origin_px.*lacks them"):
        run_piv(tmp_path / "f", tmp_path / "o.nc", settings=SETTINGS)
    assert not (tmp_path / "o.nc").exists()


def test_corrupt_frame_mid_run_stops_with_good_pairs_written(tmp_path):
    folder = _particles(tmp_path / "f")
    (folder / "frame_00005.tif").write_bytes(b"II*\0garbage")
    out = tmp_path / "o.nc"
    with pytest.raises(FrameError, match=r"frame_00005.tif.*4 finished pairs are in .*--resume.*--skip-bad-frames"):
        run_piv(folder, out, settings=SETTINGS, chunk_pairs=3)
    ds = open_flowfield(tmp_path / "o.nc.parts" / "pairs.nc")  # o.nc itself appears only when complete
    assert ds.sizes["time"] == 4  # pairs (0,1) .. (3,4): everything before the bad frame
    np.testing.assert_allclose(ds["time_bnds"].values[:, 0] * 1000.0, [0, 1, 2, 3])


def test_corrupt_frame_skipped_with_skip_bad_frames(tmp_path):
    folder = _particles(tmp_path / "f")
    (folder / "frame_00005.tif").write_bytes(b"II*\0garbage")
    ds = open_flowfield(run_piv(folder, tmp_path / "o.nc", settings=SETTINGS, chunk_pairs=3, skip_bad_frames=True))
    assert ds.sizes["time"] == 7
    flag = ds["flag"].values
    assert np.all(flag[4] == Flag.OUTSIDE) and np.all(flag[5] == Flag.OUTSIDE)  # pairs (4,5), (5,6)
    assert (flag[6] == 0).mean() > 0.5 and (flag[3] == 0).mean() > 0.5
    assert np.isnan(ds["u_x"].values[4]).all()
