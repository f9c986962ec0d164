"""Frame sources: image sequences and videos read lazily, one frame at a time.

``open_frames(path)`` picks a reader by format (a folder of images, a multi-page TIFF, a
video OpenCV decodes, optional camera formats) and returns a :class:`FrameSource`:
``len(source)``, ``source[k]`` (a 2D array in the file's own dtype), ``source.meta``
(the ``granflow.json`` sidecar, see docs/design.md) and ``source.names``.
Nothing is decoded until asked for, so memory stays bounded on long videos; every frame
read is checked against frame 0 (size and bit depth) and a bad one raises
:class:`FrameError` naming the file and frame.
"""

from __future__ import annotations

import logging
import re
from collections import OrderedDict
from pathlib import Path

import cv2
import numpy as np

from piv.sidecar import SIDECAR, SidecarError, read_sidecar

__all__ = [
    "FrameError", "FrameSource", "FolderSource", "MultiTiffSource", "VideoSource",
    "open_frames", "register_reader", "READERS", "IMAGE_SUFFIXES", "CHANNELS",
]

log = logging.getLogger(__name__)

IMAGE_SUFFIXES = (".tif", ".tiff", ".png", ".bmp", ".jpg", ".jpeg")
VIDEO_SUFFIXES = (".avi", ".mp4", ".mov", ".mkv", ".m4v", ".wmv")
# Files that live beside frames and are not frames (sidecar, ground truth, notes).
_COMPANION_SUFFIXES = (".json", ".nc", ".txt", ".md", ".csv", ".toml", ".yaml", ".yml", ".log")


class FrameError(ValueError):
    """A frame that cannot be used; ``index`` is the frame number, ``name`` its file."""

    def __init__(self, message: str, *, index: int | None = None, name: str | None = None):
        super().__init__(message)
        self.index = index
        self.name = name


def _natural_key(name: str):
    return [int(t) if t.isdigit() else t.lower() for t in re.split(r"(\d+)", name)]


def _describe(img: np.ndarray) -> str:
    return f"{img.shape[1]}x{img.shape[0]} px {img.dtype.itemsize * 8}-bit ({img.dtype})"


# Colour frames as OpenCV decodes them (BGR[A]): the channel a user's signal is in.  Photoelastic
# fringes are a wavelength-dependent colour pattern, so one channel (often green, the camera's
# densest) carries a cleaner monochromatic fringe field than the grey mix of all three.
CHANNELS = ("gray", "red", "green", "blue")
_BGR_INDEX = {"blue": 0, "green": 1, "red": 2}


def _to_gray(img: np.ndarray, channel: str = "gray") -> np.ndarray:
    """A 2D frame from a decoded image: the grey mix of a colour frame, or one of its channels."""
    colour = img.ndim == 3 and img.shape[2] in (3, 4)
    if channel != "gray":
        if not colour:
            raise ValueError(f"channel={channel!r} needs colour frames but this frame is grey; "
                             "drop --channel (or use --channel gray).")
        return np.ascontiguousarray(img[:, :, _BGR_INDEX[channel]])
    if img.ndim == 3 and img.shape[2] == 1:
        return img[:, :, 0]
    if colour:
        code = cv2.COLOR_BGR2GRAY if img.shape[2] == 3 else cv2.COLOR_BGRA2GRAY
        return cv2.cvtColor(img, code)
    return img


