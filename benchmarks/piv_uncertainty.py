"""Per-vector PIV uncertainty (piv/pair/uncertainty.py) against the true error on realistic renders.

Run: ``nice -n 10 python benchmarks/piv_uncertainty.py [--quick] [--seeds 2] [--size 384]``.
Pairs: :func:`synthetic_data.pairs.photoelastic_pair` (dense bidisperse pack, dark field, contact
forces changed by 0 / 30 % rms between the frames, photon + read noise, integer counts) with
10 / 20 / 30 px disks, and Gaussian particle images (3 px, 0.05 ppp); uniform (2.9 px), shear
(0.02 px/px) and vortex (solid rotation, 0.02 rad/frame: 0-5 px) displacements at 2 % noise,
8 bit; sweeps at 20 px disks: noise 1 / 5 %, 12 bit, uniform 0 / 0.5 / 4 / 8 px. PIVSettings()
defaults (64 -> 32 -> 16 px, correlation averaging); 30 % force change also with
PIVSettings.photoelastic().  Truth: the disks' rigid motion averaged over the disk pixels of each
16 px window (piv_accuracy.disk_window_truth), the flow at the node for particles.

Per case, pooled over seeds and both components of the OK vectors (replaced ones apart): the
fraction of |error| / sigma below 1 and 1.96 (targets 68 % / 95 %), rms error over rms sigma,
and Spearman's rank correlation of sigma with |error|.  The error is taken against the truth seen
through the vector's own spatial response (correlation averaging sums the planes of the 3 x 3
block of windows weighted 4 / 2 / 1, so the 16 px window truths are averaged with those weights),
and, in two further columns, against the 16 px window's truth alone.  Beside it the peak-ratio method
(Charonko & Vlachos 2013 style): sigma a function of the peak ratio, calibrated as the rms error
in peak-ratio bins on seed 0 of every case pooled, evaluated on the other seeds.  Cost: the time
spent in window_uncertainty over the time of correlate_pair.  Writes
``benchmarks/results/piv_uncertainty.md`` and ``.json`` (``--quick``: ``piv_uncertainty_quick``).
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from _common import RESULTS, machine_info, write_results
from piv_accuracy import disk_window_truth, nodes


def cases(quick):
    out = []
    kinds = ("particles", 10, 20, 30)
    flows = ("uniform", "shear", "vortex")
    for kind in kinds:
        for fl in flows:
            for fc in ((0.0,) if kind == "particles" else (0.0, 0.3)):
                out.append(dict(kind=kind, flow=fl, force=fc, noise=0.02, bits=8, preset="default"))
    for kind in (10, 20, 30):
        out.append(dict(kind=kind, flow="uniform", force=0.3, noise=0.02, bits=8, preset="photoelastic"))
    for n in (0.01, 0.05):
        out.append(dict(kind=20, flow="uniform", force=0.0, noise=n, bits=8, preset="default"))
    out.append(dict(kind=20, flow="uniform", force=0.0, noise=0.02, bits=12, preset="default"))
    out.append(dict(kind=20, flow="shear", force=0.3, noise=0.02, bits=12, preset="default"))
    for d in (0.0, 0.5, 4.0, 8.0):
        out.append(dict(kind=20, flow=f"uniform:{d}", force=0.0, noise=0.02, bits=8, preset="default"))
    out.append(dict(kind="particles", flow="uniform:8.0", force=0.0, noise=0.02, bits=8, preset="default"))
    out.append(dict(kind="particles", flow="uniform", force=0.0, noise=0.05, bits=12, preset="default"))
    if quick:
        out = [c for c in out if c["flow"] == "uniform" and c["noise"] == 0.02 and c["bits"] == 8]
    return out


def make_flow(name, shape):
    from synthetic_data.flows import SimpleShear, SolidRotation, Uniform

    centre = ((shape[1] - 1) / 2.0, (shape[0] - 1) / 2.0)
    if name == "uniform":
        return Uniform(dcol=2.37, drow=-1.62)
    if name == "shear":
        return SimpleShear(rate=0.02, center_row=centre[1])
    if name == "vortex":
        return SolidRotation(omega=0.02, center=centre)
    d = float(name.split(":")[1])
    return Uniform(dcol=0.8 * d, drow=-0.6 * d)


def render(c, shape, seed):
    from synthetic_data.pairs import particle_image_pair, photoelastic_pair

    flow = make_flow(c["flow"], shape)
    if c["kind"] == "particles":
        a, b = particle_image_pair(flow, shape, seed=seed, noise=c["noise"], bit_depth=c["bits"])
        cols, rows = nodes(shape)
        tc, tr = flow.displacement(cols, rows)
    else:
        a, b, truth = photoelastic_pair(flow, shape, seed=seed, disk_diameter_px=float(c["kind"]),
                                        force_change=c["force"], noise=c["noise"], bit_depth=c["bits"])
        cols, rows = nodes(shape)
        tc, tr = disk_window_truth(flow, shape, seed, cols, rows, truth=truth)
    return a, b, cols, rows, tc, tr


def response_truth(t):
    """The 16 px windows' truths averaged as correlation averaging sums their planes (4 / 2 / 1)."""
    from scipy import ndimage

    k = np.array([[1.0, 2.0, 1.0], [2.0, 4.0, 2.0], [1.0, 2.0, 1.0]])
    ok = np.isfinite(t)
    with np.errstate(invalid="ignore", divide="ignore"):
        return (ndimage.convolve(np.where(ok, t, 0.0), k, mode="constant")
                / ndimage.convolve(ok.astype(float), k, mode="constant"))


