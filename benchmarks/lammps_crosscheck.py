"""granflow's DEM against LAMMPS pair granular on the same bed, scene and contact law (issue: DEM physics
that matches LAMMPS): the intruder's depth and speed through the impact, final depth, stop time and
wall time of each engine; the restitution of every pair type; LAMMPS's seed-to-seed spread.

    nice -n 10 python benchmarks/lammps_crosscheck.py [--scenes test_small demo] [--seeds 4]

LAMMPS is the ``lammps`` extra of granflow (``pip install -e ".[lammps]"``: the PyPI wheel
``lammps[mpi]==2025.7.22.4.0``, with MPICH, without which it does not load); dem/lammps.py writes
the scene as its input.  The bed is granflow's prepared packing of the scene (cached under
benchmarks/_work/packings), run by both engines from the same state; the variants "frictionless"
(``[contact] mu = 0``; the walls keep theirs, as the shipped frictionless scenes) and "hertz"
(``[contact] model = "hertz"``) use the same bed.  The seed spread: LAMMPS runs of the same bed with
every grain's velocity perturbed by a Gaussian of ``--perturb`` m/s (seeded), and as many granflow
runs.  Both engines run on one thread each (``NUMBA_NUM_THREADS=1``, one MPI rank), one after the
other.  Results: benchmarks/results/lammps_crosscheck.md and .json.

The benchmark runs whatever contact law the tree it sits in has: rerun it after a change of
dem/contact.py.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import sys
import time

os.environ.setdefault("NUMBA_NUM_THREADS", "1")  # one thread against one rank (before numba loads)
os.environ.setdefault("OMP_NUM_THREADS", "1")

import _common  # noqa: E402  (this tree ahead of an installed granflow)
import numpy as np  # noqa: E402

from dem import lammps as lm  # noqa: E402
from dem.build import engine_for  # noqa: E402
from dem.engine import BlowUpError  # noqa: E402
from dem.prepare import prepare  # noqa: E402
from dem.run import frame_steps, run_impact  # noqa: E402
from dem.scene import load_scene  # noqa: E402
from dem.stepper import P_DT, P_GX, P_GZ  # noqa: E402
from dem.trajectory import open_trajectory  # noqa: E402

TIMES_MS = (5, 10, 20, 50, 100, 150, 200)
SPEEDS = (0.1, 1.0, 3.0)
# Hertz with the "overlap" ending: the one Hertz law both engines share exactly for every pair type.  The
# ending is one scene key ([contact] ending) for every contact type, and LAMMPS' damping coeff_restitution
# is granflow's Hertz dashpot of the overlap ending at e' = e_n; with the "force" ending (limit_damping)
# the walls' e_n = 0.1 needs c = 2.78 > sqrt(5), out of its reach (LAMMPS' walls then give 0.135).
HERTZ = {"model": "hertz", "ending": "overlap"}
VARIANTS = {"linear": {}, "frictionless": {"contact": {"mu": 0.0}}, "hertz": {"contact": HERTZ}}
WORK = _common.WORK / "lammps_crosscheck"
SCENE_PAIR_COEFFS = lm.pair_coeffs


# -- binary collisions ------------------------------------------------------------------------------
def collision_bodies(scene, pair, sizes):
    """Radii (m), kinds (0 grain, 1 wall, 2 intruder) and masses (kg) of the two bodies of ``pair``,
    as dem.lammps.binary_restitution sets them up."""
    d = list(sizes or scene.bed.diameters)
    ka, kb = ({"grain": 0, "wall": 1, "intruder": 2}[w] for w in pair.split("-"))
    ra = d[0] / 2 if ka == 0 else scene.intruder.radius
    rb = (d[-1] / 2 if ka == 0 else d[0] / 2) if kb == 0 else scene.wall_diameter / 2 if kb == 1 else \
        scene.intruder.radius
    areal = scene.bed.density * scene.bed.thickness
    mass = [areal * math.pi * r * r if k == 0 else scene.intruder_mass if k == 2 else 0.0
            for r, k in ((ra, ka), (rb, kb))]
    return (ra, rb), (ka, kb), mass


def granflow_restitution(scene, pair, speed, sizes=None):
    """The same head-on collision as dem.lammps.binary_restitution in granflow's engine (gravity off)."""
    (ra, rb), (ka, kb), mass = collision_bodies(scene, pair, sizes)
    gap = 1e-4 * (ra + rb)
    xa, xb = -ra - gap, rb + gap
    va, vb = (0.5 * speed, -0.5 * speed) if kb != 1 else (speed, 0.0)
    bodies = [(xa, va, ra, ka, mass[0]), (xb, vb, rb, kb, mass[1])]
    grains = [b for b in bodies if b[3] != 2]
    intr = [b for b in bodies if b[3] == 2]
    intruder = None
    if intr:
        x, v, r, _, m = intr[0]
        intruder = dict(x=x, z=0.0, v_x=v, v_z=0.0, radius=r, mass=m, inertia=0.5 * m * r * r, shape="disk",
                        tail_length=0.0)
    pos = np.array([[b[0], 0.0] for b in grains])
    vel = np.array([[b[1], 0.0] for b in grains])
    eng = engine_for(scene, pos, vel, np.array([b[2] for b in grains]), np.array([b[3] for b in grains]),
                     intruder=intruder)
    eng.dt = eng.prm[P_DT] = frame_steps(scene)[0]
    eng.prm[P_GX] = eng.prm[P_GZ] = 0.0

    def xv():
        x = {k: (p, v) for k, (p, v) in enumerate(zip(eng.ordered("pos")[:, 0], eng.ordered("vel")[:, 0]))}
        out, gi = [], 0
        for b in bodies:
            if b[3] == 2:
                out.append((eng.q[0], eng.u[0]))
            else:
                out.append(x[gi])
                gi += 1
        return out

    chunk = max(1, int(0.05 * (ra + rb) / speed / eng.dt))
    for _ in range(100000):
        eng.step(chunk)
        (pa, ua), (pb, ub) = xv()
        if pb - pa > ra + rb and ub - ua > 0:
            return float((ub - ua) / speed)
    raise RuntimeError(f"granflow {pair} at {speed} m/s: the contact never ended")