class FrameSource:
    """Base of all readers: lazy, indexable, checks every frame against frame 0.

    Subclasses implement ``_count()``, ``_read(k)`` (raw array or None) and ``_name(k)``.
    """

    kind = "frames"
    channel = "gray"  # which colour channel a colour frame gives (CHANNELS); open_frames sets it

    def __init__(self, path, *, meta: dict | None = None):
        self.path = Path(path)
        self.meta = dict(meta or {})
        self._ref = None  # (shape, dtype) of frame 0

    # -- protocol
    def __len__(self) -> int:
        return self._count()

    @property
    def names(self) -> list[str]:
        return [self._name(k) for k in range(len(self))]

    @property
    def shape(self) -> tuple[int, int]:
        """(rows, columns) of every frame (px)."""
        return self._reference()[0]

    @property
    def dtype(self) -> np.dtype:
        return self._reference()[1]

    def __getitem__(self, k: int) -> np.ndarray:
        n = len(self)
        k = int(k)
        if k < 0:
            k += n
        if not 0 <= k < n:
            raise IndexError(f"frame {k} out of range: {self.path} has {n} frames (0..{n - 1}).")
        img = self._checked(k)
        ref_shape, ref_dtype = self._reference()
        if img.shape != ref_shape or img.dtype != ref_dtype:
            raise FrameError(
                f"{self._where(k)} is {_describe(img)} but frame 0 ({self._name(0)}) is "
                f"{ref_shape[1]}x{ref_shape[0]} px {ref_dtype.itemsize * 8}-bit ({ref_dtype}); all frames "
                "of a sequence need one size and bit depth: re-export the sequence (or pass "
                "--skip-bad-frames to skip pairs using this frame).", index=k, name=self._name(k))
        return img

    def __iter__(self):
        for k in range(len(self)):
            yield self[k]

    def close(self) -> None:
        """Release file handles (a source reopens them on the next read)."""

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def __repr__(self) -> str:
        return f"{type(self).__name__}({str(self.path)!r}, n={len(self)})"

    # -- helpers
    def _where(self, k: int) -> str:
        return f"frame {k} ({self._name(k)})"

    def _checked(self, k: int) -> np.ndarray:
        try:
            img = self._read(k)
        except FrameError:
            raise
        except Exception as exc:  # decoder errors: report them as a bad frame, never as data
            raise FrameError(f"{self._where(k)} could not be decoded ({exc}); replace the file or "
                             "pass --skip-bad-frames.", index=k, name=self._name(k)) from exc
        if img is None or img.size == 0:
            raise FrameError(
                f"{self._where(k)} is corrupt, truncated or not an image (the decoder returned nothing); "
                "replace or delete the file, or pass --skip-bad-frames to mark the pairs that use it invalid.",
                index=k, name=self._name(k))
        try:
            img = _to_gray(np.asarray(img), self.channel)
        except ValueError as exc:
            raise FrameError(f"{self._where(k)}: {exc}", index=k, name=self._name(k)) from exc
        if img.ndim != 2:
            raise FrameError(f"{self._where(k)} has shape {img.shape}; frames must be grey images.",
                             index=k, name=self._name(k))
        if img.dtype not in (np.uint8, np.uint16, np.float32, np.float64):
            raise FrameError(f"{self._where(k)} has dtype {img.dtype}; frames must be 8/16-bit or float.",
                             index=k, name=self._name(k))
        return img

    def _reference(self):
        if self._ref is None:
            img = self._checked(0)
            self._ref = (img.shape, img.dtype)
        return self._ref

    def __getstate__(self):
        return {k: v for k, v in self.__dict__.items() if not k.startswith("_h")}


