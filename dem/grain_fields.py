"""Grain-scale fields from trajectories: granular temperature, non-affine motion D²_min, spin, contact pressure.

What a PIV window cannot see (docs/physics.md §9): per grain, then coarse-grained onto a FlowField's
:class:`~compare.field.Grid` with the velocity's kernel (:func:`dem.coarse_grain.deposit_frame`, the one
implementation of the truncated Gaussian).  Every function takes plain arrays -- positions (m), velocities
(m/s), radii (m), masses (kg), NaN where a grain is absent -- so simulated and tracked trajectories
(``piv.grains``) go through the same code; this module reads no file and knows no trajectory schema.

- granular temperature ``T_i = |v_i - u_i|^2 / (2 c_i)`` (m^2 s^-2, per unit mass), ``u_i`` the kernel-weighted
  mean velocity at the grain (the grain itself included) and ``c_i = 1 - 2 a_ii + sum_j a_ij^2`` (``a`` the
  normalised weights) the factor that makes it unbiased for independent velocities (a weighted Bessel correction);
- ``D²_min`` (Falk & Langer 1998): the residual of the best affine map of a grain's neighbour vectors over a lag,
  divided by the neighbour count (m^2);
- spin: the mass-weighted mean angular velocity (rad s^-1), where the producer has one;
- contact pressure ``P = sum_i (R_i F_i / 2) phi(x - r_i)`` (N m^-1, the 2D pressure), ``F_i`` the grain's summed
  contact-force magnitude: half the trace of each grain's stress moment ``sum_c r_c (x) f_c`` for normal forces.
"""

from __future__ import annotations

import numpy as np

from compare.field import Grid
from dem.coarse_grain import deposit_frame

__all__ = ["local_mean_velocity", "granular_temperature", "d2min", "d2min_frames", "grain_pressure_moment",
           "grain_fields", "D2MIN_LAG", "D2MIN_CUTOFF_D"]

#: default lag of D²_min (frames, centred on the frame): docs/physics.md §9 says why 4
D2MIN_LAG = 4
#: default neighbour cutoff of D²_min, centre to centre, in mean grain diameters (Falk & Langer's 2.5)
D2MIN_CUTOFF_D = 2.5


def _present(*arrays):
    ok = np.ones(np.shape(arrays[0]), bool)
    for a in arrays:
        ok &= np.isfinite(a)
    return ok


def _pairs(x, z, rc):
    """Index pairs (i < j) of points closer than ``rc`` (m), and their separations (x_j - x_i, z_j - z_i)."""
    from scipy.spatial import cKDTree

    if x.size < 2:
        e = np.zeros(0, np.int64)
        return e, e, np.zeros(0), np.zeros(0)
    p = cKDTree(np.column_stack([x, z])).query_pairs(rc, output_type="ndarray")
    i, j = p[:, 0].astype(np.int64), p[:, 1].astype(np.int64)
    return i, j, x[j] - x[i], z[j] - z[i]


def _check_kernel(width, cutoff):
    if not (np.isfinite(width) and width > 0):
        raise ValueError(f"width={width!r} m: give the kernel standard deviation as a positive length (m).")
    if not (np.isfinite(cutoff) and cutoff > 0):
        raise ValueError(f"cutoff={cutoff!r}: give the kernel truncation in widths, e.g. 3.")


