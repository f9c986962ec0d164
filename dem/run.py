"""The impact run: the intruder starts just above the settled bed at v0; states are written at
the output frame rate to the trajectory netCDF of dem/trajectory.py, with the energy budget of
each frame (dem.engine.Engine.energies, J).

Frames are written in chunks, each chunk an atomic part file in ``OUTPUT.parts/`` with an atomic
checkpoint of the full engine state beside it; ``resume=True`` restarts from the last checkpoint
and continues bit for bit, once the checkpoint's record of the scene, packing and code matches
this run (a difference is named, not mixed in).  A run without ``resume`` refuses to discard the
parts of an interrupted one unless ``fresh=True``.  When the run ends the parts are joined into
``OUTPUT`` (atomically) and the parts folder is removed.  On a blow-up the parts and the last good
checkpoint stay on disk.  ``OUTPUT.lock`` keeps a second run off the same output.
"""

from __future__ import annotations

import json
import logging
import math
import shutil
import time as _time
import zipfile
from pathlib import Path

import numpy as np

from compare.netcdf import atomic_path
from compare.outputs import OutputError, ResumeError, check_output, code_digest, config_changes, output_lock
from compare.provenance import granflow_version
from dem.build import engine_for
from dem.engine import BlowUpError
from dem.prepare import prepare
from dem.scene import REST_FRAMES, G, Scene, load_scene, rest_count
from dem.stability import advice, choose_dt, largest_contact
from dem.trajectory import ENERGY, make_trajectory, write_trajectory

log = logging.getLogger(__name__)

ENERGY_TOL = 0.02  # allowed relative growth of kinetic + potential + elastic energy


def place_intruder(scene: Scene, pos, radius, kind) -> dict:
    """Intruder at x = 0 with its lowest point ``gap`` above the highest grain beneath it, moving down at v0."""
    R = scene.intruder.radius
    g = (kind == 0) & (np.abs(pos[:, 0]) < R + 2 * max(scene.bed.diameters))
    top = float((pos[g, 1] - radius[g]).min()) if g.any() else 0.0
    gap = scene.intruder.gap if scene.intruder.gap is not None else 0.5 * scene.d_mean
    return dict(x=0.0, z=top - gap - R, v_x=0.0, v_z=scene.intruder.v0, radius=R, mass=scene.intruder_mass,
                inertia=scene.intruder_inertia, shape=scene.intruder.shape, tail_length=scene.tail_length)


def frame_steps(scene: Scene) -> tuple[float, int]:
    """(dt, steps per output frame): dt is lowered so that frames fall exactly at the frame rate."""
    dt_max = choose_dt(scene)
    period = 1.0 / scene.run.output_fps
    n = max(1, int(math.ceil(period / dt_max - 1e-9)))
    return period / n, n


def _frame(eng):
    q = eng.q
    return {
        "x": eng.ordered("pos")[:, 0].astype(np.float32), "z": eng.ordered("pos")[:, 1].astype(np.float32),
        "v_x": eng.ordered("vel")[:, 0].astype(np.float32), "v_z": eng.ordered("vel")[:, 1].astype(np.float32),
        # internal angles turn from +x towards +z; the trajectory's are counterclockwise as viewed
        "omega": (-eng.ordered("w")).astype(np.float32), "angle": (-eng.ordered("ang")).astype(np.float32),
        "force": eng.ordered("fmag").astype(np.float32),
        "intruder": {"intruder_x": q[0], "intruder_z": q[1], "intruder_v_x": eng.u[0], "intruder_v_z": eng.u[1],
                     "intruder_angle": -q[2], "intruder_force_x": eng.ifrc[0], "intruder_force_z": eng.ifrc[1]},
        "energy": {"energy_" + k: v for k, v in eng.energies().items()},
    }


def _energy(eng) -> float:
    return eng.kinetic_energy() + eng.potential_energy() + eng.elastic_energy()


def _atomic_npz(path, **arrays):
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            np.savez(fh, **arrays)


def _code_version() -> dict:
    return {"granflow": granflow_version(), "dem": code_digest(Path(__file__).parent)}


def load_checkpoint(path) -> tuple[dict, dict]:
    """(meta, engine state) of a checkpoint written by :func:`run_impact`, read without unpickling;
    :class:`compare.outputs.OutputError` naming the file if it is not one."""
    path = Path(path)
    fix = "pass --fresh to discard the interrupted run and start over"
    if not zipfile.is_zipfile(path):
        raise OutputError(f"{path}: not a readable granflow checkpoint (not an .npz archive); {fix}.")
    try:
        with np.load(path, allow_pickle=False) as z:
            st = {k: z[k] for k in z.files}
        meta = json.loads(str(st.pop("meta")))
    except ValueError as exc:
        if "allow_pickle" in str(exc):
            raise OutputError(f"{path}: holds a pickled Python object, which granflow never writes and will not "
                              f"load (it could run code); {fix}.") from None
        raise OutputError(f"{path}: not a granflow checkpoint ({exc}); {fix}.") from None
    except (OSError, KeyError, EOFError, zipfile.BadZipFile) as exc:
        raise OutputError(f"{path}: not a readable granflow checkpoint ({type(exc).__name__}: {exc}); {fix}.") \
            from None
    if not isinstance(meta, dict) or "frame" not in meta:
        raise OutputError(f"{path}: not a granflow checkpoint (no run state in its meta); {fix}.")
    return meta, st