# ------------------------------------------------------------------------- folder
class FolderSource(FrameSource):
    """A folder of numbered TIFF/PNG/BMP/JPEG frames in natural sort order."""

    kind = "folder"

    def __init__(self, path, *, meta=None):
        super().__init__(path, meta=meta)
        if not self.path.is_dir():
            raise FileNotFoundError(f"{self.path}: no such folder of frames.")
        files = sorted((p for p in self.path.iterdir() if p.is_file() and not p.name.startswith(".")),
                       key=lambda p: _natural_key(p.name))
        images = [p for p in files if p.suffix.lower() in IMAGE_SUFFIXES]
        if not images:
            raise FrameError(
                f"{self.path}: no image frames ({', '.join(IMAGE_SUFFIXES)}) in this folder; point INPUT "
                "at the folder that holds the frames, or at a video / multi-page TIFF file.")
        frames = self._select(images)
        prefixes = {re.sub(r"\d+$", "", p.stem) for p in frames}
        for p in files:
            if p.suffix.lower() in IMAGE_SUFFIXES or p.name == SIDECAR:
                continue
            if re.sub(r"\d+$", "", p.stem) in prefixes and re.search(r"\d+$", p.stem) \
                    and p.suffix.lower() not in _COMPANION_SUFFIXES:
                raise FrameError(
                    f"{p}: a file named like the frames but not an image ({p.suffix or 'no suffix'}); "
                    f"frames must be one of {', '.join(IMAGE_SUFFIXES)}: convert it or move it out of "
                    f"{self.path}.", name=p.name)
            log.debug("ignoring %s (not a frame)", p)
        self._files = frames

    def _select(self, images):
        """The frames among the folder's images: the sidecar's ``frame_pattern``, else the largest
        family of numbered names sharing a prefix (a mask.png left beside the frames is not a frame)."""
        pattern = self.meta.get("frame_pattern")
        if pattern:
            rx = re.compile("^" + re.sub(r"\\\{[^}]*\\\}", r"\\d+", re.escape(pattern)) + "$")
            chosen = [p for p in images if rx.match(p.name)]
            if chosen:
                others = len(images) - len(chosen)
                if others:
                    log.warning("%s: ignoring %d image(s) not matching frame_pattern %r (e.g. %s)", self.path,
                                others, pattern, next(p.name for p in images if not rx.match(p.name)))
                return chosen
            log.warning("%s: no file matches the sidecar's frame_pattern %r; using the numbered images",
                        self.path, pattern)
        families: dict[str, list] = {}
        for p in images:
            families.setdefault(re.sub(r"\d+$", "", p.stem) if re.search(r"\d+$", p.stem) else p.stem, []).append(p)
        best = max(families.values(), key=len)
        if len(best) < len(images) and len(best) > 1:
            skipped = [p.name for p in images if p not in best]
            log.warning("%s: ignoring %d image(s) not named like the frames: %s", self.path, len(skipped),
                        ", ".join(skipped[:3]) + (" ..." if len(skipped) > 3 else ""))
            return best
        return images

    def _count(self):
        return len(self._files)

    def _name(self, k):
        return self._files[k].name

    def _read(self, k):
        path = self._files[k]
        if path.suffix.lower() in (".jpg", ".jpeg"):
            _check_jpeg_complete(path, self._where(k), k)  # libjpeg pads a truncated file with grey, silently
        # IMREAD_UNCHANGED keeps 16-bit frames 16-bit (the default flag silently makes them 8-bit).
        img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if img is None:
            _explain_unreadable(path, self._where(k), k)
        return img


_JPEG_SOI, _JPEG_EOI = b"\xff\xd8", b"\xff\xd9"
_JPEG_TAIL = 4096  # bytes read from the end of a JPEG to find its end-of-image marker


def _check_jpeg_complete(path: Path, where: str, k: int) -> None:
    """Raise FrameError when the JPEG ``path`` lacks its end-of-image marker (FF D9): it is truncated.

    OpenCV (libjpeg) decodes a truncated JPEG without an error: the missing rows come out grey.
    The marker may be followed by padding (NUL bytes, newlines) or, rarely, appended data; inside
    the compressed data FF D9 cannot occur (an FF there is always followed by 00 or a restart
    marker), so finding it in the last few kB means the image data is complete.  A file that
    does not start like a JPEG (FF D8) is left to the decoder, which reads by content.  Costs two
    small reads of a file the decoder reads next anyway.
    """
    try:
        with open(path, "rb") as fh:
            head = fh.read(2)
            size = fh.seek(0, 2)
            fh.seek(max(0, size - _JPEG_TAIL))
            tail = fh.read()
    except OSError as exc:
        raise FrameError(f"{where} cannot be read ({exc.strerror or exc}).", index=k, name=path.name) from exc
    if head == _JPEG_SOI and _JPEG_EOI not in tail:
        raise FrameError(f"{where} is a truncated JPEG (no end-of-image marker FF D9: the file stops after {size} "
                         "bytes); copy or export the frame again, or pass --skip-bad-frames to mark the pairs that "
                         "use it invalid.", index=k, name=path.name)


