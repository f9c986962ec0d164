"""The intruder's drag law fitted to its trajectory: M dv/dt = M g - h0 v^2 (- f0 or - k z) (docs/physics.md §1).

The paper gives the grains' force on a circular-nosed intruder as ``F ~ h0 v^2`` with
``h0 / D ~ 5 kg/m^2`` (D = 2R) and no static term; an optional static resistance, which a frictional
intruder needs to stop at all, is either a constant ``f0`` (N) or grows with the depth ``z`` of the
intruder's lowest point, ``k z`` (N/m, the hydrostatic-like form of the impact literature); ``S_z``
below is then ``int z dt`` and ``k`` takes the place of ``f0``.
The fit integrates the equation of motion instead of differentiating a noisy speed: from the window's
first frame ``t_a``,

    v(t) - v(t_a) - g (t - t_a) = -(h0 / M) S(t) - (f0 / M) (t - t_a),   S(t) = int_{t_a}^t v^2 dt'

which is linear in (h0, f0); ``S`` by the trapezoid rule. SI units throughout; z and v downward.
The standard errors treat the residuals as independent; those of an integrated speed are correlated
in time, so the errors are lower bounds (seed-to-seed spreads are the honest uncertainty).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["DragFit", "fit_drag", "PAPER_H0_OVER_D"]

G = 9.81  # m s-2, gravity along +z (z downward), as the DEM's
PAPER_H0_OVER_D = 5.0  # kg m-2, the paper's h0 / D for circular-nosed intruders


@dataclass(frozen=True)
class DragFit:
    """A fitted drag law: ``h0`` (kg/m), ``h0_over_D`` (kg/m^2), ``f0`` (N, 0 when not fitted),
    their standard errors, the RMS residual of the integrated speed (m/s), the window (s) and
    the number of frames used."""

    h0: float
    h0_err: float
    h0_over_D: float
    f0: float  # N (static="constant") or N/m (static="depth": the k of k z)
    f0_err: float
    residual_rms: float
    t_start: float
    t_end: float
    n_frames: int

    def as_dict(self) -> dict:
        return dict(self.__dict__)


def _window(t, z, v, *, radius, v0, z_min, v_min_fraction):
    """Frames from the first whose centre is ``z_min`` deep (default R: the intruder submerged) to
    the last before the speed first falls below ``v_min_fraction v0``."""
    z_min = radius if z_min is None else float(z_min)
    start = np.flatnonzero(z >= z_min)
    if start.size == 0:
        raise ValueError(f"fit_drag: the intruder centre never reaches z = {z_min:.4g} m (deepest "
                         f"{np.nanmax(z):.4g} m): no submerged frame to fit; lower z_min.")
    i0 = int(start[0])
    slow = np.flatnonzero(v[i0:] < v_min_fraction * v0)
    i1 = i0 + int(slow[0]) if slow.size else t.size
    return i0, i1


def fit_drag(t, z, v, *, mass: float, radius: float, static: bool | str = False, v0: float | None = None,
             z_min: float | None = None, v_min_fraction: float = 0.25, g: float = G) -> DragFit:
    """Fit ``M dv/dt = M g - h0 v^2 (- f0)`` to an intruder trajectory.

    Parameters
    ----------
    t, z, v : arrays (nt,)
        Time (s), centre depth (m, down) and downward speed (m/s) of the intruder.
    mass : float
        Intruder mass M (kg).
    radius : float
        Intruder radius R (m): D = 2R for ``h0_over_D``, and the default start of the window.
    static : False, True / "constant", or "depth"
        Also fit a static force: a constant ``f0`` (N), or ``k z`` with z the depth of the lowest point
        (``f0`` then holds k, N/m); the paper's law has none (default).
    v0 : float, optional
        Reference speed (m/s) for the window's end; default the trajectory's first speed.
    z_min : float, optional
        The window starts at the first frame with the centre this deep (m); default R.
    v_min_fraction : float
        The window ends where the speed first drops below this fraction of ``v0``.
    g : float
        Gravity (m/s^2) along +z.
    """
    if static not in (False, True, "constant", "depth"):
        raise ValueError(f"fit_drag: static={static!r}: give False, True / 'constant' (f0, N) or 'depth' (k z, N/m).")
    t, z, v = (np.asarray(a, float) for a in (t, z, v))
    if not (t.shape == z.shape == v.shape and t.ndim == 1):
        raise ValueError(f"fit_drag: t, z and v must be 1D arrays of one length, got {t.shape}, {z.shape}, {v.shape}.")
    if not (mass > 0 and radius > 0):
        raise ValueError(f"fit_drag: mass={mass!r} kg and radius={radius!r} m must be positive.")
    ok = np.isfinite(t) & np.isfinite(z) & np.isfinite(v)
    t, z, v = t[ok], z[ok], v[ok]
    v0 = float(v[0]) if v0 is None else float(v0)
    i0, i1 = _window(t, z, v, radius=radius, v0=v0, z_min=z_min, v_min_fraction=v_min_fraction)
    n_par = 2 if static is not False else 1
    if i1 - i0 < n_par + 3:
        raise ValueError(f"fit_drag: {i1 - i0} frames between the submerged start ({t[min(i0, t.size - 1)]:.4g} s) "
                         f"and the speed's fall below {v_min_fraction:g} v0: too few; lower v_min_fraction or z_min.")
    tw, vw = t[i0:i1] - t[i0], v[i0:i1]
    S = np.concatenate([[0.0], np.cumsum(0.5 * (vw[1:] ** 2 + vw[:-1] ** 2) * np.diff(tw))])
    y = (vw - vw[0] - g * tw) * mass  # N s: the momentum the grains took, = -(h0 S + f0 t)
    if static == "depth":
        zl = z[i0:i1] + radius  # the lowest point's depth
        base = np.concatenate([[0.0], np.cumsum(0.5 * (zl[1:] + zl[:-1]) * np.diff(tw))])
    else:
        base = tw
    A = np.column_stack([-S, -base]) if static is not False else -S[:, None]
    coef, *_ = np.linalg.lstsq(A, y, rcond=None)
    res = y - A @ coef
    dof = max(1, y.size - n_par)
    cov = np.linalg.pinv(A.T @ A) * float(res @ res) / dof
    h0 = float(coef[0])
    f0 = float(coef[1]) if static is not False else 0.0
    return DragFit(h0=h0, h0_err=float(np.sqrt(cov[0, 0])), h0_over_D=h0 / (2.0 * radius), f0=f0,
                   f0_err=float(np.sqrt(cov[1, 1])) if static is not False else 0.0,
                   residual_rms=float(np.sqrt(np.mean(res ** 2))) / mass, t_start=float(t[i0]),
                   t_end=float(t[i1 - 1]), n_frames=int(i1 - i0))
