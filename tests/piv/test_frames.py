"""Frame readers: folders (8/16-bit TIFF/PNG/BMP/JPEG, natural order, sidecar), multi-page TIFF, video."""

import json
import pickle

import cv2
import numpy as np
import pytest

from piv import frames as fr
from piv.frames import FolderSource, MultiTiffSource, VideoSource, open_frames


def _frames(n, shape=(24, 32), dtype=np.uint16, seed=0):
    rng = np.random.default_rng(seed)
    top = 60000 if dtype == np.uint16 else 250
    return [rng.integers(0, top, shape).astype(dtype) for _ in range(n)]


def test_folder_16bit_tiff_natural_order_and_sidecar(tmp_path):
    imgs = _frames(12)
    for k, img in enumerate(imgs):  # unpadded numbers: lexical order would put 10 before 2
        cv2.imwrite(str(tmp_path / f"f{k}.tif"), img)
    (tmp_path / "granflow.json").write_text(json.dumps({"fps": 2333.0, "m_per_px": 4e-4, "origin_px": [16, 2]}))
    (tmp_path / "notes.txt").write_text("not a frame")
    src = open_frames(tmp_path)
    assert isinstance(src, FolderSource) and len(src) == 12
    assert src.names[:3] == ["f0.tif", "f1.tif", "f2.tif"] and src.names[10] == "f10.tif"
    assert src.meta["fps"] == 2333.0 and src.meta["origin_px"] == [16, 2]
    for k in (0, 2, 10, 11):
        got = src[k]
        assert got.dtype == np.uint16 and got.max() > 255  # IMREAD_UNCHANGED keeps 16 bits
        np.testing.assert_array_equal(got, imgs[k])
    assert src.shape == (24, 32) and src.dtype == np.uint16


@pytest.mark.parametrize("ext", [".png", ".bmp", ".jpg"])
def test_folder_8bit_formats(tmp_path, ext):
    imgs = _frames(3, dtype=np.uint8, seed=1)
    imgs = [cv2.GaussianBlur(i, (0, 0), 2.0) for i in imgs]  # smooth, so JPEG keeps it close
    for k, img in enumerate(imgs):
        cv2.imwrite(str(tmp_path / f"frame_{k:03d}{ext}"), img)
    src = open_frames(tmp_path)
    assert len(src) == 3 and src[1].dtype == np.uint8
    tol = 6 if ext == ".jpg" else 0
    assert np.abs(src[2].astype(int) - imgs[2]).max() <= tol


def test_folder_reads_lazily(tmp_path, monkeypatch):
    for k, img in enumerate(_frames(30, shape=(8, 8))):
        cv2.imwrite(str(tmp_path / f"frame_{k:05d}.png"), img)
    calls = []
    real = cv2.imread
    monkeypatch.setattr(fr.cv2, "imread", lambda *a, **k: calls.append(a[0]) or real(*a, **k))
    src = open_frames(tmp_path)
    assert len(calls) <= 3  # frame 0 (and the last, for the size check) at open, not the 30 frames
    calls.clear()
    src[17]
    assert len(calls) == 1 and calls[0].endswith("frame_00017.png")


def test_multipage_tiff_and_its_sidecar(tmp_path):
    imgs = _frames(5, seed=2)
    path = tmp_path / "stack.tif"
    assert cv2.imwritemulti(str(path), imgs)
    (tmp_path / "stack.tif.json").write_text(json.dumps({"fps": 1000.0}))
    src = open_frames(path)
    assert isinstance(src, MultiTiffSource) and len(src) == 5 and src.meta["fps"] == 1000.0
    np.testing.assert_array_equal(src[3], imgs[3])
    np.testing.assert_array_equal(src[0], imgs[0])
    assert "page 3" in src.names[3]


def test_video_sequential_and_seek(tmp_path):
    path = tmp_path / "clip.avi"
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 30, (32, 24), isColor=False)
    assert w.isOpened()
    for k in range(20):
        w.write(np.full((24, 32), 10 * k + 5, np.uint8))
    w.release()
    src = open_frames(path)
    assert isinstance(src, VideoSource) and len(src) == 20
    levels = [float(src[k].mean()) for k in (0, 1, 2, 3)]  # forward decode
    assert np.allclose(levels, [5, 15, 25, 35], atol=2)
    assert abs(float(src[15].mean()) - 155) < 2  # jump forward (seek)
    assert abs(float(src[4].mean()) - 45) < 2  # and back
    assert src[4].ndim == 2 and src[4].dtype == np.uint8  # decoded colour is turned grey
    clone = pickle.loads(pickle.dumps(src))  # a worker can reopen it
    assert abs(float(clone[7].mean()) - 75) < 2


def test_registry_and_optional_camera_readers(tmp_path):
    assert {"folder", "multitiff", "video", "mraw", "cine"} <= set(fr.READERS)
    import importlib.util

    (tmp_path / "x.mraw").write_bytes(b"\0" * 64)
    if importlib.util.find_spec("pyMRAW") is None:
        with pytest.raises(ImportError, match="pip install pyMRAW"):
            open_frames(tmp_path / "x.mraw")
    (tmp_path / "x.cine").write_bytes(b"\0" * 64)  # .cine is read natively: no package, a clear format error
    with pytest.raises(fr.FrameError, match="x.cine: not a Phantom cine"):
        open_frames(tmp_path / "x.cine")
    (tmp_path / "x.xyz").write_bytes(b"\0")
    with pytest.raises(ValueError, match="no frame reader"):
        open_frames(tmp_path / "x.xyz")


def test_folder_picks_the_frames_not_a_mask_beside_them(tmp_path):
    imgs = _frames(4, dtype=np.uint8, seed=3)
    for k, img in enumerate(imgs):
        cv2.imwrite(str(tmp_path / f"frame_{k:05d}.png"), img)
    cv2.imwrite(str(tmp_path / "mask.png"), np.ones((24, 32), np.uint8))  # same size: must not become a frame
    src = open_frames(tmp_path)
    assert src.names == [f"frame_{k:05d}.png" for k in range(4)]
    cv2.imwrite(str(tmp_path / "img_7.png"), imgs[0])
    (tmp_path / "granflow.json").write_text(json.dumps({"frame_pattern": "frame_{:05d}.png"}))
    assert len(open_frames(tmp_path)) == 4