def _explain_unreadable(path: Path, where: str, k: int) -> None:
    """Raise a FrameError saying why OpenCV could not read ``path``: empty, unreadable, or corrupt."""
    try:
        size = path.stat().st_size
    except OSError as exc:
        raise FrameError(f"{where} cannot be read ({exc.strerror or exc}).", index=k, name=path.name) from exc
    if size == 0:
        raise FrameError(f"{where} is an empty file (0 bytes); replace it, or pass --skip-bad-frames to mark "
                         "the pairs that use it invalid.", index=k, name=path.name)
    raise FrameError(
        f"{where} is corrupt, truncated or not an image ({size} bytes the {path.suffix or 'image'} decoder could "
        "not read); replace or delete the file, or pass --skip-bad-frames to mark the pairs that use it invalid.",
        index=k, name=path.name)


# ------------------------------------------------------------------- multi-page TIFF
class MultiTiffSource(FrameSource):
    """A multi-page TIFF, one page per frame, decoded one page at a time."""

    kind = "multitiff"

    def __init__(self, path, *, meta=None):
        super().__init__(path, meta=meta)
        if not self.path.is_file():
            raise FileNotFoundError(f"{self.path}: no such TIFF file.")
        try:
            n = int(cv2.imcount(str(self.path), cv2.IMREAD_UNCHANGED))
        except cv2.error as exc:
            raise FrameError(f"{self.path}: not a readable TIFF ({exc}); check the file or export "
                             "the frames as a folder of images.") from exc
        if n < 1:
            raise FrameError(f"{self.path}: OpenCV finds no pages in this TIFF; it is corrupt or not a TIFF.")
        self._n = n

    def _count(self):
        return self._n

    def _name(self, k):
        return f"{self.path.name} page {k}"

    def _read(self, k):
        ok, mats = cv2.imreadmulti(str(self.path), start=int(k), count=1, flags=cv2.IMREAD_UNCHANGED)
        return mats[0] if ok and len(mats) else None


# ------------------------------------------------------------------------- video
class VideoSource(FrameSource):
    """A video file OpenCV can decode (AVI, MP4, ...), grey frames.

    Sequential reads decode forward; a jump seeks.  A small LRU cache serves the
    overlapping frame of consecutive pairs without decoding it twice.
    """

    kind = "video"
    cache_frames = 4

    def __init__(self, path, *, meta=None):
        super().__init__(path, meta=meta)
        if not self.path.is_file():
            raise FileNotFoundError(f"{self.path}: no such video file.")
        self._hcap = None
        self._hnext = 0
        self._hcache = OrderedDict()
        cap = self._capture()
        n = int(round(cap.get(cv2.CAP_PROP_FRAME_COUNT) or 0))
        ok, first = cap.read()
        if not ok or first is None:
            self.close()
            raise FrameError(
                f"{self.path}: OpenCV cannot decode this video (codec missing or file corrupt); convert it "
                f"to a folder of TIFF frames, e.g. `ffmpeg -i {self.path.name} frame_%05d.tif`.")
        self._hnext = 1
        self._store(0, first)
        self.meta.setdefault("video_fps", float(cap.get(cv2.CAP_PROP_FPS) or 0.0))
        self._n = max(n, 1)

    def _capture(self):
        if getattr(self, "_hcap", None) is None:
            cap = cv2.VideoCapture(str(self.path))
            if not cap.isOpened():
                raise FrameError(
                    f"{self.path}: OpenCV cannot open this video (unknown container/codec or corrupt file); "
                    f"convert it to a folder of TIFF frames, e.g. `ffmpeg -i {self.path.name} frame_%05d.tif`.")
            self._hcap = cap
            self._hnext = 0
            self._hcache = OrderedDict()
        return self._hcap

    def _store(self, k, img):
        self._hcache[k] = img
        self._hcache.move_to_end(k)
        while len(self._hcache) > self.cache_frames:
            self._hcache.popitem(last=False)

    def _count(self):
        return self._n

    def _name(self, k):
        return f"{self.path.name} frame {k}"

    def _read(self, k):
        if k in getattr(self, "_hcache", {}):
            self._hcache.move_to_end(k)
            return self._hcache[k]
        cap = self._capture()
        if k != self._hnext:
            cap.set(cv2.CAP_PROP_POS_FRAMES, k)
        ok, img = cap.read()
        self._hnext = k + 1 if ok else -1
        if not ok:
            return None
        self._store(k, img)
        return img

    def close(self):
        if getattr(self, "_hcap", None) is not None:
            self._hcap.release()
        self._hcap = None
        self._hcache = OrderedDict()


