"""The trajectory schema: states of every disk at the output frame rate, simulated or tracked.

Part of the contract layer, like :mod:`compare.field` for FlowFields: written by ``dem.run`` and
``dem.lammps`` (and re-exported as ``dem.trajectory``), by ``synthetic_data.scenes`` and by grain
tracking (``piv.grains``); read by ``dem.coarse_grain`` and ``synthetic_data.video``.
A dataset with dims ``(time, particle)``, SI units, the lab frame of the FlowField
contract (x rightward, z **downward**, z = 0 at the settled free surface).

Variables
---------
per particle and time: ``x``, ``z`` (m), ``v_x``, ``v_z`` (m/s), ``omega`` (rad/s),
``angle`` (rad), ``force`` (N, the summed magnitude of the particle's contact forces:
what the photoelastic renderer turns into fringes).  ``omega`` and ``angle`` are positive
**counterclockwise as the picture is viewed** (x right, z down), the sense of docs/design.md's theta.
per particle: ``radius`` (m), ``mass`` (kg), ``kind`` (0 grain, 1 wall particle).
per time: ``intruder_x``, ``intruder_z`` (m), ``intruder_v_x``, ``intruder_v_z`` (m/s,
``intruder_v_z`` > 0 downward), ``intruder_angle`` (rad), ``intruder_force_x``,
``intruder_force_z`` (N, the grains' contact force on the intruder).
per time, optional (written by ``dem.run``): the energy budget, J per disk of the bed's thickness
(:data:`ENERGY`: kinetic energy of translation and rotation of grains and intruder, elastic energy
of the normal and tangential springs, gravitational energy, and the energy dissipated since t = 0
by normal dashpots, by tangential dashpots and sliding, and by contacts with wall particles).

Attributes: ``source = "dem"``, ``intruder_radius`` (m), ``intruder_shape`` ("disk" or
"ogive"), ``intruder_mass`` (kg), ``thickness`` (m), ``rho_bar`` (kg m-2, the average areal
mass density of the settled bed, what the coarse-grained momentum is divided by),
``bed_width``, ``bed_depth`` (m), ``bed_x_min``, ``bed_x_max`` (m, the inner wall faces),
``penetration_depth_m`` (final depth of the intruder's lowest point below z = 0, m),
plus provenance (``scene``, ``config_hash``, ``granflow_version``).
"""

from __future__ import annotations

import json

import numpy as np
import xarray as xr

from compare.field import FlowFieldError
from compare.netcdf import atomic_path, open_netcdf
from compare.provenance import granflow_version

