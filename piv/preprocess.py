"""Cheap, optional image pre-processing before correlation: arrays in, float32 arrays out.

Each step removes something the correlation would otherwise lock onto: a static background
(reflections, scratches, the box walls), slow illumination gradients (high-pass), uneven
contrast (CLAHE, local normalisation), photoelastic fringes that change with the contact forces
(``compress_fringes``: the light above the gaps' level scaled down, which keeps the disks' silhouettes).
None of them modifies its input.
"""

from __future__ import annotations

import numpy as np

__all__ = ["background", "subtract_background", "highpass", "highpass_frames", "clahe", "normalize_intensity",
           "compress_fringes", "gap_level", "GAP_QUANTILE"]

GAP_QUANTILE = 0.05  # share (1) of the pack's pixels at or below the gaps' level: the gaps are ~20 % of a dense pack


def _image(img, name="img"):
    img = np.asarray(img)
    if img.ndim != 2:
        raise ValueError(f"{name} must be a 2D grey image, got shape {img.shape}; convert colour frames to grey.")
    if img.dtype.kind not in "uif":
        raise ValueError(f"{name} must be numeric, got dtype {img.dtype}.")
    out = np.asarray(img, dtype=np.float32)
    if not np.all(np.isfinite(out)):
        raise ValueError(f"{name} has NaN or inf pixels; replace them before pre-processing.")
    return out


def _odd(n):
    n = max(1, int(round(n)))
    return n if n % 2 else n + 1


def background(frames, *, method: str = "min"):
    """Static background of a frame sequence: the per-pixel minimum or median.

    Parameters
    ----------
    frames : array (n, H, W) or sequence of 2D arrays
        Frames (intensity counts); a sample of the video is enough (e.g. every 10th frame).
    method : {"min", "median"}
        Minimum (robust to bright moving grains) or median (robust to both signs; needs the
        moving texture to cover each pixel less than half the time).

    Returns
    -------
    background : float32 array (H, W), intensity counts.
    """
    if method not in ("min", "median"):
        raise ValueError(f"method={method!r}: choose 'min' or 'median'.")
    if isinstance(frames, np.ndarray) and frames.ndim == 3:
        stack = frames
    else:
        frames = list(frames)
        if not frames:
            raise ValueError("frames is empty; give at least one frame (two or more to remove anything).")
        shapes = {np.shape(f) for f in frames}
        if len(shapes) != 1:
            raise ValueError(f"frames have different shapes {sorted(shapes)}; give frames of one size.")
        stack = np.stack([np.asarray(f) for f in frames])
    if stack.ndim != 3 or stack.shape[0] < 1:
        raise ValueError(f"frames must be a stack (n, H, W) of 2D frames, got shape {stack.shape}.")
    if method == "min":
        return stack.min(axis=0).astype(np.float32)
    return np.median(stack, axis=0).astype(np.float32)


def subtract_background(img, bg, *, clip: bool = True):
    """``img - bg`` (intensity counts), clipped at 0 unless ``clip=False``."""
    img = _image(img)
    bg = _image(bg, "bg")
    if bg.shape != img.shape:
        raise ValueError(f"background has shape {bg.shape} but the image is {img.shape}; "
                         "compute it from the same video.")
    out = img - bg
    if clip:
        np.maximum(out, 0.0, out=out)
    return out


def highpass(img, *, sigma: float = 4.0, mask=None):
    """Subtract a Gaussian-blurred copy: removes illumination varying on scales >> ``sigma``.

    Parameters
    ----------
    img : 2D array
        Image (intensity counts).
    sigma : float
        Width (px) of the Gaussian low-pass that is removed; ~1-2 particle or fringe sizes.
    mask : bool array, optional
        Pixels (True) that must not leak into the low-pass of their neighbours (the intruder):
        the blur is normalised by the blurred share of unmasked pixels; masked pixels become 0.
    """
    return highpass_frames([img], sigma=sigma, mask=mask)[0]


