"""Photoelastic-like frames rendered exactly from particle states.

Every disk is drawn from its analytic geometry.  A pixel on a disk's edge gets the exact area
fraction of the pixel square on the inner side of the edge's tangent line at that pixel
(anti-aliasing by analytic coverage; it keeps the centroid of a rendered disk within 0.008 px
of its centre for radii of 3-15 px).  Everything inside the disk is a smooth function
evaluated at the pixel centre: a dark rim, a speckle texture fixed in the disk's body frame
(compact polynomial bumps ``(1 - q)^3`` placed by a hash of the particle id, so it translates
and rotates with the disk), and isochromatic fringes ``1 - c sin^2(pi N)`` with the fringe order
``N = N0 (1 + 3 rho^2)`` growing with the load (``N0`` from :func:`fringe_order`).  Nothing is
ever warped, so the displacement of every material point is known exactly.

Two layers: :func:`render_pixels` works in pixels (used by :mod:`synthetic_data.pairs`, whose
flows are defined in pixels); :func:`render_frame` takes lab states in metres and newtons and
goes through a :class:`~synthetic_data.camera.Camera`.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
from numba import njit

from .camera import Camera

__all__ = ["DiskStyle", "render_frame", "render_pixels", "fringe_order", "to_bit_depth",
           "BIT_DEPTHS", "INTRUDER_SHAPES"]

log = logging.getLogger(__name__)

BIT_DEPTHS = (8, 12, 16)
INTRUDER_SHAPES = {"disk": 0, "ogive": 1}
# PSM-1 material fringe value f_sigma ~ 40 lb/in ~ 7 kN/m per fringe (recalled from the Vishay data
# sheet, not checked here): a *chosen*, overridable default (DiskStyle.fringe_value).
PSM1_FRINGE_VALUE = 7.0e3


@dataclass(frozen=True)
class DiskStyle:
    """How disks, intruder, illumination and sensor look (all levels are fractions of full scale).

    Parameters
    ----------
    background : float
        Level of the gaps between disks (1).
    disk_level : float
        Level of an unloaded, untextured disk centre (1).
    rim_depth : float
        Fractional darkening at the disk edge (1); 0 gives a rim-free disk.
    rim_width_px : float
        Width of the dark rim (px).
    texture_contrast : float
        Amplitude of the body-frame speckles relative to ``disk_level`` (1); 0 gives a flat disk.
    n_blobs : int
        Speckles per disk, placed by a hash of (``texture_seed``, particle id).
    blob_size : float
        Mean speckle radius as a fraction of the disk radius (1).
    min_blob_px : float
        Smallest speckle radius (px), so speckles stay resolved on small disks.
    fringe_contrast : float
        Depth of the dark isochromatic fringes (1).
    fringe_value : float
        Material fringe value f_sigma (N/m); PSM-1 is about 7 kN/m.
    intruder_level, intruder_highlight : float
        Bronze body level (1) and the relative strength of its specular stripe (1).
    vignetting : float
        Fractional illumination drop at the frame corners (1), smooth (quadratic).
    tilt : float
        Fractional left-to-right illumination gradient across half the frame (1).
    full_well : float
        Electrons at full scale (e-): sets the shot noise.
    read_noise : float
        Read noise (e- rms).
    texture_seed : int
        Seed of the body-frame textures (fixed across frames; the noise ``seed`` is separate).
    """

    background: float = 0.04
    disk_level: float = 0.65
    rim_depth: float = 0.6
    rim_width_px: float = 1.6
    texture_contrast: float = 0.45
    n_blobs: int = 8
    blob_size: float = 0.22
    min_blob_px: float = 1.2
    fringe_contrast: float = 0.8
    fringe_value: float = PSM1_FRINGE_VALUE
    intruder_level: float = 0.26
    intruder_highlight: float = 0.9
    vignetting: float = 0.25
    tilt: float = 0.05
    full_well: float = 2.0e4
    read_noise: float = 12.0
    texture_seed: int = 0

    def __post_init__(self):
        for name in ("background", "disk_level", "rim_depth", "texture_contrast", "fringe_contrast",
                     "intruder_level", "intruder_highlight", "vignetting", "tilt", "read_noise"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0):
                raise ValueError(f"DiskStyle {name}={v!r} must be a finite number >= 0.")
        for name in ("rim_width_px", "blob_size", "min_blob_px", "fringe_value", "full_well"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"DiskStyle {name}={v!r} must be a positive finite number.")
        if int(self.n_blobs) != self.n_blobs or self.n_blobs < 0:
            raise ValueError(f"DiskStyle n_blobs={self.n_blobs!r} must be a whole number >= 0.")
        if self.rim_depth > 1 or self.fringe_contrast > 1 or self.vignetting >= 1:
            raise ValueError("DiskStyle rim_depth and fringe_contrast must be <= 1 and vignetting < 1.")


# --------------------------------------------------------------------------- kernels
@njit(cache=True, inline="always")
def _mix64(z):
    # splitmix64 finaliser: a counter-based hash, so textures depend on (seed, id, k) only.
    z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return z ^ (z >> np.uint64(31))


@njit(cache=True, inline="always")
def _u01(seed, pid, k):
    h = _mix64(np.uint64(seed) * np.uint64(0x9E3779B97F4A7C15) + _mix64(np.uint64(pid) + np.uint64(0x632BE59BD9B4E019))
               + np.uint64(k) * np.uint64(0xD1B54A32D192ED03))
    return (h >> np.uint64(11)) * (1.0 / 9007199254740992.0)


@njit(cache=True, inline="always")
def _edge_coverage(u, nx, nz):
    """Exact fraction of a unit pixel on the inner side of a straight edge.

    ``u`` (px) is the signed distance from the pixel centre to the edge, positive when the centre
    is inside; ``(nx, nz)`` the edge normal.  Using the true edge orientation (rather than a ramp
    in distance alone) keeps centroids of rendered disks exact to ~1e-3 px.
    """
    a = abs(nx)
    b = abs(nz)
    if b > a:
        a, b = b, a
    h = 0.5 * (a + b)
    if u >= h:
        return 1.0
    if u <= -h:
        return 0.0
    flip = u < 0.0
    v = -u if flip else u
    g = 0.5 * (a - b)
    if v <= g:
        cov = 0.5 + v / a
    else:
        w = h - v
        cov = 1.0 - w * w / (2.0 * a * b)
    return 1.0 - cov if flip else cov


@njit(cache=True, inline="always")
def _row_span(dz, cx, reach2, j0, j1):
    """Columns (ja, jb) of the pixel row ``dz`` px from a disk centre at column ``cx`` within its reach
    (squared, px^2), clipped to [j0, j1]; jb < ja when the row misses it."""
    h2 = reach2 - dz * dz
    if h2 <= 0.0:
        return 1, 0
    h = np.sqrt(h2)
    return max(j0, int(np.ceil(cx - h))), min(j1, int(np.floor(cx + h)))


@njit(cache=True, inline="always")
def _edge_and_rim(d2, dx, dz, r, inner2, rim_width, rim_depth):
    """(coverage, rim factor) of the pixel at (dx, dz) px from a disk's centre, d2 = dx^2 + dz^2:
    only the outer ring (d2 > inner2) needs the distance itself; coverage <= 0 is off the disk."""
    rimf = 1.0
    cov = 1.0
    if d2 > inner2:
        d = np.sqrt(d2)
        if d > r - 0.7072:
            inv = 1.0 / max(d, 1e-12)
            cov = _edge_coverage(r - d, dx * inv, dz * inv)
            if cov <= 0.0:
                return cov, rimf
        t = max((r - d) / rim_width, 0.0)
        if t < 1.0:
            rimf = 1.0 - rim_depth * (1.0 - t) * (1.0 - t)
    return cov, rimf


@njit(cache=True, inline="always")
def _disk_blobs(bx, bz, bs2, ba, cx, cz, r, angle, pid, tex_seed, blob_size, min_blob, tex_contrast):
    """One disk's speckles: body-frame positions by hash, turned into the lab frame (px) once per disk."""
    c = np.cos(angle)
    s = np.sin(angle)
    for k in range(bx.size):
        rho = 0.8 * r * np.sqrt(_u01(tex_seed, pid, 4 * k))
        phi = 2.0 * np.pi * _u01(tex_seed, pid, 4 * k + 1)
        sz = max(r * blob_size * (0.6 + 0.8 * _u01(tex_seed, pid, 4 * k + 2)), min_blob)
        px = rho * np.cos(phi)
        pz = rho * np.sin(phi)
        # counterclockwise as viewed with z (rows) down: (1, 0) -> (cos a, -sin a)
        bx[k] = cx + px * c + pz * s
        bz[k] = cz - px * s + pz * c
        bs2[k] = sz * sz
        ba[k] = tex_contrast * (2.0 * _u01(tex_seed, pid, 4 * k + 3) - 1.0)


