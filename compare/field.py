"""The FlowField contract: one grid, one dataset layout, one validator.

Every producer (``piv``, ``dem``) builds its output with :func:`make_flowfield` and every
consumer opens files with :func:`compare.netcdf.open_flowfield`; nothing else in granflow knows
how a field is laid out on disk.  See docs/design.md, "The FlowField contract".

Conventions: SI units; ``x`` rightward, ``z`` **downward positive** with ``z = 0`` at the
initial free surface; dims ``(time, z, x)``; ``flag`` 0 ok, 1 replaced, 2 masked,
3 outside (:class:`Flag`); masked and outside velocities are NaN.
"""

from __future__ import annotations

import enum
import json
from dataclasses import asdict, dataclass

import numpy as np
import xarray as xr

from compare.provenance import granflow_version

__all__ = [
    "Flag", "FLAG_MEANINGS", "FlowFieldError", "Grid", "make_flowfield", "validate", "check_same_grid",
    "check_grid_size", "MAX_GRID_BYTES", "ERROR_VARS", "GRAIN_VARS", "GRAIN_ATTRIBUTE_UNITS",
]


class Flag(enum.IntEnum):
    """Status of one vector (the ``flag`` variable); velocities are NaN where MASKED or OUTSIDE."""

    OK = 0
    REPLACED = 1
    MASKED = 2
    OUTSIDE = 3


# CF flag_meanings: the members' names in value order ("ok replaced masked outside")
FLAG_MEANINGS = " ".join(f.name.lower() for f in Flag)
SOURCES = ("piv", "dem", "tracking")  # tracking: coarse-grained tracked grains (piv.grains)
FIELD_VARS = ("u_x", "u_z", "valid", "flag")
# optional standard uncertainties (1 sigma, m/s) of u_x, u_z, given together (docs/design.md)
ERROR_VARS = ("u_x_err", "u_z_err")
INTRUDER_VARS = ("intruder_x", "intruder_z", "intruder_v")
FRAME_INTRUDER_VARS = ("frame_intruder_x", "frame_intruder_z", "frame_intruder_v")
# Optional grain-scale fields (docs/physics.md §9), any producer: dims (time, z, x), NaN where no grain contributes.
GRAIN_VARS = {
    "granular_temperature": ("m2 s-2", "granular temperature |v - u|^2 / 2 per unit mass, u the local mean velocity"),
    "d2min": ("m2", "non-affine motion D2_min (Falk-Langer) per neighbour over the lag d2min_lag"),
    "spin": ("rad s-1", "mean grain angular velocity, counterclockwise as viewed"),
    "contact_pressure": ("N m-1", "2D contact pressure: sum of R F / 2 over the grains, coarse-grained"),
}
GRAIN_ATTRIBUTE_UNITS = {"d2min_lag": "s", "d2min_cutoff": "m",
                         "grain_cg_width": "m"}
# Attributes that are numbers carry their unit here (netCDF attributes cannot have attributes).
ATTRIBUTE_UNITS = {
    "intruder_radius": "m", "grid_spacing": "m", "fps": "Hz", "m_per_px": "m",
    "origin_px": "px (column, row)", "smoothing_length": "m",
}


class FlowFieldError(ValueError):
    """A dataset that breaks the FlowField contract; the message says what to fix."""


#: The most memory (bytes) a grid's arrays may take before :func:`check_grid_size` refuses it.
MAX_GRID_BYTES = 4e9