def restitution_table(scene):
    rows = []
    d = scene.bed.diameters
    cases = [("grain-grain", [d[0], d[-1]], "small-large"), ("grain-grain", [d[0], d[0]], "small-small"),
             ("grain-grain", [d[-1], d[-1]], "large-large"), ("grain-wall", [d[0]], "small"),
             ("grain-wall", [d[-1]], "large"), ("grain-intruder", [d[0]], "small"),
             ("grain-intruder", [d[-1]], "large"), ("intruder-wall", None, "")]
    for pair, sizes, label in cases:
        want = scene.walls.e_n if "wall" in pair else scene.contact.e_n
        g = []
        for v in SPEEDS:
            try:
                g.append(granflow_restitution(scene, pair, v, sizes))
            except BlowUpError:  # granflow's overlap guard (10 % of the pair's diameter); LAMMPS has none
                g.append(None)
        lam = [lm.binary_restitution(scene, pair, v, sizes=sizes) for v in SPEEDS]
        rows.append({"pair": pair, "bodies": label, "e_n": want, "granflow": g, "lammps": lam})
    return rows


# -- impacts ----------------------------------------------------------------------------------------
def metrics(path, scene):
    """Intruder depth of its lowest point (m) and downward speed (m/s) at TIMES_MS, the stop time
    (s; dem.run's rule: 10 frames under rest_speed once in the bed), the final depth (m) and the wall time."""
    ds = open_trajectory(path, load=True)
    t, z, v = ds.time.values, ds.intruder_z.values + scene.intruder.radius, ds.intruder_v_z.values
    speed = np.hypot(ds.intruder_v_x.values, v)
    at = {}
    for ms in TIMES_MS:
        s = ms * 1e-3
        at[ms] = (float(np.interp(s, t, z)), float(np.interp(s, t, v))) if s <= t[-1] + 1e-9 else (None, None)
    stop, run, touched = None, 0, False
    for k in range(t.size):
        touched = touched or z[k] > 0
        run = run + 1 if touched and speed[k] < scene.run.rest_speed else 0
        if run >= 10:
            stop = float(t[k])
            break
    final = float(np.interp(stop, t, z)) if stop is not None else float(z[-1])
    return {"at": at, "stop_s": stop, "final_depth_m": final, "wall_s": float(ds.attrs["wall_time_s"]),
            "frames": int(t.size)}


