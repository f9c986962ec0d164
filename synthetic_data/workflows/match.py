"""The ``granflow dem match`` workflow: a DEM scene TOML matched to a processed experiment (a PIV FlowField)."""

from __future__ import annotations

from pathlib import Path

from compare.netcdf import atomic_path, open_flowfield
from dem.match import match_scene, scene_toml

__all__ = ["match_experiment"]


def match_experiment(experiment, output):
    """Match a DEM scene to the PIV FlowField file ``experiment`` and write it (atomically) to ``output``.

    Returns the matched :class:`dem.scene.Scene`.
    """
    exp = open_flowfield(experiment)
    scene, notes = match_scene(exp, name=Path(output).stem)
    text = scene_toml(scene, notes, header=f"DEM scene matched to {experiment} by granflow dem match.\n"
                      "Matched keys say where they came from; the rest are docs/physics.md defaults.")
    with atomic_path(output) as tmp:
        tmp.write_text(text)
    return scene
