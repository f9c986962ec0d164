"""A DEM scene matched to a processed experiment (``granflow dem match EXP.nc -o SCENE.toml``).

What the experiment measures is taken from it: the intruder radius (the FlowField's
``intruder_radius``), the impact speed (the tracked per-frame speed at impact), the output
frame rate (``fps``), and a lower bound on the bed's width and depth (the extent of the
field where grains were measured).  Everything else is docs/physics.md's experiment-matched
default, and the written file says so beside each key.
"""

from __future__ import annotations

import math

import numpy as np
import xarray as xr

from compare.field import Flag, FlowFieldError, validate
from dem.scene import Bed, Run, make_scene

__all__ = ["match_scene", "scene_toml"]


def _impact_speed(exp: xr.Dataset) -> tuple[float, str]:
    """Downward speed at impact (m/s) and where it came from.

    Before contact the intruder is in free fall, so its tracked centre obeys
    z = z0 + v t + g t^2 / 2 exactly: a least-squares fit of the pre-contact frames gives the
    impact speed without the end effects of the smoothed per-frame speed, which also smears
    the sharp deceleration at first contact.
    """
    g = 9.81
    R = float(exp.attrs["intruder_radius"])
    if "frame_intruder_z" in exp:
        t = exp["frame_time"].values
        z = exp["frame_intruder_z"].values
        ok = np.isfinite(z)
        before = ok & (z + R < 0)
        if before.sum() >= 3:
            tb, zb = t[before], z[before] - 0.5 * g * t[before] ** 2
            slope, _ = np.polyfit(tb - tb[-1], zb, 1)
            return float(slope + g * tb[-1]), (f"free-fall fit of the {int(before.sum())} tracked frames before "
                                               f"contact (last at {tb[-1]:.6g} s)")
        v = exp["frame_intruder_v"].values
        touching = ok & np.isfinite(v) & (z + R >= 0)
        if touching.any():
            k = int(np.argmax(touching))
            return float(v[k]), f"tracked speed at first contact (frame time {float(t[k]):.6g} s)"
    v = exp["intruder_v"].values
    if np.isfinite(v).any():
        return float(np.nanmax(v)), "largest tracked speed over the field's pairs"
    raise FlowFieldError("the experiment has no finite intruder speed: track the intruder (granflow piv "
                         "--intruder-radius M) before matching a scene.")


def _measured_extent(exp: xr.Dataset) -> tuple[float, float]:
    """Width and depth (m) of the region where any vector was measured: a lower bound on the bed."""
    ok = (exp["flag"].values == Flag.OK).any(axis=0)
    if not ok.any():
        return 0.0, 0.0
    xs = exp["x"].values[ok.any(axis=0)]
    zs = exp["z"].values[ok.any(axis=1)]
    return float(xs.max() - xs.min()), float(max(zs.max(), 0.0))


def match_scene(exp: xr.Dataset, *, name: str = "matched"):
    """The scene matched to FlowField ``exp`` and the comment for each matched key.

    Returns
    -------
    scene : dem.scene.Scene
    notes : dict
        ``"section.key" -> comment`` saying where each value came from.
    """
    validate(exp)
    if "intruder_radius" not in exp.attrs or "intruder_v" not in exp:
        raise FlowFieldError("the experiment has no intruder variables: run `granflow piv` with "
                             "--intruder-radius M so the intruder is tracked, then match.")
    R = float(exp.attrs["intruder_radius"])
    v0, v_note = _impact_speed(exp)
    if not v0 > 0:
        raise FlowFieldError(f"tracked impact speed {v0:.3g} m/s is not downward; check the tracking.")
    width_seen, depth_seen = _measured_extent(exp)
    bed, run = Bed(), Run()
    depth_final = float(exp.attrs.get("penetration_depth_m", np.nan))
    # The box must hold what the camera saw; the defaults (0.90 m x 0.70 m) already exceed the paper's field of view.
    width = max(bed.width, math.ceil(width_seen * 100) / 100)
    need = max(depth_seen, depth_final if np.isfinite(depth_final) else 0.0) + 4 * R
    depth = max(bed.depth, math.ceil(need * 100) / 100)
    fps = float(exp.attrs.get("fps", run.output_fps))
    raw = {
        "bed": {"width": width, "depth": depth},
        "intruder": {"radius": R, "v0": round(v0, 4)},
        "run": {"output_fps": fps},
    }
    notes = {
        "bed.width": (f"m: docs/physics.md default {bed.width} m" if width == bed.width
                      else "m: the measured field's width")
        + f" (grains measured across {width_seen:.3f} m)",
        "bed.depth": (f"m: docs/physics.md default {bed.depth} m" if depth == bed.depth else "m: measured depth + 4 R")
        + f" (grains measured to {depth_seen:.3f} m)",
        "intruder.radius": "m: the experiment's intruder_radius",
        "intruder.v0": f"m/s: {v_note}",
        "run.output_fps": "Hz: the camera's frame rate, so the fields share time steps",
    }
    scene = make_scene(raw, name=name)
    return scene, notes