# ------------------------------------------------------------------ camera formats
_EXPORT_HINT = "or export the frames as 16-bit TIFF"


def _le(m: np.ndarray, offset: int, dtype: str) -> int:
    """One little-endian integer at a byte offset of a map."""
    return int(np.frombuffer(m, dtype, 1, offset)[0])


class _MappedSource(FrameSource):
    """A camera file read through a read-only byte map, so a frame costs only its own bytes."""

    def _map(self, path: Path) -> np.ndarray:
        # kept on _hmap: dropped on pickle/close and reopened on the next read
        if getattr(self, "_hmap", None) is None:
            if path.stat().st_size == 0:
                raise FrameError(f"{path}: the file is empty; copy it again from the camera, {_EXPORT_HINT}.")
            self._hmap = np.memmap(path, dtype=np.uint8, mode="r")
        return self._hmap

    def _name(self, k):
        return f"{self.path.name} frame {k}"

    def close(self):
        self._hmap = None


class MrawSource(_MappedSource):
    """Photron .mraw + its .cihx/.cih header, through the optional ``pyMRAW`` package.

    pyMRAW parses the header and unpacks 12-bit frames; the .mraw is memory-mapped and
    decoded one frame at a time (pyMRAW's own loader reads a whole 12-bit file into RAM).
    """

    kind = "mraw"

    def __init__(self, path, *, meta=None):
        try:
            import pyMRAW
        except ImportError as exc:
            raise ImportError(f"{path}: reading Photron .mraw needs the optional package pyMRAW: "
                              f"`pip install pyMRAW` (or `pip install 'granflow[camera]'`), {_EXPORT_HINT}.") from exc
        super().__init__(path, meta=meta)
        self._mraw, cih = self._files()
        try:
            info = pyMRAW.get_cih(str(cih))
            n, h, w = (int(info[k]) for k in ("Total Frame", "Image Height", "Image Width"))
            self._bits, fmt = int(info["Color Bit"]), str(info["File Format"])
        except Exception as exc:  # pyMRAW raises KeyError/ExpatError/... on a header it cannot parse
            raise FrameError(f"{cih}: not a Photron header pyMRAW can read ({exc!r}); save the .cihx "
                             f"again from PFV, {_EXPORT_HINT}.") from exc
        colour = str(info.get("Color Type", "Mono")).lower() != "mono"
        if fmt.lower() != "mraw" or self._bits not in (8, 12, 16) or colour:
            raise FrameError(f"{cih}: {fmt} {'colour' if colour else 'mono'} {self._bits}-bit; only "
                             f"monochrome 8/12/16-bit MRAW is read: save it so from PFV, {_EXPORT_HINT}.")
        if self._bits == 12 and (h * w) % 2:  # 12-bit packs two pixels in three bytes
            raise FrameError(f"{cih}: {w}x{h} px 12-bit frames do not end on a byte boundary; {_EXPORT_HINT}.")
        self._n, self._frame_shape = n, (h, w)
        self._dtype = np.dtype(np.uint8 if self._bits == 8 else "<u2")
        self._frame_bytes = h * w * self._bits // 8
        size = self._mraw.stat().st_size
        if size < n * self._frame_bytes:
            raise FrameError(f"{self._mraw}: {size} bytes but {cih.name} describes {n} frames of {w}x{h} px "
                             f"{self._bits}-bit ({n * self._frame_bytes} bytes); the file is truncated: copy it "
                             "again from the camera, or fix 'Total Frame' in the header.")
        if float(info.get("Record Rate(fps)", 0) or 0) > 0:
            self.meta.setdefault("camera_fps", float(info["Record Rate(fps)"]))

    def _files(self) -> tuple[Path, Path]:
        """(.mraw, header) for a path naming either; the header is .cihx (newer PFV) or .cih."""
        mraw = self.path.with_suffix(".mraw")
        headers = [self.path] if self.path.suffix.lower() in (".cih", ".cihx") else \
            [self.path.with_suffix(".cihx"), self.path.with_suffix(".cih")]
        cih = next((c for c in headers if c.is_file()), None)
        if cih is None:
            raise FrameError(f"{self.path}: no Photron header {mraw.stem}.cihx or {mraw.stem}.cih beside it; "
                             "frame size, count and bit depth are only in that header: copy the .cihx PFV saved "
                             f"with this .mraw next to it (same name), {_EXPORT_HINT}.")
        if not mraw.is_file():
            raise FrameError(f"{cih}: no {mraw.name} beside this header; copy the .mraw PFV saved with it next "
                             f"to it (same name), {_EXPORT_HINT}.")
        return mraw, cih

    def _count(self):
        return self._n

    def _read(self, k):
        nb = self._frame_bytes
        raw = np.asarray(self._map(self._mraw)[k * nb:(k + 1) * nb])
        if self._bits == 12:
            from pyMRAW import nb_read_uint12  # two pixels in three big-endian bytes

            return nb_read_uint12(raw).reshape(self._frame_shape)
        return raw.view(self._dtype).reshape(self._frame_shape).astype(self._dtype.newbyteorder("="))