def _check_resume(ckpt: Path, meta: dict, scene: Scene, packing_hash: str | None = None) -> None:
    """Refuse to resume a checkpoint made by another scene, packing or code, naming what changed."""
    old = meta.get("inputs")
    if not isinstance(old, dict):
        raise ResumeError(f"{ckpt}: no record of the scene, packing and code that made it (written by an older "
                          "granflow), so the run cannot be checked: pass --fresh to start over.")
    changes = config_changes(old.get("scene", {}), scene.config(), what="scene")
    changes += config_changes(old.get("code", {}), _code_version(), what="code")
    if packing_hash is not None and old.get("packing") != packing_hash:
        changes.append(f"packing {old.get('packing')} -> {packing_hash}")
    if changes:
        run = ckpt.parent.with_name(ckpt.parent.name.removesuffix(".parts"))
        raise ResumeError(f"cannot resume {run}: {'; '.join(changes)}. Resume with the scene, packing and "
                          "code the run started with, or pass --fresh to start over.")


def run_impact(scene, output, *, resume: bool = False, progress: bool = False, cache_dir=None,
               packing=None, max_frames: int | None = None, fresh: bool = False) -> Path:
    """Simulate the impact of ``scene`` and write its trajectory to ``output``.

    Parameters
    ----------
    scene : Scene or path
        The scene (or its TOML file).
    output : path
        Trajectory netCDF to write (dem/trajectory.py schema); not the scene file, not a folder;
        locked (``OUTPUT.lock``) while the run lasts.
    resume : bool
        Continue from the checkpoint in ``OUTPUT.parts/`` of an interrupted run (refused, naming
        the change, if the scene, packing or code differ from the run's).
    progress : bool
        tqdm bar with simulated time, steps/s, intruder depth and speed.
    cache_dir : path, optional
        Packing cache (see :func:`dem.prepare.prepare`).
    packing : Packing, optional
        Use this settled bed instead of preparing one.
    max_frames : int, optional
        Stop after this many frames (tests; interrupted runs).  The parts stay, ``output`` is not
        written, and ``resume=True`` continues.
    fresh : bool
        Discard the parts of an interrupted run and start over (without it, or ``resume``, a run
        whose ``OUTPUT.parts/`` holds finished parts is refused).

    Returns
    -------
    Path of the trajectory, or of the parts folder when stopped by ``max_frames``.
    """
    if resume and fresh:
        raise ValueError("give --resume (continue the interrupted run) or --fresh (discard it), not both.")
    if not isinstance(scene, Scene):
        scene = load_scene(scene)
    output = Path(output)
    check_output(output, kind="file", inputs=[("scene file", scene.path)])
    with output_lock(output):
        return _run_impact(scene, output, resume=resume, fresh=fresh, progress=progress, cache_dir=cache_dir,
                           packing=packing, max_frames=max_frames)