KIND_GRAIN, KIND_WALL = 0, 1
PER_PARTICLE_TIME = {
    "x": ("m", "particle centre x"),
    "z": ("m", "particle centre depth (downward)"),
    "v_x": ("m s-1", "particle velocity x"),
    "v_z": ("m s-1", "particle velocity z (downward)"),
    "omega": ("rad s-1", "angular velocity, counterclockwise as viewed"),
    "angle": ("rad", "rotation angle, counterclockwise as viewed"),
    "force": ("N", "summed magnitude of contact forces on the particle"),
}
PER_PARTICLE = {
    "radius": ("m", "particle radius"),
    "mass": ("kg", "particle mass"),
    "kind": ("1", "0 grain, 1 wall particle"),
}
PER_TIME = {
    "intruder_x": ("m", "intruder centre x"),
    "intruder_z": ("m", "intruder centre depth"),
    "intruder_v_x": ("m s-1", "intruder velocity x"),
    "intruder_v_z": ("m s-1", "intruder velocity z (downward)"),
    "intruder_angle": ("rad", "intruder rotation angle, counterclockwise as viewed"),
    "intruder_force_x": ("N", "contact force of the grains on the intruder, x"),
    "intruder_force_z": ("N", "contact force of the grains on the intruder, z"),
}
ENERGY = {  # optional: J, masses being per disk; dem.engine.Engine.energies
    "energy_kinetic_grains": ("J", "translational kinetic energy of the grains"),
    "energy_rotational_grains": ("J", "rotational kinetic energy of the grains"),
    "energy_kinetic_intruder": ("J", "translational kinetic energy of the intruder"),
    "energy_rotational_intruder": ("J", "rotational kinetic energy of the intruder"),
    "energy_elastic_normal": ("J", "energy in the normal springs of all contacts, the intruder's included"),
    "energy_elastic_tangential": ("J", "energy in the tangential springs of all contacts, the intruder's included"),
    "energy_gravitational": ("J", "gravitational energy of grains and intruder, zero at z = 0 (the free surface)"),
    "energy_dissipated_normal": ("J", "energy dissipated since t = 0 by the normal dashpots of grain-grain and "
                                      "grain-intruder contacts"),
    "energy_dissipated_tangential": ("J", "energy dissipated since t = 0 by the tangential dashpots and Coulomb "
                                          "sliding of grain-grain and grain-intruder contacts"),
    "energy_dissipated_wall": ("J", "energy dissipated since t = 0 by every contact with a wall particle "
                                    "(grain-wall and intruder-wall, normal and tangential)"),
}
ATTRIBUTE_UNITS = {
    "intruder_radius": "m", "intruder_mass": "kg", "thickness": "m", "rho_bar": "kg m-2",
    "bed_width": "m", "bed_depth": "m", "bed_x_min": "m", "bed_x_max": "m",
    "penetration_depth_m": "m", "dt": "s", "output_fps": "Hz",
    # optional, written by dem.run
    "v0": "m s-1", "intruder_tail_length": "m", "k_n": "1", "mu": "1", "e_n": "1", "packing_fraction": "1",
    "wall_time_s": "s", "particle_steps_per_s": "s-1",
}
REQUIRED_ATTRS = ("intruder_radius", "rho_bar", "thickness")


def make_trajectory(time, *, radius, mass, kind, intruder=None, energy=None, attrs=None,
                    **per_particle_time) -> xr.Dataset:
    """Build a validated trajectory dataset.

    Parameters
    ----------
    time : array (nt,)
        Output times (s).
    radius, mass, kind : arrays (n,)
        Radii (m), masses (kg), kinds (0 grain, 1 wall).
    intruder : dict, optional
        Per-time intruder arrays keyed as in ``PER_TIME`` (missing ones are NaN).
    energy : dict, optional
        Per-time energy arrays (J) keyed as in ``ENERGY``; all of them or none.
    attrs : dict
        At least ``intruder_radius`` (m), ``rho_bar`` (kg/m^2), ``thickness`` (m).
    **per_particle_time : arrays (nt, n)
        ``x``, ``z``, ``v_x``, ``v_z`` required; ``omega``, ``angle``, ``force`` default 0.
    """
    time = np.atleast_1d(np.asarray(time, float))
    n = np.asarray(radius).size
    data = {}
    for name, (unit, ln) in PER_PARTICLE_TIME.items():
        val = per_particle_time.pop(name, None)
        if val is None:
            if name in ("x", "z", "v_x", "v_z"):
                raise FlowFieldError(f"trajectory needs {name} (time, particle).")
            val = np.zeros((time.size, n), np.float32)
        val = np.asarray(val)
        if val.shape != (time.size, n):
            raise FlowFieldError(f"trajectory {name} has shape {val.shape}, "
                                 f"expected (time, particle) = {(time.size, n)}.")
        data[name] = (("time", "particle"), val, {"units": unit, "long_name": ln})
    if per_particle_time:
        raise FlowFieldError(f"unknown trajectory variables {sorted(per_particle_time)}.")
    for name, (unit, ln), val in zip(PER_PARTICLE, PER_PARTICLE.values(), (radius, mass, kind)):
        val = np.asarray(val)
        if val.shape != (n,):
            raise FlowFieldError(f"trajectory {name} has shape {val.shape}, expected ({n},).")
        data[name] = (("particle",), val.astype(np.int8) if name == "kind" else val, {"units": unit, "long_name": ln})
    intruder = dict(intruder or {})
    for name, (unit, ln) in PER_TIME.items():
        val = np.asarray(intruder.pop(name, np.full(time.size, np.nan)), float)
        data[name] = (("time",), val, {"units": unit, "long_name": ln})
    if intruder:
        raise FlowFieldError(f"unknown intruder variables {sorted(intruder)}.")
    if energy:
        energy = dict(energy)
        missing = sorted(set(ENERGY) - set(energy))
        if missing:
            raise FlowFieldError(f"trajectory energy lacks {missing}: give all of compare.trajectory.ENERGY or none.")
        for name, (unit, ln) in ENERGY.items():
            val = np.asarray(energy.pop(name), float)
            if val.shape != time.shape:
                raise FlowFieldError(f"trajectory {name} has shape {val.shape}, expected (time,) = {time.shape}.")
            data[name] = (("time",), val, {"units": unit, "long_name": ln})
        if energy:
            raise FlowFieldError(f"unknown energy variables {sorted(energy)}.")
    ds = xr.Dataset(
        data,
        coords={"time": ("time", time, {"units": "s", "long_name": "time", "standard_name": "time"}),
                "particle": ("particle", np.arange(n, dtype=np.int32), {"units": "1", "long_name": "particle index"})},
    )
    ds["kind"].attrs.update(flag_values=np.array([KIND_GRAIN, KIND_WALL], np.int8), flag_meanings="grain wall")
    ds.attrs.update({"Conventions": "CF-1.10", "source": "dem", "intruder_shape": "disk",
                     "granflow_version": granflow_version(), "attribute_units": json.dumps(ATTRIBUTE_UNITS)})
    ds.attrs.update(attrs or {})
    return validate_trajectory(ds)


