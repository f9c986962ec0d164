"""Colour frames: ``channel`` picks the one the signal is in (piv.frames.CHANNELS)."""

import cv2
import numpy as np
import pytest

from piv.frames import FrameError, open_frames


def _write(folder, frames):
    folder.mkdir()
    for k, f in enumerate(frames):
        assert cv2.imwrite(str(folder / f"f{k:03d}.png"), f)
    return folder


def test_each_channel_reads_its_own_plane(tmp_path):
    rng = np.random.default_rng(3)
    bgr = [rng.integers(0, 256, (40, 50, 3), dtype=np.uint8) for _ in range(2)]
    folder = _write(tmp_path / "rgb", bgr)
    for name, index in (("blue", 0), ("green", 1), ("red", 2)):
        src = open_frames(folder, channel=name)
        assert src.channel == name
        np.testing.assert_array_equal(src[1], bgr[1][:, :, index])
    grey = open_frames(folder)[0]
    np.testing.assert_array_equal(grey, cv2.cvtColor(bgr[0], cv2.COLOR_BGR2GRAY))


def test_a_channel_of_grey_frames_is_refused_naming_the_frame(tmp_path):
    folder = _write(tmp_path / "grey", [np.zeros((20, 20), np.uint8)] * 2)
    with pytest.raises(FrameError, match=r"frame 0 \(f000.png\).*grey.*drop --channel"):
        open_frames(folder, channel="red")


def test_unknown_channel_is_refused(tmp_path):
    folder = _write(tmp_path / "grey", [np.zeros((20, 20), np.uint8)] * 2)
    with pytest.raises(ValueError, match="channel='infrared'.*gray, red, green, blue"):
        open_frames(folder, channel="infrared")


def test_the_channel_is_part_of_the_run_configuration(tmp_path):
    from piv.run import prepare

    rng = np.random.default_rng(4)
    frames = [rng.integers(0, 256, (64, 64, 3), dtype=np.uint8) for _ in range(2)]
    folder = _write(tmp_path / "rgb", frames)
    kw = dict(fps=1000.0, m_per_px=1e-4, origin_px=(0.0, 0.0), settings={"windows": (32,)})
    a = prepare(open_frames(folder, channel="green"), **kw)
    b = prepare(open_frames(folder), **kw)
    assert a.config["channel"] == "green" and b.config["channel"] == "gray"
    assert a.hash != b.hash  # a resume with another channel is a changed input
