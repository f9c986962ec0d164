"""The FlowField contract: one grid, one dataset layout, one validator, one netCDF writer.

Every producer (``piv``, ``dem``) builds its output with :func:`make_flowfield` and every
consumer opens files with :func:`open_flowfield`; nothing else in granflow knows how a
field is laid out on disk.  See DESIGN.md, "The FlowField contract".

Conventions: SI units; ``x`` rightward, ``z`` **downward positive** with ``z = 0`` at the
initial free surface; dims ``(time, z, x)``; ``flag`` 0 ok, 1 replaced, 2 masked,
3 outside; masked and outside velocities are NaN.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import shutil
import tempfile
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import xarray as xr

__all__ = [
    "FLAG_OK", "FLAG_REPLACED", "FLAG_MASKED", "FLAG_OUTSIDE", "FLAG_MEANINGS",
    "FlowFieldError", "Grid", "make_flowfield", "validate", "check_same_grid",
    "write_flowfield", "append_flowfield", "open_flowfield", "open_netcdf", "atomic_path",
    "config_hash", "granflow_version", "to_pivpy", "from_openpiv",
]

FLAG_OK, FLAG_REPLACED, FLAG_MASKED, FLAG_OUTSIDE = 0, 1, 2, 3
FLAG_MEANINGS = "ok replaced masked outside"
SOURCES = ("piv", "dem")
FIELD_VARS = ("u_x", "u_z", "valid", "flag")
INTRUDER_VARS = ("intruder_x", "intruder_z", "intruder_v")
FRAME_INTRUDER_VARS = ("frame_intruder_x", "frame_intruder_z", "frame_intruder_v")
# Attributes that are numbers carry their unit here (netCDF attributes cannot have attributes).
ATTRIBUTE_UNITS = {
    "intruder_radius": "m", "grid_spacing": "m", "fps": "Hz", "m_per_px": "m",
    "origin_px": "px (column, row)", "smoothing_length": "m",
}


class FlowFieldError(ValueError):
    """A dataset that breaks the FlowField contract; the message says what to fix."""


def granflow_version() -> str:
    try:
        from importlib.metadata import version

        return version("granflow")
    except Exception:  # running from a source tree that was never installed
        return "0+unknown"


def config_hash(config: dict) -> str:
    """Stable short hash of a JSON-able configuration (provenance and caching keys)."""
    blob = json.dumps(config, sort_keys=True, default=str).encode()
    return hashlib.sha256(blob).hexdigest()[:16]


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
    def covering(cls, *, x_min, x_max, z_min, z_max, dx) -> "Grid":
        """The grid of spacing ``dx`` (m) whose nodes cover [x_min, x_max] x [z_min, z_max] (m)."""
        nx = int(np.floor((x_max - x_min) / dx + 1e-9)) + 1
        nz = int(np.floor((z_max - z_min) / dx + 1e-9)) + 1
        return cls(x_min, z_min, dx, nx, nz)

    @classmethod
    def from_dataset(cls, ds: xr.Dataset) -> "Grid":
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
    source : {"piv", "dem"}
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
        flag = np.where(np.isfinite(u_x) & np.isfinite(u_z), FLAG_OK, FLAG_OUTSIDE)
    flag = np.asarray(flag).astype(np.int8)
    if flag.shape != shape:
        raise FlowFieldError(f"flag has shape {flag.shape}, expected {shape}.")
    hidden = (flag == FLAG_MASKED) | (flag == FLAG_OUTSIDE)
    u_x[hidden] = np.nan
    u_z[hidden] = np.nan
    ca = _coord_attrs()
    dims = ("time", "z", "x")
    ds = xr.Dataset(
        {
            "u_x": (dims, u_x, {"units": "m s-1", "long_name": "horizontal grain velocity, rightward"}),
            "u_z": (dims, u_z, {"units": "m s-1", "long_name": "vertical grain velocity, downward"}),
            "valid": (dims, flag == FLAG_OK, {"units": "1", "long_name": "vector is a measurement"}),
            "flag": (dims, flag, {
                "units": "1", "long_name": "vector status",
                "flag_values": np.array([0, 1, 2, 3], dtype=np.int8), "flag_meanings": FLAG_MEANINGS,
            }),
        },
        coords={
            "time": ("time", time, ca["time"]),
            "z": ("z", grid.z, ca["z"]),
            "x": ("x", grid.x, ca["x"]),
        },
    )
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
    if not np.array_equal(valid, flag == FLAG_OK):
        raise FlowFieldError("valid must be exactly flag == 0 (ok); recompute it from flag.")
    hidden = (flag == FLAG_MASKED) | (flag == FLAG_OUTSIDE)
    for v in ("u_x", "u_z"):
        vals = np.asarray(ds[v].values)
        if np.any(np.isfinite(vals[hidden])):
            raise FlowFieldError(f"{v} has numbers at masked/outside vectors; those must be NaN, never 0.")
        if np.any(~np.isfinite(vals[~hidden])):
            raise FlowFieldError(f"{v} is NaN at vectors flagged ok/replaced; flag them outside (3) or fill them.")
    have = [v in ds.variables for v in INTRUDER_VARS]
    if any(have) and not all(have):
        raise FlowFieldError(f"intruder variables must come together: {INTRUDER_VARS}.")
    if all(have):
        if "intruder_radius" not in ds.attrs:
            raise FlowFieldError("intruder variables present but attribute intruder_radius (m) is missing.")
        for v in INTRUDER_VARS:
            if ds[v].dims != ("time",):
                raise FlowFieldError(f"{v} must be on dim ('time',), got {ds[v].dims}.")
    if "time_bnds" in ds.variables and ds["time_bnds"].dims != ("time", "nv"):
        raise FlowFieldError("time_bnds must have dims ('time', 'nv') with nv = 2.")
    return ds


# --------------------------------------------------------------------------- I/O
@contextlib.contextmanager
def atomic_path(path, *, copy_existing: bool = False):
    """Yield a temporary path beside ``path``; rename it over ``path`` on success.

    A crash or exception inside the block leaves ``path`` exactly as it was.  With
    ``copy_existing`` the temporary starts as a copy of the current file (for appends).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    tmp = Path(tmp)
    try:
        if copy_existing and path.exists():
            shutil.copyfile(path, tmp)
        else:
            tmp.unlink()
        yield tmp
        with open(tmp, "rb+") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def _encoding(ds: xr.Dataset) -> dict:
    enc = {}
    for name, var in ds.data_vars.items():
        e = {"zlib": True, "complevel": 1}
        if var.dtype.kind == "f":
            e["_FillValue"] = np.nan
        if var.dims and var.dims[0] in ("time", "frame_time") and var.ndim == 3:
            e["chunksizes"] = (1,) + var.shape[1:]
        enc[name] = e
    for c in ds.coords:
        enc[c] = {"_FillValue": None}
    return enc


