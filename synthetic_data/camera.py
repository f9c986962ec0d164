"""The camera model: frame rate, calibration (metres per pixel) and the pixel position of the origin.

The calibration is docs/design.md's: the centre of pixel (row i, column j) is at
``x = (j - origin_col) * m_per_px``, ``z = (i - origin_row) * m_per_px`` (z downward, like rows).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Camera", "DEFAULT_CAMERA"]


@dataclass(frozen=True)
class Camera:
    """A pinhole camera looking at the bed plane, with square pixels.

    Parameters
    ----------
    width_px, height_px : int
        Frame size (px): columns and rows.
    m_per_px : float
        Calibration (m per pixel); the default 4e-4 m is 2.5 px/mm (docs/physics.md, *chosen*).
    origin_px : (float, float)
        (column, row) of the point x = z = 0 (px), the impact point on the initial free surface;
        fractional values allowed.
    fps : float
        Frame rate (Hz); 2333 Hz as in the paper.
    """

    width_px: int = 1024
    height_px: int = 1024
    m_per_px: float = 4e-4
    origin_px: tuple = (512.0, 100.0)
    fps: float = 2333.0

    def __post_init__(self):
        for name in ("width_px", "height_px"):
            val = getattr(self, name)
            if int(val) != val or int(val) < 1:
                raise ValueError(f"Camera {name}={val!r} must be a positive whole number of pixels.")
            object.__setattr__(self, name, int(val))
        if not (np.isfinite(self.m_per_px) and self.m_per_px > 0):
            raise ValueError(f"Camera m_per_px={self.m_per_px!r} must be a positive finite number (metres per pixel).")
        if not (np.isfinite(self.fps) and self.fps > 0):
            raise ValueError(f"Camera fps={self.fps!r} must be a positive finite frame rate (Hz).")
        try:
            oc, orow = (float(v) for v in self.origin_px)
        except (TypeError, ValueError):
            raise ValueError(
                f"Camera origin_px={self.origin_px!r} must be a pair (column, row) of pixel positions."
            ) from None
        if not (np.isfinite(oc) and np.isfinite(orow)):
            raise ValueError(f"Camera origin_px={self.origin_px!r} must be finite (px).")
        object.__setattr__(self, "m_per_px", float(self.m_per_px))
        object.__setattr__(self, "fps", float(self.fps))
        object.__setattr__(self, "origin_px", (oc, orow))

    @property
    def shape(self) -> tuple[int, int]:
        """Frame shape (rows, columns) in px, as numpy orders it."""
        return (self.height_px, self.width_px)

    @property
    def dt(self) -> float:
        """Time between frames (s)."""
        return 1.0 / self.fps

    def px_from_m(self, x, z):
        """Pixel (column, row) of lab positions ``x``, ``z`` (m); arrays broadcast."""
        x = np.asarray(x, dtype=float)
        z = np.asarray(z, dtype=float)
        return x / self.m_per_px + self.origin_px[0], z / self.m_per_px + self.origin_px[1]

    def m_from_px(self, col, row):
        """Lab position (x, z) in metres of pixel positions ``col``, ``row`` (px)."""
        col = np.asarray(col, dtype=float)
        row = np.asarray(row, dtype=float)
        return (col - self.origin_px[0]) * self.m_per_px, (row - self.origin_px[1]) * self.m_per_px

    def to_sidecar(self) -> dict:
        """The camera's part of a video folder's ``granflow.json`` (fps Hz, m_per_px m, origin_px px)."""
        return {"fps": self.fps, "m_per_px": self.m_per_px, "origin_px": [self.origin_px[0], self.origin_px[1]]}

    @classmethod
    def from_sidecar(cls, meta: dict, *, shape=None) -> Camera:
        """The camera of a ``granflow.json`` dict; ``shape`` (rows, columns) px gives the frame size."""
        missing = [k for k in ("fps", "m_per_px", "origin_px") if k not in meta]
        if missing:
            raise ValueError(f"granflow.json lacks {missing}; write the folder with write_video_folder.")
        kw = {}
        if shape is not None:
            kw = {"height_px": int(shape[0]), "width_px": int(shape[1])}
        return cls(m_per_px=float(meta["m_per_px"]), origin_px=tuple(meta["origin_px"]), fps=float(meta["fps"]), **kw)


DEFAULT_CAMERA = Camera()