class Timer:
    """Wraps the uncertainty's functions (piv.pair.uncertainty, as multipass and windows call them)
    to add up the seconds spent in them."""

    def __init__(self):
        import piv.pair.multipass as MP
        import piv.pair.uncertainty as U

        self.seconds = 0.0
        for mod, name in ((U, "window_uncertainty"), (MP, "scatter_uncertainty"), (MP, "replaced_uncertainty")):
            setattr(mod, name, self.wrap(getattr(mod, name)))

    def wrap(self, inner):
        def timed(*a, **k):
            t = time.perf_counter()
            out = inner(*a, **k)
            self.seconds += time.perf_counter() - t
            return out

        return timed


def spearman(x, y):
    from scipy.stats import spearmanr

    return float(spearmanr(x, y).statistic) if x.size > 2 else float("nan")


def ppr_model(train):
    """sigma(peak ratio): rms error per component in peak-ratio quantile bins (log-interpolated)."""
    pr = np.concatenate([t[0] for t in train])
    e = np.concatenate([t[1] for t in train])
    edges = np.quantile(pr, np.linspace(0, 1, 21))
    mid, rms = [], []
    for lo, hi in zip(edges[:-1], edges[1:]):
        s = (pr >= lo) & (pr <= hi)
        if s.sum() > 10:
            mid.append(np.median(pr[s]))
            rms.append(np.sqrt(np.mean(e[s] ** 2)))
    mid, rms = np.array(mid), np.array(rms)
    return lambda x: np.exp(np.interp(np.log(np.clip(x, mid[0], mid[-1])), np.log(mid), np.log(rms)))


def stats(err, sig):
    ok = np.isfinite(err) & np.isfinite(sig) & (sig > 0)
    err, sig = err[ok], sig[ok]
    if err.size == 0:
        return {"n": 0} | dict.fromkeys(("cov1", "cov196", "rms_ratio", "spearman", "rms_err", "rms_sig"), float("nan"))
    z = np.abs(err) / sig
    return {"n": int(err.size), "cov1": float(np.mean(z < 1.0)), "cov196": float(np.mean(z < 1.96)),
            "rms_ratio": float(np.sqrt(np.mean(err ** 2)) / np.sqrt(np.mean(sig ** 2))),
            "spearman": spearman(sig, np.abs(err)), "rms_err": float(np.sqrt(np.mean(err ** 2))),
            "rms_sig": float(np.sqrt(np.mean(sig ** 2)))}


