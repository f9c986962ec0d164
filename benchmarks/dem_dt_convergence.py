"""Time-step convergence of the impact: intruder z(t), final depth and stop time against dt_fraction.

For each scene (default: test_small, linear frictional; test_small_frictionless; test_small_hertz)
the same settled packing is struck at dt_fraction = 2x, 1x, 1/2 and 1/4 of the scene's own
(0.04, 0.02, 0.01, 0.005), each run to rest or to the scene's end as dem.run does.  Reported:
intruder depth z at 5, 10, 20, 50 ms and at the end, final depth, stop time, stop reason, the
run time (wall s, on a loaded machine), and each one's difference from the finest run as its error.

A 150-grain bed is chaotic: any perturbation grows, so the error of a time step must be read
against two spreads measured at the default step: the seed-to-seed spread (the same scene prepared
with other [preparation] seeds, the spread that matters for results), and the chaos floor (the same
bed with one grain moved by 1 nm: what no time step can converge below).  Past the chaos time a
single bed cannot show a time step's bias, so the seed ensembles are run at several fractions too:
a bias is a difference of ensemble means beyond their standard errors.

    nice -n 10 python benchmarks/dem_dt_convergence.py [--scenes test_small ...] [--fractions 0.04 0.02 0.01 0.005]
                                                       [--seeds 4 5 6 7] [--ensemble 0.04 0.02 0.01] [--nudges 4]

Writes benchmarks/results/dem_dt_convergence.md and .json.
"""

from __future__ import annotations

import argparse
import copy
import logging
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from _common import load_text, machine_info, write_results

TIMES = (0.005, 0.010, 0.020, 0.050)  # s after the run's start (the intruder starts 0.5 d above the bed)


class _Count(logging.Handler):
    """The dem.stability warnings of a run (a large overlap that did not stop it)."""

    def __init__(self):
        super().__init__(logging.WARNING)
        self.records = []

    def emit(self, record):
        self.records.append(record.getMessage())


def one_run(scene, pk, out) -> dict:
    from dem.engine import BlowUpError
    from dem.run import run_impact
    from dem.trajectory import open_trajectory

    handler = _Count()
    logging.getLogger("dem.stability").addHandler(handler)
    t0 = time.perf_counter()
    try:
        path = run_impact(scene, out, packing=pk, fresh=True)
    except BlowUpError as exc:
        return {"status": f"blow-up: {str(exc)[:200]}", "wall_s": time.perf_counter() - t0}
    finally:
        logging.getLogger("dem.stability").removeHandler(handler)
    wall = time.perf_counter() - t0
    ds = open_trajectory(path, load=True)
    t, z = ds["time"].values, ds["intruder_z"].values + scene.intruder.radius  # depth of the lowest point
    stop = ds.attrs["stop_reason"]
    row = {"status": "ok", "wall_s": wall, "dt_s": float(ds.attrs["dt"]),
           "dt_fraction_effective": None, "stop_reason": stop, "t_end_s": float(t[-1]),
           # the run stops after 10 frames below the rest speed: the intruder came to rest 9 frames earlier
           "stop_time_s": float(t[-10]) if stop == "rest" else float("nan"),
           "depth_end_m": float(ds.attrs["penetration_depth_m"]),
           "z_m": {f"{1e3 * s:g} ms": float(np.interp(s, t, z)) if s <= t[-1] else float(z[-1]) for s in TIMES},
           "large_overlap_warning": handler.records[0][:160] if handler.records else ""}
    row["z_m"]["end"] = float(z[-1])
    Path(path).unlink()
    return row


def _errors(row, ref) -> dict:
    out = {k: row["z_m"][k] - ref["z_m"][k] for k in row["z_m"]}
    out["depth_end"] = row["depth_end_m"] - ref["depth_end_m"]
    out["stop_time"] = row["stop_time_s"] - ref["stop_time_s"]
    return out


