"""The paper's table: docs/physics.md §6's checklist from granflow's DEM, beside the paper's values.

    python benchmarks/paper.py [--size small|large] [--quick] [--work DIR] [--only NAME ...] [--progress]
    python benchmarks/paper.py --full [--quick] [--jobs 2] ...   (the full table: benchmarks/paper_full.py)

For the R = 6.35 cm scene in the three force models (linear frictional, Hertz frictional, linear
frictionless), and other radii for the collapse with R, each run's scene is derived from the
shipped one (dem/scenes/paper_*.toml) with ``Scene.replace``:

* a smaller bed (``--size``: small = 0.40 m x 0.45 m, large = 0.60 m x 0.70 m, instead of
  0.90 m x 0.70 m), so that the machine runs it in minutes; every run of one size shares one
  settled packing (prepared once with the linear frictional contact and passed to
  ``run_impact(packing=...)``), so the models and radii differ only in what they are meant to;
* softer grains, ``contact.v_f`` = 40 m/s instead of 300 m/s (v_f / v0 = 10; the paper: the flow
  field does not depend on the force law while v_f >> v0); the Hertz scene gets the same force at
  1 % compression as that linear one (dem.scene.stiffness_k_n);
* a lower impact speed, v0 = 2 m/s instead of 4 m/s: at 4 m/s on these soft grains (v0 / v_f = 1/10)
  the grains under the intruder overlapped by 10 % of a diameter and the engine stopped the run as a
  blow-up; v0 / v_f = 1/20 is the demo's ratio (A = u / v is normalised by the speed);
* a shorter preparation: 2 vibration cycles (0.067 s at 30 Hz, Gamma = 2) instead of 0.3 s, a
  settling criterion of 0.01 m/s instead of 0.005 m/s, and a softer preparation stiffness
  (k_n = 2e4; the bed is re-stiffened to the run's k_n in stages by dem.prepare).

Each trajectory is coarse-grained on a bed grid of spacing half a mean grain diameter
(``coarse_grain(traj, dx=d/2)``, default kernel width d), over the frames where the intruder moves
faster than 10 % of v0, and reduced by ``compare.metrics.analyse``.  Writes
benchmarks/results/paper.md (the table, the command at its top, what was reduced and why, where
granflow disagrees with the paper) and paper.json (raw summaries, fits, wall times, load
averages).  Resumable: packings, trajectories (and interrupted runs, from their checkpoints) and
fields already in the work folder are reused.  ``--quick``: the linear R = 6.35 cm run only, on the
small bed (a smoke run; its table goes to the work folder, not to results/).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np
from _common import RESULTS, WORK, fmt_value, loadavg, machine_info, read_json, write_json, write_results

from compare.metrics import PARAMETERS, analyse
from compare.netcdf import open_flowfield, write_flowfield
from dem.coarse_grain import coarse_grain
from dem.engine import BlowUpError
from dem.prepare import prepare
from dem.run import run_impact, salvage_parts
from dem.scene import load_scene
from dem.trajectory import open_trajectory

V_F = 40.0  # m/s, softened contact (shipped: 300)
V0 = 2.0  # m/s, impact speed (shipped: 4): keeps v0 / v_f = 1/20; at 4 m/s these soft grains overlap by > 10 % of d
PREP = {"gamma": 2.0, "frequency": 30.0, "vibration_time": 2 / 30.0, "settle_speed": 0.01,
        "max_settle_time": 0.6, "k_n": 2.0e4}
BEDS = {"small": {"width": 0.40, "depth": 0.45}, "large": {"width": 0.60, "depth": 0.70},
        # R = 3.18 cm in a bed as narrow in units of R as the small bed is for R = 6.35 cm (+-3.15 R):
        # separates the collapse with R from the confinement by the walls
        "narrow318": {"width": 0.20, "depth": 0.45}}
DURATION = 0.30  # s: cap of a run that stops when the intruder is at rest
LARGE_DURATION = 0.80  # s: the large bed is deep enough for the frictional intruder to stop
# runs of other sizes shown as extra columns of the small table: column name -> (size, run)
EXTRA = {"R318_linear_narrow": ("narrow318", "R318_linear"), "R635_linear_large": ("large", "R635_linear"),
         "R635_frictionless_large": ("large", "R635_frictionless")}
# (name, shipped scene, model label); the first of a size prepares the shared packing
RUNS = {
    "small": [("R635_linear", "paper_R635_linear", "linear, mu = 0.8"),
              ("R635_hertz", "paper_R635_hertz", "Hertz, mu = 0.8"),
              ("R635_frictionless", "paper_R635_frictionless", "linear, mu = 0"),
              ("R318_linear", "paper_R318_linear", "linear, mu = 0.8"),
              ("R318_frictionless", "paper_R318_frictionless", "linear, mu = 0")],
    "narrow318": [("R318_linear", "paper_R318_linear", "linear, mu = 0.8")],
    "large": [("R635_linear", "paper_R635_linear", "linear, mu = 0.8"),
              ("R635_hertz", "paper_R635_hertz", "Hertz, mu = 0.8"),
              ("R635_frictionless", "paper_R635_frictionless", "linear, mu = 0"),
              ("R318_linear", "paper_R318_linear", "linear, mu = 0.8"),
              ("R1015_linear", "paper_R1015_linear", "linear, mu = 0.8")],
}
PAPER = {  # docs/physics.md §6 / the paper
    "A_prime_rms_beneath": ("~0.1", 0.1),
    "A_prime_rms_max": ("< 0.2", 0.2),
    "correlation_time_s": ("~3 ms", 3e-3),
    "divergence_rms_over_shear_rms": ("~0 (within noise)", 0.0),
    "max_shear_rate_over_v": ("~20 /m", 20.0),
    "inertial_number": ("~0.09", 0.09),
    "xi_ar_over_R": ("0.25-0.7 (exp.); sims 0.45-1.3", None),
    "xi_br_over_R": ("~1.85 (exp.)", 1.85),
}


def agrees(key, value, row):
    """The paper's statement for ``key`` holds for ``value`` (approximate values: within a factor 1.5)."""
    if key == "divergence_rms_over_shear_rms":
        return row["divergence_zero_within_noise"]
    if value is None:
        return None
    if key == "A_prime_rms_max":
        return value < 0.2
    if key == "xi_ar_over_R":
        return 0.25 <= value <= 1.3  # experiments 0.25-0.7, the paper's simulations 0.45-1.3
    ref = PAPER[key][1]
    return ref / 1.5 <= value <= ref * 1.5


