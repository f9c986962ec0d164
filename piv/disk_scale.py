"""The mean disk diameter (px) of a frame of packed disks, from its radially averaged autocorrelation.

A dense pack of disks is an intensity field whose autocorrelation falls from 1 at zero lag to its first
zero (or first minimum, when the pack's order keeps it positive) within a disk: the silhouettes
decorrelate over a disk and the neighbours, one diameter away, bring it back. Measured on
``photoelastic_pair`` renders (bidisperse, size ratio 1.4, dark field, 0.7 px blur, 2 % noise, forces
changed or not) the lag is 5.5 / 10 / 17 px for 8 / 16 / 30 px disks, ``LAG_OFFSET_PX + LAG_PER_DIAMETER
d`` (the blur adds the offset); the diameter so read back is within 10-20 %, which is all that choosing a
window needs (``PIVSettings.for_disks``). On the PeGS photograph (disks 80-120 px) it gives 82-88 px.
"""

from __future__ import annotations

import numpy as np

__all__ = ["disk_diameter", "LAG_PER_DIAMETER", "LAG_OFFSET_PX"]

LAG_PER_DIAMETER = 0.55  # first zero (or minimum) of the autocorrelation per mean diameter (1) ...
LAG_OFFSET_PX = 1.0  # ... after this lag (px), which the optics blur adds


def disk_diameter(frame, *, max_px: float | None = None) -> float:
    """Mean disk diameter (px) of a grey frame (2D array, any intensity units).

    The frame less its 64 px Gaussian low-pass (illumination), Hann-tapered, is autocorrelated by FFT;
    the radial profile's first lag at which it turns negative or stops falling is read as
    ``LAG_OFFSET_PX + LAG_PER_DIAMETER * d``. ``max_px``: the largest diameter looked for (px; default:
    lags up to a third of the frame's smaller side).
    """
    import cv2

    f = np.asarray(frame, np.float32)
    if f.ndim != 2 or min(f.shape) < 32:
        raise ValueError(f"frame must be a 2D grey image of at least 32 x 32 px, got shape {f.shape}; "
                         "give one channel of a colour frame.")
    f = f - cv2.GaussianBlur(f, (0, 0), 64.0)
    h, w = f.shape
    f = f * np.outer(np.hanning(h), np.hanning(w)).astype(np.float32)
    spec = np.fft.rfft2(f)
    ac = np.fft.fftshift(np.fft.irfft2(spec.real ** 2 + spec.imag ** 2, s=f.shape))
    yy, xx = np.indices(ac.shape)
    r = np.rint(np.hypot(yy - h // 2, xx - w // 2)).astype(np.int64).ravel()
    rmax = (min(h, w) // 3 if max_px is None
            else int(min(min(h, w) // 2, np.ceil(max_px * LAG_PER_DIAMETER + LAG_OFFSET_PX) + 2)))
    prof = np.bincount(r, ac.ravel())[:rmax] / np.maximum(np.bincount(r)[:rmax], 1)
    if not prof[0] > 0:
        raise ValueError("frame has no texture: no disk size can be measured; give disk_px yourself.")
    prof = prof / prof[0]
    for k in range(1, rmax - 1):
        if prof[k] < 0.0:  # first zero, interpolated between the lags either side
            lag = k - 1 + prof[k - 1] / (prof[k - 1] - prof[k])
            return float(max(lag - LAG_OFFSET_PX, 1.0) / LAG_PER_DIAMETER)
        if prof[k + 1] >= prof[k]:  # first minimum
            return float(max(k - LAG_OFFSET_PX, 1.0) / LAG_PER_DIAMETER)
    raise ValueError(f"no disk size below {rmax / LAG_PER_DIAMETER:.0f} px found in the frame's autocorrelation; "
                     "give disk_px yourself.")
