"""The camera sensor: irradiance (fraction of full scale) to the counts a real camera writes.

One place for camera realism, in the order light meets it: optics blur (Gaussian PSF), uneven
illumination, photon (shot) noise from the full well and read noise, quantisation to 8/10/12/16 bits,
then optional JPEG.  Pixel integration (s x s sub-samples per pixel) happens in the renderer, where the
signal is still a function that can be sampled; :attr:`Sensor.supersample` carries it there.  The
illumination, noise and quantisation pass is :mod:`synthetic_data.render`'s ``_expose`` kernel (shot noise
as a Gaussian of variance equal to the electron count, a counter-hash generator: seeded, reproducible).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from .render import _expose

__all__ = ["Sensor", "expose", "SENSOR_BIT_DEPTHS"]

SENSOR_BIT_DEPTHS = (8, 10, 12, 16)


@dataclass(frozen=True)
class Sensor:
    """A camera: optics, illumination, noise, bit depth, compression.

    Parameters
    ----------
    bit_depth : {8, 10, 12, 16} or None
        Counts per pixel (uint8, or uint16 holding 0 .. 2^bits - 1); None keeps float32 fractions of full scale.
    full_well : float
        Electrons at full scale (e-): photon noise has variance equal to the electron count.
    read_noise : float
        Read noise (e- rms).
    psf_sigma_px : float
        Standard deviation of the Gaussian optics blur (px); 0 for none.
    supersample : int
        Sub-samples per pixel and axis the renderer integrates over (pixel integration).
    exposure : float
        Factor on the irradiance before the sensor (1): a brighter light or a longer exposure.
    vignetting, tilt : float
        Uneven illumination: fractional drop at the frame corners and left-to-right gradient across half
        the frame (1), as in :class:`synthetic_data.render.DiskStyle`.
    jpeg_quality : int, optional
        Compress through JPEG at this quality (1-100, needs ``bit_depth=8``); None writes raw counts.
    noise : bool
        Add photon and read noise.
    """

    bit_depth: int | None = 8
    full_well: float = 2.0e4
    read_noise: float = 12.0
    psf_sigma_px: float = 0.7
    supersample: int = 3
    exposure: float = 1.0
    vignetting: float = 0.0
    tilt: float = 0.0
    jpeg_quality: int | None = None
    noise: bool = True

    def __post_init__(self):
        if self.bit_depth is not None and self.bit_depth not in SENSOR_BIT_DEPTHS:
            raise ValueError(f"Sensor bit_depth={self.bit_depth!r}: use 8, 10, 12 or 16, or None for float32.")
        for name in ("full_well", "exposure"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"Sensor {name}={v!r} must be a positive finite number.")
        for name in ("read_noise", "psf_sigma_px", "vignetting", "tilt"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0):
                raise ValueError(f"Sensor {name}={v!r} must be a finite number >= 0.")
        if self.vignetting >= 1:
            raise ValueError(f"Sensor vignetting={self.vignetting!r} must be < 1.")
        if int(self.supersample) != self.supersample or not 1 <= self.supersample <= 16:
            raise ValueError(f"Sensor supersample={self.supersample!r} must be a whole number in 1..16.")
        if self.jpeg_quality is not None:
            if int(self.jpeg_quality) != self.jpeg_quality or not 1 <= self.jpeg_quality <= 100:
                raise ValueError(f"Sensor jpeg_quality={self.jpeg_quality!r} must be a whole number in 1..100.")
            if self.bit_depth != 8:
                raise ValueError("Sensor jpeg_quality needs bit_depth=8 (JPEG stores 8-bit samples).")

    def replace(self, **changes) -> Sensor:
        """A copy with some fields changed."""
        return dataclasses.replace(self, **changes)

    def with_noise(self, noise, *, mean_signal, photon_share=0.5) -> Sensor:
        """This sensor with full well and read noise set so the total noise is ``noise`` at ``mean_signal``.

        Parameters
        ----------
        noise : float
            Total rms noise (fraction of full scale) at ``mean_signal``; 0 turns noise off.
        mean_signal : float
            Signal (fraction of full scale, after ``exposure``) at which ``noise`` holds, e.g. the frame mean:
            then the noise variance averaged over the frame is ``noise**2``.
        photon_share : float
            Fraction of that variance from photon noise (1); the rest is read noise.
        """
        if not (np.isfinite(noise) and 0 <= noise < 0.5):
            raise ValueError(f"noise={noise!r} must be an rms fraction of full scale in [0, 0.5).")
        if noise == 0:
            return self.replace(noise=False)
        if not (np.isfinite(mean_signal) and mean_signal > 0):
            raise ValueError(f"mean_signal={mean_signal!r} must be a positive fraction of full scale.")
        if not 0 < photon_share <= 1:
            raise ValueError(f"photon_share={photon_share!r} must be in (0, 1].")
        full_well = mean_signal / (photon_share * noise * noise)
        read = np.sqrt((1.0 - photon_share) * noise * noise) * full_well
        return self.replace(full_well=float(full_well), read_noise=float(read), noise=True)


def expose(irradiance, sensor=None, *, seed):
    """Counts of a frame: blur, illumination, photon and read noise, quantisation, optional JPEG.

    Parameters
    ----------
    irradiance : float array (rows, columns) or (channels, rows, columns)
        Fraction of full scale (1); one channel gives a grey frame, three an RGB frame. Not modified.
    sensor : Sensor, optional
    seed : int
        Noise seed (>= 0); each channel draws its own stream from it.

    Returns
    -------
    (rows, columns) or (rows, columns, 3) RGB array: uint8 / uint16 counts, or float32 for ``bit_depth=None``.
    """
    import cv2

    sensor = sensor or Sensor()
    if not isinstance(sensor, Sensor):
        raise ValueError("sensor must be a synthetic_data.sensor.Sensor.")
    if int(seed) != seed or seed < 0:
        raise ValueError(f"seed={seed!r} must be a whole number >= 0.")
    img = np.asarray(irradiance, dtype=np.float32)
    if img.ndim == 2:
        img = img[None]
    if img.ndim != 3 or img.shape[0] not in (1, 3):
        raise ValueError(f"irradiance has shape {np.shape(irradiance)}: give (rows, columns) or "
                         "(1 or 3, rows, columns).")
    nch, nr, nc = img.shape
    bits = sensor.bit_depth
    if bits is None:
        out, scale = np.empty(img.shape, np.float32), 0.0
    else:
        out, scale = np.empty(img.shape, np.uint8 if bits == 8 else np.uint16), float(2 ** bits - 1)
    for c in range(nch):
        ch = img[c] * np.float32(sensor.exposure) if sensor.exposure != 1 else img[c]
        if sensor.psf_sigma_px > 0:
            ch = cv2.GaussianBlur(ch, (0, 0), sensor.psf_sigma_px, borderType=cv2.BORDER_REFLECT)
        _expose(np.ascontiguousarray(ch), float(sensor.vignetting), float(sensor.tilt),
                int(seed) * 3 + c if sensor.noise else -1, float(sensor.full_well), float(sensor.read_noise),
                scale, out[c])
    frame = out[0] if nch == 1 else np.ascontiguousarray(out.transpose(1, 2, 0))
    if sensor.jpeg_quality is not None:
        enc = frame if nch == 1 else frame[..., ::-1]           # OpenCV codes BGR
        ok, buf = cv2.imencode(".jpg", np.ascontiguousarray(enc), [cv2.IMWRITE_JPEG_QUALITY, int(sensor.jpeg_quality)])
        if not ok:
            raise OSError("OpenCV could not encode the frame as JPEG.")
        dec = cv2.imdecode(buf, cv2.IMREAD_GRAYSCALE if nch == 1 else cv2.IMREAD_COLOR)
        frame = dec if nch == 1 else np.ascontiguousarray(dec[..., ::-1])
    return frame
