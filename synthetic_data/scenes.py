"""Built-in test scenes: small seeded trajectories that need no DEM run.

``demo-scene``: a random dense packing of the docs/physics.md disks (4.3 and 6.0 mm) filling the
default camera's view below the free surface, struck by the default bronze disk intruder
(R = 6.35 cm) entering at 4 m/s and decelerating uniformly.  The grains move with the
potential (dipole) flow of a cylinder moving through a fluid, integrated with RK4 sub-steps,
plus a small seeded spin each; their load grows with the local flow speed, so fringes light
up around the intruder.  It is a kinematic stand-in for DEM (no contacts, no gravity), good
for exercising rendering, PIV and the file formats end to end, not for physics.
``demo-ogive`` is the same with the R = 4.65 cm ogive.
"""

from __future__ import annotations

import numpy as np

from .camera import DEFAULT_CAMERA, Camera
from .packing import random_packing

__all__ = ["SCENES", "scene_trajectory", "demo_trajectory"]

THICKNESS = 3.18e-3          # m, grain thickness (docs/physics.md)
GRAIN_DENSITY = 1200.0       # kg m-3 (docs/physics.md)
D_SMALL, D_LARGE = 4.3e-3, 6.0e-3   # m


def _dipole(x, z, cx, cz, radius, v):
    """Lab-frame fluid velocity (m/s) around a cylinder at (cx, cz) m moving down at v m/s."""
    q = (x - cx) + 1j * (z - cz)
    e = 1j                                   # motion along +z (down)
    with np.errstate(divide="ignore", invalid="ignore"):
        w = np.conj(v * radius ** 2 / (q / e) ** 2) * e
    w = np.where(np.abs(q) < radius, v * e, w)   # inside: moves with the body
    return w.real, w.imag