def study(name, fractions, seeds, ensemble, nudges, tmp) -> dict:
    from dem.prepare import prepare
    from dem.scene import load_scene
    from dem.stability import stiffest_collision_time

    base = load_scene(name)
    f0 = base.run.dt_fraction
    pk = prepare(base)
    tau_s = stiffest_collision_time(base)
    runs = {}
    for frac in sorted(fractions, reverse=True):
        r = one_run(base.replace(run={"dt_fraction": frac}), pk, tmp / f"{name}_{frac}.nc")
        if r["status"] == "ok":
            r["dt_fraction_effective"] = r["dt_s"] / tau_s
        runs[frac] = r
        print(name, frac, r.get("depth_end_m"), r.get("stop_time_s"), f"{r['wall_s']:.1f} s", r["status"][:80],
              flush=True)
    ok = [f for f in sorted(runs) if runs[f]["status"] == "ok"]
    ref = runs[ok[0]]  # the finest
    for f in ok:
        runs[f]["error"] = _errors(runs[f], ref)
    # the seed ensembles: the scene's seed and ``seeds``, at each of ``ensemble`` (the default among them)
    packings = {base.preparation.seed: pk}
    for sd in seeds:
        packings[int(sd)] = prepare(base.replace(preparation={"seed": int(sd)}))
    ensembles = {}
    for frac in sorted(set(ensemble) | {f0}, reverse=True):
        members = {}
        for sd, p in packings.items():
            if sd == base.preparation.seed and frac in runs:
                members[f"seed {sd}"] = runs[frac]
                continue
            sc = base.replace(preparation={"seed": sd}, run={"dt_fraction": frac})
            members[f"seed {sd}"] = one_run(sc, p, tmp / f"{name}_seed{sd}_{frac}.nc")
        ensembles[str(frac)] = {"stats": _spread(members), "runs": members}
    nudged = {}
    rng = np.random.default_rng(16)  # which grains are moved
    grains = np.flatnonzero(pk.kind == 0)
    for k in range(nudges):
        p2 = copy.copy(pk)
        p2.pos = pk.pos.copy()
        p2.pos[rng.choice(grains), 0] += 1e-9  # 1 nm
        nudged[f"nudge {k + 1}"] = one_run(base, p2, tmp / f"{name}_nudge{k}.nc")
    spread = {"seeds": ensembles[str(f0)]["stats"], "chaos": _spread({"default": runs[f0], **nudged}),
              "nudged_runs": nudged}
    return {"scene": name, "default_fraction": f0, "tau_s_s": tau_s, "runs": {str(f): runs[f] for f in runs},
            "finest": ok[0], "spread": spread, "ensembles": ensembles}


def _spread(members) -> dict:
    ok = [m for m in members.values() if m["status"] == "ok"]
    keys = list(ok[0]["z_m"]) if ok else []
    out = {k: float(np.std([m["z_m"][k] for m in ok], ddof=1)) for k in keys} if len(ok) > 1 else {}
    if len(ok) > 1:
        depth = [m["depth_end_m"] for m in ok]
        stops = [m["stop_time_s"] for m in ok if np.isfinite(m["stop_time_s"])]
        out["depth_end"] = float(np.std(depth, ddof=1))
        out["stop_time"] = float(np.std(stops, ddof=1)) if len(stops) > 1 else float("nan")
        out["depth_mean"], out["depth_sem"] = float(np.mean(depth)), out["depth_end"] / np.sqrt(len(depth))
        out["stop_mean"] = float(np.mean(stops)) if stops else float("nan")
        out["stop_sem"] = out["stop_time"] / np.sqrt(len(stops)) if len(stops) > 1 else float("nan")
        out["n_stopped"] = len(stops)
    out["n"] = len(ok)
    return out


def _mm(x):
    return "–" if x is None or not np.isfinite(x) else f"{1e3 * x:.2f}"