def perturbed(pk, sigma, seed):
    """The packing with every grain's velocity perturbed by a Gaussian of ``sigma`` m/s (seeded)."""
    if sigma == 0:
        return pk
    rng = np.random.default_rng(seed)
    dv = rng.normal(scale=sigma, size=pk.vel.shape) * (pk.kind == 0)[:, None]
    return dataclasses.replace(pk, vel=pk.vel + dv)


def reusable(path, scene, eng):
    """True when ``path`` is a finished trajectory of ``scene`` (its config hash) by engine ``eng``."""
    if not path.exists():
        return False
    attrs = open_trajectory(path).attrs
    return attrs.get("config_hash") == scene.hash() and attrs.get("engine") == eng


def impact(scene, pk, *, seeds, sigma, tag, reuse=False, cached_only=False):
    """granflow and LAMMPS on the same bed, plus ``seeds`` perturbed runs of each (``reuse``: a run
    whose trajectory of the same scene is in WORK is read, not rerun; its perturbation is the file's seed's)."""
    WORK.mkdir(parents=True, exist_ok=True)
    out = {"granflow": [], "lammps": []}
    for s in range(seeds + 1):
        p = perturbed(pk, sigma if s else 0.0, s)
        for eng in ("granflow", "lammps"):
            path = WORK / f"{tag}_{eng}_{s}.nc"
            t = time.perf_counter()
            if reuse and reusable(path, scene, eng):
                out[eng].append(metrics(path, scene))
                print(f"  {tag} {eng} seed {s}: reused {path.name}", flush=True)
                continue
            if cached_only and s > 0:  # the tables from the runs there are; seed 0 is always run
                continue
            try:
                if eng == "granflow":
                    run_impact(scene, path, packing=p, fresh=True)
                else:
                    lm.run_lammps(scene, path, packing=p)
            except Exception as exc:  # a blow-up is a result of the comparison, not the end of it
                out[eng].append({"error": f"{type(exc).__name__}: {str(exc)[:300]}"})
                print(f"  {tag} {eng} seed {s}: {type(exc).__name__}", flush=True)
                continue
            m = metrics(path, scene)
            out[eng].append(m)
            print(f"  {tag} {eng} seed {s}: final depth {m['final_depth_m'] * 1e3:.2f} mm, stop {m['stop_s']} s, "
                  f"{time.perf_counter() - t:.1f} s", flush=True)
    return out


def spread(runs, key):
    vals = [r for r in runs if "error" not in r]
    if key == "stop_s":
        xs = [r["stop_s"] for r in vals if r["stop_s"] is not None]
    elif key == "final_depth_m":
        xs = [r["final_depth_m"] for r in vals]
    else:
        ms, i = key
        xs = [r["at"][ms][i] for r in vals if r["at"][ms][i] is not None]
    return (float(np.mean(xs)), float(np.std(xs, ddof=1)) if len(xs) > 1 else math.nan, len(xs)) if xs else \
        (math.nan, math.nan, 0)


# -- tables -----------------------------------------------------------------------------------------
def f(x, fmt="{:.4f}"):
    return _common.fmt_value(x, fmt)