@njit(cache=True, inline="always")
def _row_texture(rowtex, ii, ja, jb, bx, bz, bs2, ba):
    """Speckle texture of row ``ii``, columns ja..jb, accumulated blob by blob over each blob's own chord."""
    for jj in range(ja, jb + 1):
        rowtex[jj - ja] = 1.0
    for k in range(bx.size):
        ez = ii - bz[k]
        hb2 = bs2[k] - ez * ez
        if hb2 <= 0.0:
            continue
        hb = np.sqrt(hb2)
        ka = max(ja, int(np.ceil(bx[k] - hb)))
        kb = min(jb, int(np.floor(bx[k] + hb)))
        inv = 1.0 / bs2[k]
        for jj in range(ka, kb + 1):
            ex = jj - bx[k]
            w = 1.0 - (ex * ex + ez * ez) * inv
            if w > 0.0:
                rowtex[jj - ja] += ba[k] * w * w * w


@njit(cache=True, fastmath=True)
def _draw_disks(img, cols, rows, radii, angles, orders, ids, tex_seed, n_blobs, blob_size, min_blob,
                level, rim_depth, rim_width, tex_contrast, fringe_contrast):
    """Composite disks (painter's order) into ``img`` (float32, modified in place)."""
    nr, nc = img.shape
    bx = np.empty(n_blobs)
    bz = np.empty(n_blobs)
    bs2 = np.empty(n_blobs)
    ba = np.empty(n_blobs)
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
        n0 = orders[i]
        reach2 = reach * reach
        inner = max(r - max(rim_width, 0.7072), 0.0)
        inner2 = inner * inner
        inv_r2 = 1.0 / (r * r)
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
                tex = rowtex[jj - ja] * rimf
                if n0 > 0.0:
                    # sin^2(pi N) by Bhaskara's rational form (error < 0.2 %): no libm call per pixel
                    f = n0 * (1.0 + 3.0 * d2 * inv_r2)
                    f -= np.floor(f)
                    p = f * (1.0 - f)
                    sn = 16.0 * p / (5.0 - 4.0 * p)
                    tex *= 1.0 - fringe_contrast * sn * sn
                val = level * max(tex, 0.0)     # overlapping dark speckles never go below black
                if cov >= 1.0:
                    img[ii, jj] = val
                else:
                    img[ii, jj] = img[ii, jj] * (1.0 - cov) + cov * val