FIT_R = np.round(np.arange(1.25, 3.01, 0.25), 3)  # r / R of the collapse


def _log_entry(work, log, key, entry):
    """Add one entry to the work folder's log, merging with what parallel invocations wrote."""
    log.update(read_json(work / "log.json"))
    log[key] = entry
    write_json(work / "log.json", log, default=float)


def derived_scene(shipped: str, size: str):
    """The shipped paper scene with the reductions of this benchmark applied (see the module doc)."""
    sc = load_scene(shipped)
    return sc.replace(bed=BEDS[size], contact={"v_f": V_F}, preparation=PREP, intruder={"v0": V0},
                      run={"stop": "rest", "duration": DURATION if size != "large" else LARGE_DURATION})


def _locked(out):
    """True while another live process of this script is running ``out`` (parallel invocations)."""
    lock = out.with_name(out.name + ".lock")
    if not lock.exists():
        return False
    try:
        os.kill(int(lock.read_text()), 0)
    except (OSError, ValueError):
        return False
    return True


def run_all(size, names, work, log, *, progress):
    """Prepare the shared packing and run every DEM case of ``size`` (reusing what exists)."""
    runs = [r for r in RUNS[size] if names is None or r[0] in names]
    base = derived_scene(RUNS[size][0][1], size)
    key = f"{size}/packing"
    load0, t0 = loadavg(), time.perf_counter()
    pk = prepare(base, cache_dir=work / "packings", progress=progress)
    if not pk.attrs.get("cache_hit"):
        _log_entry(work, log, key, {"wall_s": time.perf_counter() - t0, "load_before": load0, "load_after": loadavg(),
                                    "n_grains": int((pk.kind == 0).sum()),
                                    "packing_fraction": float(pk.attrs["packing_fraction"]),
                                    "bed_depth_m": float(pk.attrs["bed_depth"])})
    paths = {}
    for name, shipped, _ in runs:
        out = work / size / f"{name}.nc"
        out.parent.mkdir(parents=True, exist_ok=True)
        paths[name] = out
        if out.exists() or _locked(out):
            continue
        scene = derived_scene(shipped, size)
        resume = (out.with_name(out.name + ".parts") / "checkpoint.npz").exists()
        if resume and f"{size}/{name}" in log and log[f"{size}/{name}"].get("stopped_by"):
            salvage_parts(out, stop=log[f"{size}/{name}"]["stopped_by"], wall=log[f"{size}/{name}"]["wall_s"])
            continue
        load0, t0 = loadavg(), time.perf_counter()
        lock = out.with_name(out.name + ".lock")
        lock.write_text(str(os.getpid()))
        stop = None
        try:
            run_impact(scene, out, packing=pk, progress=progress, resume=resume)
        except BlowUpError as exc:
            # e.g. an intruder that reaches the bottom of the reduced bed at speed: keep the frames
            # before it (they are good, the engine checked them) and say so in the table
            stop = str(exc).split(": ", 1)[-1].split(" The last good state")[0].strip()
            salvage_parts(out, stop=stop, wall=time.perf_counter() - t0)
        finally:
            lock.unlink(missing_ok=True)
        _log_entry(work, log, f"{size}/{name}", {"wall_s": time.perf_counter() - t0, "load_before": load0,
                                                 "load_after": loadavg(), "resumed": resume, "stopped_by": stop})
    return paths


