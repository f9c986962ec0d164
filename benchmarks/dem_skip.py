"""Skipping what a scene does not need (issue 17): sleeping grains, no tangential history at mu = 0, and the
Verlet skin, each switch on and off, with its cost and its effect on the intruder against the seed spread.

For each scene (demo, 2,299 grains; ``bed6k``: 6,131 grains, 0.50 x 0.32 m, the paper's stiffness v_f = 300
m/s, the R = 3.18 cm bronze disk at 4 m/s) the same prepared bed is struck in every case, on one thread:

- ``base``: every switch as shipped; ``seed k``: base with every grain's velocity perturbed by a Gaussian of
  ``--perturb`` m/s (seeded, as benchmarks/lammps_crosscheck.py): their s.d. is the spread;
- ``sleep``: ``[run] sleep = "on"`` with its default thresholds (and any ``--sleep`` variants);
- ``mu0 ...``: grains and walls at mu = 0 with the tangential history compiled in (friction=True) or out
  (False, what such a scene runs), and the shipped frictionless variant (grains 0, walls 0.9) with the
  history on every pair (grain_friction=True, before) and on the wall pairs only (what it runs now);
- ``skin s``: the Verlet skin at s d (base: 0.3 d).

Per case: wall and CPU time of the steps (the first call, JIT compile or cache load, apart), particle-steps/s,
rebuilds, frozen grains, and the intruder's depth and speed at fixed times against base's, in units of the
spread.  Cases are cached in benchmarks/_work/dem_skip/ (``--fresh`` reruns them); the table is
benchmarks/results/dem_skip.md/.json.  The machine is shared: timings say its load.

    nice -n 10 python benchmarks/dem_skip.py [--scenes demo bed6k] [--seeds 2] [--ms 60]
"""

from __future__ import annotations

import argparse
import math
import time

import _common as C
import numpy as np

from dem.build import engine_for
from dem.prepare import Packing, prepare
from dem.run import frame_steps, place_intruder
from dem.scene import load_scene, make_scene

WORK = C.WORK / "dem_skip"
TIMES_MS = (5, 10, 20, 40, 60, 100, 200)
SKINS = (0.1, 0.2, 0.45, 0.6)


def bed6k():
    """The mid-size bed: the paper's R = 3.18 cm linear scene in a 0.50 x 0.32 m box (6,131 grains)."""
    raw = load_scene("paper_R318_linear").config()
    raw["bed"].update(width=0.50, depth=0.32)
    return make_scene(raw, name="skip_bed")


def impact(sc, pk, frames, *, sigma=0.0, seed=0, friction=None, grain_friction=None):
    """Strike ``pk`` with ``sc`` for ``frames`` output frames on one thread: per-frame depth (m), speed (m/s)
    and frozen grains, with the timings."""
    vel = pk.vel.copy()
    g = pk.kind == 0
    if sigma:
        vel[g] += np.random.default_rng(seed).normal(scale=sigma, size=(int(g.sum()), 2))
    dt, nper = frame_steps(sc)
    t0, c0 = time.perf_counter(), time.process_time()
    if sc.run.sleep == "on":  # the check's kernels compiled (or loaded) here, not in the timed frames
        warm = sc.replace(run={"sleep_speed": 500.0, "wake_speed": 1e3, "sleep_force": 1e6, "sleep_frames": 1})
        w = engine_for(warm, pk.pos, np.zeros_like(vel), pk.radius, pk.kind, sleep_every=1, threads=1,
                       friction=friction, grain_friction=grain_friction)
        w.step(2, record=True)
    eng = engine_for(sc, pk.pos, vel, pk.radius, pk.kind, intruder=place_intruder(sc, pk.pos, pk.radius, pk.kind),
                     omega=pk.omega, sleep_every=nper, threads=1, friction=friction, grain_friction=grain_friction)
    eng.dt = eng.prm[0] = dt
    eng.step(0, record=True)
    first = (time.perf_counter() - t0, time.process_time() - c0)
    t0, c0, r0 = time.perf_counter(), time.process_time(), eng.nrebuild
    depth, speed, frozen = [], [], []
    for _ in range(frames):
        eng.step(nper, record=True)  # (record: as the impact run's output frames)
        depth.append(float(eng.q[1] + sc.intruder.radius))
        speed.append(float(math.hypot(eng.u[0], eng.u[1])))
        frozen.append(int(eng.nfrozen))
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    steps = frames * nper
    n = int(g.sum())
    return {"wall_s": wall, "cpu_s": cpu, "first_call_wall_s": first[0], "first_call_cpu_s": first[1],
            "steps": steps, "grains": n, "psteps_wall": steps * n / wall, "psteps_cpu": steps * n / cpu,
            "rebuilds": eng.nrebuild - r0, "steps_per_rebuild": steps / max(eng.nrebuild - r0, 1),
            "frozen_mean": float(np.mean(frozen)) / n, "frozen_max": int(np.max(frozen)),
            "time_s": [(k + 1) / sc.run.output_fps for k in range(frames)], "depth_m": depth, "speed_m_s": speed,
            "load": C.loadavg()}