def plot(curves, name):
    """Calibration: rms true error in bins of the predicted sigma (1:1 = calibrated); |error| / sigma
    against the half-normal it should follow."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(10, 4.2))
    FigureCanvasAgg(fig)
    ax, bx = fig.add_subplot(1, 2, 1), fig.add_subplot(1, 2, 2)
    lo, hi = np.inf, 0.0
    for label, c in curves.items():
        ax.plot(c["sigma"], c["rms_error"], "o-", ms=4, label=f"{label} (n = {c['n']})")
        lo, hi = min(lo, min(c["sigma"]), min(c["rms_error"])), max(hi, max(c["sigma"]), max(c["rms_error"]))
        z = np.asarray(c["z"], float)
        bx.step(np.linspace(0, 4, 41)[:-1], z / z.sum() / 0.1, where="post", label=label)
    ax.plot([lo, hi], [lo, hi], "k--", lw=1, label="calibrated")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("predicted sigma, rms in the bin (px)")
    ax.set_ylabel("rms true error in the bin (px)")
    ax.legend(fontsize=7)
    zz = np.linspace(0, 4, 200)
    bx.plot(zz, np.sqrt(2 / np.pi) * np.exp(-zz ** 2 / 2), "k--", lw=1, label="half-normal")
    bx.set_xlabel("|error| / sigma (OK vectors, both components)")
    bx.set_ylabel("density")
    bx.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(RESULTS / name, dpi=130)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--seeds", type=int, default=2)
    ap.add_argument("--size", type=int, default=384)
    args = ap.parse_args()
    from piv.pair import correlate_pair
    from piv.settings import PIVSettings

    shape = (args.size, args.size)
    warm = render(cases(True)[1], (128, 128), 0)  # compile (or load) every kernel before timing
    for st in (PIVSettings(), PIVSettings.photoelastic()):
        correlate_pair(warm[0], warm[1], cols=warm[2], rows=warm[3], settings=st)
    timer = Timer()
    rows_out, train = [], []
    t_corr = 0.0
    for c in cases(args.quick):
        st = PIVSettings.photoelastic() if c["preset"] == "photoelastic" else PIVSettings()
        per = []
        for seed in range(args.seeds):
            a, b, cols, rows, tc, tr = render(c, shape, 100 + seed)
            t = time.perf_counter()
            res = correlate_pair(a, b, cols=cols, rows=rows, settings=st)
            t_corr += time.perf_counter() - t
            e = np.stack([res.dcol - response_truth(tc), res.drow - response_truth(tr)])
            s = np.stack([res.dcol_err, res.drow_err])
            f = np.broadcast_to(res.flag, e.shape)
            pr = np.broadcast_to(res.peak_ratio, e.shape)
            per.append((e, s, f, pr, np.stack([res.dcol - tc, res.drow - tr])))
            if seed == 0:
                ok = (f == 0) & np.isfinite(e) & np.isfinite(pr)
                train.append((pr[ok], e[ok]))
        rows_out.append((c, per))
        print(c, "done", flush=True)
    model = ppr_model(train)
    table, data = [], []
    for c, per in rows_out:
        e = np.concatenate([p[0][p[2] == 0] for p in per])
        s = np.concatenate([p[1][p[2] == 0] for p in per])
        er = np.concatenate([p[0][p[2] == 1] for p in per])
        sr = np.concatenate([p[1][p[2] == 1] for p in per])
        held = [p for p in per[1:]] or per
        ep = np.concatenate([p[0][(p[2] == 0) & np.isfinite(p[3])] for p in held])
        sp = model(np.concatenate([p[3][(p[2] == 0) & np.isfinite(p[3])] for p in held]))
        e16 = np.concatenate([p[4][p[2] == 0] for p in per])
        cs, pp, rp, c16 = stats(e, s), stats(ep, sp), stats(er, sr), stats(e16, s)
        data.append({"case": c, "cs": cs, "ppr": pp, "replaced": rp, "cs_window_truth": c16})
        table.append(c | {"cs": cs, "ppr": pp, "replaced": rp, "c16": c16})
    groups = {"forces unchanged": lambda c: c["force"] == 0.0,
              "30 % force change, default": lambda c: c["force"] > 0 and c["preset"] == "default",
              "30 % force change, photoelastic()": lambda c: c["force"] > 0 and c["preset"] == "photoelastic"}
    curves = {}
    for name, pick in groups.items():
        e = np.concatenate([p[0][p[2] == 0] for c, per in rows_out if pick(c) for p in per])
        s = np.concatenate([p[1][p[2] == 0] for c, per in rows_out if pick(c) for p in per])
        ok = np.isfinite(e) & np.isfinite(s) & (s > 0)
        e, s = e[ok], s[ok]
        edges = np.quantile(s, np.linspace(0, 1, 13))
        b = np.clip(np.searchsorted(edges, s, side="right") - 1, 0, 11)
        curves[name] = {"sigma": [float(np.sqrt(np.mean(s[b == k] ** 2))) for k in range(12)],
                        "rms_error": [float(np.sqrt(np.mean(e[b == k] ** 2))) for k in range(12)],
                        "z": np.histogram(np.abs(e) / s, bins=np.linspace(0, 4, 41))[0].tolist(), "n": int(e.size)}
    plot(curves, "piv_uncertainty_quick.png" if args.quick else "piv_uncertainty.png")
    cost = timer.seconds / t_corr
    lines = ["# Per-vector PIV uncertainty against the true error", "",
             f"`nice -n 10 python benchmarks/piv_uncertainty.py{' --quick' if args.quick else ''} --seeds {args.seeds} "
             f"--size {args.size}` — {args.size}² pairs, {args.seeds} seeds a case; OK vectors, both components "
             "pooled, error against the truth through the vector's spatial response (16 px window truths "
             "averaged 4 / 2 / 1 over the 3 x 3 block, as correlation averaging sums their planes). CS: correlation statistics (piv/pair/uncertainty.py, as stored in u_x_err / u_z_err); "
             "PPR: sigma from the peak ratio, calibrated on seed 0 of all cases, evaluated on the others. "
             "Coverage = fraction of |error| < k sigma (targets 68 / 95 %); ratio = rms error / rms sigma; "
             "rho = Spearman rank correlation of sigma with |error|. Replaced: the REPLACED vectors' CS "
             "coverage (n of them).", "",
             "| images | flow | force change | noise | bits | settings | rms error (px) | CS 1σ | CS 1.96σ | "
             "CS ratio | CS ρ | 16 px truth: CS 1σ, 1.96σ | PPR 1σ | PPR 1.96σ | PPR ρ | replaced n, 1σ, 1.96σ |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    pct = lambda x: f"{100 * x:.0f} %" if x == x else "-"  # noqa: E731
    for r in table:
        cs, pp, rp = r["cs"], r["ppr"], r["replaced"]
        kind = "particles" if r["kind"] == "particles" else f"disks {r['kind']} px"
        rep = f"{rp['n']}, {pct(rp['cov1'])}, {pct(rp['cov196'])}" if rp["n"] else "0"
        lines.append(f"| {kind} | {r['flow']} | {100 * r['force']:.0f} % | {100 * r['noise']:.0f} % | {r['bits']} | "
                     f"{r['preset']} | {cs['rms_err']:.3f} | {pct(cs['cov1'])} | {pct(cs['cov196'])} | "
                     f"{cs['rms_ratio']:.2f} | {cs['spearman']:.2f} | {pct(r['c16']['cov1'])}, {pct(r['c16']['cov196'])} | "
                     f"{pct(pp['cov1'])} | {pct(pp['cov196'])} | "
                     f"{pp['spearman']:.2f} | {rep} |")
    allc = [r["cs"] for r in table if r["cs"]["n"]]
    lines += ["", f"Cost: the uncertainty (window_uncertainty, scatter_uncertainty, replaced_uncertainty) took {100 * cost:.1f} % of correlate_pair's time "
              f"({timer.seconds:.1f} s of {t_corr:.1f} s; the windows' copies not included). "
              f"Median over cases: CS 1σ {pct(np.median([x['cov1'] for x in allc]))}, "
              f"1.96σ {pct(np.median([x['cov196'] for x in allc]))}, "
              f"ρ {np.median([x['spearman'] for x in allc]):.2f}. Timings on a loaded machine."]
    lines += ["", f"![rms error against sigma in sigma bins, and |error| / sigma]"
              f"({'piv_uncertainty_quick.png' if args.quick else 'piv_uncertainty.png'})"]
    write_results("piv_uncertainty_quick" if args.quick else "piv_uncertainty", lines,
                  {"cases": data, "calibration": curves, "cost_fraction": cost, "seconds_uncertainty": timer.seconds,
                   "seconds_correlate": t_corr}, machine=machine_info())
    print("\n".join(lines))


if __name__ == "__main__":
    main()