@njit(cache=True)
def _draw_intruder(img, cx, cz, r, angle, shape, tail, level, highlight):
    """Composite the bronze intruder: a disk, or an ogive (disk nose + rectangular tail above it)."""
    nr, nc = img.shape
    reach = r + (tail if shape == 1 else 0.0) + 1.0
    j0 = max(int(np.floor(cx - reach)), 0)
    j1 = min(int(np.ceil(cx + reach)), nc - 1)
    i0 = max(int(np.floor(cz - reach)), 0)
    i1 = min(int(np.ceil(cz + reach)), nr - 1)
    c = np.cos(angle)
    s = np.sin(angle)
    for ii in range(i0, i1 + 1):
        dz = ii - cz
        for jj in range(j0, j1 + 1):
            dx = jj - cx
            # body frame (inverse of the counterclockwise-as-viewed rotation)
            ux = c * dx - s * dz
            uz = s * dx + c * dz
            d = np.sqrt(dx * dx + dz * dz)
            sdf = d - r
            inv = 1.0 / max(d, 1e-12)
            nx = dx * inv
            nz = dz * inv
            if shape == 1:
                qx = abs(ux) - r
                qz = abs(uz + 0.5 * tail) - 0.5 * tail
                ox = max(qx, 0.0)
                oz = max(qz, 0.0)
                box = np.sqrt(ox * ox + oz * oz) + min(max(qx, qz), 0.0)
                if box < sdf:
                    sdf = box
                    # outward normal of the nearest box side, body frame -> lab frame
                    if qx > qz:
                        bnx, bnz = (1.0 if ux > 0 else -1.0), 0.0
                    else:
                        bnx, bnz = 0.0, (1.0 if uz + 0.5 * tail > 0 else -1.0)
                    nx = bnx * c + bnz * s
                    nz = -bnx * s + bnz * c
            if sdf >= 0.7072:
                continue
            cov = 1.0 if sdf <= -0.7072 else _edge_coverage(-sdf, nx, nz)
            if cov <= 0.0:
                continue
            # a vertical specular stripe fixed in the body frame: metallic, and shows rotation
            h = (ux + 0.35 * r) / (0.3 * r)
            stripe = 0.0
            if abs(h) < 1.0:
                w = 1.0 - h * h
                stripe = w * w
            val = level * (1.0 + highlight * stripe)
            img[ii, jj] = img[ii, jj] * (1.0 - cov) + cov * val