def mask_cost(sc, pk, steps):
    """CPU s per step of the bed without intruder, every grain awake (sleep off) and every grain frozen
    (thresholds that put all to sleep at the first check): what a frozen pair still costs the awake mask
    (its row walked, two states read), the most a compact list of live rows could save."""
    out = {}
    _, nper = frame_steps(sc)
    for key, sleep in (("awake", None), ("frozen", nper)):
        s = sc.replace(run={"sleep": "on", "sleep_speed": 500.0, "wake_speed": 1e3, "sleep_force": 1e6,
                            "sleep_frames": 1})
        eng = engine_for(s, pk.pos, np.zeros_like(pk.vel), pk.radius, pk.kind, sleep_every=sleep, threads=1)
        eng.step(nper)  # (JIT, and the first check)
        c0 = time.process_time()
        eng.step(steps)
        out[key] = (time.process_time() - c0) / steps
        out[key + "_frozen"] = int(eng.nfrozen)
    return out


def history_cost(sc, pk, steps, rounds):
    """Fastest CPU s per step (of ``rounds``, the variants alternated so that the machine's load hits all
    alike) of the struck bed at mu = 0 on one thread: the history on every pair, on the wall pairs only
    (walls at 0.9, what the shipped frictionless scenes run now) and nowhere (walls at 0 too)."""
    grains0 = sc.replace(contact={"mu": 0.0})
    variants = {"every pair": (grains0, True), "wall pairs": (grains0, None),
                "none (walls mu = 0)": (sc.replace(contact={"mu": 0.0}, walls={"mu": 0.0}), None)}
    dt, _ = frame_steps(sc)
    engines = {}
    for key, (s, gf) in variants.items():
        eng = engine_for(s, pk.pos, pk.vel, pk.radius, pk.kind, intruder=place_intruder(s, pk.pos, pk.radius, pk.kind),
                         omega=pk.omega, threads=1, grain_friction=gf)
        eng.dt = eng.prm[0] = dt
        eng.step(int(0.01 / dt))  # 10 ms in: the intruder in the bed (and the JIT done)
        engines[key] = eng
    best = {k: math.inf for k in variants}
    for _ in range(rounds):
        for key, eng in engines.items():
            c0 = time.process_time()
            eng.step(steps)
            best[key] = min(best[key], (time.process_time() - c0) / steps)
    return {"steps": steps, "rounds": rounds, "cpu_s_per_step": best, "load": C.loadavg()}


CACHED_ONLY = False  # --cached-only: the table of what is in WORK, nothing run


RERUN = ()  # --rerun: the cases run again even when cached (by the tag's last part: base, mu0_walls, ...)


def case(tag, fresh, fn):
    path = WORK / f"{tag}.json"
    if not (fresh or any(tag.endswith("_" + r) for r in RERUN)):
        got = C.read_json(path)
        if got or CACHED_ONLY:
            return got or None
    res = fn()
    C.write_json(path, res)
    print(f"{tag}: {res['wall_s']:.1f} s wall, {res['cpu_s']:.1f} s CPU, {res['psteps_cpu']:.3g} particle-steps/s "
          f"(CPU), frozen {res['frozen_mean']:.2f}", flush=True)
    return res


def at(res, ms):
    t = np.asarray(res["time_s"])
    if ms * 1e-3 > t[-1] + 1e-9:
        return None
    k = int(np.argmin(np.abs(t - ms * 1e-3)))
    return res["depth_m"][k], res["speed_m_s"][k]


