"""Camera formats read for real: Phantom .cine (native reader) and Photron .mraw (pyMRAW).

The .cine files are written here byte by byte from the Vision Research "Cine file format" layout
(CINEFILEHEADER, BITMAPINFOHEADER, SETUP, int64 image offsets, per image AnnotationSize + annotation
+ ImageSize + bottom-up pixels); the .mraw files by pyMRAW's own writer (8/16-bit) or by hand from the
Photron layout (12-bit packed, .cihx XML header).
"""

import pickle
import struct

import numpy as np
import pytest

from piv.frames import CineSource, FrameError, MrawSource, open_frames

N, SHAPE = 5, (24, 32)
# packed SETUP offsets (bytes from its start) and its size in software version >= 731
SETUP_SIZE, MARK, FRAMERATE, REALBPP, BLACK, WHITE = 12432, 140, 768, 896, 5732, 5736


def _frames(bits, *, n=N, shape=SHAPE, seed=0):
    rng = np.random.default_rng(seed)
    imgs = [rng.integers(0, 2 ** bits, shape).astype(np.uint8 if bits == 8 else np.uint16) for _ in range(n)]
    assert all((a != b).any() for i, a in enumerate(imgs) for b in imgs[i + 1:])  # distinct frames
    return imgs


def write_cine(path, imgs, *, real_bpp=None, fps=2333, annotation=b"", gap=0, pad_rows_to=1, magic=b"CI",
               version=1, compression=0, bi_compression=0, bit_count=None, setup_mark=b"ST"):
    """A Phantom cine per the spec; pixels bottom-up, rows padded to ``pad_rows_to`` bytes."""
    h, w = imgs[0].shape
    depth = imgs[0].dtype.itemsize * 8
    bit_count = bit_count or depth
    real_bpp = real_bpp or depth
    row = w * imgs[0].dtype.itemsize
    stride = -(-row // pad_rows_to) * pad_rows_to
    off_setup = 44 + 40
    off_offsets = off_setup + SETUP_SIZE + gap  # a gap stands for tagged blocks between SETUP and the table
    header = struct.pack("<2sHHHiIiIIIIQ", magic, 44, compression, version, 0, len(imgs), 0, len(imgs),
                         44, off_setup, off_offsets, 0)
    bmi = struct.pack("<IiiHHIIiiII", 40, w, h, 1, bit_count, bi_compression, stride * h, 0, 0, 0, 0)
    setup = bytearray(SETUP_SIZE)
    setup[MARK:MARK + 4] = struct.pack("<2sH", setup_mark, SETUP_SIZE)
    struct.pack_into("<I", setup, FRAMERATE, fps)
    struct.pack_into("<I", setup, REALBPP, real_bpp)
    struct.pack_into("<ii", setup, BLACK, 0, 2 ** real_bpp - 1)
    blocks, pos = [], off_offsets + 8 * len(imgs)
    pointers = []
    for img in imgs:
        rows = np.zeros((h, stride), np.uint8)
        rows[:, :row] = np.ascontiguousarray(img[::-1]).astype(img.dtype.newbyteorder("<")).view(np.uint8)
        ann = struct.pack("<I", 8 + len(annotation)) + annotation + struct.pack("<I", stride * h)
        pointers.append(pos)
        blocks.append(ann + rows.tobytes())
        pos += len(blocks[-1])
    path.write_bytes(header + bmi + bytes(setup) + b"\0" * gap + struct.pack(f"<{len(imgs)}q", *pointers)
                     + b"".join(blocks))
    return path


@pytest.mark.parametrize("depth,real_bpp", [(8, 8), (16, 12), (16, 16)])
def test_cine_frames_exact_fps_and_dtype(tmp_path, depth, real_bpp):
    imgs = _frames(real_bpp, seed=depth + real_bpp)
    src = open_frames(write_cine(tmp_path / "clip.cine", imgs, real_bpp=real_bpp, fps=2333))
    assert isinstance(src, CineSource) and len(src) == N
    assert src.shape == SHAPE and src.dtype == (np.uint8 if depth == 8 else np.uint16)
    assert src.meta["camera_fps"] == 2333.0
    for k in (3, 4, 0, 1, 2, 4):  # pairs in any order, each frame read on its own
        np.testing.assert_array_equal(src[k], imgs[k])
    if real_bpp == 12:
        assert 2048 <= src[2].max() < 4096  # 12 significant bits kept as stored, not rescaled
    assert "clip.cine frame 3" in src.names[3]


def test_cine_layout_annotation_gap_and_padded_rows(tmp_path):
    imgs = _frames(8, shape=(7, 30), seed=5)  # 30-byte rows padded to 32
    path = write_cine(tmp_path / "pad.cine", imgs, annotation=b"annotated!" * 3, gap=1000, pad_rows_to=4)
    src = open_frames(path)
    for k in range(N):
        np.testing.assert_array_equal(src[k], imgs[k])


def test_cine_without_setup_mark_leaves_fps_unset(tmp_path):
    src = open_frames(write_cine(tmp_path / "old.cine", _frames(8), setup_mark=b"\0\0"))
    assert "camera_fps" not in src.meta and len(src) == N


def test_cine_reads_lazily_and_pickles_small(tmp_path):
    imgs = _frames(16, shape=(64, 64), seed=7)
    path = write_cine(tmp_path / "big.cine", imgs)
    data = bytearray(path.read_bytes())
    path.write_bytes(data[:-100])  # last frame cut short: the others must still read
    src = open_frames(path)
    np.testing.assert_array_equal(src[3], imgs[3])
    with pytest.raises(FrameError, match=r"big\.cine.*truncated") as err:
        src[4]
    assert err.value.index == 4
    blob = pickle.dumps(src)
    assert len(blob) < imgs[0].nbytes  # no frame and no file map travels with the source
    np.testing.assert_array_equal(pickle.loads(blob)[1], imgs[1])


@pytest.mark.parametrize("kwargs,found", [
    (dict(magic=b"XX"), "not a Phantom cine"),
    (dict(version=0), "cine version 0"),
    (dict(bi_compression=256), "packed 10-bit"),
    (dict(bi_compression=1024), "packed 12-bit"),
    (dict(compression=1), "JPEG"),
    (dict(compression=2), "Bayer"),
    (dict(bit_count=24), "24-bit pixels \\(colour\\)"),
])
def test_cine_unsupported_is_named_with_the_fix(tmp_path, kwargs, found):
    path = write_cine(tmp_path / "bad.cine", _frames(8), **kwargs)
    with pytest.raises(FrameError, match=found) as err:
        open_frames(path)
    msg = str(err.value)
    assert str(path) in msg and "TIFF" in msg


def test_cine_truncated_table_fails_at_open(tmp_path):
    path = write_cine(tmp_path / "cut.cine", _frames(8))
    path.write_bytes(path.read_bytes()[:44 + 40 + SETUP_SIZE + 12])
    with pytest.raises(FrameError, match=r"cut\.cine.*truncated"):
        open_frames(path)
    path.write_bytes(b"")
    with pytest.raises(FrameError, match=r"cut\.cine.*empty"):
        open_frames(path)


# ---------------------------------------------------------------------------- Photron
def _cihx(n, shape, bits, fps):
    h, w = shape
    return f"""<?xml version="1.0" encoding="UTF-8" standalone="yes" ?>
<cih>
 <fileInfo><date>2026/12/13</date></fileInfo>
 <basicInfo><comment>granflow test</comment></basicInfo>
 <deviceInfo><deviceName>FASTCAM test</deviceName></deviceInfo>
 <recordInfo><recordRate>{fps}</recordRate><shutterSpeed>50000</shutterSpeed></recordInfo>
 <frameInfo><totalFrame>{n}</totalFrame><recordedFrame>{n}</recordedFrame></frameInfo>
 <imageDataInfo>
  <resolution><width>{w}</width><height>{h}</height></resolution>
  <effectiveBit><depth>{bits}</depth><side>Lower</side></effectiveBit>
  <colorInfo><type>Mono</type><bit>{bits}</bit></colorInfo>
 </imageDataInfo>
 <imageFileInfo><fileFormat>MRaw</fileFormat></imageFileInfo>
</cih>
"""


def _pack12(img):
    """Photron 12-bit: pixel pairs (a, b) as three big-endian bytes aaaaaaaa aaaabbbb bbbbbbbb."""
    a, b = img.ravel()[0::2].astype(np.uint16), img.ravel()[1::2].astype(np.uint16)
    return np.stack([a >> 4, ((a & 15) << 4) | (b >> 8), b & 255], axis=1).astype(np.uint8).tobytes()


@pytest.mark.parametrize("bits", [8, 16])
def test_mraw_written_by_pymraw(tmp_path, bits):
    pyMRAW = pytest.importorskip("pyMRAW")
    imgs = _frames(bits, seed=bits)
    mraw, cih = pyMRAW.save_mraw(np.stack(imgs), str(tmp_path / "shot.cih"), bit_depth=bits,
                                 info_dict={"Record Rate(fps)": 5000})
    for path in (mraw, cih):  # either file of the pair opens the pair
        src = open_frames(path)
        assert isinstance(src, MrawSource) and len(src) == N and src.shape == SHAPE
        assert src.dtype == (np.uint8 if bits == 8 else np.uint16) and src.meta["camera_fps"] == 5000.0
        for k in (2, 3, 0, 4):
            np.testing.assert_array_equal(src[k], imgs[k])


def test_mraw_12bit_with_cihx(tmp_path):
    pytest.importorskip("pyMRAW")
    imgs = _frames(12, seed=12)
    (tmp_path / "run.mraw").write_bytes(b"".join(_pack12(i) for i in imgs))
    (tmp_path / "run.cihx").write_text(_cihx(N, SHAPE, 12, 2333))
    src = open_frames(tmp_path / "run.mraw")
    assert len(src) == N and src.dtype == np.uint16 and src.meta["camera_fps"] == 2333.0
    for k in (4, 1, 0, 3):
        np.testing.assert_array_equal(src[k], imgs[k])
    blob = pickle.dumps(src)
    assert len(blob) < imgs[0].nbytes  # the source carries no frames, only where to read them
    np.testing.assert_array_equal(pickle.loads(blob)[2], imgs[2])


def test_mraw_missing_header_or_truncated_names_the_file(tmp_path):
    pytest.importorskip("pyMRAW")
    imgs = _frames(12, seed=3)
    mraw = tmp_path / "lone.mraw"
    mraw.write_bytes(b"".join(_pack12(i) for i in imgs))
    with pytest.raises(FrameError, match=r"lone\.mraw: no Photron header lone\.cihx or lone\.cih") as err:
        open_frames(mraw)
    assert "copy the .cihx" in str(err.value)
    (tmp_path / "lone.cihx").write_text(_cihx(N + 1, SHAPE, 12, 2333))  # header says one frame more
    with pytest.raises(FrameError, match=r"lone\.mraw.*truncated"):
        open_frames(mraw)
    (tmp_path / "lone.cihx").write_text(_cihx(N, SHAPE, 24, 2333))
    with pytest.raises(FrameError, match=r"lone\.cihx.*24-bit.*monochrome 8/12/16"):
        open_frames(mraw)
    mraw.unlink()
    with pytest.raises(FrameError, match=r"lone\.cihx: no lone\.mraw"):
        open_frames(tmp_path / "lone.cihx")


def test_mraw_without_pymraw_says_what_to_install(tmp_path, monkeypatch):
    monkeypatch.setitem(__import__("sys").modules, "pyMRAW", None)  # as if not installed
    (tmp_path / "x.mraw").write_bytes(b"\0" * 64)
    with pytest.raises(ImportError, match=r"x\.mraw: .*`pip install pyMRAW`.*granflow\[camera\]"):
        open_frames(tmp_path / "x.mraw")