@njit(cache=True)
def _expose(img, vignetting, tilt, noise_seed, full_well, read_noise, scale, out):
    """Illuminate, add sensor noise and quantise, in one pass over the frame.

    Illumination: ``1 - vignetting/2 (xr^2 + yr^2) + tilt xr`` (xr, yr in [-1, 1] across the frame).
    Noise (``noise_seed >= 0``): signal in electrons plus ``sqrt(e + read_noise^2)`` times a unit normal
    deviate approximated by the sum of four 16-bit uniforms of a per-pixel counter hash (Irwin-Hall,
    bounded at 3.46 sigma): seeded, reproducible, and several times cheaper than a Gaussian generator.
    ``scale > 0`` rounds to counts in [0, scale]; ``scale <= 0`` writes the float fraction of full scale.
    """
    nr, nc = img.shape
    hc = 0.5 * (nc - 1) if nc > 1 else 1.0
    hr = 0.5 * (nr - 1) if nr > 1 else 1.0
    key = _mix64(np.uint64(noise_seed) + np.uint64(0x5851F42D4C957F2D)) if noise_seed >= 0 else np.uint64(0)
    rn2 = read_noise * read_noise
    m16 = np.uint64(0xFFFF)
    for ii in range(nr):
        yr = (ii - hr) / hr
        vy = 0.5 * vignetting * yr * yr
        for jj in range(nc):
            xr = (jj - hc) / hc
            e = img[ii, jj] * (1.0 - vy - 0.5 * vignetting * xr * xr + tilt * xr) * full_well
            if noise_seed >= 0:
                h = _mix64(key + np.uint64(ii * nc + jj))
                u = ((h & m16) + ((h >> np.uint64(16)) & m16) + ((h >> np.uint64(32)) & m16)
                     + (h >> np.uint64(48))) * (1.0 / 65536.0)
                # four uniforms on [0, 1): mean 2, variance 1/3
                e += np.sqrt(max(e, 0.0) + rn2) * (u - 2.0 + 2.0 / 65536.0) * 1.7320508075688772
            if scale > 0.0:
                v = np.floor(e / full_well * scale + 0.5)
                out[ii, jj] = min(max(v, 0.0), scale)
            else:
                out[ii, jj] = e / full_well