# Phantom .cine layout (Vision Research "Cine file format"): all little-endian.
_CINEFILEHEADER = np.dtype([
    ("Type", "S2"), ("Headersize", "<u2"), ("Compression", "<u2"), ("Version", "<u2"),
    ("FirstMovieImage", "<i4"), ("TotalImageCount", "<u4"), ("FirstImageNo", "<i4"), ("ImageCount", "<u4"),
    ("OffImageHeader", "<u4"), ("OffSetup", "<u4"), ("OffImageOffsets", "<u4"), ("TriggerTime", "<u8")])
_BITMAPINFOHEADER = np.dtype([
    ("biSize", "<u4"), ("biWidth", "<i4"), ("biHeight", "<i4"), ("biPlanes", "<u2"), ("biBitCount", "<u2"),
    ("biCompression", "<u4"), ("biSizeImage", "<u4"), ("biXPelsPerMeter", "<i4"), ("biYPelsPerMeter", "<i4"),
    ("biClrUsed", "<u4"), ("biClrImportant", "<u4")])
# SETUP is packed (1-byte aligned): Mark "ST" and Length at 140, FrameRate (uint32 fps) at 768.
_SETUP_MARK, _SETUP_FRAMERATE = 140, 768
_CINE_COMPRESSION = {1: "JPEG-compressed images", 2: "uninterpolated colour (Bayer/CFA raw) images"}
_CINE_BI_COMPRESSION = {256: "packed 10-bit raw pixels (BI_PACKED)", 1024: "packed 12-bit raw pixels (12L)"}