def demo_trajectory(n_frames=40, *, seed=0, camera: Camera = DEFAULT_CAMERA, v0=4.0, intruder_radius=0.0635,
                    shape="disk", deceleration=60.0, load_scale=15.0, spin=30.0, substeps=4):
    """A seeded kinematic impact trajectory (dem/trajectory.py schema) framed by ``camera``.

    Parameters
    ----------
    n_frames : int
        Output frames, at the camera's frame rate.
    seed : int
        Seed of the packing, grain orientations and spins.
    camera : Camera
        The packing fills its view (plus a margin) below z = 0.
    v0 : float
        Impact speed (m/s), downward.
    intruder_radius : float
        Intruder radius (m); the centre starts at z = -radius (touching the surface).
    shape : {"disk", "ogive"}
        Intruder shape.
    deceleration : float
        Constant deceleration of the intruder (m/s^2) until it stops.
    load_scale : float
        Load (N) on a grain moving at the intruder's speed; loads scale as (|u| / v)^2.
    spin : float
        Standard deviation of the grains' random spin rates (rad/s).
    substeps : int
        RK4 sub-steps per frame for advecting the grains.
    """
    from compare.trajectory import KIND_GRAIN, make_trajectory

    if int(n_frames) != n_frames or n_frames < 1:
        raise ValueError(f"n_frames={n_frames!r} must be a whole number >= 1.")
    if not (np.isfinite(v0) and v0 > 0 and intruder_radius > 0 and deceleration >= 0):
        raise ValueError("v0 (m/s) and intruder_radius (m) must be > 0, deceleration (m/s^2) >= 0.")
    rng = np.random.default_rng(seed)
    margin = 0.02
    x0, z_top = camera.m_from_px(0, 0)
    x1, z1 = camera.m_from_px(camera.width_px - 1, camera.height_px - 1)
    x0, x1, z1 = x0 - margin, x1 + margin, z1 + margin
    width, depth = x1 - x0, z1
    x, z, r = random_packing(width, depth + 0.01, mean_diameter=0.5 * (D_SMALL + D_LARGE),
                             seed=int(rng.integers(2 ** 31)), size_ratio=D_LARGE / D_SMALL, packing_fraction=0.8)
    # drop grains poking above the free surface z = 0 (the periodic packing is cut there)
    z = z - 0.01
    keep = z - r >= 0.0
    x, z, r = x[keep] + x0, z[keep], r[keep]
    n = x.size
    mass = GRAIN_DENSITY * THICKNESS * np.pi * r ** 2
    angle0 = rng.uniform(-np.pi, np.pi, n)
    omega = spin * rng.standard_normal(n)
    dt = 1.0 / camera.fps
    t = np.arange(int(n_frames)) * dt

    def speed(tt):
        return np.maximum(v0 - deceleration * tt, 0.0)

    def centre(tt):
        ts = np.minimum(tt, v0 / deceleration) if deceleration > 0 else tt
        return -intruder_radius + v0 * ts - 0.5 * deceleration * ts ** 2

    def vel(px, pz, tt):
        return _dipole(px, pz, 0.0, centre(tt), intruder_radius, speed(tt))

    nt = t.size
    X = np.empty((nt, n))
    Z = np.empty((nt, n))
    VX = np.empty((nt, n))
    VZ = np.empty((nt, n))
    px, pz = x.copy(), z.copy()
    h = dt / substeps
    for k in range(nt):
        X[k], Z[k] = px, pz
        VX[k], VZ[k] = vel(px, pz, t[k])
        if k == nt - 1:
            break
        for s in range(substeps):
            tt = t[k] + s * h
            k1 = vel(px, pz, tt)
            k2 = vel(px + 0.5 * h * k1[0], pz + 0.5 * h * k1[1], tt + 0.5 * h)
            k3 = vel(px + 0.5 * h * k2[0], pz + 0.5 * h * k2[1], tt + 0.5 * h)
            k4 = vel(px + h * k3[0], pz + h * k3[1], tt + h)
            px = px + h / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
            pz = pz + h / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
    ANG = angle0[None, :] + omega[None, :] * t[:, None]
    v_int = speed(t)
    with np.errstate(invalid="ignore", divide="ignore"):
        rel = np.where(v_int[:, None] > 0, np.hypot(VX, VZ) / v_int[:, None], 0.0)
    force = load_scale * rel ** 2
    intruder = {"intruder_x": np.zeros(nt), "intruder_z": centre(t), "intruder_v_x": np.zeros(nt),
                "intruder_v_z": v_int, "intruder_angle": np.zeros(nt),
                "intruder_force_x": np.zeros(nt), "intruder_force_z": np.zeros(nt)}
    area = np.pi * np.sum(r ** 2)
    attrs = {"intruder_radius": float(intruder_radius), "intruder_shape": shape,
             "intruder_mass": float(8800.0 * 6.35e-3 * np.pi * intruder_radius ** 2),
             "thickness": THICKNESS, "rho_bar": float(mass.sum() / (width * depth)),
             "bed_width": float(width), "bed_depth": float(depth), "bed_x_min": float(x0), "bed_x_max": float(x1),
             "output_fps": camera.fps, "scene": "demo-ogive" if shape == "ogive" else "demo-scene",
             "packing_fraction": float(area / (width * depth)), "kinematic_stand_in": "potential flow, not DEM"}
    return make_trajectory(t, radius=r, mass=mass, kind=np.full(n, KIND_GRAIN, np.int8), intruder=intruder,
                           attrs=attrs, x=X.astype(np.float32), z=Z.astype(np.float32), v_x=VX.astype(np.float32),
                           v_z=VZ.astype(np.float32), omega=np.broadcast_to(omega, (nt, n)).astype(np.float32),
                           angle=ANG.astype(np.float32), force=force.astype(np.float32))


SCENES = {
    "demo-scene": lambda **kw: demo_trajectory(**kw),
    "demo-ogive": lambda **kw: demo_trajectory(shape="ogive", intruder_radius=0.0465, **kw),
}


def scene_trajectory(name, **kwargs):
    """The trajectory of a built-in scene by name (see ``SCENES``); keyword arguments go to its builder."""
    if name not in SCENES:
        raise ValueError(f"unknown scene {name!r}: built-in scenes are {sorted(SCENES)} "
                         "(or give a trajectory .nc file).")
    return SCENES[name](**kwargs)