def check_grid_size(nz, nx, *, frames: int = 1, bytes_per_node: float = 8.0, dx: float | None = None,
                    what: str = "grid", fix: str = "check the node spacing (m)") -> None:
    """Refuse a grid of ``nz`` x ``nx`` nodes whose arrays over ``frames`` frames would exceed
    :data:`MAX_GRID_BYTES` (a node spacing in mm taken as m makes 10^11 nodes), before allocating them.

    Raises :class:`FlowFieldError` quoting the node count, the memory and ``fix``.
    """
    nodes = float(nz) * float(nx)
    need = nodes * float(frames) * float(bytes_per_node)
    if not need <= MAX_GRID_BYTES:
        spacing = f" of spacing {dx:.3g} m" if dx is not None else ""
        size = f"{need / 1e12:.3g} TB" if need >= 1e12 else f"{need / 1e9:.3g} GB"
        raise FlowFieldError(
            f"{what}: {int(nx)} x {int(nz)} = {nodes:.3g} nodes{spacing} over {int(frames)} frame(s) would need "
            f"{size} (the limit is {MAX_GRID_BYTES / 1e9:g} GB); {fix}.")


# --------------------------------------------------------------------------- grid
@dataclass(frozen=True)
class Grid:
    """A square lattice of nodes in the lab frame, shared by PIV and DEM.

    Parameters
    ----------
    x0, z0 : float
        Position of the first node (m); ``z`` downward positive.
    dx : float
        Node spacing (m), the same along x and z.
    nx, nz : int
        Number of nodes along x and z.
    """

    x0: float
    z0: float
    dx: float
    nx: int
    nz: int

    def __post_init__(self):
        if not (np.isfinite(self.dx) and self.dx > 0):
            raise FlowFieldError(f"Grid spacing dx={self.dx!r} m must be a positive finite number.")
        if int(self.nx) < 1 or int(self.nz) < 1:
            raise FlowFieldError(f"Grid needs nx, nz >= 1, got nx={self.nx}, nz={self.nz}.")
        if not (np.isfinite(self.x0) and np.isfinite(self.z0)):
            raise FlowFieldError("Grid origin x0, z0 (m) must be finite.")
        object.__setattr__(self, "x0", float(self.x0))
        object.__setattr__(self, "z0", float(self.z0))
        object.__setattr__(self, "dx", float(self.dx))
        object.__setattr__(self, "nx", int(self.nx))
        object.__setattr__(self, "nz", int(self.nz))

    @property
    def x(self) -> np.ndarray:
        """Node x positions (m)."""
        return self.x0 + self.dx * np.arange(self.nx)

    @property
    def z(self) -> np.ndarray:
        """Node z positions (m), increasing downward."""
        return self.z0 + self.dx * np.arange(self.nz)

    @property
    def shape(self) -> tuple[int, int]:
        return (self.nz, self.nx)

    @classmethod
    def covering(cls, *, x_min, x_max, z_min, z_max, dx) -> Grid:
        """The grid of spacing ``dx`` (m) whose nodes cover [x_min, x_max] x [z_min, z_max] (m)."""
        nx = int(np.floor((x_max - x_min) / dx + 1e-9)) + 1
        nz = int(np.floor((z_max - z_min) / dx + 1e-9)) + 1
        return cls(x_min, z_min, dx, nx, nz)

    @classmethod
    def from_dataset(cls, ds: xr.Dataset) -> Grid:
        """The grid of a FlowField (checks that its coordinates are a uniform square lattice)."""
        x = np.asarray(ds["x"].values, float)
        z = np.asarray(ds["z"].values, float)
        dx = float(ds.attrs.get("grid_spacing", x[1] - x[0] if x.size > 1 else np.nan))
        grid = cls(x[0], z[0], dx, x.size, z.size)
        tol = 1e-6 * dx
        if not (np.allclose(x, grid.x, rtol=0, atol=tol) and np.allclose(z, grid.z, rtol=0, atol=tol)):
            raise FlowFieldError(
                f"coordinates x, z are not a uniform lattice of spacing grid_spacing={dx} m "
                "increasing along both axes; rebuild the field with make_flowfield(Grid(...))."
            )
        return grid

    def node_pixels(self, *, m_per_px: float, origin_px) -> tuple[np.ndarray, np.ndarray]:
        """Pixel (column, row) of every node, each of shape ``(nz, nx)``.

        ``origin_px`` is the (column, row) of x = z = 0; pixel (i, j) has its centre at
        ``x = (j - origin_col) m_per_px``, ``z = (i - origin_row) m_per_px``.
        """
        if not m_per_px > 0:
            raise FlowFieldError(f"m_per_px={m_per_px!r} must be positive (metres per pixel).")
        oc, orow = float(origin_px[0]), float(origin_px[1])
        cols = self.x / m_per_px + oc
        rows = self.z / m_per_px + orow
        return np.broadcast_to(cols[None, :], self.shape), np.broadcast_to(rows[:, None], self.shape)

    def to_attrs(self) -> dict:
        return {k: v for k, v in asdict(self).items()}