def write_flowfield(ds: xr.Dataset, path) -> Path:
    """Validate and write a FlowField to netCDF4 atomically (``time`` unlimited)."""
    validate(ds)
    path = Path(path)
    unlimited = [d for d in ("time", "frame_time") if d in ds.dims]
    with atomic_path(path) as tmp:
        ds.to_netcdf(tmp, engine="netcdf4", format="NETCDF4", unlimited_dims=unlimited,
                     encoding=_encoding(ds))
    return path


def append_flowfield(ds: xr.Dataset, path) -> Path:
    """Append the time slices of ``ds`` to the FlowField at ``path`` (created if absent).

    The new slices must be on the same grid and later in time.  Atomic: the file is
    copied beside itself, appended, then renamed, so a crash mid-append keeps the old file.
    Per-frame intruder variables (dim ``frame_time``) are appended too, skipping frames
    already present.
    """
    import netCDF4

    validate(ds)
    path = Path(path)
    if not path.exists():
        return write_flowfield(ds, path)
    with xr.open_dataset(path, engine="netcdf4", decode_times=False, decode_timedelta=False) as old:
        check_same_grid(old, ds, names=(str(path), "appended"))
        last = float(old["time"].values[-1]) if old.sizes.get("time", 0) else -np.inf
        last_frame = float(old["frame_time"].values[-1]) if old.sizes.get("frame_time", 0) else -np.inf
        old_vars = set(old.variables)
    if float(ds["time"].values[0]) <= last:
        raise FlowFieldError(
            f"appended slices start at t={float(ds['time'].values[0])} s, not after the last time "
            f"{last} s already in {path}; resume from the first missing time."
        )
    if set(ds.variables) - old_vars:
        raise FlowFieldError(f"appended slices have variables not in {path}: {sorted(set(ds.variables) - old_vars)}.")
    with atomic_path(path, copy_existing=True) as tmp:
        with netCDF4.Dataset(tmp, "a") as nc:
            n0 = nc.dimensions["time"].size
            nt = ds.sizes["time"]
            for name in ds.variables:
                var = ds[name]
                if var.dims and var.dims[0] == "time":
                    data = var.values
                    if data.dtype == bool:
                        data = data.astype(np.int8)
                    nc.variables[name][n0:n0 + nt] = data
            if "frame_time" in ds.dims and "frame_time" in nc.dimensions:
                ft = ds["frame_time"].values
                keep = ft > last_frame
                f0 = nc.dimensions["frame_time"].size
                k = int(keep.sum())
                for name in ds.variables:
                    var = ds[name]
                    if var.dims == ("frame_time",) and k:
                        nc.variables[name][f0:f0 + k] = var.values[keep]
    return path