# --------------------------------------------------------------------------- wrappers
def _vector(name, a, n, *, default=None, positive=False, nonneg=False):
    if a is None:
        return np.full(n, default, dtype=np.float64)
    if np.ndim(a) == 0:
        arr = np.full(n, float(a))
    else:
        arr = np.ascontiguousarray(a, dtype=np.float64)   # one compiled kernel signature, C layout
    if arr.shape != (n,):
        raise ValueError(f"{name} has shape {arr.shape}; give one value per disk, shape ({n},).")
    bad = ~np.isfinite(arr)
    if bad.any():
        raise ValueError(f"{name} is not finite at disk index {int(np.flatnonzero(bad)[0])}: "
                         "drop or fix that disk (NaN/inf are not allowed).")
    if positive and (arr <= 0).any():
        raise ValueError(f"{name} must be > 0; disk index {int(np.flatnonzero(arr <= 0)[0])} has "
                         f"{arr[arr <= 0][0]!r}.")
    if nonneg and (arr < 0).any():
        raise ValueError(f"{name} must be >= 0; disk index {int(np.flatnonzero(arr < 0)[0])} has "
                         f"{arr[arr < 0][0]!r}.")
    return arr


def _check_bit_depth(bit_depth):
    if bit_depth is not None and bit_depth not in BIT_DEPTHS:
        raise ValueError(f"bit_depth={bit_depth!r}: use 8, 12 (stored in uint16) or 16, or None for float32.")


def to_bit_depth(signal, *, bit_depth=16, seed=0, noise=True, style=None, illumination=False):
    """Expose a float signal (fraction of full scale) on the sensor: illumination, noise, quantisation.

    Parameters
    ----------
    signal : 2D float array
        Irradiance as a fraction of full scale (1); not modified.
    bit_depth : {8, 12, 16} or None
        Output counts: uint8, uint16 holding 0..4095, uint16; None returns float32 (fraction of full scale).
    seed : int
        Seed of the sensor noise (>= 0).
    noise : bool
        Add shot noise (Gaussian approximation of Poisson) and read noise, from ``style``.
    style : DiskStyle, optional
        Supplies ``full_well`` (e-), ``read_noise`` (e-), ``vignetting`` and ``tilt`` (1).
    illumination : bool
        Multiply by the smooth illumination field of ``style`` first.
    """
    _check_bit_depth(bit_depth)
    style = style or DiskStyle()
    if int(seed) != seed or seed < 0:
        raise ValueError(f"seed={seed!r} must be a whole number >= 0.")
    signal = np.asarray(signal, dtype=np.float32)
    if signal.ndim != 2:
        raise ValueError(f"signal must be a 2D image, got shape {signal.shape}.")
    if bit_depth is None:
        out, scale = np.empty(signal.shape, np.float32), 0.0
    else:
        out = np.empty(signal.shape, dtype=np.uint8 if bit_depth == 8 else np.uint16)
        scale = float(2 ** bit_depth - 1)
    vig, tilt = (float(style.vignetting), float(style.tilt)) if illumination else (0.0, 0.0)
    _expose(signal, vig, tilt, int(seed) if noise else -1, float(style.full_well), float(style.read_noise),
            scale, out)
    return out