def scene_cases(sc, pk, frames, prefix, a, want):
    """Every case of one scene (cached runs reused): {label: result}."""
    def tag(s):
        return prefix + s

    runs = {}
    runs["base"] = case(tag("base"), a.fresh, lambda: impact(sc, pk, frames))
    if "seeds" in want:
        for s in range(1, a.seeds + 1):
            runs[f"seed {s}"] = case(tag(f"seed{s}"), a.fresh,
                                     lambda s=s: impact(sc, pk, frames, sigma=a.perturb, seed=s))
    if "sleep" in want:
        runs["sleep"] = case(tag("sleep"), a.fresh, lambda: impact(sc.replace(run={"sleep": "on"}), pk, frames))
        for v in a.sleep:
            kw = {k: (int(x) if k == "sleep_frames" else float(x)) for k, x in (p.split("=") for p in v.split(","))}
            runs[f"sleep {v}"] = case(tag("sleep_" + v.replace(",", "_").replace("=", "")), a.fresh,
                                      lambda kw=kw: impact(sc.replace(run={"sleep": "on", **kw}), pk, frames))
    if "mu0" in want:
        zero = sc.replace(contact={"mu": 0.0}, walls={"mu": 0.0})
        runs["mu0, history on"] = case(tag("mu0_on"), a.fresh, lambda: impact(zero, pk, frames, friction=True))
        runs["mu0, history off"] = case(tag("mu0_off"), a.fresh, lambda: impact(zero, pk, frames))
        runs["mu0 grains, walls 0.9, history on every pair"] = case(
            tag("mu0_walls"), a.fresh, lambda: impact(sc.replace(contact={"mu": 0.0}), pk, frames, grain_friction=True))
        runs["mu0 grains, walls 0.9, history on wall pairs"] = case(
            tag("mu0_walls_only"), a.fresh, lambda: impact(sc.replace(contact={"mu": 0.0}), pk, frames))
    if "mu0" in want:
        path = WORK / f"{prefix}history_cost.json"
        if not CACHED_ONLY and (a.fresh or "history_cost" in RERUN or not C.read_json(path)):
            C.write_json(path, history_cost(sc, pk, 1000, 5))
        runs["history cost"] = C.read_json(path) or None
    if "mask" in want:
        path = WORK / f"{prefix}mask.json"
        if not CACHED_ONLY and (a.fresh or not C.read_json(path)):
            C.write_json(path, mask_cost(sc, pk, 3000))
        runs["mask"] = C.read_json(path) or None
    if "skin" in want:
        for s in a.skins:
            runs[f"skin {s}"] = case(tag(f"skin{s}"), a.fresh,
                                     lambda s=s: impact(sc.replace(run={"skin": s}), pk, frames))
    return {k: v for k, v in runs.items() if v is not None}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scenes", nargs="+", default=["demo", "bed6k"])
    ap.add_argument("--seeds", type=int, default=2, help="perturbed base runs (the spread)")
    ap.add_argument("--perturb", type=float, default=1e-4, help="RMS velocity perturbation per component (m/s)")
    ap.add_argument("--ms", type=float, nargs="+", default=[200.0, 60.0], help="simulated time per scene (ms)")
    ap.add_argument("--sleep", nargs="*", default=[], help="extra sleep variants, key=value,key=value")
    ap.add_argument("--only", nargs="*", default=None, help="cases to run (base, seeds, sleep, mu0, skin, mask)")
    ap.add_argument("--skins", type=float, nargs="*", default=list(SKINS), help="skins (of d) besides 0.3")
    ap.add_argument("--fresh", action="store_true")
    ap.add_argument("--cached-only", action="store_true", help="the table of the cached cases, nothing run")
    ap.add_argument("--rerun", nargs="*", default=[], help="cases run again though cached (base, mu0_walls, ...)")
    ap.add_argument("--packing", nargs="*", default=[], metavar="SCENE=FILE",
                    help="a scene's packing from this file (one prepared before a preparation change)")
    a = ap.parse_args(argv)
    global CACHED_ONLY, RERUN
    CACHED_ONLY, RERUN = a.cached_only, tuple(a.rerun)
    files = dict(p.split("=", 1) for p in a.packing)
    WORK.mkdir(parents=True, exist_ok=True)
    machine = C.machine_info()
    data = {"perturb_m_s": a.perturb, "seeds": a.seeds, "times_ms": TIMES_MS, "scenes": {}}
    lines = ["# Skipping what a scene does not need: sleeping grains, mu = 0, the Verlet skin", "",
             "`nice -n 10 python benchmarks/dem_skip.py` (one thread per run; the 2-core machine was shared with "
             "other jobs, so wall times are inflated and noisy: CPU time is the figure to compare). Depth and speed "
             f"differences are against the base run, in units of the s.d. of {a.seeds} base runs perturbed by "
             f"{a.perturb:g} m/s (the spread); |diff| <= 2 spreads is within the noise of one chaotic run.", ""]
    want = set(a.only) if a.only else {"base", "seeds", "sleep", "mu0", "skin", "mask"}
    for name, ms in zip(a.scenes, a.ms + [a.ms[-1]] * len(a.scenes)):
        sc = bed6k() if name == "bed6k" else load_scene(name)
        pk = Packing.load(files[name]) if name in files else prepare(sc)
        frames = int(round(ms * 1e-3 * sc.run.output_fps))
        runs = scene_cases(sc, pk, frames, f"{name}_{int(ms)}ms_", a, want)
        data["scenes"][name] = {"ms": ms, "grains": pk.n_grains, "runs": runs}
        lines += table(name, sc, pk, ms, runs, a.seeds)
    lines += ["What the figures decide (docs/physics.md §2, \"Sleeping grains\", \"Verlet skin\", \"Tangential "
              "force\"): sleeping stays off (during an impact the bed keeps moving, < 0.4 % of it sleeps, nothing is "
              "gained; looser thresholds freeze the far field and change the depth by many spreads); mu = 0 without "
              "the history is 1.45 x on the same trajectory (the mu0 on/off rows), and the shipped frictionless scenes (walls at "
              "0.9) keep the history on the wall pairs only, on the same trajectory (the two mu0-grains rows); the skin "
              "stays 0.3 d.", ""]
    for sc_data in data["scenes"].values():  # per-frame series to 0.1 um, 10 um/s, 1 us: the file stays small
        for r in sc_data["runs"].values():
            for key, nd in (("depth_m", 7), ("speed_m_s", 5), ("time_s", 6)):
                if key in r:
                    r[key] = [round(x, nd) for x in r[key]]
    C.write_results("dem_skip", lines, data, machine=machine, indent=None)
    print("\n".join(lines))