def impact_lines(name, variant, res):
    g0, l0 = res["granflow"][0], res["lammps"][0]
    lines = [f"### {name}, {variant}", ""]
    for eng, r in (("granflow", g0), ("LAMMPS", l0)):
        if "error" in r:
            lines.append(f"- {eng} (unperturbed bed) stopped: {r['error']}")
    if "error" in g0 or "error" in l0:
        lines.append("")
    lines += ["| t (ms) | depth granflow (mm) | depth LAMMPS (mm) | diff (mm) | v granflow (m/s) | v LAMMPS (m/s) | "
              "diff (m/s) | seed means: depth g / L (mm) | v g / L (m/s) | LAMMPS spread: depth (mm), v (m/s) | "
              "|mean diff| / LAMMPS spread: depth, v |",
              "|---|---|---|---|---|---|---|---|---|---|---|"]

    def get(r, ms, i):
        return None if "error" in r else r["at"][ms][i]

    for ms in TIMES_MS:
        zg, zl, vg, vl = get(g0, ms, 0), get(l0, ms, 0), get(g0, ms, 1), get(l0, ms, 1)
        (mzg, _, _), (mvg, _, _) = spread(res["granflow"], (ms, 0)), spread(res["granflow"], (ms, 1))
        (mzl, sz, _), (mvl, sv, _) = spread(res["lammps"], (ms, 0)), spread(res["lammps"], (ms, 1))
        dz = None if zg is None or zl is None else zg - zl
        dv = None if vg is None or vl is None else vg - vl
        rz = abs(mzg - mzl) / sz if sz > 0 else None
        rv = abs(mvg - mvl) / sv if sv > 0 else None
        lines.append(f"| {ms} | {f(zg and zg * 1e3, '{:.2f}')} | {f(zl and zl * 1e3, '{:.2f}')} | "
                     f"{f(dz and dz * 1e3, '{:+.2f}')} | {f(vg, '{:.3f}')} | {f(vl, '{:.3f}')} | {f(dv, '{:+.3f}')} | "
                     f"{f(mzg * 1e3, '{:.2f}')} / {f(mzl * 1e3, '{:.2f}')} | {f(mvg, '{:.3f}')} / {f(mvl, '{:.3f}')} | "
                     f"{f(sz * 1e3, '{:.2f}')}, {f(sv, '{:.3f}')} | {f(rz, '{:.1f}')}, {f(rv, '{:.1f}')} |")
    lines.append("")
    for key, label, scale, unit in (("final_depth_m", "final depth", 1e3, "mm"), ("stop_s", "stop time", 1e3, "ms")):
        g, lam = spread(res["granflow"], key), spread(res["lammps"], key)
        g_0 = None if "error" in g0 else g0[key]
        l_0 = None if "error" in l0 else l0[key]
        lines.append(f"- {label}: granflow {f(g_0 and g_0 * scale, '{:.2f}')} {unit} (its seeds "
                     f"{f(g[0] * scale, '{:.2f}')} ± {f(g[1] * scale, '{:.2f}')}, n = {g[2]}), LAMMPS "
                     f"{f(l_0 and l_0 * scale, '{:.2f}')} {unit} (seeds {f(lam[0] * scale, '{:.2f}')} ± "
                     f"{f(lam[1] * scale, '{:.2f}')}, n = {lam[2]}); |mean difference| / LAMMPS spread "
                     f"{f(abs(g[0] - lam[0]) / lam[1] if lam[1] > 0 else None, '{:.1f}')}")
    walls = [(r.get("wall_s"), q.get("wall_s")) for r, q in zip(res["granflow"], res["lammps"])]
    wg = [a for a, _ in walls if a is not None]
    wl = [b for _, b in walls if b is not None]
    lines.append(f"- wall time of a run (one thread / one rank, loaded machine): granflow "
                 f"{f(min(wg) if wg else None, '{:.1f}')} s, LAMMPS {f(min(wl) if wl else None, '{:.1f}')} s "
                 f"(fastest of {len(wg)} and {len(wl)} runs; "
                 f"{f(g0.get('frames'), '{}')} frames)")
    return lines + [""]


