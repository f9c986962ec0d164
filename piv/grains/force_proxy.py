"""The photoelastic force proxy: G², the mean squared intensity gradient over each disk, and its force calibration.

Howell, Behringer & Veje (1999): the fringes of a loaded photoelastic disk grow denser with its load, so the
mean of ``|grad I|^2`` over the disk rises monotonically with the summed contact-force magnitude, linearly
below fringe saturation (docs/physics.md §9).  :func:`gradient_squared` computes it per disk from a frame, given
centres and radii (from the tracker, ``piv.grains``, or the renderer's truth); :class:`ForceCalibration` fits
and inverts ``G²(F)`` against known forces (the renderer's, or a calibration experiment's).

Image space: centres and radii in px, intensities as fractions of full scale, G² in px^-2.  The mean runs over
the pixels whose centres lie within ``radius - rim_px`` of the disk centre.  Leaving out a rim of 1-2 px, to keep
the edge step to the gaps and the dark rim from dominating, was measured and not kept (``rim_px = 0``,
benchmarks/results/grains_force_proxy.md): the loads sit on the rim and the Flamant fringes are densest next to
them, so every pixel of rim left out lowered R² (17 px disks 0.975 / 0.957 / 0.927 for rims 0 / 1 / 2 px), with
even or uneven illumination; the edge adds a near-constant part of the unloaded level ``g0``, and centre errors
of 0.05-0.3 px or radius errors of +-0.3 px changed R² by less than 0.01.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

__all__ = ["gradient_squared", "peak_force", "ForceCalibration", "RIM_PX", "ATTRIBUTE_UNITS"]

#: pixels left out inside the disk edge: none (measured, benchmarks/grains_force_proxy.py; docs/physics.md §9)
RIM_PX = 0.0


@njit(cache=True)
def _g2_disks(img, cols, rows, radii, rim, min_inside, g2, npx):
    """Mean of the four-direction ``|grad I|^2`` over the pixels of each disk within ``radius - rim`` (in place).

    ``|grad I|^2`` averages the axis pair of central differences and the diagonal pair (spacing sqrt 2), which
    keeps it isotropic to second order (as in Howell et al. 1999).  A disk whose inner region leaves the
    image (the stencil needs one pixel more) is averaged over its part inside, provided that holds at least
    ``min_inside`` of its pixels; otherwise it gets NaN.
    """
    nr, nc = img.shape
    for k in range(cols.size):
        c = cols[k]
        r = rows[k]
        ri = radii[k] - rim
        g2[k] = np.nan
        npx[k] = 0
        if not (np.isfinite(c) and np.isfinite(r) and np.isfinite(ri)) or ri < 1.0:
            continue
        i0 = max(int(np.ceil(r - ri)), 1)
        i1 = min(int(np.floor(r + ri)), nr - 2)
        j0 = max(int(np.ceil(c - ri)), 1)
        j1 = min(int(np.floor(c + ri)), nc - 2)
        s = 0.0
        n = 0
        ri2 = ri * ri
        for i in range(i0, i1 + 1):
            dz = i - r
            for j in range(j0, j1 + 1):
                dx = j - c
                if dx * dx + dz * dz > ri2:
                    continue
                gx = 0.5 * (img[i, j + 1] - img[i, j - 1])
                gz = 0.5 * (img[i + 1, j] - img[i - 1, j])
                d1 = 0.5 * (img[i + 1, j + 1] - img[i - 1, j - 1])
                d2 = 0.5 * (img[i + 1, j - 1] - img[i - 1, j + 1])
                s += 0.5 * (gx * gx + gz * gz) + 0.25 * (d1 * d1 + d2 * d2)
                n += 1
        if n > 0 and n >= min_inside * np.pi * ri2:
            g2[k] = s / n
            npx[k] = n


def gradient_squared(frame, cols, rows, radius_px, *, rim_px=RIM_PX, full_scale=None, min_inside=0.5):
    """G² of every disk of a frame (px^-2, intensity as a fraction of full scale).

    Parameters
    ----------
    frame : 2D array
        A grey frame (counts or floats); colour frames: pass the channel the fringes are measured in.
    cols, rows : arrays (n,)
        Disk centres (px; pixel (i, j) has its centre at row i, column j); NaN for an absent disk.
    radius_px : array (n,) or float
        Disk radii (px).
    rim_px : float
        Pixels left out inside the edge (>= 0); default :data:`RIM_PX`.
    full_scale : float, optional
        The count of full scale; default 255 for uint8, 65535 for uint16, 1 for floats.  A 12-bit camera in a
        uint16 container: 4095.
    min_inside : float
        A disk cut by the frame edge is averaged over its part inside when that holds at least this fraction of
        its pixels (the fringes next to a contact inside still say its load; dropping it lowers a pressure field
        at the edges).

    Returns
    -------
    g2 : array (n,)
        Mean ``|grad I|^2`` over each disk's inner pixels (px^-2); NaN where the disk is absent, smaller than
        the rim, or less than ``min_inside`` of it lies in the frame.
    npx : int array (n,)
        Pixels averaged.
    """
    img = np.asarray(frame)
    if img.ndim != 2:
        raise ValueError(f"frame has shape {img.shape}: give a 2D grey frame (one colour channel).")
    if full_scale is None:
        full_scale = float(np.iinfo(img.dtype).max) if img.dtype.kind in "ui" else 1.0
    if not (np.isfinite(full_scale) and full_scale > 0):
        raise ValueError(f"full_scale={full_scale!r} must be the positive count of full scale (e.g. 255).")
    if not (np.isfinite(min_inside) and 0 < min_inside <= 1):
        raise ValueError(f"min_inside={min_inside!r} must be a fraction of a disk's pixels in (0, 1].")
    if not (np.isfinite(rim_px) and rim_px >= 0):
        raise ValueError(f"rim_px={rim_px!r} must be a number of pixels >= 0.")
    cols = np.ascontiguousarray(cols, dtype=np.float64)
    if cols.ndim != 1:
        raise ValueError(f"cols must be a 1D array (one value per disk), got shape {cols.shape}.")
    n = cols.size
    rows = np.ascontiguousarray(np.broadcast_to(np.asarray(rows, float), (n,)))
    rad = np.ascontiguousarray(np.broadcast_to(np.asarray(radius_px, float), (n,)))
    g2 = np.empty(n)
    npx = np.zeros(n, np.int64)
    _g2_disks(np.ascontiguousarray(img, dtype=np.float64) / full_scale, cols, rows, rad, float(rim_px),
              float(min_inside), g2, npx)
    return g2, npx


def peak_force(g2, force, *, bins=12):
    """The force (N) beyond which G² stops rising: the upper edge of the force bin (equal counts) whose median
    G² is largest.  Past it the fringes near the contacts are denser than the pixels resolve and G² falls, so
    a calibration holds only below it.  ``g2``, ``force``: per disk (px^-2, N)."""
    g2, force = np.asarray(g2, float), np.asarray(force, float)
    ok = np.isfinite(g2) & np.isfinite(force)
    if ok.sum() < 2 * bins:
        raise ValueError(f"peak_force: {int(ok.sum())} disks for {bins} bins; give at least {2 * bins}.")
    g2, force = g2[ok], force[ok]
    edges = np.quantile(force, np.linspace(0.0, 1.0, bins + 1))
    med = [np.median(g2[(force >= edges[k]) & (force <= edges[k + 1])]) for k in range(bins)]
    return float(edges[int(np.argmax(med)) + 1])


@dataclass(frozen=True)
class ForceCalibration:
    """``G²(F) = g0 + g_sat (1 - exp(-(F / f_sat)^p))``: a rise from the unloaded level that saturates.

    ``p = 1`` is the classic G² proportional to F at small loads (Howell et al. 1999); on renders ``p`` comes out
    1.3-2, the onset being steeper (below the resolution limit each contact's fringes add ~ F^2).  Fringes
    denser than the pixels (and the optics' blur) resolve stop adding gradient, so G² bends over and levels at
    ``g0 + g_sat``; ``f_sat`` (N) is the force at which it has made 1 - 1/e of that rise.  Monotonic, hence
    invertible: :meth:`force` maps a measured G² back to a force.  Fit it below :func:`peak_force`.

    Attributes
    ----------
    g0 : float
        G² of an unloaded disk (px^-2): texture, edge and sensor noise (white noise of rms s adds 0.75 s^2).
    g_sat : float
        Rise of G² at saturation (px^-2).
    f_sat : float
        Saturation force (N).
    p : float
        Shape of the onset (1).
    r2 : float
        Coefficient of determination of the fit on the calibration disks (1).
    n : int
        Disks fitted.
    f_max : float
        Largest force fitted (N): the calibration's range.
    g0_noise : float
        Rms residual of G² over the fitted disks of the lowest force quintile (px^-2): how far an unloaded disk's
        G² strays from ``g0``.  :meth:`force` reads a G² within twice this of ``g0`` as no load, where the
        steep onset (``p > 1``) would turn noise into force.
    """

    g0: float
    g_sat: float
    f_sat: float
    p: float = 1.0
    r2: float = float("nan")
    n: int = 0
    f_max: float = float("inf")
    g0_noise: float = 0.0

    def g2(self, force):
        """G² (px^-2) at summed contact-force magnitudes ``force`` (N)."""
        return self.g0 + self.g_sat * -np.expm1(-(np.clip(np.asarray(force, float), 0.0, None) / self.f_sat) ** self.p)

    def force(self, g2, *, clip=0.98, cap=True):
        """Summed contact-force magnitude (N) from a measured G² (px^-2), the fit inverted.

        Below ``g0 + 2 g0_noise`` the force is 0.  Above ``clip`` of the way to saturation, or above the calibrated
        range ``f_max``, the inversion is not trusted: the force there is only a lower bound, which ``cap`` returns
        (the force at ``clip``, at most ``f_max``: a pressure field then misses part of the loudest grains'
        load instead of all of it); ``cap=False`` gives NaN.
        """
        q = (np.asarray(g2, float) - self.g0) / self.g_sat
        with np.errstate(invalid="ignore", divide="ignore"):
            f = self.f_sat * (-np.log1p(-np.clip(q, 0.0, clip))) ** (1.0 / self.p)
        f = np.where(q * self.g_sat < 2.0 * self.g0_noise, 0.0, f)
        over = (q > clip) | (f > self.f_max)
        if cap:
            return np.where(np.isfinite(q), np.minimum(f, self.f_max), np.nan)
        return np.where(over | ~np.isfinite(q), np.nan, f)

    @staticmethod
    def _model(x, g0, gs, fs, p):
        return g0 + gs * -np.expm1(-(x / fs) ** p)

    @classmethod
    def fit(cls, g2, force, *, f_max=None, shape=None) -> ForceCalibration:
        """Least-squares fit to disks of known G² (px^-2) and force (N), those with ``force <= f_max`` (N; default
        all: pass :func:`peak_force` of the same disks); ``shape`` fixes ``p`` (1: the linear onset)."""
        from scipy.optimize import curve_fit

        g2, force = np.asarray(g2, float), np.asarray(force, float)
        ok = np.isfinite(g2) & np.isfinite(force) & (force >= 0)
        if f_max is not None:
            ok &= force <= f_max
        if ok.sum() < 5:
            raise ValueError(f"ForceCalibration.fit: {int(ok.sum())} disks with a finite G² and force in range; "
                             "give >= 5.")
        g, f = g2[ok], force[ok]
        fmax = float(f.max()) if f.max() > 0 else 1.0
        lo = float(np.quantile(g, 0.02))
        p0 = (lo, max(float(np.quantile(g, 0.98)) - lo, 1e-12), 0.5 * fmax, 1.0)
        bounds = ([-np.inf, 0.0, 1e-3 * fmax, 0.5], [np.inf, np.inf, 1e3 * fmax, 4.0])
        try:  # the linear onset first (robust start), then the shape of the onset free
            (g0, gs, fs), _ = curve_fit(lambda x, a, b, c: cls._model(x, a, b, c, 1.0), f, g, p0=p0[:3],
                                        bounds=(bounds[0][:3], bounds[1][:3]), maxfev=20000)
            p = 1.0 if shape is None else float(shape)
            if shape is None:
                (g0, gs, fs, p), _ = curve_fit(cls._model, f, g, p0=(g0, gs, fs, 1.0), bounds=bounds, maxfev=20000)
            elif p != 1.0:
                (g0, gs, fs), _ = curve_fit(lambda x, a, b, c: cls._model(x, a, b, c, p), f, g, p0=(g0, gs, fs),
                                            bounds=(bounds[0][:3], bounds[1][:3]), maxfev=20000)
        except RuntimeError as exc:
            raise ValueError(f"ForceCalibration.fit did not converge on {f.size} disks ({exc}); check that G² "
                             "rises with force in the range given (f_max below the peak_force).") from None
        resid = g - cls._model(f, g0, gs, fs, p)
        r2 = 1.0 - float(np.sum(resid**2) / np.sum((g - g.mean()) ** 2))
        low = f <= np.quantile(f, 0.2)
        return cls(float(g0), float(gs), float(fs), float(p), r2, int(f.size), fmax,
                   float(np.sqrt(np.mean(resid[low] ** 2))))

    def to_attrs(self, prefix="g2_") -> dict:
        """The calibration as netCDF attributes (units in :data:`ATTRIBUTE_UNITS`)."""
        return {prefix + k: float(getattr(self, k)) for k in ("g0", "g_sat", "f_sat", "p", "r2", "f_max", "g0_noise")}


ATTRIBUTE_UNITS = {"g2_g0": "px-2", "g2_g_sat": "px-2", "g2_f_sat": "N", "g2_p": "1", "g2_r2": "1", "g2_f_max": "N",
                   "g2_g0_noise": "px-2"}
