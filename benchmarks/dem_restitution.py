"""Restitution every pair type realises: pair type x law x ending x e_n x impact speed (docs/physics.md §2).

Head-on binary collisions on the Engine (dem.binary: the shipped scenes' 4.3 / 6.0 mm grains, wall
particles of the mean diameter, an intruder of 10 mean grain masses), gravity and friction off, at
the default step (1/50 of the stiffest contact's collision time).  Each cell: the restitution
realised and the steps the contact lasted; the dashpot coefficient c (gamma_m = c sqrt(k_eff m_eff))
of each law and ending, and the e' LAMMPS `pair granular` needs for the same dashpot, head the table.

    python benchmarks/dem_restitution.py

Writes benchmarks/results/dem_restitution.md and .json (about 10 s).
"""

from __future__ import annotations

import _common  # noqa: F401  (this tree first on sys.path)
from _common import machine_info, write_results

from dem.binary import PAIRS, collide
from dem.damping import damping_coefficient, lammps_restitution

E_N = (0.1, 0.5, 0.9)
SPEEDS = (0.1, 1.0, 3.0)  # m/s
LAWS = (("linear", False), ("hertz", True))
ENDINGS = ("force", "overlap")


def measure() -> dict:
    rows = []
    for law, hertz in LAWS:
        for ending in ENDINGS:
            for pair in PAIRS:
                for e_n in E_N:
                    for v0 in SPEEDS:
                        e, steps = collide(pair, e_n, v0, ending=ending, hertz=hertz)
                        rows.append(dict(pair=pair, law=law, ending=ending, e_n=e_n, v0=v0, e=float(e), steps=steps))
    coeffs = [dict(law=law, ending=ending, e_n=e_n, c=damping_coefficient(e_n, ending, hertz),
                   lammps_coeff_restitution=lammps_restitution(e_n, ending, hertz, "coeff_restitution"),
                   lammps_tsuji=lammps_restitution(e_n, ending, hertz, "tsuji"),
                   lammps_tsuji_without_sqrt2=lammps_restitution(e_n, ending, hertz, "tsuji", sqrt2=False))
              for law, hertz in LAWS for ending in ENDINGS for e_n in E_N]
    return {"rows": rows, "coefficients": coeffs, "speeds_m_s": list(SPEEDS)}


def table(res: dict) -> list[str]:
    md = ["# DEM restitution by pair type (benchmarks/dem_restitution.py)", "",
          "Head-on binary collisions, gravity and friction off, default step (1/50 of the stiffest contact's "
          "collision time). Every contact's dashpot is `c sqrt(k_eff m_eff)` with its own m_eff (dem.damping). "
          "Cells: realised e at 0.1 / 1 / 3 m/s (steps in contact at 1 m/s).", "",
          "## Dashpot coefficient and the LAMMPS `pair granular` equivalent", "",
          "| law | ending | e_n | c | e' for `damping coeff_restitution` | e' for `damping tsuji` (x sqrt 2) "
          "| e' for `damping tsuji` (no sqrt 2) |", "|---|---|---|---|---|---|---|"]
    fmt = lambda x: "n/a" if x != x else f"{x:.4f}"  # noqa: E731  (NaN: LAMMPS' formula cannot reach c)
    for c in res["coefficients"]:
        md.append(f"| {c['law']} | {c['ending']} | {c['e_n']} | {c['c']:.5f} | {fmt(c['lammps_coeff_restitution'])} "
                  f"| {fmt(c['lammps_tsuji'])} | {fmt(c['lammps_tsuji_without_sqrt2'])} |")
    md += ["", "The 'force' ending is LAMMPS' `limit_damping`; n/a: the contact is overdamped beyond what that "
           "LAMMPS formula gives.", ""]
    rows = res["rows"]
    worst = {}
    for law, _ in LAWS:
        for ending in ENDINGS:
            md += [f"## {law}, '{ending}' ending", "", "| pair | " + " | ".join(f"e_n = {e}" for e in E_N) + " |",
                   "|---|" + "---|" * len(E_N)]
            for pair in PAIRS:
                cells = []
                for e_n in E_N:
                    sel = [r for r in rows if (r["law"], r["ending"], r["pair"], r["e_n"]) == (law, ending, pair, e_n)]
                    es = " / ".join(f"{r['e']:.4f}" for r in sel)
                    steps = next(r["steps"] for r in sel if r["v0"] == 1.0)
                    cells.append(f"{es} ({steps})")
                    worst[(law, ending)] = max(worst.get((law, ending), 0.0), *(abs(r["e"] - e_n) for r in sel))
                md.append(f"| {pair} | " + " | ".join(cells) + " |")
            md += ["", f"Largest |e - e_n|: {worst[(law, ending)]:.4f}.", ""]
    return md


def main():
    res = measure()
    print(write_results("dem_restitution", table(res), res, machine=machine_info()))


if __name__ == "__main__":
    main()