LINEAR_NOTE = "the scene e_n realised exactly by LAMMPS"
HERTZ_NOTE = ("'overlap' ending, the law both engines share exactly: LAMMPS damping coeff_restitution at e' = e_n "
              "for every pair type")


def restitution_lines(name, model, rows):
    lines = [f"### {name}, {model} law ({LINEAR_NOTE if model == 'linear' else HERTZ_NOTE})",
             "", "| pair | bodies | scene e_n | granflow 0.1 / 1 / 3 m/s | LAMMPS 0.1 / 1 / 3 m/s | max |diff| |",
             "|---|---|---|---|---|---|"]
    for r in rows:
        diffs = [abs(a - b) for a, b in zip(r["granflow"], r["lammps"]) if a is not None]
        lines.append(f"| {r['pair']} | {r['bodies']} | {r['e_n']} | "
                     f"{' / '.join('blow-up' if e is None else f'{e:.4f}' for e in r['granflow'])} | "
                     f"{' / '.join(f'{e:.4f}' for e in r['lammps'])} | {f(max(diffs) if diffs else None)} |")
    return lines + ["(blow-up: granflow's guard stopped the collision at an overlap of 10 % of the pair's diameter; "
                    "LAMMPS has no such guard.)", ""]


EARLY_MS, LATE_MS = (5, 10, 20), (50, 100, 150, 200)


def mean_diff(res, key):
    """granflow's seed mean minus LAMMPS's, its standard error, LAMMPS's mean and spread (s.d.), granflow's spread."""
    (mg, sg, ng), (ml, sl, nl) = spread(res["granflow"], key), spread(res["lammps"], key)
    se = math.sqrt(sg ** 2 / ng + sl ** 2 / nl) if ng > 1 and nl > 1 else math.nan
    return mg - ml, se, ml, sl, sg


def verdict(res):
    """The acceptance lines of the issue judged on seed means (module docstring): a dict of figures and a bool."""
    out = {}
    z = {ms: mean_diff(res, (ms, 0)) for ms in EARLY_MS}
    v = {ms: mean_diff(res, (ms, 1)) for ms in EARLY_MS}
    mz = max(EARLY_MS, key=lambda ms: abs(z[ms][0]))
    mv = max(EARLY_MS, key=lambda ms: abs(v[ms][0] / v[ms][2]))
    out["early_depth"] = {"t_ms": mz, "diff_m": z[mz][0], "se_m": z[mz][1], "ok": abs(z[mz][0]) <= 1e-3}
    out["early_speed"] = {"t_ms": mv, "rel": v[mv][0] / v[mv][2], "se_rel": v[mv][1] / abs(v[mv][2]),
                          "ok": abs(v[mv][0] / v[mv][2]) <= 0.03}
    late = []
    for ms in LATE_MS:
        for i, what in ((0, "depth"), (1, "v")):
            d, se, _, sl, _ = mean_diff(res, (ms, i))
            if not math.isnan(d):
                late.append((abs(d) / sl if sl > 0 else math.inf, ms, what, d, se, sl))
    if late:
        r, ms, what, d, se, sl = max(late)
        out["late"] = {"ratio": r, "t_ms": ms, "what": what, "diff": d, "se": se, "spread": sl, "ok": r <= 3.0}
    for key in ("stop_s", "final_depth_m"):
        d, se, _, sl, _ = mean_diff(res, key)
        r = abs(d) / sl if sl > 0 else math.nan
        out[key] = {"diff": d, "se": se, "spread": sl, "ratio": r, "ok": bool(r <= 3.0)}
    return out


