"""G² against force on realistic photoelastic renders: the calibration, its R², where the fringes saturate.

Renders: :func:`synthetic_data.pairs.photoelastic_pair` frame a (dense bidisperse pack, size ratio 1.4, dark
field, PSM-1 f_sigma = 7 kN/m at 0.4 mm/px, each disk's stress field from its contacts through the stress-optic
law, PSF 0.7 px, pixel integration, 2 % sensor noise, 8 bit), 512 x 512 px, mean diameters 10, 20, 30 px, loads
spread by rendering at mean centre fringe orders 0.05 ... 0.8 (exponential contact forces within each), seeds
0-2.  Truth: each disk's summed contact-force magnitude (N) from the renderer's contacts.  G² per disk from
:func:`piv.grains.force_proxy.gradient_squared` at the true centres plus an error of ``centre_error`` px rms (the
tracker's acceptance: 0.05 px), for rims of 0-3 px.  Per size class (the two diameters apart): the binned
median of G² against F gives the peak force ``F_peak`` beyond which G² falls (fringes denser than the pixels);
:class:`piv.grains.force_proxy.ForceCalibration` is fitted on the disks with F <= F_peak and its R² reported, with
``f_sat`` (the saturation force of the fit), Spearman's rho and whether the binned medians rise monotonically.

Then end to end on a DEM run (the shipped ``test_small`` scene, 1 m/s impact, its first 80 frames): the video
rendered with the photoelastic model (contacts by overlap, 2 % noise, 8 bit) at 0.2 and 0.4 mm/px, a G² calibration
per disk size fitted on the even frames (:func:`synthetic_data.workflows.grains.calibrate_render`), and on the odd
frames the contact pressure from the image (G² through it) against the one from the forces the renderer drew and
the one from the DEM's own ``force`` (dashpots and friction included), all on one grid of 2 mm nodes with the
velocity's kernel (:func:`synthetic_data.workflows.grains.grain_flowfield`, :func:`compare.grains.grain_comparison`).

    nice -n 10 python benchmarks/grains_force_proxy.py          # about 5 min on a loaded machine
"""

from __future__ import annotations

import time

import _common  # noqa: F401  (this tree first on sys.path)
import numpy as np

from piv.grains.force_proxy import ForceCalibration, gradient_squared, peak_force
from synthetic_data.flows import Uniform
from synthetic_data.pairs import photoelastic_pair

SIZES = (10.0, 20.0, 30.0)
LOADS = (0.05, 0.1, 0.2, 0.35, 0.5, 0.8)
SEEDS = (0, 1, 2)
RIMS = (0.0, 1.0, 2.0)
CENTRE_ERRORS = (0.0, 0.05)
SHAPE = (512, 512)
BINS = 12
# the end-to-end material: test_small's soft grains (v_f = 30 m/s) carry at most ~4 N, fringe orders below 0.3 in PSM-1;
# an experiment picks its material for its loads: 1 kN/m (*chosen*) brings them to ~1
F_SIGMA = 1e3


def _renders(d):
    """Per disk of every render: (radius px, force N, frame index) and the frames with their centres."""
    frames, rows = [], []
    for load in LOADS:
        for seed in SEEDS:
            a, _, tr = photoelastic_pair(Uniform(0.0, 0.0), SHAPE, seed=seed, disk_diameter_px=d, noise=0.02,
                                         bit_depth=8, mean_fringe_order=load)
            n = tr.cols_a.size
            frames.append((a, tr.cols_a, tr.rows_a, tr.radius))
            rows.append(np.column_stack([tr.radius, tr.contacts_a.load_on(n), np.full(n, len(frames) - 1)]))
    return frames, np.concatenate(rows)


def _spearman(a, b):
    ra, rb = np.argsort(np.argsort(a)), np.argsort(np.argsort(b))
    return float(np.corrcoef(ra, rb)[0, 1])


def _class_study(g2, force):
    """Peak force from binned medians, the calibration below it, and its figures."""
    ok = np.isfinite(g2)
    g2, force = g2[ok], force[ok]
    edges = np.quantile(force, np.linspace(0, 1, BINS + 1))
    centre = 0.5 * (edges[1:] + edges[:-1])
    med = np.array([np.median(g2[(force >= edges[k]) & (force <= edges[k + 1])]) for k in range(BINS)])
    kp = int(np.argmax(med))
    f_peak = peak_force(g2, force, bins=BINS)
    below = force <= f_peak
    cal = ForceCalibration.fit(g2, force, f_max=f_peak)
    lin = ForceCalibration.fit(g2, force, f_max=f_peak, shape=1.0)
    inv = cal.force(g2[below], cap=False)
    fin = np.isfinite(inv)
    mono = bool(np.all(np.diff(med[:kp + 1]) > 0))
    return {"n": int(below.sum()), "n_all": int(ok.sum()), "f_peak": f_peak, "f_max": float(force.max()),
            "g0": cal.g0, "g_sat": cal.g_sat, "f_sat": cal.f_sat, "p": cal.p, "r2": cal.r2, "r2_p1": lin.r2,
            "f_sat_p1": lin.f_sat, "force_rms_error": float(np.sqrt(np.mean((inv[fin] - force[below][fin]) ** 2))),
            "force_rms": float(np.sqrt(np.mean(force[below] ** 2))), "inverted_fraction": float(fin.mean()),
            "spearman": _spearman(g2[below], force[below]), "monotonic_bins": mono,
            "bins_F": centre.tolist(), "bins_G2": med.tolist()}