def _table(res) -> list[str]:
    keys = [f"{1e3 * s:g} ms" for s in TIMES] + ["end"]
    lines = [f"### {res['scene']} (default dt_fraction {res['default_fraction']}, tau_s = {1e6 * res['tau_s_s']:.1f} µs)",
             "", "| dt_fraction | effective | steps | wall (s) | " + " | ".join(f"z {k} (mm)" for k in keys)
             + " | final depth (mm) | stop time (ms) | stop |", "|---" * (len(keys) + 7) + "|"]
    for f, r in sorted(res["runs"].items(), key=lambda kv: -float(kv[0])):
        if r["status"] != "ok":
            lines.append(f"| {f} | | {r['wall_s']:.1f} | {r['status']} |")
            continue
        lines.append(f"| {f} | {r['dt_fraction_effective']:.4f} | {r['t_end_s'] / r['dt_s']:.0f} | {r['wall_s']:.1f} | "
                     + " | ".join(_mm(r["z_m"][k]) for k in keys)
                     + f" | {_mm(r['depth_end_m'])} | {_mm(r['stop_time_s'])} | {r['stop_reason']} |")
    lines += ["", f"Difference from the finest run (dt_fraction {res['finest']}), mm and ms, and the spreads "
              "(standard deviation) at the default step:", "",
              "| | " + " | ".join(f"z {k}" for k in keys) + " | final depth | stop time |",
              "|---" * (len(keys) + 3) + "|"]
    for f, r in sorted(res["runs"].items(), key=lambda kv: -float(kv[0])):
        if r["status"] == "ok" and float(f) != res["finest"]:
            e = r["error"]
            lines.append(f"| dt_fraction {f} | " + " | ".join(_mm(e[k]) for k in keys)
                         + f" | {_mm(e['depth_end'])} | {_mm(e['stop_time'])} |")
    for what, label in (("seeds", "seed-to-seed"), ("chaos", "chaos floor (1 nm nudges)")):
        sp = res["spread"].get(what, {})
        if sp.get("n", 0) > 1:
            lines.append(f"| {label}, n = {sp['n']} | " + " | ".join(_mm(sp[k]) for k in keys)
                         + f" | {_mm(sp['depth_end'])} | {_mm(sp['stop_time'])} |")
    ens = res.get("ensembles", {})
    if ens:
        fin = ens[min(ens, key=float)]["stats"]
        lines += ["", f"Seed ensembles (preparation seeds {', '.join(k.split()[1] for k in next(iter(ens.values()))['runs'])}"
                  "): mean ± standard error, and the difference of means from the finest ensemble in units of their "
                  "combined standard error:", "",
                  "| dt_fraction | n | final depth (mm) | Δ depth (mm) | Δ / σ | stopped | stop time (ms) | Δ stop (ms) "
                  "| Δ / σ |", "|---|---|---|---|---|---|---|---|---|"]
        for f in sorted(ens, key=lambda k: -float(k)):
            st = ens[f]["stats"]
            dd = st["depth_mean"] - fin["depth_mean"]
            sd = float(np.hypot(st["depth_sem"], fin["depth_sem"]))
            ds_ = st["stop_mean"] - fin["stop_mean"]
            ss = float(np.hypot(st["stop_sem"], fin["stop_sem"]))
            same = f == min(ens, key=float)
            lines.append(f"| {f} | {st['n']} | {_mm(st['depth_mean'])} ± {_mm(st['depth_sem'])} | "
                         f"{'' if same else _mm(dd)} | {'' if same else f'{dd / sd:+.2f}'} | {st['n_stopped']} | "
                         f"{_mm(st['stop_mean'])} ± {_mm(st['stop_sem'])} | {'' if same else _mm(ds_)} | "
                         f"{'' if same or not np.isfinite(ds_ / ss) else f'{ds_ / ss:+.2f}'} |")
    warned = [f for f, r in res["runs"].items() if r.get("large_overlap_warning")]
    if warned:
        lines += ["", f"Large-overlap warning (run went on) at dt_fraction {', '.join(warned)}: "
                  f"{res['runs'][warned[0]]['large_overlap_warning']}…"]
    return lines + [""]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", nargs="+", default=["test_small", "test_small_frictionless", "test_small_hertz"])
    ap.add_argument("--fractions", type=float, nargs="+", default=[0.04, 0.02, 0.01, 0.005])
    ap.add_argument("--seeds", type=int, nargs="*", default=[4, 5, 6, 7],
                    help="other preparation seeds (the scene's is 3)")
    ap.add_argument("--ensemble", type=float, nargs="*", default=[0.04, 0.02, 0.01],
                    help="dt_fractions run on every seed")
    ap.add_argument("--nudges", type=int, default=4, help="runs with one grain moved by 1 nm")
    a = ap.parse_args(argv)
    logging.basicConfig(level=logging.ERROR)
    tmp = Path(tempfile.mkdtemp(prefix="dt_convergence_"))
    results = [study(s, a.fractions, a.seeds, a.ensemble, a.nudges, tmp) for s in a.scenes]
    cmd = "nice -n 10 python benchmarks/dem_dt_convergence.py " + " ".join(sys.argv[1:] if argv is None else argv)
    md = ["# DEM time-step convergence: intruder depth, final depth and stop time against dt_fraction", "",
          "Each scene's own settled packing, struck at each dt_fraction (dt lowered slightly so output frames fall "
          "at 2333 Hz: the effective fraction), run to rest (10 frames below 0.02 m/s; the stop time is the first "
          "of them) or to the scene's end (0.25 s). z is the depth of the intruder's lowest point below the free "
          "surface. Wall times on a shared 2-core machine under load ("
          f"{load_text(os.getloadavg())}): compare them within a scene only. Command: `{cmd.strip()}`.", ""]
    for res in results:
        md += _table(res)
    write_results("dem_dt_convergence", md, {"times_s": list(TIMES), "scenes": results}, machine=machine_info(),
                  default=str)
    print("\n".join(md))


if __name__ == "__main__":
    main()