def local_mean_velocity(x, z, v_x, v_z, weight, *, width, cutoff=3.0):
    """Kernel-weighted mean velocity at every grain, the grain itself included, and its Bessel factor.

    Parameters
    ----------
    x, z : arrays (n,)
        Grain centres (m); NaN for an absent grain.
    v_x, v_z : arrays (n,)
        Velocities (m/s); NaN for an unknown one.
    weight : array (n,)
        Mass (kg) or any weight proportional to it (the area for disks of one density and thickness).
    width, cutoff : float
        The coarse-graining kernel: Gaussian standard deviation (m) truncated at ``cutoff`` widths.

    Returns
    -------
    u_x, u_z : arrays (n,)
        ``sum_j a_ij v_j`` (m/s), ``a_ij = m_j phi(r_i - r_j) / sum_k m_k phi(r_i - r_k)``; NaN where absent.
    c : array (n,)
        ``1 - 2 a_ii + sum_j a_ij^2``: ``E|v_i - u_i|^2 = 2 sigma^2 c_i`` for independent velocities of variance
        sigma^2 per component about a locally uniform mean (0 for a grain with no neighbour in reach).
    """
    _check_kernel(width, cutoff)
    x, z, v_x, v_z, weight = (np.asarray(a, float) for a in (x, z, v_x, v_z, weight))
    n = x.size
    if any(a.shape != (n,) for a in (z, v_x, v_z, weight)):
        raise ValueError("x, z, v_x, v_z and weight must be 1D arrays of one length (one entry per grain).")
    ok = _present(x, z, v_x, v_z, weight)
    idx = np.flatnonzero(ok)
    m, vx, vz = weight[idx], v_x[idx], v_z[idx]
    i, j, dx, dz = _pairs(x[idx], z[idx], cutoff * width)
    g = np.exp(-(dx * dx + dz * dz) / (2.0 * width * width))
    wij, wji = m[j] * g, m[i] * g          # weight of j at i, of i at j
    k = idx.size

    def both(a, b):
        return np.bincount(i, a, minlength=k) + np.bincount(j, b, minlength=k)

    s0 = m + both(wij, wji)
    s1x = m * vx + both(wij * vx[j], wji * vx[i])
    s1z = m * vz + both(wij * vz[j], wji * vz[i])
    s2 = m * m + both(wij * wij, wji * wji)
    ux, uz, c = (np.full(n, np.nan) for _ in range(3))
    ux[idx], uz[idx] = s1x / s0, s1z / s0
    c[idx] = 1.0 - 2.0 * m / s0 + s2 / (s0 * s0)
    return ux, uz, c


def granular_temperature(x, z, v_x, v_z, weight, *, width, cutoff=3.0, min_c=0.05):
    """Per-grain granular temperature ``|v_i - u_i|^2 / (2 c_i)`` (m^2 s^-2, per unit mass).

    ``u_i`` and ``c_i`` are those of :func:`local_mean_velocity` (same arguments); the division by ``c_i``
    removes the bias of measuring the fluctuation against a mean the grain itself and a few neighbours make.
    NaN for an absent grain and where ``c_i < min_c`` (a grain nearly alone in its kernel).
    """
    ux, uz, c = local_mean_velocity(x, z, v_x, v_z, weight, width=width, cutoff=cutoff)
    dv2 = (np.asarray(v_x, float) - ux) ** 2 + (np.asarray(v_z, float) - uz) ** 2
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(c >= min_c, 0.5 * dv2 / c, np.nan)


def d2min(x0, z0, x1, z1, *, cutoff, min_neighbours=3):
    """Non-affine motion of every grain from positions ``(x0, z0)`` to ``(x1, z1)`` (Falk & Langer 1998).

    For grain i with neighbours j within ``cutoff`` (m, centre to centre, at the first positions; both present
    at both times), ``J_i`` minimises ``sum_j |d'_ij - J d_ij|^2`` over the 2 x 2 matrices (``d`` the neighbour
    vectors before, ``d'`` after), and ``D²_min,i`` is that minimum divided by the neighbour count.

    Returns
    -------
    d2 : array (n,)
        Mean squared non-affine displacement per neighbour (m^2); NaN with fewer than ``min_neighbours``
        neighbours, or when they are collinear.
    count : int array (n,)
        Neighbours used.
    """
    x0, z0, x1, z1 = (np.asarray(a, float) for a in (x0, z0, x1, z1))
    n = x0.size
    if any(a.shape != (n,) for a in (z0, x1, z1)):
        raise ValueError("x0, z0, x1, z1 must be 1D arrays of one length (one entry per grain, NaN when absent).")
    if not (np.isfinite(cutoff) and cutoff > 0):
        raise ValueError(f"cutoff={cutoff!r} m: give the neighbour distance as a positive length (m).")
    if int(min_neighbours) != min_neighbours or min_neighbours < 2:
        raise ValueError(f"min_neighbours={min_neighbours!r}: give a whole number >= 2 (J has 4 unknowns).")
    idx = np.flatnonzero(_present(x0, z0, x1, z1))
    k = idx.size
    i, j, dx, dz = _pairs(x0[idx], z0[idx], cutoff)
    ex, ez = x1[idx][j] - x1[idx][i], z1[idx][j] - z1[idx][i]
    # each pair is a neighbour of both ends: (d, d') at i, (-d, -d') at j; the products below are even in the sign
    ii = np.concatenate([i, j])

    def s(a):
        a = np.concatenate([a, a])
        return np.bincount(ii, a, minlength=k)

    cnt = np.bincount(ii, minlength=k)
    yxx, yxz, yzz = s(dx * dx), s(dx * dz), s(dz * dz)             # Y = sum d d^T
    xxx, xxz, xzx, xzz = s(ex * dx), s(ex * dz), s(ez * dx), s(ez * dz)   # X = sum d' d^T
    det = yxx * yzz - yxz * yxz
    good = (cnt >= min_neighbours) & (det > 1e-12 * (yxx + yzz) ** 2)
    inv = np.where(good, 1.0 / np.where(good, det, 1.0), 0.0)
    # J = X Y^-1, Y^-1 = [[yzz, -yxz], [-yxz, yxx]] / det
    jxx = (xxx * yzz - xxz * yxz) * inv
    jxz = (xxz * yxx - xxx * yxz) * inv
    jzx = (xzx * yzz - xzz * yxz) * inv
    jzz = (xzz * yxx - xzx * yxz) * inv
    # residuals summed explicitly (not sum|d'|^2 - tr(X Y^-1 X^T)): an affine motion gives 0 to round-off
    rx = np.concatenate([ex - jxx[i] * dx - jxz[i] * dz, -ex + jxx[j] * dx + jxz[j] * dz])
    rz = np.concatenate([ez - jzx[i] * dx - jzz[i] * dz, -ez + jzx[j] * dx + jzz[j] * dz])
    res = np.bincount(ii, rx * rx + rz * rz, minlength=k)
    d2 = np.full(n, np.nan)
    count = np.zeros(n, np.int64)
    count[idx] = cnt
    with np.errstate(invalid="ignore", divide="ignore"):
        d2[idx] = np.where(good, res / cnt, np.nan)
    return d2, count