def check_same_grid(a: xr.Dataset, b: xr.Dataset, *, names=("first", "second")) -> Grid:
    """Raise a FlowFieldError saying how two fields' grids differ; return the common grid."""
    ga, gb = Grid.from_dataset(a), Grid.from_dataset(b)
    if ga != gb:
        diffs = ", ".join(
            f"{k}: {getattr(ga, k)!r} vs {getattr(gb, k)!r}"
            for k in ("x0", "z0", "dx", "nx", "nz")
            if not np.isclose(getattr(ga, k), getattr(gb, k), rtol=1e-9, atol=1e-12)
        )
        if diffs:
            raise FlowFieldError(
                f"{names[0]} and {names[1]} fields are on different grids ({diffs}); "
                "coarse-grain the simulation with --like PIV.nc so both share the PIV grid."
            )
    return ga


# --------------------------------------------------------------------------- build
def _coord_attrs():
    return {
        "x": {"units": "m", "long_name": "horizontal position, rightward", "axis": "X"},
        "z": {"units": "m", "long_name": "depth below the initial free surface", "axis": "Z",
              "positive": "down"},
        "time": {"units": "s", "long_name": "time", "standard_name": "time", "axis": "T"},
        "frame_time": {"units": "s", "long_name": "time of each camera or output frame"},
    }


