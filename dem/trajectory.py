"""The DEM's trajectory output: the shared trajectory schema of :mod:`compare.trajectory`, re-exported.

The schema (variables, units, validation, writing and opening) lives in the contract layer so that every
producer of trajectories (``dem.run``, ``dem.lammps``, and grain tracking in ``piv.grains``) writes the
one format that ``dem.coarse_grain`` and the renderer read; ``dem`` code keeps importing it from here.
"""

from compare.trajectory import (  # noqa: F401 - re-exported
    ATTRIBUTE_UNITS,
    ENERGY,
    KIND_GRAIN,
    KIND_WALL,
    PER_PARTICLE,
    PER_PARTICLE_TIME,
    PER_TIME,
    REQUIRED_ATTRS,
    make_trajectory,
    open_trajectory,
    validate_trajectory,
    write_trajectory,
)

__all__ = ["ATTRIBUTE_UNITS", "ENERGY", "KIND_GRAIN", "KIND_WALL", "PER_PARTICLE", "PER_PARTICLE_TIME", "PER_TIME",
           "REQUIRED_ATTRS", "make_trajectory", "open_trajectory", "validate_trajectory", "write_trajectory"]