def d2min_frames(x, z, *, cutoff, lag=D2MIN_LAG, min_neighbours=3):
    """:func:`d2min` at every frame of a trajectory, over ``lag`` frames centred on it.

    Frame k gets the motion from frame ``k - lag // 2`` to ``k - lag // 2 + lag`` (NaN where that runs off the
    trajectory), so the field lines up with the velocity of frame k.  ``x, z``: arrays (frames, grains), m.
    """
    x, z = np.asarray(x, float), np.asarray(z, float)
    if x.ndim != 2 or z.shape != x.shape:
        raise ValueError(f"x and z must be (frames, grains) arrays of one shape, got {x.shape} and {z.shape}.")
    if int(lag) != lag or lag < 1:
        raise ValueError(f"lag={lag!r}: give the D2_min lag as a whole number of frames >= 1.")
    nt, n = x.shape
    out = np.full((nt, n), np.nan)
    for k in range(nt):
        a = k - int(lag) // 2
        b = a + int(lag)
        if a >= 0 and b < nt:
            out[k] = d2min(x[a], z[a], x[b], z[b], cutoff=cutoff, min_neighbours=min_neighbours)[0]
    return out


def grain_pressure_moment(radius, force):
    """``R_i F_i / 2`` (N m): half the trace of a disk's stress moment ``sum_c r_c (x) f_c`` for normal contact
    forces ``f_c`` at its rim (|r_c| = R_i), with ``F_i = sum_c |f_c|`` (N) the summed contact-force magnitude.

    Coarse-grained with the kernel it is the 2D pressure (N m^-1; divided by the disk thickness, Pa).
    """
    return 0.5 * np.asarray(radius, float) * np.asarray(force, float)


def _mean_field(x, z, value, weight, grid, width, cutoff):
    """``sum w v phi / sum w phi`` on the nodes (NaN where no grain with a value is in reach)."""
    ok = _present(x, z, value, weight)
    w, p, _, count = deposit_frame(x[ok], z[ok], value[ok], np.zeros(int(ok.sum())), weight[ok], grid,
                                   width=width, cutoff=cutoff)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where((count > 0) & (w > 0), p / w, np.nan)