def _intruder_px(intruder, where="intruder"):
    """Validate an intruder dict in pixels: {col, row, radius, angle, shape, tail}."""
    try:
        col = float(intruder["col"])
        row = float(intruder["row"])
        rad = float(intruder["radius"])
    except KeyError as exc:
        raise ValueError(f"{where} needs key {exc.args[0]!r} (position and radius).") from None
    ang = float(intruder.get("angle", 0.0) or 0.0)
    shape = intruder.get("shape", "disk")
    if shape not in INTRUDER_SHAPES:
        raise ValueError(f"{where} shape={shape!r}: use 'disk' or 'ogive'.")
    tail = intruder.get("tail")
    tail = 2.0 * rad if tail is None else float(tail)
    if not all(np.isfinite(v) for v in (col, row, rad, ang, tail)):
        raise ValueError(f"{where} has a non-finite position, radius, angle or tail; fix its state.")
    if rad <= 0 or tail < 0:
        raise ValueError(f"{where} radius must be > 0 and tail >= 0 (got {rad!r}, {tail!r}).")
    return col, row, rad, ang, INTRUDER_SHAPES[shape], tail


def render_pixels(cols, rows, radius_px, *, shape, angle=None, fringe_order=None, ids=None, intruder=None,
                  end_state=None, blur_samples=5, style=None, seed=0, noise=True, bit_depth=None,
                  illumination=True):
    """Render disks given in pixels (the layer under :func:`render_frame`).

    Parameters
    ----------
    cols, rows : arrays (n,)
        Disk centres (px): column and row of the centre (pixel centres are at integers).
    radius_px : array (n,) or float
        Disk radii (px), > 0.
    shape : (int, int)
        Frame (rows, columns) in px.
    angle : array (n,), optional
        Body rotation (rad), counterclockwise as viewed; default 0.
    fringe_order : array (n,), optional
        Isochromatic fringe order at each disk centre (1); it grows 4x to the rim. Default 0.
    ids : int array (n,), optional
        Particle ids that seed each disk's texture (default ``arange(n)``): keep them fixed across frames.
    intruder : dict, optional
        ``{col, row, radius}`` (px) plus optional ``angle`` (rad), ``shape`` ('disk'/'ogive'), ``tail`` (px).
    end_state : dict, optional
        Motion blur: the state at the end of the exposure, keys ``cols``, ``rows`` and optional ``angle``,
        ``intruder``; the frame is the mean of ``blur_samples`` renders at states linearly interpolated
        between (given state) and ``end_state`` at the sub-exposure midpoints (with one sample: the
        state half-way through the exposure).
    blur_samples : int
        Sub-exposures of the motion blur (>= 1).
    style : DiskStyle, optional
    seed : int
        Sensor noise seed.
    noise : bool
        Add sensor noise.
    bit_depth : {8, 12, 16} or None
        Output counts, or None for float32 (fraction of full scale).
    illumination : bool
        Apply the smooth non-uniform illumination of ``style``.

    Returns
    -------
    2D array of ``shape``: uint8/uint16 counts or float32.
    """
    style = style or DiskStyle()
    if not isinstance(style, DiskStyle):
        raise ValueError("style must be a synthetic_data.render.DiskStyle.")
    _check_bit_depth(bit_depth)
    try:
        nr, nc = (int(v) for v in shape)
    except (TypeError, ValueError):
        raise ValueError(f"shape={shape!r} must be (rows, columns) in px.") from None
    if nr < 1 or nc < 1:
        raise ValueError(f"shape={shape!r} must be positive (rows, columns).")
    cols_arr = np.asarray(cols, dtype=np.float64)
    if cols_arr.ndim != 1:
        raise ValueError(f"disk positions must be 1D arrays (one value per disk), got shape {cols_arr.shape}.")
    n = cols_arr.size
    cols = _vector("cols", cols_arr, n)
    rows = _vector("rows", rows, n)
    rad = _vector("radius", radius_px, n, positive=True)
    ang = _vector("angle", angle, n, default=0.0)
    order = _vector("fringe_order", fringe_order, n, default=0.0, nonneg=True)
    if ids is None:
        ids = np.arange(n, dtype=np.int64)
    else:
        ids = np.ascontiguousarray(ids, dtype=np.int64)
        if ids.shape != (n,):
            raise ValueError(f"ids has shape {ids.shape}; give one particle id per disk, shape ({n},).")
    intr = _intruder_px(intruder) if intruder is not None else None
    if int(blur_samples) != blur_samples or blur_samples < 1:
        raise ValueError(f"blur_samples={blur_samples!r} must be a whole number >= 1.")

    states = [(cols, rows, ang, intr)]
    if end_state is not None:
        if not isinstance(end_state, dict) or end_state.get("cols") is None or end_state.get("rows") is None:
            raise ValueError("end_state must be a dict with the end-of-exposure 'cols' and 'rows' (px).")
        cols1 = _vector("end_state cols", end_state["cols"], n)
        rows1 = _vector("end_state rows", end_state["rows"], n)
        ang1 = _vector("end_state angle", end_state["angle"], n) if end_state.get("angle") is not None else ang
        intr1 = end_state.get("intruder")
        intr1 = _intruder_px(intr1, "end_state intruder") if intr1 is not None else intr
        if (intr is None) != (intr1 is None):
            raise ValueError("give the intruder in both the state and end_state, or in neither.")
        states = []
        for k in range(int(blur_samples)):
            f = (k + 0.5) / blur_samples
            it = None
            if intr is not None:
                it = tuple(a + f * (b - a) for a, b in zip(intr[:4], intr1[:4])) + (intr[4], intr[5])
            states.append((cols + f * (cols1 - cols), rows + f * (rows1 - rows), ang + f * (ang1 - ang), it))

    acc = np.zeros((nr, nc), np.float32) if len(states) > 1 else None
    for c_, r_, a_, it in states:
        img = np.full((nr, nc), style.background, dtype=np.float32)
        _draw_disks(img, c_, r_, rad, a_, order, ids, int(style.texture_seed), int(style.n_blobs),
                    float(style.blob_size), float(style.min_blob_px), float(style.disk_level),
                    float(style.rim_depth), float(style.rim_width_px), float(style.texture_contrast),
                    float(style.fringe_contrast))
        if it is not None:
            _draw_intruder(img, it[0], it[1], it[2], it[3], it[4], it[5], float(style.intruder_level),
                           float(style.intruder_highlight))
        if acc is None:
            acc = img
        else:
            acc += img
    if len(states) > 1:
        acc /= np.float32(len(states))
    return to_bit_depth(acc, bit_depth=bit_depth, seed=seed, noise=noise, style=style, illumination=illumination)