def analyse_run(traj_path, field_path):
    """Coarse-grain (reused if on disk) and analyse one run; returns a JSON-able dict."""
    traj = open_trajectory(traj_path, load=True)
    v0 = float(traj.attrs["v0"])
    R = float(traj.attrs["intruder_radius"])
    vz = traj["intruder_v_z"].values
    fast = np.flatnonzero(vz >= 0.1 * v0)
    frames = slice(0, int(fast[-1]) + 2)  # contiguous: the correlation time needs consecutive frames
    d = float(2 * np.mean(traj["radius"].values[traj["kind"].values == 0]))
    t0 = time.perf_counter()
    if field_path.exists():
        field = open_flowfield(field_path)
        t_cg = None
    else:
        field = coarse_grain(traj, dx=0.5 * d, frames=frames)
        t_cg = time.perf_counter() - t0
        write_flowfield(field, field_path)
    t0 = time.perf_counter()
    an = analyse(field, label=traj_path.stem, r_over_R=FIT_R)
    t_an = time.perf_counter() - t0
    s = dict(an.summary)
    stop = str(traj.attrs.get("stop_reason", "?"))
    depth = float(traj.attrs["penetration_depth_m"])
    bed_depth = float(traj.attrs["bed_depth"])
    z_low = traj["intruder_z"].values + R
    t = traj["time"].values
    row = {"summary": s, "problems": an.problems, "stop_reason": stop, "final_depth_m": depth,
           "bed_depth_m": bed_depth, "bottomed": bool(depth > bed_depth - 2 * d),
           "time_end_s": float(t[-1]), "v_end": float(vz[-1]), "v0": v0, "R": R, "d_mean": d,
           "n_grains": int((traj["kind"].values == 0).sum()), "frames": int(traj.sizes["time"]),
           "frames_coarse_grained": frames.stop, "n_selected": int(an.steady.attrs["n_selected"]),
           "dt_s": float(traj.attrs["dt"]), "k_n": float(traj.attrs["k_n"]), "model": traj.attrs["model"],
           "mu": float(traj.attrs["mu"]), "engine_wall_s": float(traj.attrs.get("wall_time_s", np.nan)),
           "particle_steps_per_s": float(traj.attrs.get("particle_steps_per_s", np.nan)),
           "coarse_grain_s": t_cg, "analyse_s": t_an, "grid_spacing_m": float(field.attrs["grid_spacing"]),
           "depth_at_50ms_m": float(np.interp(0.05, t - t[0], z_low)),
           "depth_at_100ms_m": float(np.interp(0.10, t - t[0], z_low)),
           "depth_at_200ms_m": float(np.interp(0.20, t - t[0], z_low)) if t[-1] - t[0] >= 0.2 else None,
           "v_at_100ms": float(np.interp(0.10, t - t[0], vz)),
           "v_at_200ms": float(np.interp(0.20, t - t[0], vz)) if t[-1] - t[0] >= 0.2 else None}
    # shear rate against A'_rms (the paper: well correlated), over the nodes where both exist
    try:
        sh = an.kinematics["shear_rate"].values
        ap = an.steady["Ap_rms"].values
        ok = np.isfinite(sh) & np.isfinite(ap)
        row["corr_shear_Ap_rms"] = float(np.corrcoef(sh[ok], ap[ok])[0, 1]) if ok.sum() > 10 else None
    except (KeyError, ValueError):
        row["corr_shear_Ap_rms"] = None
    row["divergence_zero_within_noise"] = bool(an.kinematics.attrs.get("divergence_zero_within_noise", False))
    # the same run normalised by the local density instead of rho_bar: isolates the divergence that
    # d rho/dt puts into p / rho_bar (see the notes); a diagnostic, not the paper's definition
    local_path = field_path.with_name(field_path.stem + "_local.nc")
    if local_path.exists():
        fl = open_flowfield(local_path)
    else:
        fl = coarse_grain(traj, dx=0.5 * d, frames=frames, normalise="local")
        write_flowfield(fl, local_path)
    al = analyse(fl, label=traj_path.stem + "_local", r_over_R=FIT_R)
    row["local"] = {k: al.summary[k] for k in ("divergence_rms_over_shear_rms", "max_shear_rate_over_v",
                                               "inertial_number", "A_prime_rms_beneath", "xi_ar_over_R")}
    dec = an.decomposition
    row["fits"] = {"r_over_R": [float(q) for q in dec["r_over_R"].values]}
    for p in PARAMETERS:
        row["fits"][p] = [None if not np.isfinite(v) else float(v) for v in dec[p].values]
        row["fits"][p + "_err"] = [None if not np.isfinite(v) else float(v) for v in dec[p + "_err"].values]
    return row