def grain_fields(positions, velocities, radius, grid: Grid, *, width, mass=None, omega=None, force=None,
                 cutoff=3.0, lag=D2MIN_LAG, neighbour_cutoff=None, min_neighbours=3):
    """Grain-scale fields of a trajectory on the nodes of ``grid``, frame by frame.

    Parameters
    ----------
    positions : array (frames, grains, 2)
        Centres (x, z) in m, z downward; NaN where a grain is absent (not yet in view, hidden, lost).
    velocities : array (frames, grains, 2)
        (v_x, v_z) in m/s; NaN where unknown.
    radius : array (grains,)
        Radii (m).
    grid : Grid
        The FlowField's nodes (m).
    width : float
        Kernel standard deviation (m): the velocity field's (``cg_width``), so every field sees one kernel.
    mass : array (grains,), optional
        Masses (kg); default the disk areas ``pi R^2`` (kg for a uniform density and thickness, which cancel in
        every per-mass field here).
    omega : array (frames, grains), optional
        Angular velocity (rad/s, counterclockwise as viewed); None (or all NaN): no ``spin`` field.
    force : array (frames, grains), optional
        Summed contact-force magnitude of each grain (N); None: no ``contact_pressure`` field.
    cutoff : float
        Kernel truncation (widths), as the velocity's.
    lag : int
        D²_min lag (frames, centred); :data:`D2MIN_LAG` by default.
    neighbour_cutoff : float, optional
        D²_min neighbour distance (m); default :data:`D2MIN_CUTOFF_D` mean diameters.
    min_neighbours : int
        Fewest neighbours for a D²_min.

    Returns
    -------
    dict
        ``granular_temperature`` (m^2 s^-2), ``d2min`` (m^2), optionally ``spin`` (rad s^-1) and
        ``contact_pressure`` (N m^-1): arrays (frames, nz, nx), NaN where no grain contributes; and ``attrs``:
        ``d2min_lag_frames``, ``d2min_cutoff`` (m).  T and spin are mass-weighted means, D²_min a mean over
        grains, the pressure a density (:func:`grain_pressure_moment` deposited with the kernel); names and
        units are those of :data:`compare.field.GRAIN_VARS`.
    """
    pos = np.asarray(positions, float)
    vel = np.asarray(velocities, float)
    if pos.ndim != 3 or pos.shape[2] != 2 or vel.shape != pos.shape:
        raise ValueError(f"positions and velocities must be (frames, grains, 2) arrays of one shape, got "
                         f"{pos.shape} and {vel.shape}.")
    nt, n, _ = pos.shape
    radius = np.asarray(radius, float)
    if radius.shape != (n,) or not (np.isfinite(radius) & (radius > 0)).all():
        raise ValueError(f"radius must hold one positive radius (m) per grain, shape ({n},).")
    mass = np.pi * radius**2 if mass is None else np.asarray(mass, float)
    if mass.shape != (n,):
        raise ValueError(f"mass must hold one mass (kg) per grain, shape ({n},).")
    for name, a in (("omega", omega), ("force", force)):
        if a is not None and np.shape(a) != (nt, n):
            raise ValueError(f"{name} must be a (frames, grains) = {(nt, n)} array, got {np.shape(a)}.")
    if omega is not None and not np.isfinite(omega).any():
        omega = None
    rc = D2MIN_CUTOFF_D * 2.0 * float(np.mean(radius)) if neighbour_cutoff is None else float(neighbour_cutoff)
    _check_kernel(width, cutoff)
    x, z = pos[..., 0], pos[..., 1]
    d2 = d2min_frames(x, z, cutoff=rc, lag=lag, min_neighbours=min_neighbours)
    out = {"granular_temperature": np.full((nt,) + grid.shape, np.nan), "d2min": np.full((nt,) + grid.shape, np.nan)}
    if omega is not None:
        out["spin"] = np.full((nt,) + grid.shape, np.nan)
    if force is not None:
        out["contact_pressure"] = np.full((nt,) + grid.shape, np.nan)
        moment = grain_pressure_moment(radius[None, :], force)
    ones = np.ones(n)
    for k in range(nt):
        xk, zk = x[k], z[k]
        t = granular_temperature(xk, zk, vel[k, :, 0], vel[k, :, 1], mass, width=width, cutoff=cutoff)
        out["granular_temperature"][k] = _mean_field(xk, zk, t, mass, grid, width, cutoff)
        out["d2min"][k] = _mean_field(xk, zk, d2[k], ones, grid, width, cutoff)
        if omega is not None:
            out["spin"][k] = _mean_field(xk, zk, np.asarray(omega[k], float), mass, grid, width, cutoff)
        if force is not None:
            ok = _present(xk, zk, moment[k])
            p, _, _, count = deposit_frame(xk[ok], zk[ok], ones[ok], ones[ok], moment[k][ok], grid,
                                           width=width, cutoff=cutoff)
            out["contact_pressure"][k] = np.where(count > 0, p, np.nan)
    out["attrs"] = {"d2min_lag_frames": int(lag), "d2min_cutoff": rc}
    return out