class CineSource(_MappedSource):
    """Phantom .cine, uncompressed monochrome 8/16-bit, read natively one frame at a time.

    16-bit frames keep the stored values (10/12/14 significant bits are not rescaled); rows are
    stored bottom-up and returned top-down. ``meta["camera_fps"]`` is the SETUP block's FrameRate.
    """

    kind = "cine"

    def __init__(self, path, *, meta=None):
        super().__init__(path, meta=meta)
        if not self.path.is_file():
            raise FileNotFoundError(f"{self.path}: no such .cine file.")
        m = self._map(self.path)
        if m.size < _CINEFILEHEADER.itemsize or bytes(m[:2]) != b"CI":
            raise FrameError(f"{self.path}: not a Phantom cine file (starts with {bytes(m[:2])!r}, a cine starts "
                             f"with b'CI'); check the file, {_EXPORT_HINT}.")
        head = self._struct(_CINEFILEHEADER, 0, "file header")
        bmi = self._struct(_BITMAPINFOHEADER, int(head["OffImageHeader"]), "BITMAPINFOHEADER")
        bits, bi_comp, comp = int(bmi["biBitCount"]), int(bmi["biCompression"]), int(head["Compression"])
        found = None
        if int(head["Version"]) != 1:
            found = f"cine version {int(head['Version'])} (only version 1, 64-bit image offsets, is read)"
        elif comp:
            found = _CINE_COMPRESSION.get(comp, f"unknown Compression code {comp}")
        elif bi_comp:
            found = _CINE_BI_COMPRESSION.get(bi_comp, f"unknown biCompression code {bi_comp}")
        elif bits not in (8, 16):
            found = f"{bits}-bit pixels" + (" (colour)" if bits in (24, 48) else "")
        if found:
            raise FrameError(f"{self.path}: {found}; only uncompressed monochrome 8/16-bit cine is read: save it "
                             "from PCC as a 16-bit uncompressed cine, or export the frames as 16-bit TIFF.")
        w, h = int(bmi["biWidth"]), int(bmi["biHeight"])
        if w <= 0 or h == 0:
            raise FrameError(f"{self.path}: BITMAPINFOHEADER gives a {w}x{h} px image; the header is corrupt.")
        self._bottom_up = h > 0  # a negative height (BMP convention) means top-down rows
        self._frame_shape, self._dtype = (abs(h), w), np.dtype(np.uint8 if bits == 8 else "<u2")
        n, off = int(head["ImageCount"]), int(head["OffImageOffsets"])
        if off + 8 * n > m.size:
            raise FrameError(f"{self.path}: {m.size} bytes, too short for the table of {n} image offsets at byte "
                             f"{off}; the file is truncated: copy it again from the camera or PCC.")
        self._offsets = np.frombuffer(m, "<i8", n, off).copy()
        setup = int(head["OffSetup"])
        if setup + _SETUP_FRAMERATE + 4 <= m.size and bytes(m[setup + _SETUP_MARK:][:2]) == b"ST" \
                and _le(m, setup + _SETUP_MARK + 2, "<u2") >= _SETUP_FRAMERATE + 4:  # SETUP long enough
            fps = _le(m, setup + _SETUP_FRAMERATE, "<u4")
            if fps > 0:
                self.meta.setdefault("camera_fps", float(fps))

    def _struct(self, dtype: np.dtype, offset: int, what: str):
        m = self._map(self.path)
        if offset + dtype.itemsize > m.size:
            raise FrameError(f"{self.path}: {m.size} bytes, too short for the {what} at byte {offset}; the file "
                             "is truncated: copy it again from the camera or PCC.")
        return np.frombuffer(m, dtype, 1, offset)[0]

    def _count(self):
        return len(self._offsets)

    def _read(self, k):
        # each image: uint32 AnnotationSize, annotation, uint32 ImageSize (the annotation's last 4 bytes), pixels
        m = self._map(self.path)
        rows, cols = self._frame_shape
        row_bytes = cols * self._dtype.itemsize
        p = int(self._offsets[k])
        ann = _le(m, p, "<u4") if 0 <= p and p + 4 <= m.size else -1
        size = _le(m, p + ann - 4, "<u4") if ann >= 8 and p + ann <= m.size else -1
        if size < rows * row_bytes or p + ann + size > m.size:
            raise FrameError(
                f"{self._where(k)} of {self.path}: image at byte {p} (annotation {ann}, image {size} bytes, "
                f"{rows * row_bytes} needed) runs past the {m.size}-byte file or is corrupt; the file is truncated: "
                "copy it again from the camera or PCC, or pass --skip-bad-frames.", index=k, name=self._name(k))
        stride = size // rows if size % rows == 0 else row_bytes  # rows may be padded (e.g. to 4 bytes)
        img = m[p + ann:p + ann + rows * stride].reshape(rows, stride)[:, :row_bytes]
        img = np.array(img[::-1] if self._bottom_up else img).view(self._dtype)  # a copy: frames outlive the map
        return img.astype(self._dtype.newbyteorder("="), copy=False)