def _run_impact(scene, output, *, resume, fresh, progress, cache_dir, packing, max_frames) -> Path:
    from tqdm.auto import tqdm

    parts = output.with_name(output.name + ".parts")
    ckpt = parts / "checkpoint.npz"
    if resume and not ckpt.exists():
        raise FileNotFoundError(f"{ckpt}: no checkpoint to resume from; run without --resume.")
    if not resume and parts.exists():
        finished = sorted(parts.glob("part_*.nc"))
        if finished and not fresh:
            raise OutputError(f"{parts}/ holds {len(finished)} finished part(s) of an interrupted run: pass --resume "
                              "to continue it, or --fresh to discard them and start over.")
        shutil.rmtree(parts)
    meta = {}
    if resume:
        meta, st = load_checkpoint(ckpt)
        _check_resume(ckpt, meta, scene)  # before preparing: another scene would prepare another bed
    parts.mkdir(parents=True, exist_ok=True)
    pk = packing if packing is not None else prepare(scene, cache_dir=cache_dir, progress=progress)
    dt, nper = frame_steps(scene)
    intr = place_intruder(scene, pk.pos, pk.radius, pk.kind)
    eng = engine_for(scene, pk.pos, pk.vel, pk.radius, pk.kind, intruder=intr, omega=pk.omega, sleep_every=nper)
    eng.dt = dt
    eng.prm[0] = dt
    mobile = pk.kind == 0
    packing_hash = str(pk.attrs.get("hash", ""))
    if resume:
        _check_resume(ckpt, meta, scene, packing_hash)
        eng.load_state(st)
        frame = int(meta["frame"])
        for stale in parts.glob("part_*.nc"):  # written after the checkpoint by the run that died: redone
            if stale.name >= f"part_{int(meta['chunks']):05d}.nc":
                stale.unlink()
        log.info("%s: resuming at frame %d (t = %.4g s)", scene.name, frame, eng.time)
    else:
        frame = 0
        meta = {"frame": 0, "e0": _energy(eng), "ke0": eng.kinetic_energy(), "rest_frames": 0, "chunks": 0,
                "touched": False,
                "inputs": {"scene": scene.config(), "packing": packing_hash, "code": _code_version()}}
        _atomic_npz(ckpt, meta=np.array(json.dumps(meta)), **eng.state_dict())  # the initial state is good
    duration = scene.run.duration
    n_total = int(math.floor(duration * scene.run.output_fps + 1e-9)) + 1
    escale = meta["ke0"] + abs(G * float(pk.mass[mobile].sum()) * scene.d_mean)
    bar = tqdm(total=n_total, initial=frame, desc=f"dem run {scene.name}", unit="frame", disable=not progress)
    buf = []
    t_wall, steps_done = _time.perf_counter(), 0
    stop_reason = "duration"
    try:
        while frame < n_total:
            if frame > 0:
                eng.step(nper, record=True)
                steps_done += nper
            else:
                eng.step(0, record=True)
            st = _frame(eng)
            st["time"] = eng.time
            buf.append(st)
            frame += 1
            bar.update()
            depth = eng.q[1] + scene.intruder.radius
            speed = float(np.hypot(eng.u[0], eng.u[1]))
            if progress:
                rate = steps_done / max(_time.perf_counter() - t_wall, 1e-9)
                bar.set_postfix_str(f"t={eng.time * 1e3:.1f} ms, {rate:.3g} steps/s, depth={depth * 100:.1f} cm, "
                                    f"v={speed:.2f} m/s")
            e = _energy(eng)
            if e > meta["e0"] + ENERGY_TOL * escale:
                c = largest_contact(eng)
                cause, text, fix = advice(eng, c, overlap=False)
                at = f"; the largest overlap is the {c.name()}" if c is not None else ""
                raise BlowUpError(f"DEM blow-up at t = {eng.time:.6g} s: energy grew from {meta['e0']:.4g} J to "
                                  f"{e:.4g} J (the system only dissipates){at}; {text}.", cause=cause, fix=fix,
                                  contact=c)
            meta["touched"] = bool(meta["touched"] or depth > 0)
            meta["rest_frames"] = rest_count(meta["rest_frames"], meta["touched"], speed, scene.run.rest_speed)
            at_rest = scene.run.stop == "rest" and meta["rest_frames"] >= REST_FRAMES
            limit = max_frames is not None and frame >= max_frames
            if len(buf) >= scene.run.frames_per_chunk or at_rest or limit or frame >= n_total:
                meta["frame"] = frame
                _write_part(parts / f"part_{meta['chunks']:05d}.nc", buf, scene, pk, eng, dt)
                meta["chunks"] += 1
                buf = []
                _atomic_npz(ckpt, meta=np.array(json.dumps(meta)), **eng.state_dict())
            if at_rest:
                stop_reason = "rest"
                break
            if limit:
                bar.close()
                return parts
    except BlowUpError as exc:
        bar.close()
        fix = scene_fix(scene, exc.fix)
        raise BlowUpError(f"{scene.path or scene.name}: {exc}{f' For this scene: {fix}.' if fix else ''} The last "
                          f"good state is in {ckpt} and the frames before it in {parts}/.", cause=exc.cause,
                          fix=exc.fix, contact=exc.contact) from None
    bar.close()
    wall = _time.perf_counter() - t_wall
    penetration = float(eng.q[1] + scene.intruder.radius)
    out = _join_parts(sorted(parts.glob("part_*.nc")), output, penetration=penetration, stop=stop_reason,
                      wall=wall, steps=steps_done, n=int(mobile.sum()))
    shutil.rmtree(parts)
    log.info("%s: %d frames, penetration %.4g m, %.3g s wall, %.3g particle-steps/s", scene.name, frame,
                penetration, wall, steps_done * mobile.sum() / max(wall, 1e-9))
    if eng.max_overlap is not None:
        log.info("%s: the largest overlap, to 25 %%, was %.3g of the smaller diameter (%s)", scene.name,
                 eng.max_overlap[0], eng.max_overlap[1].kind)
    return out