def open_netcdf(path, *, what: str, hint: str = "", load: bool = True) -> xr.Dataset:
    """Open a granflow netCDF file (no CF time decoding: times are seconds), naming it on failure.

    ``what`` names the kind of file in the messages; ``hint`` says how to make one.
    """
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such {what} file{' (' + hint + ')' if hint else ''}.")
    try:
        ds = xr.open_dataset(path, engine="netcdf4", decode_times=False, decode_timedelta=False)
    except OSError as exc:
        raise FlowFieldError(f"{path}: not a readable netCDF {what} ({exc}).") from exc
    if load:
        ds = ds.load()
        ds.close()
    return ds


def open_flowfield(path, *, load: bool = True) -> xr.Dataset:
    """Open and validate a FlowField file.

    Raises FileNotFoundError or FlowFieldError naming the file and what is wrong.
    """
    ds = open_netcdf(path, what="FlowField", load=load)
    if "valid" in ds and ds["valid"].dtype != bool:
        ds["valid"] = ds["valid"].astype(bool)
    if "flag" in ds and ds["flag"].dtype != np.int8:
        ds["flag"] = ds["flag"].astype(np.int8)
    bnds = ds["time"].attrs.get("bounds") if "time" in ds.variables else None
    if bnds in ds.variables:  # CF bounds inherit the parent's units; xarray drops them on write
        ds[bnds].attrs.setdefault("units", ds["time"].attrs.get("units", "s"))
    if "origin_px" in ds.attrs:
        ds.attrs["origin_px"] = np.asarray(ds.attrs["origin_px"], float)
    try:
        return validate(ds)
    except FlowFieldError as exc:
        raise FlowFieldError(f"{path}: {exc}") from exc


# --------------------------------------------------------------------------- converters
def to_pivpy(ds: xr.Dataset) -> xr.Dataset:
    """The PIVPy layout: dims (y, x, t), variables u, v, chc (1 = valid), y and v upward.

    Units stay SI (m, m/s); PIVPy's ``units`` attributes say so.
    """
    validate(ds)
    out = xr.Dataset(
        {
            "u": (("y", "x", "t"), ds["u_x"].transpose("z", "x", "time").values, {"units": "m/s"}),
            "v": (("y", "x", "t"), -ds["u_z"].transpose("z", "x", "time").values, {"units": "m/s"}),
            "chc": (("y", "x", "t"), ds["valid"].transpose("z", "x", "time").values.astype(np.int8),
                    {"units": "1"}),
        },
        coords={
            "x": ("x", ds["x"].values, {"units": "m"}),
            "y": ("y", -ds["z"].values, {"units": "m", "positive": "up"}),
            "t": ("t", ds["time"].values, {"units": "s"}),
        },
    )
    out.attrs.update({"variables": ["x", "y", "u", "v"], "units": ["m", "m", "m/s", "m/s"],
                      "dt": float(np.median(np.diff(ds["time"].values))) if ds.sizes["time"] > 1 else 0.0,
                      "files": str(ds.attrs.get("input", ""))})
    return out


