"""The photoelastic image model: a disk's stress field from its contact forces, and what a polariscope shows.

Physics (docs/physics.md §8, "The photoelastic image model"):

- **Stress.** A 2D disk of radius R and thickness t loaded at boundary points by forces F_k (a normal,
  compressive-positive component and a tangential one) carries the superposition of the Flamant
  point-load fields, each purely radial from its load point P_k,
  ``sigma = -(2 / (pi t)) (F_k . r) r r^T / |r|^4`` with ``r = p - P_k``, plus the uniform tension
  ``(sum_k F_n,k) / (2 pi R t)`` that makes the rim traction-free.  The rim is exactly traction-free
  when the loads balance (net force and torque zero); otherwise the residual is the net load spread
  uniformly over the rim (what a disk that accelerates feels as its inertia).
- **Optics.** The isochromatic fringe order is ``N = t (sigma_1 - sigma_2) / f_sigma`` (stress-optic law,
  material fringe value f_sigma in N/m); a circular polariscope shows ``I0 sin^2(pi N)`` in dark field and
  ``I0 cos^2(pi N)`` in bright field.  In white light f_sigma grows with the wavelength
  (``f_sigma = lambda / C``), so each colour channel sees its own order ``N lambda_ref / lambda``.
  Thickness cancels in N: only the loads (N), f_sigma (N/m) and lengths enter.
- **Forces from a simulation.** :func:`contact_forces` finds contacts by overlap and returns the elastic
  normal force of each (linear ``k x`` or the DEM's Hertz form), with the contact angle on each disk.

Angles are positive counterclockwise as viewed (x right, z down; docs/design.md "Rotation sense"): the
contact at angle ``beta`` sits at ``centre + R (cos beta, -sin beta)`` in (x, z), and a positive tangential
force points along ``(-sin beta, -cos beta)`` (counterclockwise about the centre).

Rendering (:func:`render_disks`) evaluates the field at s x s sub-samples of every pixel inside each disk
(pixel integration), at a cost of (disk pixels) x s^2 x (contacts of that disk); edges keep the exact
area coverage of :mod:`synthetic_data.render`.  :mod:`synthetic_data.sensor` turns the irradiance into
camera counts.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
from numba import njit

from .render import PSM1_FRINGE_VALUE, _disk_blobs, _draw_intruder, _edge_and_rim, _intruder_px, _row_span, _row_texture

__all__ = ["Contacts", "ContactLaw", "Channel", "PhotoelasticStyle", "MONO", "PEGS_RGB", "disk_stress",
           "fringe_order_field", "polariscope", "contact_forces", "render_disks"]

log = logging.getLogger(__name__)

REFERENCE_WAVELENGTH = 546e-9  # m: the mercury green line, at which fringe values are usually quoted


# --------------------------------------------------------------------------- stress field
def _load_vectors(angle, normal, tangent):
    """Load points (unit circle) and force vectors on the disk, (x, z) components."""
    c, s = np.cos(angle), np.sin(angle)
    # outward normal (c, -s); counterclockwise tangent (-s, -c); force = -F_n n + F_t t
    return c, -s, -normal * c - tangent * s, normal * s - tangent * c


def disk_stress(x, z, radius, angle, normal, tangent=None, *, thickness):
    """Plane stress (Pa) at points of a disk loaded by boundary point forces.

    Parameters
    ----------
    x, z : arrays (any broadcastable shape)
        Points relative to the disk centre (m), x right, z down.
    radius : float
        Disk radius R (m).
    angle : array (m,)
        Contact angles (rad), counterclockwise as viewed from +x.
    normal : array (m,)
        Normal force of each contact (N), compressive positive.
    tangent : array (m,), optional
        Tangential force (N), counterclockwise positive; default 0.
    thickness : float
        Disk thickness t (m).

    Returns
    -------
    sxx, szz, sxz : arrays of the points' shape (Pa), tension positive.  Infinite at a load point.
    """
    angle = np.atleast_1d(np.asarray(angle, float))
    normal = np.broadcast_to(np.asarray(normal, float), angle.shape)
    tangent = np.zeros_like(angle) if tangent is None else np.broadcast_to(np.asarray(tangent, float), angle.shape)
    if not (np.isfinite(radius) and radius > 0 and np.isfinite(thickness) and thickness > 0):
        raise ValueError(f"radius={radius!r} and thickness={thickness!r} must be positive lengths (m).")
    x, z = np.broadcast_arrays(np.asarray(x, float), np.asarray(z, float))
    px, pz, fx, fz = _load_vectors(angle, normal, tangent)
    rx = x[..., None] - radius * px
    rz = z[..., None] - radius * pz
    r2 = rx * rx + rz * rz
    with np.errstate(divide="ignore", invalid="ignore"):
        w = (fx * rx + fz * rz) / (r2 * r2)
    k = -2.0 / (np.pi * thickness)
    p0 = normal.sum() / (2.0 * np.pi * radius * thickness)   # the uniform term: rim traction-free
    return (k * (w * rx * rx).sum(-1) + p0, k * (w * rz * rz).sum(-1) + p0, k * (w * rx * rz).sum(-1))


def fringe_order_field(sxx, szz, sxz, *, thickness, fringe_value=PSM1_FRINGE_VALUE):
    """Isochromatic fringe order ``N = t (sigma_1 - sigma_2) / f_sigma`` (1) of a plane stress (Pa)."""
    return thickness * np.sqrt((np.asarray(sxx) - szz) ** 2 + 4.0 * np.asarray(sxz) ** 2) / fringe_value


def polariscope(order, *, field="dark", i0=1.0):
    """Circular-polariscope intensity of a fringe order (1): ``I0 sin^2(pi N)`` (dark) or ``I0 cos^2`` (bright)."""
    if field not in ("dark", "bright"):
        raise ValueError(f"field={field!r}: use 'dark' or 'bright'.")
    s = np.sin(np.pi * np.asarray(order, float)) ** 2
    return i0 * (s if field == "dark" else 1.0 - s)


# --------------------------------------------------------------------------- contacts
@dataclass(frozen=True)
class Contacts:
    """Contact loads, one row per side of a contact: the disk it acts on, where, and how much.

    Attributes
    ----------
    disk : int array (m,)
        Index of the loaded disk.
    angle : float array (m,)
        Contact angle on that disk (rad), counterclockwise as viewed from +x.
    normal : float array (m,)
        Normal force (N), compressive positive.
    tangent : float array (m,)
        Tangential force (N), counterclockwise about the disk's centre positive.
    pair : int array (m,)
        Contact id: the two sides of one contact share it (a contact with the intruder or a boundary has one).
    """

    disk: np.ndarray
    angle: np.ndarray
    normal: np.ndarray
    tangent: np.ndarray
    pair: np.ndarray

    def __post_init__(self):
        m = np.shape(self.disk)
        for name in ("disk", "angle", "normal", "tangent", "pair"):
            v = np.asarray(getattr(self, name), np.int64 if name in ("disk", "pair") else np.float64)
            if v.shape != m or v.ndim != 1:
                raise ValueError(f"Contacts {name} has shape {v.shape}; every field needs one value per row {m}.")
            if name not in ("disk", "pair") and not np.isfinite(v).all():
                raise ValueError(f"Contacts {name} has NaN/inf values: drop or fix those contacts.")
            object.__setattr__(self, name, v)
        if (self.normal < 0).any():
            raise ValueError("Contacts normal forces must be >= 0 N (compressive positive): contacts do not pull.")

    @classmethod
    def from_pairs(cls, i, j, angle_i, normal, tangent=None):
        """Both sides of disk-disk contacts: the load on ``j`` sits at ``angle_i + pi`` (Newton's third law)."""
        i, j = np.asarray(i, np.int64), np.asarray(j, np.int64)
        angle_i, normal = np.asarray(angle_i, float), np.asarray(normal, float)
        tangent = np.zeros_like(normal) if tangent is None else np.asarray(tangent, float)
        ids = np.arange(i.size)
        return cls(np.concatenate([i, j]), np.concatenate([angle_i, angle_i + np.pi]),
                   np.concatenate([normal, normal]), np.concatenate([tangent, tangent]), np.concatenate([ids, ids]))

    def __len__(self):
        return int(self.disk.size)

    def replace(self, *, angle=None, normal=None, tangent=None):
        """A copy with some per-row fields replaced."""
        return Contacts(self.disk, self.angle if angle is None else angle, self.normal if normal is None else normal,
                        self.tangent if tangent is None else tangent, self.pair)

    def load_on(self, n_disks):
        """Sum of the normal forces on each of ``n_disks`` disks (N)."""
        return np.bincount(self.disk, weights=self.normal, minlength=n_disks)


@dataclass(frozen=True)
class ContactLaw:
    """The elastic part of a DEM's normal contact law (docs/physics.md §2), given by the caller's scene.

    Parameters
    ----------
    k : float
        Stiffness (N/m): ``F = k x`` for ``"linear"``; for ``"hertz"`` the prefactor of
        ``F = k x sqrt(2 r_i r_j / (r_i + r_j) x) / d_mean``.
    law : {"linear", "hertz"}
    d_mean : float, optional
        Mean grain diameter (m), needed by ``"hertz"``.
    """

    k: float
    law: str = "linear"
    d_mean: float | None = None

    def __post_init__(self):
        if not (np.isfinite(self.k) and self.k > 0):
            raise ValueError(f"ContactLaw k={self.k!r} must be a positive stiffness (N/m).")
        if self.law not in ("linear", "hertz"):
            raise ValueError(f"ContactLaw law={self.law!r}: use 'linear' or 'hertz'.")
        if self.law == "hertz" and not (self.d_mean is not None and np.isfinite(self.d_mean) and self.d_mean > 0):
            raise ValueError("ContactLaw law='hertz' needs d_mean, the mean grain diameter (m).")

    def force(self, overlap, r_i, r_j):
        """Elastic normal force (N) at ``overlap`` (m) between radii ``r_i``, ``r_j`` (m)."""
        f = self.k * overlap
        if self.law == "hertz":
            f = f * np.sqrt(2.0 * r_i * r_j / (r_i + r_j) * overlap) / self.d_mean
        return f


def contact_forces(x, z, radius, *, law, kind=None, intruder=None):
    """Contacts of disks found by overlap, with the elastic normal force of each (no history needed).

    Parameters
    ----------
    x, z : arrays (n,)
        Disk centres (m); NaN rows are skipped.
    radius : array (n,) or float
        Radii (m).
    law : ContactLaw
        The scene's stiffness and law (the caller reads them from its scene; this module knows no DEM).
    kind : int array (n,), optional
        0 grain, 1 wall particle: contacts between two wall particles are dropped.
    intruder : dict, optional
        ``{x, z, radius}`` (m): a disk (an ogive is represented by its nose circle) whose contacts load the
        grains; it takes ``2 radius`` as its diameter in the Hertz factor, as the DEM does.

    Returns
    -------
    Contacts
        Both sides of every disk pair (``pair`` ids 0..p-1), then the intruder's (ids p.., one side each).
    """
    from scipy.spatial import cKDTree

    if not isinstance(law, ContactLaw):
        raise ValueError("law must be a synthetic_data.photoelastic.ContactLaw(k, law, d_mean) from the scene.")
    x = np.asarray(x, float)
    n = x.size
    z = np.broadcast_to(np.asarray(z, float), (n,))
    r = np.broadcast_to(np.asarray(radius, float), (n,))
    if not (np.isfinite(r).all() and (r > 0).all()):
        raise ValueError("contact_forces radius must be positive and finite (m).")
    ok = np.flatnonzero(np.isfinite(x) & np.isfinite(z))
    pts = np.column_stack([x[ok], z[ok]])
    empty = np.zeros(0, np.int64)
    i = j = empty
    if ok.size > 1:
        pairs = cKDTree(pts).query_pairs(2.0 * float(r[ok].max()), output_type="ndarray")
        if pairs.size:
            i, j = ok[pairs[:, 0]], ok[pairs[:, 1]]
    dx, dz = x[j] - x[i], z[j] - z[i]
    dist = np.hypot(dx, dz)
    ov = r[i] + r[j] - dist
    keep = (ov > 0) & (dist > 0)
    if kind is not None:
        kind = np.broadcast_to(np.asarray(kind), (n,))
        keep &= ~((kind[i] == 1) & (kind[j] == 1))
    i, j, dx, dz, ov = i[keep], j[keep], dx[keep], dz[keep], ov[keep]
    out = Contacts.from_pairs(i, j, np.arctan2(-dz, dx), law.force(ov, r[i], r[j]))
    if intruder is None:
        return out
    try:
        ix, iz, ir = float(intruder["x"]), float(intruder["z"]), float(intruder["radius"])
    except KeyError as exc:
        raise ValueError(f"intruder needs key {exc.args[0]!r} (m).") from None
    dxi, dzi = ix - x[ok], iz - z[ok]
    di = np.hypot(dxi, dzi)
    ovi = r[ok] + ir - di
    hit = (ovi > 0) & (di > 0)
    g = ok[hit]
    fi = law.force(ovi[hit], r[g], ir)
    p0 = len(out) // 2
    return Contacts(np.concatenate([out.disk, g]), np.concatenate([out.angle, np.arctan2(-dzi[hit], dxi[hit])]),
                    np.concatenate([out.normal, fi]), np.concatenate([out.tangent, np.zeros(g.size)]),
                    np.concatenate([out.pair, p0 + np.arange(g.size)]))


# --------------------------------------------------------------------------- looks
@dataclass(frozen=True)
class Channel:
    """One colour channel: its wavelength and what reaches the camera through the polariscope.

    Parameters
    ----------
    wavelength : float
        Centre wavelength (m); the fringe order in this channel is ``N lambda_ref / wavelength``.
    level : float
        Light through a disk at the peak of a fringe (fraction of full scale).
    unpolarised : float
        Fraction of ``level`` that reaches the camera whatever the stress (stray and depolarised light,
        imperfect wave plates): what an unloaded disk shows in dark field (1).
    background : float
        Level of the gaps between disks (fraction of full scale).
    field : {"dark", "bright"}, optional
        This channel's polariscope field, when it differs from the style's (wave plates tuned to another
        colour leave some channels closer to the other field).
    """

    wavelength: float = REFERENCE_WAVELENGTH
    level: float = 0.48
    unpolarised: float = 0.35
    background: float = 0.13
    field: str | None = None

    def __post_init__(self):
        for name in ("level", "unpolarised", "background"):
            v = getattr(self, name)
            if not (np.isfinite(v) and 0 <= v <= 1):
                raise ValueError(f"Channel {name}={v!r} must be in [0, 1] (fraction of full scale).")
        if self.field not in (None, "dark", "bright"):
            raise ValueError(f"Channel field={self.field!r}: use 'dark', 'bright' or None (the style's).")
        if not (np.isfinite(self.wavelength) and 200e-9 < self.wavelength < 2e-6):
            raise ValueError(f"Channel wavelength={self.wavelength!r} must be in metres (e.g. 546e-9).")


# Levels read off the PeGS photograph (red, green, blue of 255: gaps 33, 34, 21; unloaded disks 90, 43, 30;
# green fringe peaks 68, 115-125, 62: red dims where green brightens): *chosen* to look like it.
MONO = (Channel(),)
PEGS_RGB = (Channel(630e-9, 0.36, 0.75, 0.13, "bright"), Channel(530e-9, 0.48, 0.35, 0.13),
            Channel(460e-9, 0.24, 0.50, 0.08))


@dataclass(frozen=True)
class PhotoelasticStyle:
    """How a circular polariscope shows the disks (levels are fractions of full scale).

    Parameters
    ----------
    field : {"dark", "bright"}
        Dark field ``sin^2(pi N)`` or bright field ``cos^2(pi N)``.
    fringe_value : float
        Material stress-fringe value f_sigma (N/m) at ``reference_wavelength``; PSM-1 about 7 kN/m (*chosen*).
    reference_wavelength : float
        Wavelength (m) at which ``fringe_value`` holds.
    channels : tuple of Channel
        One channel (grey output) or three (RGB output); :data:`MONO` is the green channel of the PeGS
        photograph, :data:`PEGS_RGB` its three channels.
    rim_depth, rim_width_px : float
        Fractional darkening at the disk edge (1) and its width (px).
    texture_contrast, n_blobs, blob_size, min_blob_px, texture_seed :
        Faint body-frame blemishes (dust, scratches) as in :class:`synthetic_data.render.DiskStyle`.
    intruder_level : float
        The opaque intruder's level (fraction of full scale) in every channel.
    contact_core_px : float
        Distance (px) inside which a point load's field is held at its value: it keeps the 1/r singularity
        finite at the sub-samples next to a contact (the camera integrates it anyway).
    """

    field: str = "dark"
    fringe_value: float = PSM1_FRINGE_VALUE
    reference_wavelength: float = REFERENCE_WAVELENGTH
    channels: tuple = MONO
    rim_depth: float = 0.35
    rim_width_px: float = 1.2
    texture_contrast: float = 0.08
    n_blobs: int = 6
    blob_size: float = 0.12
    min_blob_px: float = 0.8
    texture_seed: int = 0
    intruder_level: float = 0.02
    contact_core_px: float = 0.25

    def __post_init__(self):
        if self.field not in ("dark", "bright"):
            raise ValueError(f"PhotoelasticStyle field={self.field!r}: use 'dark' or 'bright'.")
        chans = tuple(self.channels)
        if len(chans) not in (1, 3) or not all(isinstance(c, Channel) for c in chans):
            raise ValueError("PhotoelasticStyle channels must be one Channel (grey) or three (RGB).")
        object.__setattr__(self, "channels", chans)
        for name in ("fringe_value", "reference_wavelength", "rim_width_px", "blob_size", "min_blob_px",
                     "contact_core_px"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"PhotoelasticStyle {name}={v!r} must be a positive finite number.")
        for name in ("rim_depth", "texture_contrast", "intruder_level"):
            v = getattr(self, name)
            if not (np.isfinite(v) and 0 <= v <= 1):
                raise ValueError(f"PhotoelasticStyle {name}={v!r} must be in [0, 1].")
        if int(self.n_blobs) != self.n_blobs or self.n_blobs < 0:
            raise ValueError(f"PhotoelasticStyle n_blobs={self.n_blobs!r} must be a whole number >= 0.")


# --------------------------------------------------------------------------- rendering
@njit(cache=True, fastmath=True, inline="always")
def _fringe_sample(acc, sx, sz, k0, k1, lpx, lpz, lqx, lqz, lq, core2, scale):
    """Add ``sin^2(pi N_c)`` of the point (sx, sz) (px from the centre) to ``acc[c]`` for every channel c.

    Returns min over the loads of ``r^2 / |q|`` (px), which says how dense the fringes are there.
    """
    sxx = 0.0
    szz = 0.0
    sxz = 0.0
    near = 1e300                  # no infinities under fastmath
    for k in range(k0, k1):
        rx = sx - lpx[k]
        rz = sz - lpz[k]
        q2 = max(rx * rx + rz * rz, core2)
        near = min(near, q2 * lq[k])
        w = (lqx[k] * rx + lqz[k] * rz) / (q2 * q2)
        sxx += w * rx * rx
        szz += w * rz * rz
        sxz += w * rx * rz
    dd = sxx - szz
    order = (2.0 / np.pi) * np.sqrt(dd * dd + 4.0 * sxz * sxz)
    for c in range(acc.size):
        sn = np.sin(np.pi * order * scale[c])
        acc[c] += sn * sn
    return near


@njit(cache=True, fastmath=True)
def _draw_photoelastic(img, cols, rows, radii, angles, ids, cstart, lpx, lpz, lqx, lqz, lq, scale, level, unpol,
                       bright, ss, dense, core2, tex_seed, n_blobs, blob_size, min_blob, rim_depth, rim_width,
                       tex_contrast):
    """Composite photoelastic disks (painter's order) into ``img`` (channel, row, column), in place.

    Disk i's loads are rows ``cstart[i]:cstart[i+1]`` of the load points ``(lpx, lpz)`` (px from its centre)
    and force vectors ``(lqx, lqz)`` in fringe units (px: force / (f_sigma m_per_px)), ``lq`` = 1 / |q|.
    A pixel whose centre has ``r^2 / |q| < dense`` for some load is integrated over ss x ss sub-samples.
    """
    nch, nr, nc = img.shape
    bx = np.empty(n_blobs)
    bz = np.empty(n_blobs)
    bs2 = np.empty(n_blobs)
    ba = np.empty(n_blobs)
    acc = np.empty(nch)
    off = np.empty(ss)
    for a in range(ss):
        off[a] = (a + 0.5) / ss - 0.5
    rmax = 0.0
    for i in range(radii.size):
        rmax = max(rmax, radii[i])
    rowtex = np.empty(min(int(2.0 * rmax + 4.0), nc + 2))
    for i in range(cols.size):
        cx = cols[i]
        cz = rows[i]
        r = radii[i]
        reach = r + 0.7072
        j0 = max(int(np.floor(cx - reach)), 0)
        j1 = min(int(np.ceil(cx + reach)), nc - 1)
        i0 = max(int(np.floor(cz - reach)), 0)
        i1 = min(int(np.ceil(cz + reach)), nr - 1)
        if j0 > j1 or i0 > i1:
            continue
        _disk_blobs(bx, bz, bs2, ba, cx, cz, r, angles[i], ids[i], tex_seed, blob_size, min_blob, tex_contrast)
        k0 = cstart[i]
        k1 = cstart[i + 1]
        reach2 = reach * reach
        inner = max(r - max(rim_width, 0.7072), 0.0)
        inner2 = inner * inner
        edge2 = max(r - 0.7072, 0.0) ** 2
        r2d = r * r
        for ii in range(i0, i1 + 1):
            dz = ii - cz
            ja, jb = _row_span(dz, cx, reach2, j0, j1)
            if jb < ja:
                continue
            _row_texture(rowtex, ii, ja, jb, bx, bz, bs2, ba)
            for jj in range(ja, jb + 1):
                dx = jj - cx
                d2 = dx * dx + dz * dz
                if d2 >= reach2:
                    continue
                cov, rimf = _edge_and_rim(d2, dx, dz, r, inner2, rim_width, rim_depth)
                if cov <= 0.0:
                    continue
                for c in range(nch):
                    acc[c] = 0.0
                if k1 > k0:
                    # the pixel centre first; where the fringes are dense (near a load: |grad N| ~ (2/pi) q / r^2),
                    # the pixel is integrated over its ss x ss sub-samples inside the disk instead
                    near = _fringe_sample(acc, dx, dz, k0, k1, lpx, lpz, lqx, lqz, lq, core2, scale)
                    if ss > 1 and near < dense:
                        for c in range(nch):
                            acc[c] = 0.0
                        cnt = 0
                        for a in range(ss):
                            sz = dz + off[a]
                            for b in range(ss):
                                sx = dx + off[b]
                                if d2 > edge2 and sx * sx + sz * sz > r2d:
                                    continue
                                _fringe_sample(acc, sx, sz, k0, k1, lpx, lpz, lqx, lqz, lq, core2, scale)
                                cnt += 1
                        if cnt > 0:
                            for c in range(nch):
                                acc[c] /= cnt
                tex = max(rowtex[jj - ja] * rimf, 0.0)
                for c in range(nch):
                    p = 1.0 - acc[c] if bright[c] else acc[c]
                    val = level[c] * tex * (unpol[c] + (1.0 - unpol[c]) * p)
                    if cov >= 1.0:
                        img[c, ii, jj] = val
                    else:
                        img[c, ii, jj] = img[c, ii, jj] * (1.0 - cov) + cov * val


def render_disks(cols, rows, radius_px, *, shape, m_per_px, contacts=None, angle=None, ids=None, intruder=None,
                 style=None, supersample=3, dense_fringes=0.15):
    """Irradiance of photoelastic disks (fraction of full scale) from their contact forces, in pixels.

    Parameters
    ----------
    cols, rows : arrays (n,)
        Disk centres (px).
    radius_px : array (n,) or float
        Disk radii (px).
    shape : (int, int)
        Frame (rows, columns) px.
    m_per_px : float
        Calibration (m/px): turns forces (N) into fringe orders with the style's f_sigma (N/m).
    contacts : Contacts, optional
        The loads; ``disk`` indexes ``cols``. None: every disk unloaded.
    angle : array (n,), optional
        Body rotation (rad, counterclockwise as viewed) of the blemish texture; default 0.
    ids : int array (n,), optional
        Particle ids seeding the textures (default ``arange(n)``); keep them fixed across frames.
    intruder : dict, optional
        ``{col, row, radius}`` px plus optional ``angle``, ``shape``, ``tail``, drawn opaque.
    style : PhotoelasticStyle, optional
    supersample : int
        s: the fringe term is averaged over s x s sub-samples per pixel (pixel integration) ...
    dense_fringes : float
        ... wherever the fringes are denser than this (fringes per px, estimated as ``(2/pi) |q| / r^2`` of the
        nearest load); elsewhere the pixel centre's value is used.  0 integrates every pixel.  The default
        0.15 stays within 0.2-0.4 % of full scale (rms) of integrating every pixel at s = 3, at 25-75 % of its
        cost (30 to 8 px disks; docs/physics.md §8).

    Returns
    -------
    float32 array (channels, rows, columns).
    """
    from .render import _vector

    style = style or PhotoelasticStyle()
    if not isinstance(style, PhotoelasticStyle):
        raise ValueError("style must be a synthetic_data.photoelastic.PhotoelasticStyle.")
    if int(supersample) != supersample or not 1 <= supersample <= 16:
        raise ValueError(f"supersample={supersample!r} must be a whole number in 1..16 (sub-samples per axis).")
    if not (np.isfinite(m_per_px) and m_per_px > 0):
        raise ValueError(f"m_per_px={m_per_px!r} must be a positive calibration (m per px).")
    try:
        nr, nc = (int(v) for v in shape)
    except (TypeError, ValueError):
        raise ValueError(f"shape={shape!r} must be (rows, columns) in px.") from None
    cols_arr = np.asarray(cols, dtype=np.float64)
    if cols_arr.ndim != 1:
        raise ValueError(f"disk positions must be 1D arrays (one value per disk), got shape {cols_arr.shape}.")
    n = cols_arr.size
    cols = _vector("cols", cols_arr, n)
    rows = _vector("rows", rows, n)
    rad = _vector("radius", radius_px, n, positive=True)
    ang = _vector("angle", angle, n, default=0.0)
    ids = np.arange(n, dtype=np.int64) if ids is None else np.ascontiguousarray(ids, dtype=np.int64)
    if ids.shape != (n,):
        raise ValueError(f"ids has shape {ids.shape}; give one particle id per disk, shape ({n},).")
    if contacts is None:
        contacts = Contacts(*(np.zeros(0),) * 5)
    if not isinstance(contacts, Contacts):
        raise ValueError("contacts must be a synthetic_data.photoelastic.Contacts (see contact_forces).")
    if len(contacts) and (contacts.disk.min() < 0 or contacts.disk.max() >= n):
        raise ValueError(f"contacts index disks outside 0..{n - 1}: pass the contacts of these disks.")
    order = np.argsort(contacts.disk, kind="stable")
    dsk = contacts.disk[order]
    cstart = np.searchsorted(dsk, np.arange(n + 1)).astype(np.int64)
    px, pz, fx, fz = _load_vectors(contacts.angle[order], contacts.normal[order], contacts.tangent[order])
    if not (np.isfinite(dense_fringes) and dense_fringes >= 0):
        raise ValueError(f"dense_fringes={dense_fringes!r} must be >= 0 (fringes per px).")
    q = 1.0 / (style.fringe_value * m_per_px)            # N -> fringe units (px)
    qn = q * np.hypot(fx, fz)
    lq = np.where(qn > 0, 1.0 / np.maximum(qn, 1e-290), 1e300)      # finite: the kernel uses fastmath
    # |grad N| ~ (2/pi) |q| / r^2 > dense_fringes  <=>  r^2 / |q| < 2 / (pi dense_fringes)
    dense = 1e301 if dense_fringes == 0 else 2.0 / (np.pi * dense_fringes)
    r_c = rad[dsk]
    chans = style.channels
    scale = np.array([style.reference_wavelength / c.wavelength for c in chans])
    img = np.empty((len(chans), nr, nc), np.float32)
    for k, c in enumerate(chans):
        img[k] = c.background
    _draw_photoelastic(img, cols, rows, rad, ang, ids, cstart, np.ascontiguousarray(r_c * px),
                       np.ascontiguousarray(r_c * pz), np.ascontiguousarray(q * fx), np.ascontiguousarray(q * fz),
                       np.ascontiguousarray(lq), scale, np.array([c.level for c in chans]),
                       np.array([c.unpolarised for c in chans]),
                       np.array([(c.field or style.field) == "bright" for c in chans]), int(supersample),
                       float(dense), float(style.contact_core_px) ** 2,
                       int(style.texture_seed), int(style.n_blobs), float(style.blob_size), float(style.min_blob_px),
                       float(style.rim_depth), float(style.rim_width_px), float(style.texture_contrast))
    if intruder is not None:
        it = _intruder_px(intruder)
        for k in range(len(chans)):
            _draw_intruder(img[k], it[0], it[1], it[2], it[3], it[4], it[5], float(style.intruder_level), 0.0)
    return img
