"""Image pairs and sequences with a known displacement at every point, rendered exactly.

Two kinds of images, both drawn from particle states (never warped):

- classic PIV images of Gaussian particles whose pixel intensities are the exact integral of
  the Gaussian over each pixel (products of erf differences);
- photoelastic disk images (a random dense packing rendered by
  :func:`synthetic_data.render.render_pixels`), each disk moved by the flow at its centre and
  rotated by the flow's local rotation there, so the truth at a point is the rigid motion of
  the disk that covers it;
- the same packing seen through a circular polariscope (:func:`photoelastic_pair`): a contact-force
  network on the touching disks, fringes from the disk stress field
  (:mod:`synthetic_data.photoelastic`), the forces changed between the frames as in an impact, and a
  real camera (:mod:`synthetic_data.sensor`).

Positions follow :mod:`synthetic_data.flows`: states are defined at the middle of the pair and
placed in frames a and b with :meth:`Flow.positions`.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

import numpy as np
from numba import njit

from .flows import CylinderFlow, Flow, Uniform
from .packing import random_packing
from .photoelastic import Contacts, PhotoelasticStyle, render_disks
from .render import DiskStyle, render_pixels, to_bit_depth
from .sensor import Sensor, expose

__all__ = ["particle_image_pair", "disk_image_pair", "photoelastic_pair", "sequence", "render_particles",
           "ParticleTruth", "DiskTruth", "PhotoelasticTruth"]

log = logging.getLogger(__name__)


# --------------------------------------------------------------------------- Gaussian particles
@njit(cache=True)
def _draw_particles(img, cols, rows, sigma, peak):
    """Add Gaussian particles with exact pixel integrals (erf differences, separable)."""
    nr, nc = img.shape
    s2 = math.sqrt(2.0) * sigma
    ex = np.empty(64)
    ez = np.empty(64)
    for p in range(cols.size):
        cx, cz = cols[p], rows[p]
        sg = s2[p]
        half = min(int(math.ceil(3.0 * sigma[p] + 1.0)), 31)
        norm = peak[p] / (math.erf(0.5 / sg) ** 2)
        j0 = max(int(math.floor(cx)) - half, 0)
        j1 = min(int(math.floor(cx)) + half, nc - 1)
        i0 = max(int(math.floor(cz)) - half, 0)
        i1 = min(int(math.floor(cz)) + half, nr - 1)
        if j0 > j1 or i0 > i1:
            continue
        # pixel integrals are differences of erf at the pixel edges: one erf per edge
        lo = math.erf((j0 - 0.5 - cx) / sg)
        for j in range(j0, j1 + 1):
            hi = math.erf((j + 0.5 - cx) / sg)
            ex[j - j0] = 0.5 * (hi - lo)
            lo = hi
        lo = math.erf((i0 - 0.5 - cz) / sg)
        for i in range(i0, i1 + 1):
            hi = math.erf((i + 0.5 - cz) / sg)
            ez[i - i0] = 0.5 * (hi - lo)
            lo = hi
        for i in range(i0, i1 + 1):
            wz = norm * ez[i - i0]
            for j in range(j0, j1 + 1):
                img[i, j] += wz * ex[j - j0]


def render_particles(cols, rows, *, shape, diameter=3.0, peak=None):
    """Float image (fraction of full scale) of Gaussian particles, exactly integrated over pixels.

    Parameters
    ----------
    cols, rows : arrays (n,)
        Particle centres (px).
    shape : (int, int)
        Image (rows, columns) px.
    diameter : float or array (n,)
        Particle image diameter (px) at the e^-2 intensity level: sigma = diameter / 4.
    peak : float or array (n,), optional
        Peak intensity of a particle centred on a pixel (fraction of full scale); default 0.8.
    """
    cols = np.ascontiguousarray(cols, dtype=np.float64)
    rows = np.ascontiguousarray(rows, dtype=np.float64)
    if cols.ndim != 1 or cols.shape != rows.shape:
        raise ValueError(f"cols and rows must be 1D arrays of equal length, got {cols.shape} and {rows.shape}.")
    if not (np.isfinite(cols).all() and np.isfinite(rows).all()):
        raise ValueError("particle positions contain NaN/inf: drop those particles first.")
    n = cols.size
    d = np.broadcast_to(np.asarray(diameter, float), (n,)).astype(np.float64)
    if not (np.isfinite(d).all() and (d > 0).all() and (d <= 40).all()):
        raise ValueError("particle diameter must be in (0, 40] px.")
    pk = np.broadcast_to(np.asarray(0.8 if peak is None else peak, float), (n,)).astype(np.float64)
    img = np.zeros(tuple(int(v) for v in shape), np.float32)
    _draw_particles(img, cols, rows, d / 4.0, pk)
    return img


@dataclass
class ParticleTruth:
    """Ground truth of a Gaussian-particle pair: the flow itself, plus the particle states (px)."""

    flow: Flow
    cols_mid: np.ndarray
    rows_mid: np.ndarray

    def displacement(self, col, row):
        """Exact (dcol, drow) px from frame a to frame b of the material point at (col, row) at mid-pair."""
        return self.flow.displacement(col, row)

    def mask(self, shape):
        return self.flow.mask(shape)


def _check_flow(flow):
    if not isinstance(flow, Flow):
        raise ValueError("flow must be one of synthetic_data.flows "
                         "(Uniform, SimpleShear, SolidRotation, CylinderFlow).")


def _check_shape(shape):
    try:
        nr, nc = (int(v) for v in shape)
    except (TypeError, ValueError):
        raise ValueError(f"shape={shape!r} must be (rows, columns) in px.") from None
    if nr < 8 or nc < 8:
        raise ValueError(f"shape={shape!r}: images must be at least 8 x 8 px.")
    return nr, nc


def _exposed(img, *, noise, bit_depth, seed):
    """Additive Gaussian noise (std ``noise``, fraction of full scale) then optional quantisation."""
    if noise:
        img = img + np.random.default_rng(seed).normal(0.0, noise, img.shape).astype(np.float32)
    if bit_depth is None:
        return img.astype(np.float32, copy=False)
    return to_bit_depth(np.clip(img, 0, 1), bit_depth=bit_depth, noise=False)


def particle_image_pair(flow, shape=(1024, 1024), *, seed, density=0.05, diameter=3.0, diameter_std=0.0,
                        peak_range=(0.5, 1.0), noise=0.0, bit_depth=None, return_truth=False):
    """A classic PIV image pair of Gaussian particles moved exactly by ``flow``.

    Parameters
    ----------
    flow : Flow
        Known displacement field (px per pair).
    shape : (int, int)
        Image (rows, columns) px.
    seed : int
        Seed of particle positions, sizes, brightness and noise.
    density : float
        Particles per pixel (ppp), typically 0.01-0.1.
    diameter, diameter_std : float
        Mean and standard deviation of the particle image diameter (px, e^-2 level).
    peak_range : (float, float)
        Uniform range of particle peak intensities (fraction of full scale).
    noise : float
        Standard deviation of additive Gaussian noise (fraction of full scale); 0 for none.
    bit_depth : {8, 12, 16} or None
        Quantise to counts, or None for float32.
    return_truth : bool
        Also return a :class:`ParticleTruth`.

    Returns
    -------
    (a, b) or (a, b, truth)
    """
    _check_flow(flow)
    nr, nc = _check_shape(shape)
    if not (np.isfinite(density) and 0 < density <= 1):
        raise ValueError(f"density={density!r} particles per pixel must be in (0, 1].")
    if not (np.isfinite(diameter) and diameter > 0) or diameter_std < 0:
        raise ValueError(f"diameter={diameter!r} px must be > 0 and diameter_std >= 0.")
    if noise < 0:
        raise ValueError(f"noise={noise!r} must be >= 0 (standard deviation, fraction of full scale).")
    lo, hi = (float(v) for v in peak_range)
    if not (0 < lo <= hi):
        raise ValueError(f"peak_range={peak_range!r} must be (low, high) with 0 < low <= high "
                         "(fraction of full scale).")
    rng = np.random.default_rng(seed)
    margin = flow.max_displacement((nr, nc)) + 2.0 * diameter + 4.0
    area = (nr + 2 * margin) * (nc + 2 * margin)
    n = rng.poisson(density * area)
    cm = rng.uniform(-margin, nc - 1 + margin, n)
    rm = rng.uniform(-margin, nr - 1 + margin, n)
    ca, ra, cb, rb = flow.positions(cm, rm)
    keep = np.isfinite(ca) & np.isfinite(ra) & np.isfinite(cb) & np.isfinite(rb)
    if isinstance(flow, CylinderFlow):
        # no particle may sit inside the cylinder in either frame
        (c0, r0), (c1, r1) = flow.cylinder_positions()
        keep &= (np.hypot(ca - c0, ra - r0) >= flow.radius) & (np.hypot(cb - c1, rb - r1) >= flow.radius)
    cm, rm, ca, ra, cb, rb = (v[keep] for v in (cm, rm, ca, ra, cb, rb))
    n = cm.size
    d = np.clip(diameter + diameter_std * rng.standard_normal(n), 0.5, 40.0)
    pk = rng.uniform(lo, hi, n)
    a = render_particles(ca, ra, shape=(nr, nc), diameter=d, peak=pk)
    b = render_particles(cb, rb, shape=(nr, nc), diameter=d, peak=pk)
    noise_seeds = rng.integers(0, 2 ** 31, 2)
    a = _exposed(a, noise=noise, bit_depth=bit_depth, seed=int(noise_seeds[0]))
    b = _exposed(b, noise=noise, bit_depth=bit_depth, seed=int(noise_seeds[1]))
    if return_truth:
        return a, b, ParticleTruth(flow, cm, rm)
    return a, b


# --------------------------------------------------------------------------- disks
def _rot(dc, dr, angle):
    c, s = np.cos(angle), np.sin(angle)
    return dc * c + dr * s, -dc * s + dr * c


@dataclass
class DiskTruth:
    """Ground truth of a disk pair: every disk's state at mid-pair and its rigid motion (px, rad).

    ``displacement(col, row)`` is the displacement from frame a to frame b of the material point at
    (col, row) at mid-pair: the rigid motion of the top-most disk covering it (NaN in the gaps and
    inside a cylinder).
    """

    cols_mid: np.ndarray
    rows_mid: np.ndarray
    radius: np.ndarray
    angle_mid: np.ndarray
    cols_a: np.ndarray
    rows_a: np.ndarray
    cols_b: np.ndarray
    rows_b: np.ndarray
    turn: np.ndarray                     # rotation from a to b (rad, counterclockwise as viewed)
    flow: Flow
    _tree: object = field(default=None, repr=False)

    def owner(self, col, row):
        """Index of the top-most (last drawn) disk covering each point at mid-pair, -1 in gaps."""
        from scipy.spatial import cKDTree

        if self._tree is None:
            self._tree = cKDTree(np.column_stack([self.cols_mid, self.rows_mid]))
        col, row = np.broadcast_arrays(np.asarray(col, float), np.asarray(row, float))
        pts = np.column_stack([col.ravel(), row.ravel()])
        k = min(8, self.cols_mid.size)
        dist, idx = self._tree.query(pts, k=k)
        dist, idx = dist.reshape(len(pts), k), idx.reshape(len(pts), k)
        inside = dist < self.radius[np.minimum(idx, self.radius.size - 1)]
        cand = np.where(inside, idx, -1)
        return cand.max(axis=1).reshape(col.shape)

    def displacement(self, col, row):
        col, row = np.broadcast_arrays(np.asarray(col, float), np.asarray(row, float))
        i = self.owner(col, row)
        ok = i >= 0
        j = np.where(ok, i, 0)
        qc, qr = col - self.cols_mid[j], row - self.rows_mid[j]
        ac, ar = _rot(qc, qr, -0.5 * self.turn[j])
        bc, br = _rot(qc, qr, 0.5 * self.turn[j])
        dc = (self.cols_b[j] + bc) - (self.cols_a[j] + ac)
        dr = (self.rows_b[j] + br) - (self.rows_a[j] + ar)
        return np.where(ok, dc, np.nan), np.where(ok, dr, np.nan)

    def mask(self, shape):
        return self.flow.mask(shape)


def _disk_states(flow, nr, nc, *, seed, disk_diameter_px, size_ratio, packing_fraction, tol=0.01):
    rng = np.random.default_rng(seed)
    margin = flow.max_displacement((nr, nc)) + disk_diameter_px * 1.5
    w, h = nc + 2 * margin, nr + 2 * margin
    x, y, rad = random_packing(w, h, mean_diameter=disk_diameter_px, seed=int(rng.integers(2 ** 31)),
                               size_ratio=size_ratio, packing_fraction=packing_fraction, tol=tol)
    cm, rm = x - margin, y - margin
    if isinstance(flow, CylinderFlow):
        keep = np.hypot(cm - flow.center[0], rm - flow.center[1]) >= flow.radius + rad
        cm, rm, rad = cm[keep], rm[keep], rad[keep]
    ang = rng.uniform(-np.pi, np.pi, cm.size)
    return cm, rm, rad, ang, rng


def _intruders(flow, f):
    """Intruder dicts (px) of a CylinderFlow in frames a and b, as bronze disks (f: the frames' fractions)."""
    if not isinstance(flow, CylinderFlow):
        return [None for _ in f]
    (c0, r0), (c1, r1) = flow.cylinder_positions()
    return [{"col": c0 + t * (c1 - c0), "row": r0 + t * (r1 - r0), "radius": flow.radius} for t in f]


def disk_image_pair(flow, shape=(1024, 1024), *, seed, disk_diameter_px=20.0, size_ratio=1.4,
                    packing_fraction=0.8, fringe_order=0.0, style=None, noise=True, bit_depth=None,
                    draw_intruder=True, return_truth=False):
    """A photoelastic-disk image pair: a random dense packing moved rigidly, disk by disk, by ``flow``.

    Parameters
    ----------
    flow : Flow
        Known displacement field (px per pair); each disk follows the flow at its centre and turns by
        ``flow.rotation`` there.
    shape : (int, int)
        Image (rows, columns) px.
    seed : int
        Seed of the packing, the disk orientations, the textures and the sensor noise.
    disk_diameter_px : float
        Mean disk diameter (px); half the disks are ``size_ratio`` times larger than the other half.
    size_ratio : float
        Large-to-small diameter ratio (1).
    packing_fraction : float
        Area fraction of the packing (1).
    fringe_order : float, array (n,) or (value_a, value_b)
        Isochromatic fringe order at the disk centres (1) in both frames, or a pair of them for frames
        a and b (loads that change between the frames change the texture, as in experiments).
    style : DiskStyle, optional
    noise : bool
        Sensor shot and read noise.
    bit_depth : {8, 12, 16} or None
        Quantise to counts, or None for float32.
    draw_intruder : bool
        With a :class:`CylinderFlow`, draw the cylinder as the bronze intruder in both frames.
    return_truth : bool
        Also return a :class:`DiskTruth`.

    Returns
    -------
    (a, b) or (a, b, truth)
    """
    _check_flow(flow)
    nr, nc = _check_shape(shape)
    if not (np.isfinite(disk_diameter_px) and 2 <= disk_diameter_px <= min(nr, nc) / 2):
        raise ValueError(f"disk_diameter_px={disk_diameter_px!r} must be between 2 px and half the image.")
    style = style or DiskStyle(texture_seed=int(seed))
    cm, rm, rad, ang, rng = _disk_states(flow, nr, nc, seed=seed, disk_diameter_px=disk_diameter_px,
                                         size_ratio=size_ratio, packing_fraction=packing_fraction)
    n = cm.size
    fo = fringe_order
    if isinstance(fo, tuple):
        if len(fo) != 2:
            raise ValueError("fringe_order as a tuple must be (frame a, frame b).")
        fo_a, fo_b = fo
    else:
        fo_a = fo_b = fo
    ca, ra, cb, rb = flow.positions(cm, rm)
    turn = np.asarray(flow.rotation(cm, rm), float)
    intr = _intruders(flow, (0.0, 1.0)) if draw_intruder else [None, None]
    seeds = rng.integers(0, 2 ** 31, 2)
    ids = np.arange(n)
    a = render_pixels(ca, ra, rad, shape=(nr, nc), angle=ang - 0.5 * turn, fringe_order=fo_a, ids=ids,
                      intruder=intr[0], style=style, seed=int(seeds[0]), noise=noise, bit_depth=bit_depth)
    b = render_pixels(cb, rb, rad, shape=(nr, nc), angle=ang + 0.5 * turn, fringe_order=fo_b, ids=ids,
                      intruder=intr[1], style=style, seed=int(seeds[1]), noise=noise, bit_depth=bit_depth)
    if return_truth:
        return a, b, DiskTruth(cm, rm, rad, ang, ca, ra, cb, rb, turn, flow)
    return a, b


@dataclass
class PhotoelasticTruth(DiskTruth):
    """Ground truth of a :func:`photoelastic_pair`: the disks' rigid motion (as :class:`DiskTruth`) plus the
    contact loads of each frame (:class:`~synthetic_data.photoelastic.Contacts`, disk indices into the
    truth's arrays, angles in each frame's lab frame) and the calibration that made forces into fringes."""

    contacts_a: Contacts = None
    contacts_b: Contacts = None
    m_per_px: float = 4e-4


def _touching(cm, rm, rad, gap):
    """Disk pairs (i < j) whose surfaces are closer than ``gap`` (px), with the angle from i to j on i."""
    from scipy.spatial import cKDTree

    pairs = cKDTree(np.column_stack([cm, rm])).query_pairs(2.0 * rad.max() + gap, output_type="ndarray")
    i, j = pairs[:, 0], pairs[:, 1]
    dc, dr = cm[j] - cm[i], rm[j] - rm[i]
    keep = np.hypot(dc, dr) - rad[i] - rad[j] < gap
    return i[keep], j[keep], np.arctan2(-dr[keep], dc[keep])


def _balance(disk, angle, pair, f0, free, *, stiffness=20.0):
    """Forces close to ``f0`` (per contact) that nearly balance every disk where ``free`` is True.

    Minimises ``|A f|^2 + |f - f0|^2 / stiffness`` (A: the net force on each free disk, both components),
    then clips at zero: a disk with too few contacts to balance (a rattler) ends up lightly loaded, as in
    real packs.
    """
    from scipy import sparse
    from scipy.sparse.linalg import spsolve

    m = f0.size
    use = free[disk]
    rows = np.concatenate([2 * disk[use], 2 * disk[use] + 1])
    cols = np.concatenate([pair[use], pair[use]])
    vals = np.concatenate([-np.cos(angle[use]), np.sin(angle[use])])   # force on the disk per unit normal load
    a = sparse.csr_matrix((vals, (rows, cols)), shape=(2 * free.size, m))
    lhs = (a.T @ a + sparse.identity(m) / stiffness).tocsc()
    return np.maximum(spsolve(lhs, f0 / stiffness), 0.0)


def _force_network(cm, rm, rad, *, rng, gap, mean_force, cylinder, bounds):
    """A contact-force network on the touching disks at mid-pair: exponential forces, nearly balanced."""
    i, j, ang = _touching(cm, rm, rad, gap)
    disk, angle, pid = [i, j], [ang, ang + np.pi], [np.arange(i.size)] * 2
    if cylinder is not None:
        (cc, cr), cyl_r = cylinder
        d = np.hypot(cc - cm, cr - rm)
        g = np.flatnonzero(d - rad - cyl_r < gap)
        disk.append(g)
        angle.append(np.arctan2(-(cr - rm[g]), cc - cm[g]))
        pid.append(i.size + np.arange(g.size))
    disk, angle, pid = (np.concatenate(v) for v in (disk, angle, pid))
    f0 = rng.exponential(1.0, i.size + (pid.size - 2 * i.size))
    c0, r0, c1, r1 = bounds
    # disks cut by the edge of the rendered domain miss neighbours: they are not asked to balance
    free = (cm - rad > c0) & (cm + rad < c1) & (rm - rad > r0) & (rm + rad < r1)
    f = _balance(disk, angle, pid, f0, free)
    f *= mean_force / max(f.mean(), 1e-12)
    return Contacts(disk, angle, f[pid], np.zeros(pid.size), pid)


def photoelastic_pair(flow, shape=(1024, 1024), *, seed, disk_diameter_px=16.0, force_change=0.0, noise=0.01,
                      bit_depth=8, mean_fringe_order=0.5, size_ratio=1.4, packing_fraction=0.8, contact_gap=0.05,
                      style=None, sensor=None, m_per_px=4e-4, draw_intruder=True):
    """A photoelastic PIV pair: a dense pack under a contact-force network, moved by ``flow``, forces changing.

    The disks of a random bidisperse packing that are closer than ``contact_gap`` mean diameters touch; each
    contact carries an exponentially distributed normal force (as in real packs), adjusted to nearly balance
    every disk.  Frame b shows every disk moved rigidly by the flow (its contacts turning with it) and every
    contact force multiplied by ``1 + force_change * xi``, ``xi`` a standard normal per contact (clipped at
    zero force).  Both frames go through :func:`synthetic_data.photoelastic.render_disks` and the camera
    (:func:`synthetic_data.sensor.expose`).

    Parameters
    ----------
    flow : Flow
        Known displacement field (px per pair).
    shape : (int, int)
        Image (rows, columns) px.
    seed : int
        Seed of the packing, the forces, their change, the textures and the noise.
    disk_diameter_px : float
        Mean disk diameter (px), 4 to half the image; half the disks are ``size_ratio`` times the others.
    force_change : float
        rms relative change of each contact force from frame a to frame b (1): 0, 0.1, 0.3, ...
    noise : float or None
        Total rms sensor noise (fraction of full scale) over frame a, half of its variance photon noise
        (:meth:`Sensor.with_noise`); 0 for none; None keeps the ``sensor``'s own full well and read noise.
    bit_depth : {8, 10, 12, 16} or None
        Output counts (overrides the ``sensor``'s), None for float32.
    mean_fringe_order : float
        Load scale (1): the mean contact force is the diametral load that gives this fringe order at the
        centre of a disk of the mean diameter, ``8 F / (pi d f_sigma)``.
    size_ratio, packing_fraction : float
        As in :func:`disk_image_pair` (1).
    contact_gap : float
        Surfaces closer than this many mean diameters are in contact (1).
    style : PhotoelasticStyle, optional
        Polariscope, colour channels, fringe value; default dark field, the green channel of the PeGS photo.
    sensor : Sensor, optional
        Optics blur, supersampling, illumination, JPEG; default ``Sensor()``.
    m_per_px : float
        Calibration (m/px) linking pixel lengths to forces (N) and f_sigma (N/m).
    draw_intruder : bool
        With a :class:`CylinderFlow`, draw the cylinder (opaque) and load the disks touching it.

    Returns
    -------
    (frame_a, frame_b, truth) : the frames ((rows, columns), or (rows, columns, 3) for three channels) and a
    :class:`PhotoelasticTruth`.
    """
    _check_flow(flow)
    nr, nc = _check_shape(shape)
    if not (np.isfinite(disk_diameter_px) and 4 <= disk_diameter_px <= min(nr, nc) / 2):
        raise ValueError(f"disk_diameter_px={disk_diameter_px!r} must be between 4 px and half the image.")
    if not (np.isfinite(force_change) and 0 <= force_change <= 2):
        raise ValueError(f"force_change={force_change!r} must be an rms relative change in [0, 2].")
    if not (np.isfinite(mean_fringe_order) and mean_fringe_order >= 0):
        raise ValueError(f"mean_fringe_order={mean_fringe_order!r} must be >= 0.")
    if not (np.isfinite(contact_gap) and 0 <= contact_gap < 0.5):
        raise ValueError(f"contact_gap={contact_gap!r} must be in [0, 0.5) mean diameters.")
    style = style or PhotoelasticStyle(texture_seed=int(seed))
    sensor = (sensor or Sensor()).replace(bit_depth=bit_depth)
    # overlaps up to 0.5 px (at least 5 % of the small radius) are contacts here: the relaxation stops sooner
    r_small = disk_diameter_px / (1.0 + size_ratio)
    cm, rm, rad, ang, rng = _disk_states(flow, nr, nc, seed=seed, disk_diameter_px=disk_diameter_px,
                                         size_ratio=size_ratio, packing_fraction=packing_fraction,
                                         tol=max(0.05, 0.5 / r_small))
    cyl = None
    intr = [None, None]
    if isinstance(flow, CylinderFlow) and draw_intruder:
        cyl = (tuple(flow.center), flow.radius)
        intr = _intruders(flow, (0.0, 1.0))
    margin = flow.max_displacement((nr, nc)) + disk_diameter_px * 1.5
    mean_force = mean_fringe_order * np.pi * disk_diameter_px * m_per_px * style.fringe_value / 8.0
    net = _force_network(cm, rm, rad, rng=rng, gap=contact_gap * disk_diameter_px, mean_force=mean_force,
                         cylinder=cyl, bounds=(-margin, -margin, nc - 1 + margin, nr - 1 + margin))
    xi = rng.standard_normal(int(net.pair.max()) + 1 if len(net) else 0)
    turn = np.asarray(flow.rotation(cm, rm), float)
    con_a = net.replace(angle=net.angle - 0.5 * turn[net.disk])
    con_b = net.replace(angle=net.angle + 0.5 * turn[net.disk],
                        normal=net.normal * np.maximum(1.0 + force_change * xi[net.pair], 0.0))
    ca, ra, cb, rb = flow.positions(cm, rm)
    seeds = rng.integers(0, 2 ** 31, 2)
    kw = dict(shape=(nr, nc), m_per_px=m_per_px, ids=np.arange(cm.size), style=style,
              supersample=sensor.supersample)
    irr_a = render_disks(ca, ra, rad, contacts=con_a, angle=ang - 0.5 * turn, intruder=intr[0], **kw)
    irr_b = render_disks(cb, rb, rad, contacts=con_b, angle=ang + 0.5 * turn, intruder=intr[1], **kw)
    if noise is not None:
        sensor = sensor.with_noise(noise, mean_signal=float(irr_a.mean()) * sensor.exposure)
    a = expose(irr_a, sensor, seed=int(seeds[0]))
    b = expose(irr_b, sensor, seed=int(seeds[1]))
    truth = PhotoelasticTruth(cm, rm, rad, ang, ca, ra, cb, rb, turn, flow, contacts_a=con_a, contacts_b=con_b,
                              m_per_px=float(m_per_px))
    return a, b, truth


def sequence(flow, n_frames, shape=(512, 512), *, seed, kind="disks", disk_diameter_px=20.0, size_ratio=1.4,
             packing_fraction=0.8, density=0.05, diameter=3.0, style=None, noise=True, bit_depth=None):
    """``n_frames`` frames of a steady flow (Uniform, SimpleShear, SolidRotation), exactly advected.

    Frame k shows the states advanced by ``k`` frames with the flow's exact flow map; the truth of
    every consecutive pair (k, k+1) is ``flow.displacement`` (particles) or the disks' rigid motion.

    Parameters
    ----------
    flow : Flow
        A flow with an exact flow map.
    n_frames : int
        Number of frames (>= 2).
    shape : (int, int)
        Image (rows, columns) px.
    seed : int
        Seed of states, textures and noise.
    kind : {"disks", "particles"}
        Photoelastic disks or Gaussian particles.
    disk_diameter_px, size_ratio, packing_fraction :
        As in :func:`disk_image_pair` (px, 1, 1).
    density, diameter :
        As in :func:`particle_image_pair` (particles per px, px).
    style : DiskStyle, optional
    noise : bool
        Sensor noise on disk frames (particles: additive noise of 0.01 of full scale when True).
    bit_depth : {8, 12, 16} or None

    Returns
    -------
    frames : list of 2D arrays
    truth : callable ``truth(k)`` giving the truth object of pair (k, k+1)
    """
    _check_flow(flow)
    if not flow.steady:
        raise ValueError(f"{type(flow).__name__} is unsteady: sequences need Uniform, SimpleShear or "
                         "SolidRotation; use disk_image_pair/particle_image_pair for one pair.")
    if int(n_frames) != n_frames or n_frames < 2:
        raise ValueError(f"n_frames={n_frames!r} must be a whole number >= 2.")
    if kind not in ("disks", "particles"):
        raise ValueError(f"kind={kind!r}: use 'disks' or 'particles'.")
    nr, nc = _check_shape(shape)
    n_frames = int(n_frames)
    span = n_frames - 1
    reach = max(flow.max_displacement((nr, nc)) * span, 0.0)
    frames = []
    if kind == "particles":
        rng = np.random.default_rng(seed)
        margin = reach + 2 * diameter + 4
        n = rng.poisson(density * (nr + 2 * margin) * (nc + 2 * margin))
        c0 = rng.uniform(-margin, nc - 1 + margin, n)
        r0 = rng.uniform(-margin, nr - 1 + margin, n)
        pk = rng.uniform(0.5, 1.0, n)
        for k in range(n_frames):
            ck, rk = flow.advance(c0, r0, k)
            img = render_particles(ck, rk, shape=(nr, nc), diameter=diameter, peak=pk)
            frames.append(_exposed(img, noise=0.01 if noise else 0.0, bit_depth=bit_depth, seed=int(seed) + 7919 * k))

        def truth(k):
            return ParticleTruth(flow, *flow.advance(c0, r0, k + 0.5))

        return frames, truth

    style = style or DiskStyle(texture_seed=int(seed))
    rng = np.random.default_rng(seed)
    margin = reach + disk_diameter_px * 1.5
    x, y, rad = random_packing(nc + 2 * margin, nr + 2 * margin, mean_diameter=disk_diameter_px,
                               seed=int(rng.integers(2 ** 31)), size_ratio=size_ratio,
                               packing_fraction=packing_fraction)
    c0, r0 = x - margin, y - margin
    ang0 = rng.uniform(-np.pi, np.pi, c0.size)
    turn = np.asarray(flow.rotation(c0, r0), float)   # per frame; constant for the steady flows
    ids = np.arange(c0.size)
    for k in range(n_frames):
        ck, rk = flow.advance(c0, r0, k)
        frames.append(render_pixels(ck, rk, rad, shape=(nr, nc), angle=ang0 + k * turn, ids=ids, style=style,
                                    seed=int(seed) + 7919 * k, noise=noise, bit_depth=bit_depth))

    def truth(k):
        if not 0 <= k < span:
            raise ValueError(f"pair index k={k} must be in [0, {span - 1}].")
        cm, rm = flow.advance(c0, r0, k + 0.5)
        ca, ra = flow.advance(c0, r0, k)
        cb, rb = flow.advance(c0, r0, k + 1)
        return DiskTruth(cm, rm, rad, ang0 + (k + 0.5) * turn, ca, ra, cb, rb, turn, flow)

    return frames, truth


def moving_pack(n_frames, *, shape=(1024, 1024), disk_diameter_px=20.0, step_px=(0.5, 0.3), seed=7):
    """Frames of one dense photoelastic pack moving rigidly by ``step_px`` per frame, every contact force
    redrawn as ``(1 + 0.3 xi)`` of its mean in each frame, 2 % noise, 8 bit."""
    _, _, tr = photoelastic_pair(Uniform(0.0, 0.0), shape, seed=seed, disk_diameter_px=disk_diameter_px,
                                 noise=0.02, bit_depth=8)
    rng = np.random.default_rng(seed)
    style = PhotoelasticStyle(texture_seed=seed)
    out, sensor = [], None
    for k in range(n_frames):
        con = tr.contacts_a
        xi = rng.standard_normal(int(con.pair.max()) + 1)
        con = con.replace(normal=con.normal * np.maximum(1.0 + 0.3 * xi[con.pair], 0.0))
        irr = render_disks(tr.cols_a + k * step_px[0], tr.rows_a + k * step_px[1], tr.radius, shape=shape,
                           m_per_px=4e-4, contacts=con, angle=tr.angle_mid, ids=np.arange(tr.radius.size), style=style)
        sensor = sensor or Sensor().with_noise(0.02, mean_signal=float(irr.mean()))
        out.append(expose(irr, sensor, seed=seed * 1000 + k))
    return np.stack(out)