def _end_to_end(m_per_px, work):
    """Pressure from the image against the renderer's forces and the DEM's, on the odd frames of a test_small run."""
    from compare.grains import grain_comparison
    from dem.run import run_impact
    from dem.scene import load_scene
    from dem.trajectory import open_trajectory
    from synthetic_data.photoelastic import ContactLaw, PhotoelasticStyle, contact_forces
    from synthetic_data.sensor import Sensor
    from synthetic_data.video import render_trajectory
    from synthetic_data.workflows.demo import demo_camera
    from synthetic_data.workflows.grains import calibrate_render, grain_flowfield

    scene = load_scene("test_small")
    path = work / "test_small.nc"
    if not path.exists():
        run_impact(scene, path, cache_dir=work / "cache")
    traj = open_trajectory(path, load=True).isel(time=slice(0, 80))
    law = ContactLaw(k=scene.k, law=scene.contact.model, d_mean=scene.d_mean)
    cam = demo_camera(traj, m_per_px=m_per_px)
    video = work / f"video_{m_per_px * 1e3:g}mm_fsigma{F_SIGMA:g}"
    if not (video / "granflow.json").exists():
        render_trajectory(traj, cam, video, bit_depth=8, fmt="png", photoelastic=PhotoelasticStyle(fringe_value=F_SIGMA),
                          contact_law=law, sensor=Sensor().with_noise(0.02, mean_signal=0.2), fresh=True)
    nt = traj.sizes["time"]
    cal = calibrate_render(traj, video, contact_law=law, frames=np.arange(0, nt, 2), bins=8)
    # the renderer's own per-grain forces (elastic, from the overlaps), as a trajectory variable
    kind, radius = np.asarray(traj["kind"].values), np.asarray(traj["radius"].values, float)
    drawn = np.zeros((nt, radius.size), np.float32)
    for k in range(nt):
        st = traj.isel(time=k)
        ix, iz = float(st["intruder_x"]), float(st["intruder_z"])
        intr = {"x": ix, "z": iz, "radius": float(traj.attrs["intruder_radius"])} if np.isfinite(ix + iz) else None
        c = contact_forces(st["x"].values, st["z"].values, radius, law=law, kind=kind, intruder=intr)
        drawn[k] = np.bincount(c.disk, weights=c.normal, minlength=radius.size)
    odd = np.arange(1, nt, 2)
    kw = dict(dx=0.002, frames=odd)
    f_img = grain_flowfield(traj, video=video, calibration=cal, **kw)
    f_drawn = grain_flowfield(traj.assign(force=(("time", "particle"), drawn, traj["force"].attrs)), **kw)
    f_dem = grain_flowfield(traj, **kw)
    comp = grain_comparison([f_drawn, f_img, f_dem], ["renderer forces", "image G²", "DEM force"])
    rows = comp["contact_pressure"]["rows"]
    d_px = sorted(2 * r / m_per_px for r in cal)
    return {"m_per_px": m_per_px, "disk_d_px": d_px, "calibration": {f"{2 * r / m_per_px:.1f}": vars(c) | {}
                                                                   for r, c in cal.items()},
            "pressure": rows, "granular_temperature_mean": comp["granular_temperature"]["rows"][2]["mean"],
            "d2min_mean": comp["d2min"]["rows"][2]["mean"], "spin_rms": float(np.sqrt(np.nanmean(
                f_dem["spin"].values ** 2))) if "spin" in f_dem else None}


