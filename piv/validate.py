"""Vector validation on a lattice: normalised median test, replacement, smoothing.

Fields are 2D arrays (rows, cols) of displacements in px; NaN marks "no vector here"
(masked, or not measured) and such nodes are never used as neighbours.
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["normalized_median_test", "replace_invalid", "smooth_field", "REPLACEMENTS"]


@njit(cache=True, inline="always")
def _median_small(x, m):
    """Median of x[:m] (m <= 8), insertion sort in place."""
    for i in range(1, m):
        v = x[i]
        j = i - 1
        while j >= 0 and x[j] > v:
            x[j + 1] = x[j]
            j -= 1
        x[j + 1] = v
    if m % 2:
        return x[m // 2]
    return 0.5 * (x[m // 2 - 1] + x[m // 2])


@njit(cache=True)
def _median_kernel(u, v, threshold, eps, balanced, out, residual):
    ny, nx = u.shape
    bu = np.empty(8)
    bv = np.empty(8)
    tu = np.empty(8)
    tv = np.empty(8)
    for i in range(ny):
        for j in range(nx):
            out[i, j] = False
            residual[i, j] = np.nan
            if not (np.isfinite(u[i, j]) and np.isfinite(v[i, j])):
                continue
            m = 0
            # 3x3 block shifted inwards at the borders, so edge nodes keep 8 neighbours and a
            # strong gradient is not mistaken for an outlier there
            a0 = min(max(i - 1, 0), max(ny - 3, 0))
            b0 = min(max(j - 1, 0), max(nx - 3, 0))
            for a in range(a0, min(a0 + 3, ny)):
                for b in range(b0, min(b0 + 3, nx)):
                    if (a != i or b != j) and np.isfinite(u[a, b]) and np.isfinite(v[a, b]):
                        bu[m] = u[a, b]
                        bv[m] = v[a, b]
                        m += 1
            if m < (8 if balanced[i, j] else 5):
                # too few neighbours to judge: keep (the peak tests still apply). A one-sided
                # neighbourhood (the edge of the intruder's mask) in the steep, curved flow round
                # the intruder rejected right vectors, which were then replaced ~10 % too small
                continue
            mu = _median_small(bu, m)
            mv = _median_small(bv, m)
            for q in range(m):
                tu[q] = abs(bu[q] - mu)
                tv[q] = abs(bv[q] - mv)
            ru = _median_small(tu, m)
            rv = _median_small(tv, m)
            du = abs(u[i, j] - mu)
            dv = abs(v[i, j] - mv)
            residual[i, j] = np.sqrt(du * du + dv * dv)
            eu = du / (ru + eps)
            ev = dv / (rv + eps)
            out[i, j] = eu * eu + ev * ev > threshold * threshold


def normalized_median_test(u, v, *, threshold: float = 2.0, eps: float = 0.1, return_residual: bool = False,
                           balanced=None):
    """Normalised median test of Westerweel & Scarano (2005) on the 3x3 neighbourhood.

    Each component's residual ``|u0 - median(u_i)| / (median(|u_i - median(u_i)|) + eps)``
    is taken over the valid (finite) neighbours; a vector is rejected when the norm of the
    two residuals exceeds ``threshold``. Nodes with fewer than 5 valid neighbours (8 where
    ``balanced``) are kept.
    At the lattice borders the 3x3 block is shifted inwards (8 neighbours, not 3 or 5), so
    a steep gradient at an edge is not taken for an outlier.

    Parameters
    ----------
    u, v : 2D arrays
        Displacement components (px) on a lattice; NaN = no vector.
    threshold : float
        Rejection threshold (dimensionless), ~2.
    eps : float
        Noise floor (px), ~0.1, that keeps a uniform field from rejecting its own noise.

    return_residual : bool
        Also return each vector's distance from its neighbours' median, ``hypot(u0 - median(u_i),
        v0 - median(v_i))`` (px; NaN where not judged): zero on a linear field, the noise where
        the vectors disagree.
    balanced : bool 2D array, optional
        Nodes judged only when all 8 neighbours are valid (else kept), e.g. those beside a mask:
        with the neighbours on one side their median lags a steep gradient by about a node's step
        of it, which the test takes for an outlier, while the median of a full 3 x 3 block of a
        linear field is its centre value.

    Returns
    -------
    outlier : bool 2D array, True where the vector fails the test (never at NaN nodes);
    with ``return_residual``, ``(outlier, residual)``.
    """
    u = np.asarray(u, dtype=np.float64)
    v = np.asarray(v, dtype=np.float64)
    if u.ndim != 2 or u.shape != v.shape:
        raise ValueError(f"u and v must be 2D arrays of the same shape, got {u.shape} and {v.shape}.")
    if not threshold > 0:
        raise ValueError(f"threshold={threshold!r} must be positive (typically 2).")
    if not eps >= 0:
        raise ValueError(f"eps={eps!r} px must be >= 0 (typically 0.1).")
    out = np.zeros(u.shape, dtype=np.bool_)
    residual = np.empty(u.shape)
    balanced = np.zeros(u.shape, dtype=np.bool_) if balanced is None else np.asarray(balanced, dtype=np.bool_)
    if balanced.shape != u.shape:
        raise ValueError(f"balanced has shape {balanced.shape}; give one flag per node, shape {u.shape}.")
    _median_kernel(u, v, float(threshold), float(eps), balanced, out, residual)
    return (out, residual) if return_residual else out


@njit(cache=True)
def _replace_kernel(u, v, todo, max_iter):
    ny, nx = u.shape
    nu = u.copy()
    nv = v.copy()
    left = todo.copy()
    for _ in range(max_iter):
        changed = 0
        remaining = 0
        for i in range(ny):
            for j in range(nx):
                if not left[i, j]:
                    continue
                su = 0.0
                sv = 0.0
                m = 0
                for a in range(max(i - 1, 0), min(i + 2, ny)):
                    for b in range(max(j - 1, 0), min(j + 2, nx)):
                        if (a != i or b != j) and not left[a, b] and np.isfinite(u[a, b]):
                            su += u[a, b]
                            sv += v[a, b]
                            m += 1
                if m > 0:
                    nu[i, j] = su / m
                    nv[i, j] = sv / m
                    changed += 1
                else:
                    remaining += 1
        # commit this sweep's fills together so the result does not depend on scan order
        for i in range(ny):
            for j in range(nx):
                if left[i, j] and np.isfinite(nu[i, j]):
                    u[i, j] = nu[i, j]
                    v[i, j] = nv[i, j]
                    left[i, j] = False
        if changed == 0 or remaining == 0:
            break
    return left


@njit(cache=True)
def _plane_kernel(u, v, todo, radius, min_nodes):
    """Fill the ``todo`` nodes that have >= min_nodes valid nodes within ``radius`` (Chebyshev)
    with the inverse-distance weighted least-squares plane through them, evaluated at the node.
    Only originally valid nodes are used, so the result does not depend on scan order. Returns
    the nodes left to fill (too few neighbours, or all of them on one line)."""
    ny, nx = u.shape
    nu = u.copy()
    nv = v.copy()
    left = todo.copy()
    for i in range(ny):
        for j in range(nx):
            if not todo[i, j]:
                continue
            # normal equations of the plane f = f0 + fi * di + fj * dj, weights 1/d^2
            s00 = s01 = s02 = s11 = s12 = s22 = 0.0
            bu0 = bu1 = bu2 = bv0 = bv1 = bv2 = 0.0
            m = 0
            for a in range(max(i - radius, 0), min(i + radius + 1, ny)):
                for b in range(max(j - radius, 0), min(j + radius + 1, nx)):
                    if todo[a, b] or not (np.isfinite(u[a, b]) and np.isfinite(v[a, b])):
                        continue
                    di = float(a - i)
                    dj = float(b - j)
                    w = 1.0 / (di * di + dj * dj)
                    s00 += w
                    s01 += w * di
                    s02 += w * dj
                    s11 += w * di * di
                    s12 += w * di * dj
                    s22 += w * dj * dj
                    bu0 += w * u[a, b]
                    bu1 += w * di * u[a, b]
                    bu2 += w * dj * u[a, b]
                    bv0 += w * v[a, b]
                    bv1 += w * di * v[a, b]
                    bv2 += w * dj * v[a, b]
                    m += 1
            if m < min_nodes:
                continue
            # f0 by Cramer's rule; a near-singular system (collinear nodes) is left to the mean fill
            c0 = s11 * s22 - s12 * s12
            c1 = s01 * s22 - s12 * s02
            c2 = s01 * s12 - s11 * s02
            det = s00 * c0 - s01 * c1 + s02 * c2
            if det <= 1e-9 * s00 * s00 * s00:
                continue
            nu[i, j] = (bu0 * c0 - s01 * (bu1 * s22 - s12 * bu2) + s02 * (bu1 * s12 - s11 * bu2)) / det
            nv[i, j] = (bv0 * c0 - s01 * (bv1 * s22 - s12 * bv2) + s02 * (bv1 * s12 - s11 * bv2)) / det
            left[i, j] = False
    for i in range(ny):
        for j in range(nx):
            if todo[i, j] and not left[i, j]:
                u[i, j] = nu[i, j]
                v[i, j] = nv[i, j]
    return left


REPLACEMENTS = ("plane", "mean")


def replace_invalid(u, v, invalid, *, max_iter: int = 50, method: str = "mean"):
    """Fill ``invalid`` nodes from their valid neighbours.

    Parameters
    ----------
    u, v : 2D arrays
        Displacement components (px); NaN nodes that are not ``invalid`` are never used
        and stay NaN (e.g. masked windows).
    invalid : bool 2D array
        Nodes to replace.
    max_iter : int
        Sweeps at most of the mean fill; each sweep fills the nodes touching already valid ones.
    method : {"mean", "plane"}
        "mean": the mean of the valid 3x3 neighbours, growing inwards. "plane": first the
        inverse-distance weighted least-squares plane through the valid nodes of the 5x5
        neighbourhood (at least 6 of them), exact on a linear field wherever the neighbours sit
        (next to a mask they are all on one side, and the mean lags the gradient); the nodes
        without such support then get the mean fill.

    Returns
    -------
    u, v : new arrays with the replacements; ``unfilled`` bool array of invalid nodes
        that had no valid node within ``max_iter`` steps (NaN there).
    """
    u = np.array(u, dtype=np.float64, copy=True)
    v = np.array(v, dtype=np.float64, copy=True)
    invalid = np.asarray(invalid, dtype=np.bool_)
    if u.ndim != 2 or u.shape != v.shape or invalid.shape != u.shape:
        raise ValueError(
            f"u, v and invalid must be 2D arrays of one shape, got {u.shape}, {v.shape}, {invalid.shape}."
        )
    if int(max_iter) < 1:
        raise ValueError(f"max_iter={max_iter!r} must be >= 1.")
    if method not in REPLACEMENTS:
        raise ValueError(f"method={method!r} must be one of {REPLACEMENTS}.")
    u[invalid] = np.nan
    v[invalid] = np.nan
    todo = invalid.copy()
    if method == "plane":
        todo = _plane_kernel(u, v, todo, 2, 6)
    left = _replace_kernel(u, v, todo, int(max_iter))
    return u, v, left


def smooth_field(u, v, *, sigma: float = 1.0):
    """Normalised Gaussian smoothing of a field with holes (NaN nodes stay NaN).

    Parameters
    ----------
    u, v : 2D arrays
        Displacement components (px).
    sigma : float
        Gaussian width (grid nodes).

    Returns
    -------
    u, v : smoothed copies; each node is the Gaussian-weighted mean of the finite nodes
        within 3 sigma.
    """
    import cv2

    u = np.asarray(u, dtype=np.float64)
    v = np.asarray(v, dtype=np.float64)
    if u.ndim != 2 or u.shape != v.shape:
        raise ValueError(f"u and v must be 2D arrays of the same shape, got {u.shape} and {v.shape}.")
    if not sigma > 0:
        raise ValueError(f"sigma={sigma!r} (grid nodes) must be positive.")
    good = np.isfinite(u) & np.isfinite(v)
    k = 2 * int(np.ceil(3 * sigma)) + 1
    w = cv2.GaussianBlur(good.astype(np.float64), (k, k), sigma, borderType=cv2.BORDER_CONSTANT)
    out = []
    for f in (u, v):
        s = cv2.GaussianBlur(np.where(good, f, 0.0), (k, k), sigma, borderType=cv2.BORDER_CONSTANT)
        with np.errstate(invalid="ignore", divide="ignore"):
            out.append(np.where(good, s / w, np.nan))
    return out[0], out[1]