def highpass_frames(frames, *, sigma: float = 4.0, mask=None) -> list:
    """:func:`highpass` of several frames under one ``mask``, its blurred share computed once."""
    import cv2

    frames = [_image(f, "img" if len(frames) == 1 else f"frame {i}") for i, f in enumerate(frames)]
    if not (np.isfinite(sigma) and sigma > 0):
        raise ValueError(f"sigma={sigma!r} px must be positive.")
    k = _odd(6 * sigma + 1)
    if mask is None:
        return [img - cv2.GaussianBlur(img, (k, k), sigma, borderType=cv2.BORDER_REFLECT) for img in frames]
    keep = (~np.asarray(mask, bool)).astype(np.float32)
    share = np.maximum(cv2.GaussianBlur(keep, (k, k), sigma, borderType=cv2.BORDER_REFLECT), 1e-6)
    out = []
    for img in frames:
        hp = img - cv2.GaussianBlur(img * keep, (k, k), sigma, borderType=cv2.BORDER_REFLECT) / share
        hp[keep == 0] = 0.0
        out.append(hp)
    return out


def clahe(img, *, clip_limit: float = 2.0, tile_px: int = 64):
    """Contrast-limited adaptive histogram equalisation (OpenCV), output scaled to [0, 1].

    Parameters
    ----------
    img : 2D array
        Image (intensity counts); rescaled min-max to 16 bits for OpenCV.
    clip_limit : float
        Histogram clip limit (dimensionless, OpenCV convention, ~2).
    tile_px : int
        Side of the equalisation tiles (px).
    """
    import cv2

    img = _image(img)
    if not clip_limit > 0:
        raise ValueError(f"clip_limit={clip_limit!r} must be positive (typically 2).")
    if int(tile_px) < 8:
        raise ValueError(f"tile_px={tile_px!r} must be >= 8 px.")
    lo, hi = float(img.min()), float(img.max())
    if hi <= lo:
        return np.zeros_like(img)
    u16 = np.round((img - lo) * (65535.0 / (hi - lo))).astype(np.uint16)
    tiles = (max(1, img.shape[1] // int(tile_px)), max(1, img.shape[0] // int(tile_px)))
    out = cv2.createCLAHE(clipLimit=float(clip_limit), tileGridSize=tiles).apply(u16)
    return out.astype(np.float32) / 65535.0


def normalize_intensity(img, *, method: str = "minmax", size_px: int = 32):
    """Local intensity normalisation over ``size_px`` neighbourhoods.

    Parameters
    ----------
    img : 2D array
        Image (intensity counts).
    method : {"minmax", "meanstd"}
        ``(img - local min) / (local max - local min)`` in [0, 1], or
        ``(img - local mean) / local std`` (dimensionless).
    size_px : int
        Neighbourhood size (px), larger than a particle or disk.
    """
    import cv2

    img = _image(img)
    if method not in ("minmax", "meanstd"):
        raise ValueError(f"method={method!r}: choose 'minmax' or 'meanstd'.")
    if int(size_px) < 3:
        raise ValueError(f"size_px={size_px!r} must be >= 3 px.")
    k = _odd(size_px)
    if method == "minmax":
        kernel = np.ones((k, k), np.uint8)
        lo = cv2.erode(img, kernel, borderType=cv2.BORDER_REFLECT)
        hi = cv2.dilate(img, kernel, borderType=cv2.BORDER_REFLECT)
        # smooth the envelopes so block edges of the min/max filters do not print into the image
        lo = cv2.blur(lo, (k, k), borderType=cv2.BORDER_REFLECT)
        hi = cv2.blur(hi, (k, k), borderType=cv2.BORDER_REFLECT)
        span = np.maximum(hi - lo, 1e-6 * max(float(np.abs(img).max()), 1e-30))
        return np.clip((img - lo) / span, 0.0, 1.0).astype(np.float32)
    mean = cv2.blur(img, (k, k), borderType=cv2.BORDER_REFLECT)
    sq = cv2.blur(img * img, (k, k), borderType=cv2.BORDER_REFLECT)
    std = np.sqrt(np.maximum(sq - mean * mean, 0.0))
    floor = 1e-6 * max(float(std.max()), 1e-30)
    return ((img - mean) / np.maximum(std, floor)).astype(np.float32)


def gap_level(img, *, mask=None):
    """The light of the gaps between the disks and its noise, from the 3 x 3 median of a frame.

    Returns ``(level, noise)`` (the frame's units): the ``GAP_QUANTILE`` of the median-filtered frame over
    the grain pack (``piv.masks.container_mask``, less ``mask``; the dark surroundings of a real pack
    would otherwise set it), and the robust sd (MAD) of the frame less its median over the darkest tenth
    of the pack's pixels, where no fringe lies.
    """
    import cv2

    from piv.masks import MaskError, container_mask

    img = _image(img)
    med = cv2.medianBlur(img, 3)
    keep = np.ones(img.shape, bool) if mask is None else ~np.asarray(mask, bool)
    try:
        out = container_mask([img[::4, ::4]], scale_px=2.0).repeat(4, 0).repeat(4, 1)  # on a 4x subsample
        bed = keep & ~out[:img.shape[0], :img.shape[1]]
    except MaskError:
        bed = keep
    if bed.sum() >= 0.1 * img.size:
        keep = bed
    vals = med[keep]
    if vals.size < 16:
        raise ValueError("too few unmasked pixels to find the gaps' level; give a smaller mask.")
    level = float(np.quantile(vals, GAP_QUANTILE))
    dark = keep & (med <= np.quantile(vals, 0.1))
    res = (img - med)[dark]
    noise = float(1.4826 * np.median(np.abs(res - np.median(res))))
    return level, noise


def compress_fringes(frames, *, gain: float, cap_sd: float = 1.5, mask=None, level=None) -> list:
    """Photoelastic frames with their fringes scaled down: what changes with the contact forces is kept small.

    In a polariscope a disk's light is its unpolarised share plus the fringes, ``I0 sin^2(pi N)`` (dark
    field), and N follows the contact forces, so between two frames whose forces change the fringes move
    while the disk outlines, clipped at every disk's edge, move only with the grains. Each frame's 3 x 3
    median (sensor noise down by ~2.4, edges kept) is kept up to a cap ``cap_sd`` noise sd above the gaps'
    level (:func:`gap_level` of the first frame, the same cap for every frame) and the light above the cap is
    multiplied by ``gain``: 0 leaves the silhouettes only (where the disk bodies meet the gaps), 1 the median
    frames.

    Parameters
    ----------
    frames : sequence of 2D arrays
        The frames of a pair (intensity counts).
    gain : float
        Share (1, in [0, 1]) of the light above the cap that is kept.
    cap_sd : float
        The cap, in noise standard deviations (1) of the gaps above their level.
    mask : bool array, optional
        Pixels (True) left out of the level estimate (the intruder).
    level : float, optional
        The cap itself (the frames' units), instead of the estimate.
    """
    import cv2

    if not (np.isfinite(gain) and 0.0 <= gain <= 1.0):
        raise ValueError(f"gain={gain!r} must be in [0, 1] (the share of the fringes' light kept; 1 = unchanged).")
    if not (np.isfinite(cap_sd) and cap_sd >= 0.0):
        raise ValueError(f"cap_sd={cap_sd!r} must be >= 0 noise sd above the gaps' level, e.g. 1.5.")
    frames = [_image(f, f"frame {i}") for i, f in enumerate(frames)]
    if not frames:
        raise ValueError("frames is empty; give the two frames of a pair.")
    if level is None:
        gap, noise = gap_level(frames[0], mask=mask)
        level = gap + cap_sd * noise
    c = np.float32(level)
    out = []
    for f in frames:
        med = cv2.medianBlur(f, 3)
        out.append(np.where(med > c, c + np.float32(gain) * (med - c), med).astype(np.float32))
    return out