def _f(x, fmt="{:.3g}"):
    return fmt_value(x, fmt)


def collapse(rows, names):
    """Max spread over the runs ``names`` (different radii) of each parameter at each r / R."""
    lin = {k: rows[k] for k in names if k in rows}
    if len(lin) < 2:
        return None
    out = {}
    rr = next(iter(lin.values()))["fits"]["r_over_R"]
    for p in PARAMETERS:
        spread = []
        for i in range(len(rr)):
            vals = [r["fits"][p][i] for r in lin.values() if r["fits"][p][i] is not None]
            errs = [r["fits"][p + "_err"][i] for r in lin.values() if r["fits"][p + "_err"][i] is not None]
            spread.append((max(vals) - min(vals), max(errs) if errs else None) if len(vals) == len(lin) else None)
        out[p] = spread
    return {"radii": list(lin), "r_over_R": rr, "spread": out}


COLLAPSES = {  # title: runs compared
    "same bed (0.40 m: +-3.15 R for R = 6.35 cm, +-6.3 R for R = 3.18 cm)": ["R635_linear", "R318_linear"],
    "same confinement in R (+-3.15 R: R = 3.18 cm in a 0.20 m bed)": ["R635_linear", "R318_linear_narrow"],
}


def _stop_label(row):
    """Why the run ended, in a few words."""
    import re

    stop = row["stop_reason"]
    if stop == "rest":
        return "at rest: final"
    if stop == "duration":
        return f"cap of {row['time_end_s'] * 1e3:.0f} ms, still at {row['v_end']:.2f} m/s: not final"
    mt = re.search(r"at t = ([0-9.eE+-]+) s", stop)
    mz = re.search(r"z = ([0-9.eE+-]+) m", stop)
    if mz and abs(float(mz.group(1)) - row["bed_depth_m"]) < 2 * row["d_mean"]:
        when = f" at {float(mt.group(1)) * 1e3:.0f} ms" if mt else ""
        return (f"reached the bottom{when}, engine stop; last saved frame at "
                f"{row['time_end_s'] * 1e3:.0f} ms, {row['v_end']:.2f} m/s: not final")
    return f"{stop[:80]}: not final"