def judged(d, se, tol):
    """A mean difference ``d`` (>= 0) with standard error ``se`` against the line ``tol``, in words: met or
    not met on the means, and whether 2 standard errors resolve that."""
    if d <= tol:
        return "**met**" if d + 2 * se <= tol else "**met** on the means (|diff| + 2 SE beyond the line: not resolved)"
    return "**not met**" if d - 2 * se > tol else "**not resolved** (beyond the line, but within 2 SE of it)"


def verdict_lines(name, variant, res):
    """One line per acceptance line, judged on the seed means; then the seed spread against the single-run
    difference at 5-20 ms (is the unperturbed runs' difference of the size chaos gives two runs?)."""
    n = [len([r for r in res[e] if "error" not in r]) for e in ("granflow", "lammps")]
    vd = verdict(res)
    ok = lambda b: "**met**" if b else "**not met**"  # noqa: E731
    ez, ev = vd["early_depth"], vd["early_speed"]
    ez["status"] = judged(abs(ez["diff_m"]), ez["se_m"], 1e-3)
    ev["status"] = judged(abs(ev["rel"]), ev["se_rel"], 0.03)
    lines = [f"Acceptance on the seed means ({n[0]} granflow and {n[1]} LAMMPS runs; ± the standard error of the "
             "mean difference, sqrt(s_g²/n_g + s_L²/n_L)):", "",
             f"- depth through 20 ms within 1 mm: max |mean diff| {abs(ez['diff_m']) * 1e3:.2f} ± "
             f"{ez['se_m'] * 1e3:.2f} mm (at {ez['t_ms']} ms): {ez['status']}",
             f"- speed through 20 ms within 3 %: max |mean diff| / v {abs(ev['rel']) * 100:.1f} ± "
             f"{ev['se_rel'] * 100:.1f} % (at {ev['t_ms']} ms): {ev['status']}"]
    if "late" in vd:
        la = vd["late"]
        sc, unit = (1e3, "mm") if la["what"] == "depth" else (1.0, "m/s")
        lines.append(f"- 50-200 ms within 3 LAMMPS spreads (depth and speed): worst |mean diff| {abs(la['diff']) * sc:.3g}"
                     f" ± {la['se'] * sc:.2g} {unit} = {la['ratio']:.1f} spreads ({la['what']} at {la['t_ms']} ms): "
                     f"{ok(la['ok'])}")
    for key, label, sc, unit in (("stop_s", "stop time", 1e3, "ms"), ("final_depth_m", "final depth", 1e3, "mm")):
        e = vd[key]
        lines.append(f"- {label} within 3 LAMMPS spreads: |mean diff| {abs(e['diff']) * sc:.2f} ± {e['se'] * sc:.2f} "
                     f"{unit}, spread {e['spread'] * sc:.2f} {unit}, {f(e['ratio'], '{:.1f}')} spreads: {ok(e['ok'])}")
    lines += ["", "Seed-to-seed spread (s.d.) against the unperturbed runs' difference (is it the size of two chaotic "
              "runs' difference, sqrt(s_g² + s_L²)?):", "",
              "| t (ms) | spread depth g / L (mm) | single diff depth (mm) | / sqrt(s_g²+s_L²) | spread v g / L (m/s) | "
              "single diff v (m/s) | / sqrt(s_g²+s_L²) |", "|---|---|---|---|---|---|---|"]
    g0, l0 = res["granflow"][0], res["lammps"][0]
    for ms in EARLY_MS:
        row = [str(ms)]
        for i, sc, fm in ((0, 1e3, "{:.4f}"), (1, 1.0, "{:.4f}")):
            _, _, _, sl, sg = mean_diff(res, (ms, i))
            d1 = None if "error" in g0 or "error" in l0 else g0["at"][ms][i] - l0["at"][ms][i]
            both = math.hypot(sg, sl)
            row += [f"{fm.format(sg * sc)} / {fm.format(sl * sc)}", f(d1 and d1 * sc, fm.replace("{:", "{:+")),
                    f(abs(d1) / both if d1 is not None and both > 0 else None, "{:.1f}")]
        lines.append("| " + " | ".join(row) + " |")
    return lines + [""], vd