def table(name, sc, pk, ms, runs, seeds):
    base = runs["base"]
    times = [t for t in TIMES_MS if at(base, t) is not None]
    spread = {}
    for t in times:
        vals = np.array([at(runs[f"seed {s}"], t) for s in range(1, seeds + 1) if f"seed {s}" in runs] +
                        [at(base, t)])
        spread[t] = vals.std(axis=0, ddof=1) if len(vals) > 2 else np.full(2, np.nan)
    loads = [r["load"][0] for r in runs.values() if "load" in r]
    lines = [f"## {name}: {pk.n_grains} grains, R = {sc.intruder.radius * 100:.2f} cm at {sc.intruder.v0:g} m/s, "
             f"v_f = {sc.contact.v_f or 300:g} m/s, {ms:g} ms (1-min load average during the runs "
             f"{min(loads):.1f}-{max(loads):.1f} on 2 cores)", "",
             "spread (s.d. of the base and perturbed runs): " + ", ".join(
                 f"{t} ms: {spread[t][0] * 1e3:.3f} mm, {spread[t][1]:.4f} m/s" for t in times), "",
             "| case | CPU s | wall s | first call s (JIT or cache) | particle-steps/s (CPU) | vs base | steps per "
             "rebuild | frozen (mean, max) | " + " | ".join(f"{t} ms: depth mm (diff/spread)" for t in times)
             + f" | {times[-1]} ms: speed m/s (diff/spread) |",
             "|" + "---|" * (9 + len(times))]
    mask = runs.get("mask")
    for key, r in runs.items():
        if key in ("mask", "history cost"):
            continue
        cells = []
        for t in times:
            d = at(r, t)[0]
            rel = (d - at(base, t)[0]) / spread[t][0] if key != "base" and spread[t][0] > 0 else None
            cells.append(f"{d * 1e3:.2f}" + (f" ({rel:+.1f})" if rel is not None else ""))
        v = at(r, times[-1])[1]
        vrel = (v - at(base, times[-1])[1]) / spread[times[-1]][1] if key != "base" and spread[times[-1]][1] > 0 \
            else None
        cells.append(f"{v:.3f}" + (f" ({vrel:+.1f})" if vrel is not None else ""))
        lines.append(f"| {key} | {r['cpu_s']:.1f} | {r['wall_s']:.1f} | {r['first_call_wall_s']:.1f} | "
                     f"{r['psteps_cpu']:.3g} | {r['psteps_cpu'] / base['psteps_cpu']:.2f} | "
                     f"{r['steps_per_rebuild']:.0f} | {r['frozen_mean']:.2f}, {r['frozen_max']} | "
                     + " | ".join(cells) + " |")
    if mask:
        lines += ["", f"The awake mask's cost (bed without intruder, 3000 steps, CPU): every grain awake "
                  f"{mask['awake'] * 1e6:.0f} us/step, every grain frozen ({mask['frozen_frozen']}) "
                  f"{mask['frozen'] * 1e6:.0f} us/step ({mask['frozen'] / mask['awake']:.2f}): the most a compact "
                  "list of live rows could save on a frozen pair."]
    hc = runs.get("history cost")
    if hc:
        c = hc["cpu_s_per_step"]
        ref = c["every pair"]
        lines += ["", f"Tangential history at mu = 0 (grains and intruder), step cost of the struck bed 10 ms in, one "
                  f"thread, fastest of {hc['rounds']} alternated rounds of {hc['steps']} steps (CPU): "
                  + ", ".join(f"{k} {v * 1e6:.0f} us ({ref / v:.2f} x)" for k, v in c.items())
                  + f"; load {hc['load'][0]:.1f}."]
    return lines + [""]


if __name__ == "__main__":
    main()