def write_table(size, rows, log, argv, load_start, order, *, res=None, machine=None):
    """paper.md and paper.json in ``res`` (default benchmarks/results); ``machine``: machine_info() of
    the runs' machine (the saved one when the table is rewritten), its line goes under the table."""
    cmd = "python benchmarks/paper.py " + " ".join(argv)
    cols = {title: collapse(rows, names) for title, names in COLLAPSES.items()}
    cols = {k: v for k, v in cols.items() if v}
    data = {"command": cmd, "size": size, "bed": BEDS[size], "v_f": V_F, "preparation": PREP, "v0": V0,
            "runs": rows, "log": log, "collapse": cols, "load_at_start": load_start, "load_at_end": loadavg()}
    names = [n for n in order if n in rows]
    any_row = rows[names[0]]
    pk = log.get(f"{size}/packing", {})
    L = ["# The paper's checklist (docs/physics.md §6) from granflow's DEM", "",
         f"Made by `{cmd}`.", "",
         f"**Reduced size (say so):** bed {BEDS[size]['width']:.2f} m wide x {BEDS[size]['depth']:.2f} m deep "
         f"(paper 0.90 x 0.70 m) to fit the machine's time: {any_row['n_grains']} grains (full size ~24,000); "
         f"all runs of this table share one packing (linear frictional preparation, passed with `packing=`); the "
         f"extra columns `*_narrow` and `*_large` are the same protocol in the bed given in the 'bed' row, their own "
         f"packing (`--size narrow318` / `--size large --runs-only` first). "
         f"Softer grains: v_f = {V_F:.0f} m/s instead of 300 m/s (v_f / v0 = {V_F / any_row['v0']:.0f}, the "
         f"paper's condition v_f >> v0), collision time d / v_f = {any_row['d_mean'] / V_F * 1e6:.0f} us, "
         f"dt = {any_row['dt_s'] * 1e6:.2f} us. Shorter preparation: 2 vibration cycles (Gamma = 2, 30 Hz) "
         f"instead of 0.3 s, settled at 0.01 m/s instead of 0.005 m/s, prepared at k_n = 2e4 and re-stiffened. "
         f"Runs stop when the intruder is at rest or after {DURATION} s. **v0 = {any_row['v0']} m/s instead of 4 m/s**: "
         f"at 4 m/s (v0 / v_f = 1/10) the grains under the intruder overlapped by 10 % of d at 17 ms and the "
         f"engine stopped the run as a blow-up; v0 / v_f = 1/20 is the demo's ratio. A = u/v is normalised by the "
         f"intruder speed, so the steady field is comparable; penetration depths are not (and see below). "
         f"Intruders: bronze disks as shipped. Fields: `coarse_grain(traj, dx = d/2 = "
         f"{any_row['grid_spacing_m'] * 1e3:.2f} mm)`, kernel width d, frames with v > 0.1 v0; "
         f"`analyse` defaults (box -1.5R..+4R, +-3R; frames with v > 0.15 v0, intruder submerged).", "",
         "| quantity | paper | " + " | ".join(n.replace("_", " ") for n in names) + " | agrees (runs) |",
         "|---|---|" + "---|" * (len(names) + 1)]
    for key, (ptxt, _) in PAPER.items():
        cells = []
        for n in names:
            s = rows[n]["summary"]
            v = s.get(key)
            if key == "correlation_time_s":
                cells.append(_f(v and v * 1e3, "{:.2g} ms"))
            elif key.startswith("xi_") and v is not None:
                ci = s.get(key + "_ci") or [None, None]
                cells.append(f"{v:.2f} [{_f(ci[0], '{:.2f}')}, {_f(ci[1], '{:.2f}')}]")
            else:
                cells.append(_f(v))
        ok = [agrees(key, rows[n]["summary"].get(key), rows[n]) for n in names]
        L.append(f"| {key} | {ptxt} | " + " | ".join(cells) +
                 f" | {sum(bool(o) for o in ok)}/{sum(o is not None for o in ok)} |")
    for key in ("divergence_rms_over_shear_rms", "max_shear_rate_over_v", "inertial_number", "A_prime_rms_beneath"):
        L.append(f"| {key}, u = p / rho_local (diagnostic) | {PAPER[key][0]} | " +
                 " | ".join(_f(rows[n].get("local", {}).get(key)) for n in names) + " | |")
    L.append("| divergence zero within noise (computed) | yes | " +
             " | ".join("yes" if rows[n]["divergence_zero_within_noise"] else "no" for n in names) + " | |")
    L.append("| corr(shear rate, A'_rms) over the box | 'well correlated' | " +
             " | ".join(_f(rows[n]["corr_shear_Ap_rms"], "{:.2f}") for n in names) + " | |")
    L.append("| depth of the lowest point at the end (cm) | final: 42 (mu=0.8), 60 (mu=0), R = 6.35 cm, 4 m/s | " +
             " | ".join(_f(rows[n]["final_depth_m"] * 100, "{:.1f}") + f" ({_stop_label(rows[n])})"
                        for n in names) + " | |")
    L.append("| depth at 50 / 100 / 200 ms after the start (cm) | - | " +
             " | ".join(f"{rows[n]['depth_at_50ms_m'] * 100:.1f} / {rows[n]['depth_at_100ms_m'] * 100:.1f} / "
                        f"{_f(rows[n]['depth_at_200ms_m'] and rows[n]['depth_at_200ms_m'] * 100, '{:.1f}')}"
                        for n in names) + " | |")
    L.append("| intruder speed at 100 / 200 ms (m/s); at the end of the run | - | " +
             " | ".join(f"{rows[n]['v_at_100ms']:.2f} / {_f(rows[n]['v_at_200ms'], '{:.2f}')}; "
                        f"{rows[n]['v_end']:.2f} at {rows[n]['time_end_s'] * 1e3:.0f} ms" for n in names) + " | |")
    L.append("| frames selected for A | - | " + " | ".join(str(rows[n]["n_selected"]) for n in names) + " | |")
    def lk(n):
        return f"{EXTRA[n][0]}/{EXTRA[n][1]}" if n in EXTRA else f"{size}/{n}"

    L.append("| DEM wall time, s (load avg 1 min before) | - | " +
             " | ".join(_f(log.get(lk(n), {}).get("wall_s"), "{:.0f}") +
                        f" ({_f((log.get(lk(n), {}).get('load_before') or [None])[0], '{:.1f}')})"
                        for n in names) + " | |")
    L.append("| bed width (m), grains | 0.90, ~24,000 | " +
             " | ".join(f"{BEDS[EXTRA[n][0] if n in EXTRA else size]['width']:.2f} x "
                        f"{BEDS[EXTRA[n][0] if n in EXTRA else size]['depth']:.2f}, {rows[n]['n_grains']}"
                        for n in names) + " | |")
    L.append("| engine particle-steps/s | - | " + " | ".join(_f(rows[n]["particle_steps_per_s"]) for n in names) + " | |")
    L += ["", f"Packing: {_f(pk.get('wall_s'), '{:.0f}')} s wall (load {pk.get('load_before')}), "
          f"packing fraction {_f(pk.get('packing_fraction'), '{:.3f}')}, settled depth "
          f"{_f(pk.get('bed_depth_m'), '{:.3f}')} m (reused from the work folder when no time is given)."]
    pen = {n: rows[n] for n in names}
    for ka, kb in (("R635_linear", "R635_frictionless"), ("R318_linear", "R318_frictionless"),
                   ("R635_linear_large", "R635_frictionless_large")):
        a, b, R = pen.get(ka), pen.get(kb), ka.replace("_linear", "")
        if a and b:
            final = a["stop_reason"] == "rest" and b["stop_reason"] == "rest"
            L.append(f"Penetration with / without friction, {R}: {a['final_depth_m'] * 100:.1f} / "
                     f"{b['final_depth_m'] * 100:.1f} cm, ratio {b['final_depth_m'] / a['final_depth_m']:.2f} "
                     f"(paper, R = 6.35 cm, v0 = 4 m/s, full bed: 60 / 42 = 1.43)" +
                     ("" if final else " -- NOT final depths: depths reached when the runs ended (see the table), "
                      "so the ratio is not the paper's quantity") + ".")
    for title, col in cols.items():
        L += ["", f"**Collapse with R, {title}** (linear frictional runs {', '.join(col['radii'])}): largest "
              "difference between radii of each parameter at the same r/R (in brackets the larger fit "
              "uncertainty there).", "",
              "| r/R | " + " | ".join(PARAMETERS) + " |", "|---|" + "---|" * len(PARAMETERS)]
        for i, q in enumerate(col["r_over_R"]):
            L.append(f"| {q:g} | " + " | ".join(
                "-" if col["spread"][p][i] is None else
                f"{col['spread'][p][i][0]:.3f} ({_f(col['spread'][p][i][1], '{:.3f}')})" for p in PARAMETERS) + " |")
    L += ["", "Fit parameters against r/R (value +- standard error):", "",
          "| run | r/R | " + " | ".join(PARAMETERS) + " |", "|---|---|" + "---|" * len(PARAMETERS)]
    for n in names:
        f = rows[n]["fits"]
        for i, q in enumerate(f["r_over_R"]):
            if q in (1.5, 2.0, 3.0):
                L.append(f"| {n} | {q:g} | " + " | ".join(
                    f"{_f(f[p][i], '{:.3f}')} +- {_f(f[p + '_err'][i], '{:.3f}')}" for p in PARAMETERS) + " |")
    probs = [(n, p) for n in names for p in rows[n]["problems"]]
    if probs:
        L += ["", "What analyse could not compute:", ""] + [f"- {n}: {p}" for n, p in probs]
    L += ["", NOTES.strip()]
    return write_results("paper", L, data, default=float, machine=machine, results=res)