def perturbation_scan(scene, pk, *, amplitudes, seeds, tag, reuse):
    """LAMMPS runs of one bed at several perturbation amplitudes (m/s): if the spread at 5-20 ms does not
    depend on the amplitude, it has saturated, and any difference between the engines (a perturbation of
    its own size) gives two runs that far apart -- one run of each cannot be compared more closely."""
    rows = {}
    for amp in amplitudes:
        runs = []
        for s in range(1, seeds + 1):
            path = WORK / f"{tag}_scan{amp:g}_lammps_{s}.nc"
            if not (reuse and reusable(path, scene, "lammps")):
                lm.run_lammps(scene, path, packing=perturbed(pk, amp, 1000 + s))
            runs.append(metrics(path, scene))
        rows[amp] = {ms: (spread(runs, (ms, 0))[1], spread(runs, (ms, 1))[1]) for ms in EARLY_MS}
        print(f"  scan {amp:g} m/s: " + ", ".join(f"{ms} ms {z * 1e3:.3f} mm {v:.4f} m/s"
                                                 for ms, (z, v) in rows[amp].items()), flush=True)
    lines = [f"LAMMPS seed spread (s.d. of {seeds} runs) against the perturbation's size, {tag}:", "",
             "| perturbation (m/s) | " + " | ".join(f"{ms} ms: depth (mm), v (m/s)" for ms in EARLY_MS) + " |",
             "|---|" + "---|" * len(EARLY_MS)]
    for amp, r in rows.items():
        lines.append(f"| {amp:g} | " + " | ".join(f"{z * 1e3:.4f}, {v:.4f}" for z, v in r.values()) + " |")
    return lines + [""], rows


