"""Converters between FlowFields and other PIV tools' layouts (PIVPy datasets, OpenPIV text files)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import xarray as xr

from compare.field import Flag, FlowFieldError, Grid, make_flowfield, validate

__all__ = ["to_pivpy", "from_openpiv"]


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
    flag = np.full(u_x.shape, Flag.OUTSIDE, np.int8)
    for k, arr in enumerate(fields):
        j = np.rint((arr[:, 0] * scaling_factor - 0.5 - cols[0]) / step).astype(int)
        i = np.rint((image_height_px - arr[:, 1] * scaling_factor - 0.5 - rows[0]) / step).astype(int)
        ok = np.isfinite(arr[:, 2]) & np.isfinite(arr[:, 3])
        f = np.where(ok, Flag.OK, Flag.OUTSIDE)
        if arr.shape[1] >= 5:
            f = np.where(ok & (arr[:, 4] != 0), Flag.REPLACED, f)
        if arr.shape[1] >= 6:
            f = np.where(arr[:, 5] != 0, Flag.MASKED, f)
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