def from_openpiv(paths, *, fps: float, m_per_px: float, origin_px, image_height_px: int,
                 times=None, scaling_factor: float = 1.0) -> xr.Dataset:
    """A PIV FlowField from OpenPIV text files (``openpiv.tools.save``: x y u v flags mask).

    Parameters
    ----------
    paths : path or list of paths
        One text file per frame pair, in time order.
    fps : float
        Camera frame rate (Hz); OpenPIV's displacements are per frame (dt = 1/fps).
    m_per_px : float
        Calibration (m per pixel).
    origin_px : (col, row)
        Pixel position of x = z = 0.
    image_height_px : int
        Height of the frames (px), to undo OpenPIV's y-up convention.
    times : array, optional
        Field times (s); default ``(k + 0.5) / fps``.
    scaling_factor : float
        The ``scaling_factor`` given to ``openpiv.scaling.uniform`` (px per unit), 1 if none.
        Displacements are taken as (units)/frame when ``dt`` was 1.
    """
    if isinstance(paths, (str, os.PathLike)):
        paths = [paths]
    paths = [Path(p) for p in paths]
    fields = []
    for p in paths:
        try:
            arr = np.loadtxt(p, comments="#")
        except Exception as exc:
            raise FlowFieldError(f"{p}: not an OpenPIV text file (x y u v flags mask): {exc}") from exc
        if arr.ndim != 2 or arr.shape[1] < 4:
            raise FlowFieldError(f"{p}: expected columns x y u v [flags mask], got shape {arr.shape}.")
        fields.append(arr)
    first = fields[0]
    xs = np.unique(first[:, 0] * scaling_factor)
    ys = np.unique(first[:, 1] * scaling_factor)
    # OpenPIV: pixel-edge coordinates (+0.5 px) and y measured upward from the bottom edge.
    cols = xs - 0.5
    rows = np.sort(image_height_px - ys) - 0.5
    if xs.size > 1 and not np.allclose(np.diff(cols), np.diff(cols)[0]):
        raise FlowFieldError(f"{paths[0]}: OpenPIV x positions are not uniformly spaced.")
    step = float(np.diff(cols)[0]) if cols.size > 1 else float(np.diff(rows)[0])
    grid = Grid((cols[0] - origin_px[0]) * m_per_px, (rows[0] - origin_px[1]) * m_per_px,
                step * m_per_px, cols.size, rows.size)
    nt = len(fields)
    u_x = np.full((nt, grid.nz, grid.nx), np.nan)
    u_z = np.full_like(u_x, np.nan)
    flag = np.full(u_x.shape, FLAG_OUTSIDE, np.int8)
    for k, arr in enumerate(fields):
        j = np.rint((arr[:, 0] * scaling_factor - 0.5 - cols[0]) / step).astype(int)
        i = np.rint((image_height_px - arr[:, 1] * scaling_factor - 0.5 - rows[0]) / step).astype(int)
        ok = np.isfinite(arr[:, 2]) & np.isfinite(arr[:, 3])
        f = np.where(ok, FLAG_OK, FLAG_OUTSIDE)
        if arr.shape[1] >= 5:
            f = np.where(ok & (arr[:, 4] != 0), FLAG_REPLACED, f)
        if arr.shape[1] >= 6:
            f = np.where(arr[:, 5] != 0, FLAG_MASKED, f)
        flag[k, i, j] = f
        u_x[k, i, j] = arr[:, 2] * scaling_factor * m_per_px * fps
        u_z[k, i, j] = -arr[:, 3] * scaling_factor * m_per_px * fps
    if times is None:
        times = (np.arange(nt) + 0.5) / fps
    times = np.asarray(times, float)
    return make_flowfield(grid, times, u_x, u_z, flag=flag, source="piv",
                          time_bnds=np.stack([times - 0.5 / fps, times + 0.5 / fps], axis=1),
                          input=";".join(str(p) for p in paths), fps=float(fps), m_per_px=float(m_per_px),
                          origin_px=np.asarray(origin_px, float), converted_from="openpiv")