NOTES = """
## Where granflow disagrees with the paper, and why I think it does

Written from the runs of 13 Dec 2026 (numbers rounded; a rerun differs by the run-to-run scatter, about
0.05-0.08 in a fit parameter, see pipeline_cost.md).

- **Divergence, shear rate and I agree** once the kinematics leave out the layer next to the intruder
  (compare.kinematics, since 13 Dec 15:32: a smoothing length of the coarse-graining plus one node): div/shear
  ~0.1-0.15, zero within noise in 6 of 8 runs; max shear rate / v 18-30 /m (paper ~20); I 0.075-0.12
  (paper 0.09). Within a kernel width of the rim, u = p / rho_bar is not divergence-free: mass conservation
  gives div(p / rho_bar) = (v / rho_bar) d rho/dz in the frame of the intruder, and the kernel smears the
  intruder's empty disk into a density step. Before that exclusion the ratio was ~1 and the maximum shear rate
  ~31 /m; the diagnostic rows (u = p / rho_local) show the same cure from the other side.
- **|A'| beneath the intruder ~0.2 with friction (paper ~0.1), ~0.13 without; its maximum 0.17-1 (paper < 0.2).**
  The DEM field keeps grain-scale fluctuations that PIV windows of several grains average out (kernel width d,
  grid d/2); the largest values sit at the rim and, in the large bed's late frames, near the free surface, where
  few grains fill a kernel. Frictionless beds fluctuate less (no stick-slip of force chains; a guess).
  benchmarks/closure.py compares the PIV and the coarse-grained fields of the same grains, the place to measure
  how much the windows average out.
- **xi_br/R ~0.5 for R = 6.35 cm in the 0.40 m bed (paper 1.85; none fitted for the linear run), 1.0-1.1 in the
  0.60 m bed, 1.4-1.7 for R = 3.18 cm.** With walls at +-3.15 R, b_r - 1 falls to ~0 (even below) by 3R, so its
  fitted decay is short; R = 3.18 cm in a bed as narrow in R gives no fit either. Confinement, not R.
- **The collapse with R holds once the walls are as far in units of R; in the same bed it fails in a_theta.**
  In the 0.40 m bed, R = 3.18 and 6.35 cm differ by up to ~0.3-0.46 in a_theta at the same r/R
  (a_theta(1.5R) ~1.36 vs ~1.75): the grains displaced by the large intruder must pass between it and walls 3R
  away, a strong tangential flow. With R = 3.18 cm in a 0.20 m bed (walls at +-3.15 R, like R = 6.35 cm in the
  0.40 m bed), the four parameters agree within ~0.01-0.09 over 1.5-3 R, mostly within the fit uncertainties:
  the paper's collapse, and a warning that a narrow bed changes the field's angular part.
- **Force models: agreement.** Linear and Hertz frictional fields agree within the scatter (fit parameters
  within ~0.02-0.05, xi_ar/R 0.44 vs 0.48); without friction the radial parameters near the intruder change most
  (a_r(1.5R), b_r(1.5R) up), as the paper says friction mainly changes the radial decay.
- **Penetration.** The one final depth: R = 6.35 cm, frictional, 0.60 m x 0.70 m bed: at rest at ~53 cm after
  0.43 s (v0 = 2 m/s; the paper: 42 cm at 4 m/s in the 0.90 m bed). Deeper at half the speed: the softer grains
  (v_f = 40 m/s), the shorter preparation (packing fraction 0.81-0.82) and the closer walls all plausibly weaken
  the static resistance that stops the intruder; which one dominates is not measured. In the 0.40 m x 0.45 m bed
  no depth is final: the frictional R = 6.35 cm runs still move at ~0.9 m/s at the 0.3 s cap (~39-40 cm), and
  without friction the intruder hardly decelerates (~2 m/s, drag ~ weight, like a heavy body in a fluid) until it
  meets the bottom, where the engine stops the run (overlap with the bottom wall > 0.1 d); the frames before are
  used. At equal times the frictionless intruder is deeper and faster (R = 6.35 cm: 21 vs 17 cm at 100 ms, 2.2 vs
  1.4 m/s), the paper's ordering. R = 3.18 cm: 26.6 cm (frictional, 0.06 m/s, essentially at rest) vs >= 42 cm
  (frictionless, bottomed): ratio >= 1.6 (paper, R = 6.35 cm: 60/42 = 1.43). Whether the paper's frictionless
  intruder was stopped by its bed's bottom (60 cm + R is within ~1 R of it) I cannot tell from here; in our
  0.60 m x 0.70 m bed the frictionless R = 6.35 cm intruder speeds up to ~2.5 m/s and reaches the bottom (67 cm
  at its last saved frame) while the frictional one stops at ~53 cm: ratio >= 1.26.
- **v0 = 2 m/s, not 4.** At 4 m/s on v_f = 40 m/s grains the engine stopped the run (overlap 0.1 d under the
  intruder at 17 ms); the paper's speed needs v_f >= 80 m/s, twice the steps, and the 0.70 m bed: ~10-20 min a run
  on this machine when it is quiet (the 16,000-grain packing took 5.6 min at load ~3; the 6,900-grain one 23 min
  at load ~6).
"""


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    if "--full" in argv:  # the full table with seed spreads (and its --quick proof): benchmarks/paper_full.py
        import paper_full

        return paper_full.main(argv)
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--size", choices=sorted(BEDS), default="small")
    ap.add_argument("--quick", action="store_true", help="the linear R = 6.35 cm run only, small bed")
    ap.add_argument("--only", nargs="*", help="run names to do (default all of the size)")
    ap.add_argument("--work", default=str(WORK / "paper"))
    ap.add_argument("--progress", action="store_true", help="tqdm bars")
    ap.add_argument("--runs-only", action="store_true", help="DEM runs only, no analysis or table (use it for "
                    "the sizes other than small: their runs appear as extra columns of the small table)")
    ap.add_argument("--table-only", action="store_true", help="rewrite paper.md from results/paper.json")
    args = ap.parse_args(argv)
    if args.table_only:
        data = json.loads((RESULTS / "paper.json").read_text())
        rows = data["runs"]
        order = [r[0] for r in RUNS[data["size"]]] + [n for n in EXTRA if n in rows]
        print(write_table(data["size"], rows, data["log"], data["command"].split()[2:], data["load_at_start"], order,
                          machine=data.get("machine")))
        return
    size = "small" if args.quick else args.size
    names = ["R635_linear"] if args.quick else args.only
    work = Path(args.work)
    work.mkdir(parents=True, exist_ok=True)
    load_start = loadavg()
    log = read_json(work / "log.json")
    paths = run_all(size, names, work, log, progress=args.progress)
    if args.runs_only:
        return
    rows = {}
    order = [r[0] for r in RUNS[size]]
    for name in order:
        if name not in paths or not paths[name].exists():
            continue  # not run (--only) or being run by another invocation
        rows[name] = analyse_run(paths[name], work / size / f"{name}_field.nc")
        print(json.dumps({name: rows[name]["summary"]}, default=float), flush=True)
    for col, (sz, run) in EXTRA.items():  # e.g. the confinement-matched R = 3.18 cm run
        extra = work / sz / f"{run}.nc"
        if size == "small" and names is None and extra.exists():
            rows[col] = analyse_run(extra, work / sz / f"{run}_field.nc")
            order.append(col)
    # a smoke run or a partial set must not overwrite the full table
    partial = args.quick or names is not None
    print(write_table(size, rows, log, argv, load_start, order, res=work if partial else None, machine=machine_info()))
    if partial:
        print(f"(partial run: table written to {work}/paper.md, not to benchmarks/results/)")


if __name__ == "__main__":
    main()
