"""Masks in the image plane: static (image or polygon), the moving intruder, the intruder's box.

Kernels take arrays and return boolean images (True = masked) or boolean node arrays;
only :func:`load_static_mask` touches files.  Polygons are given in metres (lab frame,
z downward) and placed with the calibration of docs/design.md.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path

import cv2
import numpy as np

__all__ = ["MaskError", "mask_from_image", "polygon_mask", "read_mask_json", "parse_polygons", "load_static_mask",
           "check_intruder_radius", "disk_mask", "roi_nodes", "window_outside", "ROI_BOX", "container_mask"]

log = logging.getLogger(__name__)

# The paper's box about the intruder (docs/physics.md §4), in units of R:
# +-3R across, from -1.5R (above the centre) to +4R (below) along z.
ROI_BOX = {"x_min": -3.0, "x_max": 3.0, "z_min": -1.5, "z_max": 4.0}


class MaskError(ValueError):
    """A mask file (image or JSON polygon) or an intruder size that cannot be used; the message names it."""


_POLYGON_FORMS = ("a list of (x, z) vertices in metres, e.g. [[-0.1, 0.2], [0.1, 0.2], [0.0, 0.3]], a list of "
                  "such polygons, or {\"polygon\": [...]}")


def _json_text(v) -> str:
    if isinstance(v, bool):
        return f"the boolean {str(v).lower()}"
    if isinstance(v, (int, float)):
        return f"the number {v!r}"
    if isinstance(v, str):
        return f"the string {v[:40]!r}"
    if v is None:
        return "null"
    if isinstance(v, dict):
        return f"an object with keys {sorted(map(str, v))[:5]}"
    text = repr(v)
    return f"the list {text if len(text) <= 60 else text[:57] + '...'}"


def parse_polygons(data, *, name: str = "mask") -> list[np.ndarray]:
    """The polygons of a parsed mask.json: a list of (n, 2) float arrays of (x, z) in metres, n >= 3.

    Accepts a list of vertices, a list of such lists, or an object with a ``polygon`` (or
    ``polygons``) key holding either; anything else raises :class:`MaskError` naming ``name``,
    the polygon and the vertex.
    """
    if isinstance(data, dict):
        if "polygon" not in data and "polygons" not in data:
            raise MaskError(f"{name}: a JSON object needs a \"polygon\" key, got {_json_text(data)}; "
                            f"expected {_POLYGON_FORMS}.")
        data = data.get("polygon", data.get("polygons"))
    if not isinstance(data, list) or not data:
        raise MaskError(f"{name}: expected {_POLYGON_FORMS}; got {_json_text(data)}.")
    many = isinstance(data[0], list) and bool(data[0]) and all(isinstance(v, list) for v in data[0])
    polys = data if many else [data]
    out = []
    for p, poly in enumerate(polys):
        which = f"polygon {p + 1}" if many else "polygon"
        if not isinstance(poly, list) or len(poly) < 3:
            got = f"{len(poly)} vertices" if isinstance(poly, list) else _json_text(poly)
            raise MaskError(f"{name}: {which} needs at least 3 (x, z) vertices in metres, got {got}; "
                            f"expected {_POLYGON_FORMS}.")
        for k, v in enumerate(poly):
            ok = isinstance(v, list) and len(v) == 2 and all(
                isinstance(c, (int, float)) and not isinstance(c, bool) and np.isfinite(float(c)) for c in v)
            if not ok:
                raise MaskError(f"{name}: {which}, vertex {k + 1} must be two finite numbers [x, z] in metres, "
                                f"got {_json_text(v)}.")
        out.append(np.asarray(poly, float))
    return out


def read_mask_json(path) -> list[np.ndarray]:
    """Read and check a JSON polygon mask file: see :func:`parse_polygons`."""
    path = Path(path)
    name = f"mask {path}"
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError, RecursionError) as exc:
        raise MaskError(f"{name}: not valid JSON ({exc}); expected {_POLYGON_FORMS}.") from exc
    except OSError as exc:
        raise MaskError(f"{name}: cannot be read ({exc.strerror or exc}).") from exc
    return parse_polygons(data, name=name)


def check_intruder_radius(radius_m: float, *, m_per_px: float, shape, where: str = "input") -> float:
    """The intruder radius in px; a :class:`MaskError` when a disk that size cannot appear in the frames.

    A diameter larger than the frame's larger side is a unit slip (mm for m) or a wrong
    calibration: refused before tracking builds kernels the size of the disk.
    """
    h, w = _check_shape(shape)
    radius_px = float(radius_m) / float(m_per_px)
    if not (np.isfinite(radius_px) and 2.0 * radius_px <= max(h, w)):
        raise MaskError(
            f"{where}: the intruder radius {radius_m:g} m is {radius_px:.4g} px at {m_per_px:g} m/px, but the frames "
            f"are {w}x{h} px: a disk that size cannot be seen in them; give --intruder-radius (or intruder_radius_m "
            "in granflow.json) in metres, e.g. 0.0635, and check --m-per-px.")
    return radius_px


_FAR_PX = 1e7  # a polygon vertex this many px from the image is a unit slip (OpenCV's limit is 2^27 px)


def _check_shape(shape):
    try:
        h, w = (int(s) for s in shape)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"shape={shape!r} must be (rows, columns) in px.") from exc
    if h < 1 or w < 1:
        raise ValueError(f"shape={shape!r} must be positive (rows, columns) in px.")
    return h, w


def mask_from_image(image, *, shape, name: str = "mask") -> np.ndarray:
    """Boolean mask from an image: nonzero pixels are masked.

    Parameters
    ----------
    image : 2D or 3D array
        The mask image (any dtype; colour is reduced to "any channel nonzero").
    shape : (int, int)
        Frame shape (rows, columns) in px the mask must match.
    name : str
        What to call the mask in error messages (e.g. its file name).
    """
    h, w = _check_shape(shape)
    img = np.asarray(image)
    if img.ndim == 3:
        img = img.any(axis=2)
    if img.ndim != 2:
        raise MaskError(f"{name}: a mask image must be 2D, got shape {img.shape}.")
    if img.shape != (h, w):
        raise MaskError(
            f"{name} is {img.shape[1]}x{img.shape[0]} px but the frames are {w}x{h} px; "
            "draw the mask on a frame of this sequence (same size), or give a polygon in metres.")
    return img != 0


def polygon_mask(points_m, *, shape, m_per_px: float, origin_px) -> np.ndarray:
    """Boolean mask of the inside of a polygon given in metres.

    Parameters
    ----------
    points_m : array (n, 2)
        Vertices (x, z) in m, lab frame (z downward), n >= 3.
    shape : (int, int)
        Frame shape (rows, columns) in px.
    m_per_px : float
        Calibration (m per px).
    origin_px : (float, float)
        (column, row) of x = z = 0 (px).
    """
    h, w = _check_shape(shape)
    pts = np.asarray(points_m, float)
    if pts.ndim != 2 or pts.shape[1] != 2 or pts.shape[0] < 3 or not np.all(np.isfinite(pts)):
        raise ValueError(f"polygon must be a list of at least 3 finite (x, z) vertices in metres, "
                         f"got shape {pts.shape}; e.g. [[-0.1, 0.2], [0.1, 0.2], [0.0, 0.3]].")
    if not m_per_px > 0:
        raise ValueError(f"m_per_px={m_per_px!r} must be positive (m per px).")
    cols = pts[:, 0] / m_per_px + float(origin_px[0])
    rows = pts[:, 1] / m_per_px + float(origin_px[1])
    far = np.flatnonzero((np.abs(cols) > _FAR_PX) | (np.abs(rows) > _FAR_PX))
    if far.size:  # beyond OpenCV's fixed-point range: the polygon would be drawn wrong (empty), silently
        k = int(far[0])
        raise MaskError(f"polygon vertex {k + 1} at (x, z) = ({pts[k, 0]:g}, {pts[k, 1]:g}) m is at pixel "
                        f"({cols[k]:.3g}, {rows[k]:.3g}) with {m_per_px:g} m/px, far outside the {w}x{h} px frames; "
                        "give the vertices in metres.")
    out = np.zeros((h, w), np.uint8)
    shift = 4  # fixed-point vertices (1/16 px) so fractional positions are honoured
    poly = np.round(np.stack([cols, rows], axis=1) * (1 << shift)).astype(np.int32)
    cv2.fillPoly(out, [poly], 1, lineType=cv2.LINE_8, shift=shift)
    return out.astype(bool)


def load_static_mask(spec, *, shape, m_per_px: float, origin_px) -> np.ndarray:
    """A static mask from a file: an image (nonzero = masked) or a JSON polygon in metres.

    Parameters
    ----------
    spec : path, or list of (x, z)
        An image file (``.png``, ``.tif`` ...), a ``.json`` file holding a list of (x, z)
        vertices in m (or ``{"polygon": [...]}`` / a list of such lists), or the vertices.
    shape : (int, int)
        Frame shape (rows, columns) in px.
    m_per_px : float
        Calibration (m per px).
    origin_px : (float, float)
        (column, row) of x = z = 0 (px).
    """
    if not isinstance(spec, (str, Path)):
        return polygon_mask(spec, shape=shape, m_per_px=m_per_px, origin_px=origin_px)
    path = Path(spec)
    if not path.is_file():
        raise FileNotFoundError(f"mask {path}: no such file; give an image (nonzero = masked) or a JSON "
                                "polygon of (x, z) vertices in metres.")
    if path.suffix.lower() == ".json":
        polys = read_mask_json(path)
        out = np.zeros(_check_shape(shape), bool)
        for poly in polys:
            try:
                out |= polygon_mask(poly, shape=shape, m_per_px=m_per_px, origin_px=origin_px)
            except ValueError as exc:
                raise MaskError(f"mask {path}: {exc}") from exc
        return out
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise MaskError(f"mask {path}: not a readable image; give a PNG/TIFF (nonzero = masked) of the "
                         "frames' size or a JSON polygon in metres.")
    return mask_from_image(img, shape=shape, name=f"mask {path}")


def container_mask(frames, *, scale_px: float = 8.0) -> np.ndarray:
    """The static mask outside the grain pack: container walls, the frame's dark border, the empty
    container above the pack (True = masked), found from the frames themselves.

    The pack is where the frames are bright on the scale of a few grains: the per-pixel median of
    ``frames`` (moving grains average out, walls stay) is blurred over ``scale_px``, split from the
    dark surroundings by Otsu's threshold, closed over the gaps between grains, hole-filled, and
    the largest such region kept.  Its outline follows the container's inner edges and the free
    surface; thin walls darker than the grains fall outside.  A wall brighter than the grains and
    within ``scale_px`` of them joins the pack: mask it with a polygon as well.

    Parameters
    ----------
    frames : sequence of 2D arrays
        One or more frames of the sequence (any dtype).
    scale_px : float
        Smoothing length (px): about half a grain diameter.
    """
    if not (np.isfinite(scale_px) and scale_px > 0):
        raise ValueError(f"scale_px={scale_px!r} must be a positive length in pixels (about half a grain).")
    stack = np.stack([np.asarray(f, np.float32) for f in frames])
    if stack.ndim != 3:
        raise ValueError(f"frames must be 2D grey images, got shape {stack.shape[1:]}.")
    img = np.median(stack, axis=0) if len(stack) > 1 else stack[0]
    k = int(2 * round(3 * scale_px) + 1)
    smooth = cv2.GaussianBlur(img, (k, k), scale_px, borderType=cv2.BORDER_REPLICATE)
    lo, hi = float(smooth.min()), float(smooth.max())
    if not hi > lo:
        raise MaskError("mask auto: the frames are uniform, so no grain pack stands out; give a mask file instead.")
    u8 = np.round(255 * (smooth - lo) / (hi - lo)).astype(np.uint8)
    _, fg = cv2.threshold(u8, 0, 1, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
    ell = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k))
    # beyond the frame the edge pixels go on (a pack cut by the frame stays; a dark border stays
    # dark), padded before closing: any border mode of the closing itself keeps all its dilation
    # pushed to the frame's edge
    fg = cv2.copyMakeBorder(fg, k, k, k, k, cv2.BORDER_REPLICATE)
    fg = cv2.morphologyEx(fg, cv2.MORPH_CLOSE, ell, borderType=cv2.BORDER_CONSTANT, borderValue=0)[k:-k, k:-k]
    n, labels, stats, _ = cv2.connectedComponentsWithStats(fg, connectivity=4)
    if n < 2:
        raise MaskError("mask auto: no bright region (grain pack) found in the frames; give a mask file instead.")
    pack = labels == 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    # fill the holes of the pack (dark disks, a crater): whatever the border cannot reach through the outside
    flood = np.pad(~pack, 1, constant_values=True).astype(np.uint8)  # a ring of outside round the frame
    cv2.floodFill(flood, np.zeros((flood.shape[0] + 2, flood.shape[1] + 2), np.uint8), (0, 0), 2)
    return flood[1:-1, 1:-1] == 2


def disk_mask(shape, centres, radius_px: float, *, margin_px: float = 2.0) -> np.ndarray:
    """Pixels within ``radius_px + margin_px`` of any of the given centres.

    Parameters
    ----------
    shape : (int, int)
        Frame shape (rows, columns) in px.
    centres : array (n, 2)
        Disk centres (column, row) in px (e.g. the intruder in both frames of a pair);
        non-finite centres are ignored.
    radius_px, margin_px : float
        Disk radius and safety margin (px).
    """
    h, w = _check_shape(shape)
    if not radius_px > 0 or margin_px < 0:
        raise ValueError(f"radius_px={radius_px!r} must be > 0 and margin_px={margin_px!r} >= 0 (px).")
    c = np.atleast_2d(np.asarray(centres, float))
    out = np.zeros((h, w), bool)
    r = radius_px + margin_px
    for col, row in c:
        if not (np.isfinite(col) and np.isfinite(row)):
            continue
        r0, r1 = max(int(np.floor(row - r)), 0), min(int(np.ceil(row + r)) + 1, h)
        c0, c1 = max(int(np.floor(col - r)), 0), min(int(np.ceil(col + r)) + 1, w)
        if r0 >= r1 or c0 >= c1:
            continue
        ii, jj = np.ogrid[r0:r1, c0:c1]
        out[r0:r1, c0:c1] |= (ii - row) ** 2 + (jj - col) ** 2 <= r * r
    return out


def roi_nodes(cols, rows, centre_px, radius_px: float, *, box=ROI_BOX) -> np.ndarray:
    """Nodes inside the paper's box about the intruder (True = inside, to be correlated).

    Parameters
    ----------
    cols, rows : arrays (nz, nx)
        Node positions (px).
    centre_px : (float, float)
        Intruder centre (column, row) in px.
    radius_px : float
        Intruder radius (px).
    box : dict
        Box edges in units of R (x_min, x_max across; z_min, z_max along z, downward).
    """
    if not radius_px > 0:
        raise ValueError(f"radius_px={radius_px!r} must be > 0 (px): the intruder radius sets the box.")
    col, row = float(centre_px[0]), float(centre_px[1])
    if not (np.isfinite(col) and np.isfinite(row)):
        return np.zeros(np.shape(cols), bool)
    dc = (np.asarray(cols) - col) / radius_px
    dr = (np.asarray(rows) - row) / radius_px
    return (dc >= box["x_min"]) & (dc <= box["x_max"]) & (dr >= box["z_min"]) & (dr <= box["z_max"])


def window_outside(cols, rows, *, window: int, shape) -> np.ndarray:
    """Nodes whose final interrogation window (``window`` px square) leaves the image."""
    h, w = _check_shape(shape)
    half = window / 2.0
    cols = np.asarray(cols)
    rows = np.asarray(rows)
    # window pixels span centre - half + 0.5 .. centre + half - 0.5 (pixel centres)
    return (cols - half + 0.5 < 0) | (rows - half + 0.5 < 0) | (cols + half - 0.5 > w - 1) | \
        (rows + half - 0.5 > h - 1)
