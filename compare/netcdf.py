"""FlowField files on disk: atomic netCDF4 writes and appends, and opening them with validation.

All netCDF I/O of FlowFields sits behind these functions (as xarray backends hide theirs), so the
layout of :mod:`compare.field` never meets a file handle.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import stat
import tempfile
import threading
from pathlib import Path

import numpy as np
import xarray as xr

from compare.field import FlowFieldError, check_same_grid, validate

__all__ = ["atomic_path", "current_umask", "file_mode", "write_flowfield", "append_flowfield", "open_netcdf",
           "open_flowfield"]


_UMASK_LOCK = threading.Lock()


def current_umask() -> int:
    """The process umask, read without changing it where the system allows (``/proc/self/status``).

    Elsewhere it is read by setting it and back, under a lock and through 0o077, so a file another
    thread creates in that instant is private rather than world-writable.
    """
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    with _UMASK_LOCK:
        mask = os.umask(0o077)
        os.umask(mask)
    return mask


def file_mode() -> int:
    """Mode of a new output file: what ``open(..., "w")`` gives, 0o666 less the umask."""
    return 0o666 & ~current_umask()


def _seal(tmp: Path, path: Path) -> None:
    """fsync the finished temporary, give it the umask's mode; refuse it if no longer a regular file."""
    try:
        fd = os.open(tmp, os.O_RDONLY | os.O_NOFOLLOW | getattr(os, "O_CLOEXEC", 0))
    except OSError as exc:
        raise OSError(f"{tmp}: the temporary for {path} was removed or replaced by a link while being "
                      f"written ({exc.strerror}); {path} is unchanged.") from exc
    try:
        if not stat.S_ISREG(os.fstat(fd).st_mode):
            raise OSError(f"{tmp}: the temporary for {path} is no longer a regular file; {path} is unchanged.")
        os.fchmod(fd, file_mode())
        os.fsync(fd)
    finally:
        os.close(fd)


@contextlib.contextmanager
def atomic_path(path, *, copy_existing: bool = False, suffix: str = ".tmp"):
    """Yield a temporary path beside ``path``; rename it over ``path`` on success.

    The temporary is created (empty) by ``tempfile.mkstemp`` in the destination folder: an
    unpredictable name opened with O_EXCL, so a link planted in the folder is never followed.
    Writers open it by name and truncate it.  On success it is fsynced, given mode 0o666 less
    the umask (mkstemp makes 0600) and renamed over ``path``; a crash or exception inside the
    block leaves ``path`` exactly as it was.  With ``copy_existing`` the temporary starts as a
    copy of the current file (for appends).  ``suffix`` ends the temporary's name (writers that
    pick a format from the extension need it, e.g. ``".tmp.tif"``).
    """
    path = Path(path)
    if path.is_dir():
        raise IsADirectoryError(f"{path} is a folder; name a file to write instead.")
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=suffix, dir=path.parent)
    os.close(fd)
    tmp = Path(tmp)
    try:
        if copy_existing and path.exists():
            shutil.copyfile(path, tmp)
        yield tmp
        _seal(tmp, path)
        os.replace(tmp, path)
    finally:
        if os.path.lexists(tmp):
            os.unlink(tmp)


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