def scene_fix(scene: Scene, fix: dict) -> str:
    """A blow-up's fix (dem.stability.advice) as the scene key to set, e.g. "set [run] dt_fraction = 0.1"."""
    if "dt_fraction" in fix:
        return f"set [run] dt_fraction = {fix['dt_fraction']:.2g} (now {scene.run.dt_fraction:.3g})"
    if "stiffness_factor" not in fix:
        return ""
    f, c = fix["stiffness_factor"], scene.contact
    if c.k_n is not None:
        key, now, new = "k_n", c.k_n, c.k_n * f
    elif c.force_1pct is not None:
        key, now, new = "force_1pct", c.force_1pct, c.force_1pct * f
    else:  # k_n ~ v_f^2
        key, now = "v_f", c.v_f if c.v_f is not None else 300.0
        new = now * math.sqrt(f)
    return f"set [contact] {key} = {new:.3g} (now {now:.3g}; {key} sets the stiffness k)"


def _write_part(path, buf, scene, pk, eng, dt):
    time = np.array([b["time"] for b in buf])
    per = {name: np.stack([b[name] for b in buf]) for name in ("x", "z", "v_x", "v_z", "omega", "angle", "force")}
    intr = {name: np.array([b["intruder"][name] for b in buf]) for name in buf[0]["intruder"]}
    energy = {name: np.array([b["energy"][name] for b in buf]) for name in ENERGY}
    ds = make_trajectory(time, radius=pk.radius, mass=pk.mass, kind=pk.kind, intruder=intr, energy=energy,
                         attrs=trajectory_attrs(scene, pk, dt), **per)
    write_trajectory(ds, path)


def trajectory_attrs(scene: Scene, pk, dt: float) -> dict:
    """The attributes of the trajectory of ``scene`` run on packing ``pk`` with time step ``dt`` (s):
    shared by both engines (dem.lammps writes the same), so a reader cannot tell which one ran."""
    return {"engine": "granflow", "intruder_radius": scene.intruder.radius, "intruder_shape": scene.intruder.shape,
            "intruder_mass": scene.intruder_mass, "thickness": scene.bed.thickness,
            "rho_bar": float(pk.attrs["rho_bar"]), "bed_width": scene.bed.width,
            "bed_depth": float(pk.attrs["bed_depth"]), "bed_x_min": float(pk.attrs["bed_x_min"]),
            "bed_x_max": float(pk.attrs["bed_x_max"]), "dt": dt, "output_fps": scene.run.output_fps,
            "scene": scene.name, "config_hash": scene.hash(), "packing_hash": str(pk.attrs.get("hash", "")),
            "model": scene.contact.model, "mu": scene.contact.mu, "e_n": scene.contact.e_n, "k_n": scene.k_n,
            "v0": scene.intruder.v0, "intruder_tail_length": scene.tail_length,
            "packing_fraction": float(pk.attrs.get("packing_fraction", np.nan))}


def salvage_parts(output, *, stop: str, wall: float) -> Path:
    """Join the part files of a run the engine stopped (e.g. an intruder that reached the bottom)
    into ``output``; the penetration depth is the last saved frame's. The checkpoint is dropped.

    ``stop`` (text) and ``wall`` (s) become the trajectory's ``stop_reason`` and ``wall_time_s``.
    """
    import netCDF4

    output = Path(output)
    parts = output.with_name(output.name + ".parts")
    paths = sorted(parts.glob("part_*.nc"))
    if not paths:
        raise FileNotFoundError(f"{parts}: the run stopped ({stop}) before its first chunk was written.")
    with netCDF4.Dataset(paths[-1]) as last:
        penetration = float(last.variables["intruder_z"][-1]) + float(last.getncattr("intruder_radius"))
    out = _join_parts(paths, output, penetration=penetration, stop=f"engine stop: {stop}", wall=wall)
    shutil.rmtree(parts)
    return out


def _join_parts(paths, output, *, penetration, stop, wall, steps=None, n=None):
    """Concatenate the part files along time into ``output`` (atomic, streaming); the run's
    particle-steps/s when its steps and particle count are known."""
    import netCDF4

    with atomic_path(output) as tmp:
        shutil.copyfile(paths[0], tmp)
        with netCDF4.Dataset(tmp, "a") as dst:
            for p in paths[1:]:
                with netCDF4.Dataset(p) as src:
                    n0 = dst.dimensions["time"].size
                    nt = src.dimensions["time"].size
                    for name, var in src.variables.items():
                        if var.dimensions and var.dimensions[0] == "time":
                            dst.variables[name][n0:n0 + nt] = var[:]
            dst.setncattr("penetration_depth_m", penetration)
            dst.setncattr("stop_reason", stop)
            dst.setncattr("wall_time_s", wall)
            if steps is not None:
                dst.setncattr("particle_steps_per_s", steps * n / max(wall, 1e-9))
    return Path(output)