_DEFAULT_NOTES = {
    "bed.diameters": "m: bidisperse 4.3 / 6.0 mm (docs/physics.md §1, chosen; mean d ~ 5 mm: paper)",
    "bed.fractions": "equal numbers (docs/physics.md §1)",
    "bed.thickness": "m: PSM-1 sheet (docs/physics.md §1, chosen to match the paper's 0.1 g grain)",
    "bed.density": "kg m-3: PSM-1 (docs/physics.md §1)",
    "contact.model": "linear; 'hertz' for the paper's Hertzian runs",
    "contact.e_n": "paper: grain-grain and grain-intruder restitution",
    "contact.mu": "paper: grain-grain and grain-intruder friction (Puckett 2013)",
    "contact.v_f": "m/s: force speed ~ 300 m/s >> v0 (paper, Clark 2015); softer is faster, see benchmarks",
    "walls.e_n": "paper: very inelastic wall particles",
    "walls.mu": "paper: very frictional wall particles",
    "intruder.shape": "disk (or 'ogive': circular nose with a rectangular tail)",
    "intruder.density": "kg m-3: bronze (docs/physics.md §1)",
    "intruder.thickness": "m: docs/physics.md §1, chosen",
    "preparation.gamma": "vibration Gamma = a w^2 / g in [1, 5]; the paper finds no dependence",
    "run.dt_fraction": "time step / collision time of the stiffest contact (docs/physics.md §2)",
    "run.stop": "run until the intruder is at rest",
}


def _toml_value(v) -> str:
    if isinstance(v, str):
        return f'"{v}"'
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (tuple, list)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return repr(float(v)) if isinstance(v, float) else repr(v)


def scene_toml(scene, notes: dict, *, header: str = "") -> str:
    """The TOML text of ``scene`` with a comment on every key written."""
    sections = {"bed": scene.bed, "contact": scene.contact, "walls": scene.walls, "intruder": scene.intruder,
                "preparation": scene.preparation, "run": scene.run}
    keep = {"bed": ("width", "depth", "diameters", "fractions", "thickness", "density"),
            "contact": ("model", "e_n", "mu", "v_f"),
            "walls": ("e_n", "mu"),
            "intruder": ("shape", "radius", "density", "thickness", "v0"),
            "preparation": ("seed", "gamma", "frequency"),
            "run": ("dt_fraction", "output_fps", "stop", "duration")}
    lines = [f"# {line}" for line in header.splitlines()] + [""] if header else []
    for sec, obj in sections.items():
        lines.append(f"[{sec}]")
        for key in keep[sec]:
            val = getattr(obj, key)
            if val is None:
                if (sec, key) == ("contact", "v_f"):
                    val = 300.0
                else:
                    continue
            note = notes.get(f"{sec}.{key}") or _DEFAULT_NOTES.get(f"{sec}.{key}", "docs/physics.md default")
            lines.append(f"{key} = {_toml_value(val)}  # {note}")
        lines.append("")
    return "\n".join(lines)