def main():
    out = {"cases": []}
    t0 = time.perf_counter()
    for d in SIZES:
        frames, per = _renders(d)
        rng = np.random.default_rng(7)
        for err in CENTRE_ERRORS:
            for rim in RIMS:
                g2 = np.empty(per.shape[0])
                k = 0
                for a, c, r, rad in frames:
                    dc, dr = (err / np.sqrt(2)) * rng.standard_normal((2, c.size))
                    g2[k:k + c.size] = gradient_squared(a, c + dc, r + dr, rad, rim_px=rim)[0]
                    k += c.size
                small = per[:, 0] < 0.5 * (per[:, 0].min() + per[:, 0].max())
                for cls, sel in (("small", small), ("large", ~small)):
                    res = _class_study(g2[sel], per[sel, 1])
                    res.update(d_mean_px=d, d_px=float(2 * np.median(per[sel, 0])), cls=cls, rim_px=rim,
                               centre_error_px=err)
                    out["cases"].append(res)
        print(f"d = {d:g} px done ({time.perf_counter() - t0:.0f} s)", flush=True)
    lines = ["# G² against force on photoelastic renders", "",
             "`nice -n 10 python benchmarks/grains_force_proxy.py`: `photoelastic_pair` frame a, 512², dark field, "
             "PSM-1 at 0.4 mm/px, PSF 0.7 px, 2 % noise, 8 bit, mean centre fringe orders "
             f"{', '.join(map(str, LOADS))} x seeds {list(SEEDS)} per size; the two disk sizes of each pack apart. "
             "Fit `G² = g0 + g_sat (1 - exp(-(F / f_sat)^p))` on the disks with F <= F_peak (the upper edge of the "
             f"force bin, of {BINS} with equal counts, whose median G² is largest; beyond it the fringes are denser "
             "than the pixels and G² falls). F: summed contact-force magnitude per disk (N); G² in px^-2 "
             "(intensity as a fraction of full scale). R² (p = 1): the same fit with the linear onset. Force error: "
             "rms of the inverted calibration against the truth over the fitted disks that invert (fraction "
             "given), beside the rms force.", "",
             "| disk d (px) | rim (px) | centre error (px) | disks fitted / all | F_peak (N) | F max (N) | g0 | "
             "g_sat | f_sat (N) | p | R² | R² (p = 1) | force error / rms force (N) | inverted | Spearman | "
             "binned medians rise |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for c in out["cases"]:
        lines.append(f"| {c['d_px']:.1f} | {c['rim_px']:g} | {c['centre_error_px']:g} | {c['n']} / {c['n_all']} | "
                     f"{c['f_peak']:.3g} | {c['f_max']:.3g} | {c['g0']:.2e} | {c['g_sat']:.2e} | {c['f_sat']:.3g} | "
                     f"{c['p']:.2f} | {c['r2']:.3f} | {c['r2_p1']:.3f} | {c['force_rms_error']:.3g} / "
                     f"{c['force_rms']:.3g} | {100 * c['inverted_fraction']:.0f} % | {c['spearman']:.3f} | "
                     f"{'yes' if c['monotonic_bins'] else 'no'} |")
    work = _common.WORK / "grains"
    work.mkdir(parents=True, exist_ok=True)
    out["end_to_end"] = [_end_to_end(m, work) for m in (2e-4, 4e-4)]
    print(f"end to end done ({time.perf_counter() - t0:.0f} s)", flush=True)
    lines += ["", "## End to end: a DEM run, its photoelastic video, the contact pressure from G²", "",
              "test_small (1 m/s), frames 0-79; calibration per disk size on the even frames, pressure (N/m, 2 mm "
              "grid, kernel = the velocity's) on the odd frames; differences and correlations (node by node) "
              "against the pressure from the forces the renderer drew.", "",
              "| m/px (mm) | disks (px) | calibration R² per size | pressure from | mean (N/m) | rms difference "
              "(N/m) | relative | correlation |", "|---|---|---|---|---|---|---|---|"]
    for e in out["end_to_end"]:
        r2 = ", ".join(f"{c['r2']:.3f}" for c in e["calibration"].values())
        for r in e["pressure"]:
            rel = "-" if r["relative_rms_difference"] is None else f"{100 * r['relative_rms_difference']:.0f} %"
            lines.append(f"| {e['m_per_px'] * 1e3:g} | {', '.join(f'{d:.0f}' for d in e['disk_d_px'])} | {r2} | "
                         f"{r['label']} | {_common.fmt_value(r['mean'], '{:.3g}')} | "
                         f"{_common.fmt_value(r['rms_difference'], '{:.3g}')} | {rel} | "
                         f"{_common.fmt_value(r['correlation'], '{:.3f}')} |")
    e = out["end_to_end"][0]
    lines += ["", f"DEM grain fields on the same frames (means over nodes with data): granular temperature "
              f"{e['granular_temperature_mean']:.3g} m²/s², D²_min {e['d2min_mean']:.3g} m² (lag 4 frames), "
              f"spin rms {e['spin_rms']:.3g} rad/s."]
    _common.write_results("grains_force_proxy", lines, out, machine=_common.machine_info())
    print("\n".join(lines))


if __name__ == "__main__":
    main()