def make_flowfield(
    grid: Grid,
    time,
    u_x,
    u_z,
    *,
    source: str,
    flag=None,
    time_bnds=None,
    intruder_x=None,
    intruder_z=None,
    intruder_v=None,
    frame_time=None,
    frame_intruder_x=None,
    frame_intruder_z=None,
    frame_intruder_v=None,
    intruder_radius: float | None = None,
    u_x_err=None,
    u_z_err=None,
    extra_vars: dict | None = None,
    **provenance,
) -> xr.Dataset:
    """Build a validated FlowField.

    Parameters
    ----------
    grid : Grid
        Node lattice (m).
    time : array (nt,)
        Field times (s); for PIV the midpoints of the frame pairs.
    u_x, u_z : arrays (nt, nz, nx)
        Velocity (m/s) in the lab frame, ``u_z > 0`` downward.
    source : {"piv", "dem", "tracking"}
    flag : int array (nt, nz, nx), optional
        0 ok, 1 replaced, 2 masked, 3 outside.  Default: ok where both components are
        finite, outside elsewhere.  Masked and outside velocities are set to NaN.
    time_bnds : array (nt, 2), optional
        The two frame times (s) of each PIV pair.
    intruder_x, intruder_z, intruder_v : arrays (nt,), optional
        Intruder centre (m) and downward speed (m/s) at the field times.
    frame_time, frame_intruder_* : arrays (nf,), optional
        The raw per-frame intruder track (s, m, m, m/s).
    intruder_radius : float, optional
        Intruder radius (m); required when intruder variables are given.
    u_x_err, u_z_err : arrays (nt, nz, nx), optional
        Standard uncertainty (1 sigma, m/s) of ``u_x``, ``u_z``, given together: PIV the
        per-vector estimate (docs/physics.md §7), DEM the coarse-graining's sampling error (§3).
        NaN where unknown; set to NaN where masked or outside.
    extra_vars : dict, optional
        Further ``name -> DataArray`` (each must carry ``units``).
    **provenance
        ``input``, ``fps`` (Hz), ``m_per_px`` (m), ``origin_px`` (px), ``config_hash`` ...;
        ``smoothing_length`` (m): how far from a node the flow still enters its value (PIV: half
        the final window; DEM: two kernel widths), so the analysis can leave out the boundary
        layer where a node also averages the empty intruder.
    """
    if source not in SOURCES:
        raise FlowFieldError(f"source={source!r}: must be one of {SOURCES}.")
    time = np.atleast_1d(np.asarray(time, dtype=float))
    shape = (time.size, grid.nz, grid.nx)
    u_x = np.array(u_x, dtype=np.result_type(np.asarray(u_x).dtype, np.float32), copy=True)
    u_z = np.array(u_z, dtype=np.result_type(np.asarray(u_z).dtype, np.float32), copy=True)
    for name, arr in (("u_x", u_x), ("u_z", u_z)):
        if arr.shape != shape:
            raise FlowFieldError(
                f"{name} has shape {arr.shape}, expected (time, z, x) = {shape} for this grid and time."
            )
    if flag is None:
        flag = np.where(np.isfinite(u_x) & np.isfinite(u_z), Flag.OK, Flag.OUTSIDE)
    flag = np.asarray(flag).astype(np.int8)
    if flag.shape != shape:
        raise FlowFieldError(f"flag has shape {flag.shape}, expected {shape}.")
    hidden = (flag == Flag.MASKED) | (flag == Flag.OUTSIDE)
    u_x[hidden] = np.nan
    u_z[hidden] = np.nan
    ca = _coord_attrs()
    dims = ("time", "z", "x")
    ds = xr.Dataset(
        {
            "u_x": (dims, u_x, {"units": "m s-1", "long_name": "horizontal grain velocity, rightward"}),
            "u_z": (dims, u_z, {"units": "m s-1", "long_name": "vertical grain velocity, downward"}),
            "valid": (dims, flag == Flag.OK, {"units": "1", "long_name": "vector is a measurement"}),
            "flag": (dims, flag, {
                "units": "1", "long_name": "vector status",
                "flag_values": np.array(list(Flag), dtype=np.int8), "flag_meanings": FLAG_MEANINGS,
            }),
        },
        coords={
            "time": ("time", time, ca["time"]),
            "z": ("z", grid.z, ca["z"]),
            "x": ("x", grid.x, ca["x"]),
        },
    )
    if (u_x_err is None) != (u_z_err is None):
        raise FlowFieldError("give both u_x_err and u_z_err (m/s) or neither.")
    if u_x_err is not None:
        for name, arr, comp in (("u_x_err", u_x_err, "u_x"), ("u_z_err", u_z_err, "u_z")):
            arr = np.array(arr, dtype=np.float32, copy=True)
            if arr.shape != shape:
                raise FlowFieldError(f"{name} has shape {arr.shape}, expected (time, z, x) = {shape}.")
            arr[hidden] = np.nan
            ds[name] = (dims, arr, {"units": "m s-1", "long_name": f"standard uncertainty (1 sigma) of {comp}"})
            ds[comp].attrs["ancillary_variables"] = name
    if time_bnds is not None:
        ds["time"].attrs["bounds"] = "time_bnds"
        ds["time_bnds"] = (("time", "nv"), np.asarray(time_bnds, float).reshape(time.size, 2),
                           {"units": "s", "long_name": "times of the two frames of each pair"})
    tracked = [v is not None for v in (intruder_x, intruder_z, intruder_v)]
    if any(tracked):
        if not all(tracked):
            raise FlowFieldError("give all of intruder_x, intruder_z, intruder_v or none of them.")
        ds["intruder_x"] = ("time", np.asarray(intruder_x, float), {"units": "m", "long_name": "intruder centre x"})
        ds["intruder_z"] = ("time", np.asarray(intruder_z, float), {"units": "m", "long_name": "intruder centre depth"})
        ds["intruder_v"] = ("time", np.asarray(intruder_v, float),
                            {"units": "m s-1", "long_name": "intruder downward speed"})
    if frame_time is not None:
        ds = ds.assign_coords(frame_time=("frame_time", np.asarray(frame_time, float), ca["frame_time"]))
        for name, val, unit, ln in (
            ("frame_intruder_x", frame_intruder_x, "m", "intruder centre x per frame"),
            ("frame_intruder_z", frame_intruder_z, "m", "intruder centre depth per frame"),
            ("frame_intruder_v", frame_intruder_v, "m s-1", "intruder downward speed per frame"),
        ):
            if val is None:
                raise FlowFieldError(f"frame_time given without {name}.")
            ds[name] = ("frame_time", np.asarray(val, float), {"units": unit, "long_name": ln})
    for name, da in (extra_vars or {}).items():
        ds[name] = da
    attrs = {
        "Conventions": "CF-1.10",
        "title": f"granflow FlowField ({source})",
        "source": source,
        "grid_spacing": grid.dx,
        "granflow_version": granflow_version(),
        "attribute_units": json.dumps(ATTRIBUTE_UNITS),
    }
    if intruder_radius is not None:
        attrs["intruder_radius"] = float(intruder_radius)
    for key, val in provenance.items():
        if val is None:
            continue
        attrs[key] = np.asarray(val, float) if key == "origin_px" else val
    ds.attrs.update(attrs)
    return validate(ds)