def validate_trajectory(ds: xr.Dataset) -> xr.Dataset:
    """Check a trajectory dataset; raise FlowFieldError saying what to fix."""
    for name in list(PER_PARTICLE_TIME) + list(PER_PARTICLE) + list(PER_TIME):
        if name not in ds.variables:
            raise FlowFieldError(f"not a granflow trajectory: variable {name!r} missing "
                                 "(write it with make_trajectory).")
        if "units" not in ds[name].attrs:
            raise FlowFieldError(f"trajectory variable {name!r} has no units.")
    for name in ENERGY:
        if name in ds.variables and ds[name].attrs.get("units") != "J":
            raise FlowFieldError(f"trajectory variable {name!r} must be in J (units attribute 'J').")
    for name in PER_PARTICLE_TIME:
        if ds[name].dims != ("time", "particle"):
            raise FlowFieldError(f"trajectory {name} has dims {ds[name].dims}; expected ('time', 'particle').")
    for key in REQUIRED_ATTRS:
        if key not in ds.attrs:
            raise FlowFieldError(f"trajectory attribute {key!r} ({ATTRIBUTE_UNITS[key]}) is missing.")
    t = ds["time"].values
    if t.size == 0:
        raise FlowFieldError("trajectory has no frames (its time axis is empty): nothing to coarse-grain or render; "
                             "rerun `granflow dem run` (an interrupted run continues with --resume).")
    if t.size > 1 and not np.all(np.diff(t) > 0):
        raise FlowFieldError("trajectory time must increase strictly.")
    return ds


def write_trajectory(ds: xr.Dataset, path):
    """Write a trajectory to netCDF4 atomically (``time`` unlimited, float32 states compressed)."""
    validate_trajectory(ds)
    enc = {name: {"zlib": True, "complevel": 1} for name in ds.data_vars}
    for name in PER_PARTICLE_TIME:
        enc[name]["chunksizes"] = (1, ds.sizes["particle"])
    for c in ds.coords:
        enc[c] = {"_FillValue": None}
    with atomic_path(path) as tmp:
        ds.to_netcdf(tmp, engine="netcdf4", format="NETCDF4", unlimited_dims=["time"], encoding=enc)
    return path


def open_trajectory(path, *, load: bool = False) -> xr.Dataset:
    """Open a trajectory file lazily (frames are read on demand) and validate it."""
    ds = open_netcdf(path, what="trajectory", hint="make one with `granflow dem run`", load=load)
    try:
        return validate_trajectory(ds)
    except FlowFieldError as exc:
        raise FlowFieldError(f"{path}: {exc}") from exc