# ------------------------------------------------------------------------ registry
READERS: dict[str, tuple[tuple[str, ...], type]] = {}


def register_reader(name: str, cls: type, *, suffixes: tuple[str, ...]) -> None:
    """Register a reader class for files ending in ``suffixes`` (folders use name ``"folder"``)."""
    READERS[name] = (tuple(s.lower() for s in suffixes), cls)


register_reader("folder", FolderSource, suffixes=())
register_reader("multitiff", MultiTiffSource, suffixes=(".tif", ".tiff"))
register_reader("video", VideoSource, suffixes=VIDEO_SUFFIXES)
register_reader("mraw", MrawSource, suffixes=(".mraw", ".cih", ".cihx"))
register_reader("cine", CineSource, suffixes=(".cine",))


def _sidecar_for(path: Path) -> Path | None:
    candidates = [path / SIDECAR] if path.is_dir() else [
        path.with_name(path.name + ".json"), path.with_name(path.stem + ".granflow.json")]
    return next((c for c in candidates if c.is_file()), None)


def open_frames(path, *, format: str | None = None, min_frames: int = 2, channel: str = "gray") -> FrameSource:
    """Open a sequence of frames lazily.

    Parameters
    ----------
    path : str or Path
        A folder of frames (with an optional ``granflow.json`` sidecar), a multi-page TIFF,
        a video file, or a camera file (``.mraw``/``.cih(x)``, ``.cine``).  For a file the
        sidecar is ``<file>.json`` or ``<stem>.granflow.json`` beside it.
    format : str, optional
        Force a reader by its registered name (``"folder"``, ``"multitiff"``, ``"video"``,
        ``"mraw"``, ``"cine"``); default: from the path.
    min_frames : int
        Fewest frames accepted (2: PIV needs a pair).
    channel : {"gray", "red", "green", "blue"}
        What a colour frame gives: the grey mix (default) or one channel, where the signal is.

    Returns
    -------
    FrameSource
    """
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such file or folder of frames.")
    if format is None:
        if path.is_dir():
            format = "folder"
        else:
            suffix = path.suffix.lower()
            format = next((name for name, (sfx, _cls) in READERS.items() if suffix in sfx), None)
            if format is None:
                known = sorted({s for sfx, _ in READERS.values() for s in sfx})
                raise FrameError(f"{path}: no frame reader for '{suffix}' files; use a folder of images or "
                                 f"one of {', '.join(known)}.")
    if format not in READERS:
        raise ValueError(f"format={format!r}: choose one of {sorted(READERS)}.")
    if channel not in CHANNELS:
        raise ValueError(f"channel={channel!r}: choose one of {', '.join(CHANNELS)}.")
    sidecar = _sidecar_for(path)
    try:
        meta = read_sidecar(sidecar) if sidecar else {}
    except SidecarError as exc:
        raise FrameError(str(exc)) from exc
    if sidecar:
        meta["_sidecar"] = str(sidecar)
    source = READERS[format][1](path, meta=meta)
    source.channel = channel
    n = len(source)
    if n < min_frames:
        raise FrameError(f"{path}: {n} frame(s) found; PIV needs at least {min_frames} consecutive frames "
                         "(a pair). Check INPUT points at the whole sequence.")
    source._reference()  # decode frame 0 now so a bad first frame fails at open
    if format == "folder" and n > 1:
        source[n - 1]  # and a size/depth mismatch of the last frame too (every read is checked again)
    if sidecar and "n_frames" in meta and int(meta["n_frames"]) != n:
        log.warning("%s says n_frames=%s but %s holds %d frames", sidecar, meta["n_frames"], path, n)
    return source