def fringe_order(load, radius, *, fringe_value=PSM1_FRINGE_VALUE):
    """Isochromatic fringe order at a disk's centre under a diametral load.

    ``N = 8 F / (pi d f_sigma)``: the centre of a disk of diameter d compressed by F has
    ``sigma_1 - sigma_2 = 8 F / (pi d t)``, and ``N = (sigma_1 - sigma_2) t / f_sigma``, so the
    thickness t cancels.

    Parameters
    ----------
    load : array
        Load on the disk (N), >= 0.
    radius : array
        Disk radius (m).
    fringe_value : float
        Material fringe value f_sigma (N/m).
    """
    return 8.0 * np.asarray(load, float) / (np.pi * 2.0 * np.asarray(radius, float) * fringe_value)


def render_frame(x, z, radius, *, camera, angle=None, load=None, intruder=None, seed=0, bit_depth=16,
                 ids=None, end_state=None, blur_samples=5, style=None, noise=True, illumination=True):
    """Render one photoelastic-like frame of disks (and an intruder) from lab states.

    Parameters
    ----------
    x, z : arrays (n,)
        Disk centres (m), x rightward, z downward (image rows grow with z).
    radius : array (n,) or float
        Disk radii (m), > 0.
    camera : Camera
        Calibration and frame size.
    angle : array (n,), optional
        Rotation angles (rad), counterclockwise as viewed (the trajectory's convention). Default 0.
    load : array (n,), optional
        Load on each disk (N), >= 0: sets the fringe order (see :func:`fringe_order`). Default 0.
    intruder : dict, optional
        ``{x, z, radius}`` (m) plus optional ``angle`` (rad), ``shape`` ('disk' or 'ogive') and ``tail``
        (m, the ogive's rectangular tail length above the nose centre; default 2 radius).
    seed : int
        Sensor-noise seed: identical seeds give identical frames.
    bit_depth : {8, 12, 16} or None
        uint8, uint16 with 0..4095, uint16; None gives float32 (fraction of full scale).
    ids : int array (n,), optional
        Particle ids seeding the body-frame textures (default: the array index).
    end_state : dict, optional
        Motion blur over the exposure: the state at its end, keys ``x``, ``z`` (m) and optional
        ``angle`` (rad), ``intruder`` (dict as above).
    blur_samples : int
        Sub-exposures averaged for the motion blur.
    style : DiskStyle, optional
    noise : bool
        Add shot and read noise.
    illumination : bool
        Apply the smooth non-uniform illumination.

    Returns
    -------
    2D array (camera.height_px, camera.width_px).
    """
    if not isinstance(camera, Camera):
        raise ValueError("camera must be a synthetic_data.camera.Camera (it converts metres to pixels).")
    style = style or DiskStyle()
    x_arr = np.asarray(x, dtype=np.float64)
    if x_arr.ndim != 1:
        raise ValueError(f"x must be a 1D array of disk centres (m), got shape {x_arr.shape}.")
    n = x_arr.size
    x = _vector("x", x_arr, n)
    z = _vector("z", z, n)
    rad = _vector("radius", radius, n, positive=True)
    ld = _vector("load", load, n, default=0.0, nonneg=True)
    cols, rows = camera.px_from_m(x, z)
    intr = _intruder_to_px(intruder, camera) if intruder is not None else None
    end_px = None
    if end_state is not None:
        if "x" not in end_state or "z" not in end_state:
            raise ValueError("end_state needs the end-of-exposure positions 'x' and 'z' (m).")
        c1, r1 = camera.px_from_m(_vector("end_state x", end_state["x"], n), _vector("end_state z", end_state["z"], n))
        end_px = {"cols": c1, "rows": r1}
        if end_state.get("angle") is not None:
            end_px["angle"] = end_state["angle"]
        if end_state.get("intruder") is not None:
            end_px["intruder"] = _intruder_to_px(end_state["intruder"], camera, "end_state intruder")
    return render_pixels(cols, rows, rad / camera.m_per_px, shape=camera.shape, angle=angle,
                         fringe_order=fringe_order(ld, rad, fringe_value=style.fringe_value), ids=ids,
                         intruder=intr, end_state=end_px, blur_samples=blur_samples, style=style, seed=seed,
                         noise=noise, bit_depth=bit_depth, illumination=illumination)


def _intruder_to_px(intruder, camera, where="intruder"):
    if not isinstance(intruder, dict):
        raise ValueError(f"{where} must be a dict {{x, z, radius, angle, shape}} in metres.")
    for key in ("x", "z", "radius"):
        if key not in intruder:
            raise ValueError(f"{where} needs key {key!r} (m).")
    col, row = camera.px_from_m(intruder["x"], intruder["z"])
    out = {"col": float(col), "row": float(row), "radius": float(intruder["radius"]) / camera.m_per_px,
           "angle": float(intruder.get("angle", 0.0) or 0.0), "shape": intruder.get("shape", "disk")}
    if intruder.get("tail") is not None:
        out["tail"] = float(intruder["tail"]) / camera.m_per_px
    return out