def granflow_pair_coeffs(sc, types):
    """dem.lammps.pair_coeffs for LAMMPS with the dashpots of docs/physics.md §2's rule as it stood before per-pair
    restitution (gamma_n m_eff for grain pairs, gamma_n sqrt(m_eff k) tau_c / pi for the others,
    gamma_n = -2 ln(e_n) / tau_c), linear law: the diagnostic ``--dashpot granflow``, which tells the
    damping's share of a difference between the engines from everything else (Hertz: unchanged)."""
    if sc.contact.model != "linear":
        return SCENE_PAIR_COEFFS(sc, types)
    c, w = sc.contact, sc.walls
    out = []
    for a in range(1, types.n + 1):
        for b in range(a, types.n + 1):
            e, mu = (w.e_n, w.mu) if types.wall in (a, b) else (c.e_n, c.mu)
            m = types.m_eff(a, b)
            g = -2.0 * math.log(e) / sc.tau_c
            eta = g * m if max(a, b) < types.wall else g * math.sqrt(m * sc.k) * sc.tau_c / math.pi
            out.append(f"pair_coeff {a} {b} hooke {sc.k!r} {eta!r} damping velocity tangential linear_history "
                       f"{sc.k * c.k_t_ratio!r} {c.gamma_t_ratio!r} {mu!r}" +
                       (" limit_damping" if c.ending == "force" else ""))
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", nargs="+", default=["test_small"])
    ap.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    ap.add_argument("--seeds", type=int, default=4, help="perturbed runs per engine (the spread)")
    ap.add_argument("--perturb", type=float, default=1e-4, help="RMS velocity perturbation per component (m/s)")
    ap.add_argument("--stem", default="lammps_crosscheck")
    ap.add_argument("--reuse", action="store_true",
                    help="read a run whose trajectory of the same scene is in benchmarks/_work/lammps_crosscheck")
    ap.add_argument("--cached-only", action="store_true",
                    help="with --reuse: a perturbed run not in WORK is left out, not run (the tables of what is there)")
    ap.add_argument("--no-restitution", action="store_true", help="skip the binary-collision tables")
    ap.add_argument("--scan", type=float, nargs="*", default=[],
                    help="perturbation amplitudes (m/s) of a LAMMPS-only spread scan of the first scene's first variant")
    ap.add_argument("--scan-runs", type=int, default=8, help="LAMMPS runs per amplitude of --scan")
    ap.add_argument("--dashpot", choices=("scene", "granflow"), default="scene",
                    help="LAMMPS's linear dashpots: the scene's e_n realised per pair (default) or granflow's "
                    "pre-change rule (a diagnostic: give --stem another name)")
    a = ap.parse_args(argv)
    if a.dashpot == "granflow":
        lm.pair_coeffs = granflow_pair_coeffs  # input_script looks it up at each call
        global LINEAR_NOTE
        LINEAR_NOTE = "LAMMPS given granflow's pre-change dashpots, --dashpot granflow"
    reason = lm.lammps_available()
    if reason:
        raise SystemExit(f"lammps_crosscheck: {reason}")
    machine = _common.machine_info()
    data = {"scenes": {}, "seeds": a.seeds, "perturb_m_s": a.perturb, "times_ms": TIMES_MS, "speeds_m_s": SPEEDS}
    md = ["# granflow DEM against LAMMPS pair granular (same bed, scene and law)", "",
          f"`nice -n 10 python benchmarks/lammps_crosscheck.py {' '.join(argv if argv is not None else sys.argv[1:])}`; "
          "LAMMPS 2025.7.22 (`lammps[mpi]` wheel, the `lammps` extra), dem/lammps.py's translation of the scene. "
          f"Runs of each engine: the unperturbed bed and up to {a.seeds} with every grain's velocity perturbed by a "
          f"Gaussian of {a.perturb:g} m/s (each block gives its count); spread: their standard deviation; diff = "
          "granflow - LAMMPS on the unperturbed bed (the single-run columns). Depth is the "
          "intruder's lowest point below the surface.", ""]
    for name in a.scenes:
        base = load_scene(name).replace(run={"stop": "duration"})
        pk = prepare(base, cache_dir=WORK / "packings", progress=False)
        entry = data["scenes"][name] = {"n_grains": pk.n_grains, "impacts": {}, "restitution": {}}
        md += [f"## {name}: {pk.n_grains} grains, intruder R = {base.intruder.radius * 100:g} cm at "
               f"{base.intruder.v0:g} m/s, {base.run.duration:g} s", ""]
        for model in () if a.no_restitution else ("linear", "hertz"):
            sc = base.replace(contact={"model": "linear"} if model == "linear" else HERTZ)
            t = time.perf_counter()
            rows = restitution_table(sc)
            print(f"{name} restitution {model}: {time.perf_counter() - t:.1f} s", flush=True)
            entry["restitution"][model] = rows
            md += restitution_lines(name, model, rows)
        for variant in a.variants:
            sc = base.replace(**VARIANTS[variant])
            print(f"{name} {variant}", flush=True)
            res = impact(sc, pk, seeds=a.seeds, sigma=a.perturb, tag=f"{name}_{variant}", reuse=a.reuse,
                         cached_only=a.cached_only)
            entry["impacts"][variant] = res
            md += impact_lines(name, variant, res)
            vlines, entry.setdefault("verdict", {})[variant] = verdict_lines(name, variant, res)
            md += vlines
            if a.scan and variant == a.variants[0] and name == a.scenes[0]:
                slines, entry["scan"] = perturbation_scan(sc, pk, amplitudes=a.scan, seeds=a.scan_runs,
                                                          tag=f"{name}_{variant}", reuse=a.reuse)
                md += slines
            _common.write_results(a.stem, md, data, machine=machine, default=str)
    _common.write_results(a.stem, md, data, machine=_common.machine_info(), default=str)
    print("\n".join(md))


if __name__ == "__main__":
    main()