# --------------------------------------------------------------------------- validate
def validate(ds: xr.Dataset) -> xr.Dataset:
    """Check a dataset against the FlowField contract; return it unchanged or raise.

    Each failure raises :class:`FlowFieldError` whose message names the variable and
    says how to fix it.
    """
    missing = [v for v in FIELD_VARS if v not in ds.variables]
    if missing:
        raise FlowFieldError(f"not a FlowField: missing variable(s) {missing}; build it with make_flowfield().")
    for v in FIELD_VARS:
        if ds[v].dims != ("time", "z", "x"):
            raise FlowFieldError(
                f"{v} has dims {ds[v].dims}; the contract is ('time', 'z', 'x'): "
                f"use ds.transpose('time', 'z', 'x')."
            )
    for name, var in ds.variables.items():
        if name == "valid" or var.dtype == bool:
            continue
        if "units" not in var.attrs and "units" not in var.encoding:
            raise FlowFieldError(f"variable {name!r} has no 'units' attribute; every variable needs one (SI).")
    if ds["u_x"].attrs.get("units") != "m s-1" or ds["u_z"].attrs.get("units") != "m s-1":
        raise FlowFieldError("u_x and u_z must be in 'm s-1'; convert pixels/frame with the calibration first.")
    for c in ("x", "z"):
        if ds[c].attrs.get("units") != "m":
            raise FlowFieldError(f"coordinate {c} must be in metres (units='m'), got {ds[c].attrs.get('units')!r}.")
    if ds["z"].attrs.get("positive") != "down":
        raise FlowFieldError(
            "z must point down (attribute positive='down', values increasing with depth); "
            "flip an upward axis with z = -y and u_z = -v."
        )
    z = np.asarray(ds["z"].values)
    if z.size > 1 and not np.all(np.diff(z) > 0):
        raise FlowFieldError("z values must increase (downward positive, first row at the top); "
                             "sort the field with ds.sortby('z').")
    x = np.asarray(ds["x"].values)
    if x.size > 1 and not np.all(np.diff(x) > 0):
        raise FlowFieldError("x values must increase to the right; sort the field with ds.sortby('x').")
    if "grid_spacing" not in ds.attrs:
        raise FlowFieldError("attribute grid_spacing (m) is missing; build the field with make_flowfield().")
    Grid.from_dataset(ds)  # uniform square lattice
    t = np.asarray(ds["time"].values, dtype=float)
    if t.size > 1 and not np.all(np.diff(t) > 0):
        raise FlowFieldError("time must increase strictly; sort the field with ds.sortby('time').")
    src = ds.attrs.get("source")
    if src not in SOURCES:
        raise FlowFieldError(f"attribute source={src!r}; must be one of {SOURCES}.")
    flag = np.asarray(ds["flag"].values)
    if flag.size and (flag.min() < 0 or flag.max() > 3):
        raise FlowFieldError("flag values must be 0 ok, 1 replaced, 2 masked, 3 outside.")
    if ds["flag"].attrs.get("flag_meanings") != FLAG_MEANINGS:
        raise FlowFieldError(f"flag needs flag_meanings='{FLAG_MEANINGS}' and flag_values=0,1,2,3.")
    valid = np.asarray(ds["valid"].values).astype(bool)
    if not np.array_equal(valid, flag == Flag.OK):
        raise FlowFieldError("valid must be exactly flag == 0 (ok); recompute it from flag.")
    hidden = (flag == Flag.MASKED) | (flag == Flag.OUTSIDE)
    for v in ("u_x", "u_z"):
        vals = np.asarray(ds[v].values)
        if np.any(np.isfinite(vals[hidden])):
            raise FlowFieldError(f"{v} has numbers at masked/outside vectors; those must be NaN, never 0.")
        if np.any(~np.isfinite(vals[~hidden])):
            raise FlowFieldError(f"{v} is NaN at vectors flagged ok/replaced; flag them outside (3) or fill them.")
    have = [v in ds.variables for v in ERROR_VARS]
    if any(have) and not all(have):
        raise FlowFieldError(f"uncertainty variables must come together: {ERROR_VARS}.")
    for v in ERROR_VARS if all(have) else ():
        if ds[v].dims != ("time", "z", "x") or ds[v].attrs.get("units") != "m s-1":
            raise FlowFieldError(f"{v} must be on ('time', 'z', 'x') in 'm s-1', like u_x; "
                                 "build it with make_flowfield.")
        vals = np.asarray(ds[v].values)
        if np.any(np.isfinite(vals[hidden])):
            raise FlowFieldError(f"{v} has numbers at masked/outside vectors; those must be NaN.")
        if np.any(vals[np.isfinite(vals)] < 0):
            raise FlowFieldError(f"{v} has negative values; an uncertainty (1 sigma) is >= 0 or NaN (unknown).")
    have = [v in ds.variables for v in INTRUDER_VARS]
    if any(have) and not all(have):
        raise FlowFieldError(f"intruder variables must come together: {INTRUDER_VARS}.")
    if all(have):
        if "intruder_radius" not in ds.attrs:
            raise FlowFieldError("intruder variables present but attribute intruder_radius (m) is missing.")
        for v in INTRUDER_VARS:
            if ds[v].dims != ("time",):
                raise FlowFieldError(f"{v} must be on dim ('time',), got {ds[v].dims}.")
    for v, (unit, _) in GRAIN_VARS.items():
        if v in ds.variables:
            if ds[v].dims != ("time", "z", "x"):
                raise FlowFieldError(f"{v} has dims {ds[v].dims}; grain fields are on ('time', 'z', 'x').")
            if ds[v].attrs.get("units", ds[v].encoding.get("units")) != unit:
                raise FlowFieldError(f"{v} must be in {unit!r} (units attribute), got {ds[v].attrs.get('units')!r}.")
    if "time_bnds" in ds.variables and ds["time_bnds"].dims != ("time", "nv"):
        raise FlowFieldError("time_bnds must have dims ('time', 'nv') with nv = 2.")
    return ds
