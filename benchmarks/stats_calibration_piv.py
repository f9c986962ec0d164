"""Coverage of the comparison's 95 % intervals on PIV of a rendered DEM run, against that run's own truth.

Run: ``nice -n 10 python benchmarks/stats_calibration_piv.py [--realisations 12] [--workers 2] [--quick]``.

1. The demo scene (2,299 grains, its shipped packing) is run by DEM once (cached in the work folder).
2. The frames of its steady phase (intruder centre deeper than R, v >= 0.15 v0) and 12 either side are
   rendered once with the physical photoelastic model (synthetic_data.photoelastic: every frame's
   contact forces from the DEM overlaps, dark field, PSM-1 look, PSF 0.7 px, the default vignetting
   and tilt) as noise-free irradiance (cached).  The fringe value is *chosen* so that the median
   contact force of the steady phase gives a centre fringe order of 0.5, photoelastic_pair's default
   (the demo's soft grains carry 0.03 N, a millionth of a fringe at PSM-1's 7 kN/m).
3. Each realisation adds its own camera noise (photon + read noise, 2 % rms at the frame mean) and
   quantisation (8 bit) to those irradiances and runs the PIV as an experiment (tracking, default
   settings, ``roi="intruder"``).
4. The truth of every PIV vector is the DEM's motion seen the way the vector sees it (``window_truth``):
   per pair (k, k+1), the grains' rigid displacements (translation and spin) at their mid-pair
   positions, averaged over the grain-covered points of each final 16 px window, then over the 3 x 3
   block of windows with correlation averaging's 4 / 2 / 1 weights (a window 5-25 % masked by the
   intruder keeps its own plane and is not summed into its neighbours', as the PIV does); the intruder
   track is the DEM's.  The final pass measures its residual from the predictor with a gain g < 1 (it does
   not undo the overlap weighting, PIVSettings.debias = "predictor"; g measured by ``final_pass_gain`` on
   photoelastic pairs of the demo's disk size), so 1 - g of the predictor's lag stays in every vector: the
   truth is ``t + (1 - g) (p - t)``, ``p`` the predictor's truth (32 px windows, the 3 x 3 mean of the
   predictor filter).  The row ``window, final pass alone`` leaves that share out.  The truth field is
   given the PIV's gaps (NaN where the PIV vector is), so both
   means average the same frames at each node: the DEM's fluctuations are common to both and do not
   count as error (the comparison is paired).
5. Both fields are reduced by compare (steady state, fits at r/R = 1.5 ... 3.0); the truth's profiles
   and decay lengths are fitted with the PIV's weights, so that a difference is the PIV's error alone.

Intervals (95 %, normal quantile) of a_r, b_r, a_theta, b_theta at every radius, xi_ar, xi_br, and A
at every node of the box (both components):

- ``compare``: the standard errors compare reports (frame-to-frame scatter, per-vector floor): the
  uncertainty of A as an estimate of the flow's steady field, which holds the DEM's own fluctuations;
- ``meas, independent``: the PIV's per-vector uncertainties alone (u_x_err, u_z_err) propagated as
  compare's floor does, every node and frame independent;
- ``meas, correlated``: the same with the spatial correlation of neighbouring vectors' errors that the
  PIV states (``u_err_correlation``, piv/pair/uncertainty.py): what the PIV alone can say;
- ``paired``: compare.paired.paired_errors, the per-frame difference PIV - truth's frame-to-frame scatter
  with the correlated per-vector floor: what a paired report of PIV against the DEM of one run can say.

Coverage = fraction of |PIV - truth| <= 1.96 sigma over realisations and radii (target 93-97 %);
z = (PIV - truth) / sigma histograms and p-value histograms in ``stats_calibration_piv.png``.
Gaussian coarse-grainings of the same mid-pair states (``dem.coarse_grain.deposit_frame``; widths
``matched_width``, ``response_width`` and one grain diameter) stand in for the window truth in further
rows, to show the kernel's bias.  ``vector_summary`` gives the per-vector coverage, the outliers' share
and the slope of the error on the truth (the PIV's shrinkage).
Writes ``benchmarks/results/stats_calibration_piv.md`` / ``.json`` (``--quick``: ``_quick``).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import time
from pathlib import Path

import numpy as np
from _common import RESULTS, WORK, load_text, machine_info, write_results
from numba import njit

RADII = np.round(np.arange(1.5, 3.01, 0.25), 3)
PARAMS = ("a_r", "b_r", "a_theta", "b_theta")
FINAL_ONLY = "window, final pass alone (no predictor share)"
MARGIN_FRAMES = 12  # rendered either side of the steady phase: the tracker's Savitzky-Golay window (21)
MEAN_FRINGE_ORDER = 0.5  # centre fringe order of a disk under the median contact force (photoelastic_pair's)


# ------------------------------------------------------------------------------------------ stages
def dem_stage(work: Path):
    from dem.run import run_impact
    from dem.scene import load_scene
    from dem.trajectory import open_trajectory

    path = work / "dem_trajectory.nc"
    t0 = time.perf_counter()
    if not path.exists():
        run_impact(load_scene("demo"), path)
    return open_trajectory(path, load=True), time.perf_counter() - t0


def steady_span(traj):
    """First and last DEM frame of the steady phase (centre deeper than R, v >= 0.15 v0)."""
    iz, iv = traj["intruder_z"].values, traj["intruder_v_z"].values
    R = float(traj.attrs["intruder_radius"])
    sel = np.flatnonzero((iz > R) & (iv >= 0.15 * np.nanmax(iv)))
    return int(sel[0]), int(sel[-1])


def _intruder(traj, k):
    return {"x": float(traj["intruder_x"][k]), "z": float(traj["intruder_z"][k]),
            "radius": float(traj.attrs["intruder_radius"]), "angle": float(traj["intruder_angle"][k]),
            "shape": str(traj.attrs.get("intruder_shape", "disk"))}


def render_stage(traj, work: Path):
    """Noise-free irradiance (fraction of full scale, after PSF and illumination) of the frames rendered."""
    from synthetic_data.photoelastic import PhotoelasticStyle, contact_forces
    from synthetic_data.render import DiskStyle
    from synthetic_data.sensor import Sensor
    from synthetic_data.video import _photoelastic_frame
    from synthetic_data.workflows.cli import scene_contact_law
    from synthetic_data.workflows.demo import demo_camera

    cam = demo_camera(traj)
    k0, k1 = steady_span(traj)
    first, last = max(0, k0 - MARGIN_FRAMES), min(traj.sizes["time"] - 1, k1 + MARGIN_FRAMES)
    path, meta_path = work / "irradiance.npy", work / "irradiance.json"
    if path.exists() and meta_path.exists():
        meta = json.loads(meta_path.read_text())
        if meta["first"] == first and meta["last"] == last:
            return np.load(path, mmap_mode="r"), meta, cam, 0.0
    t0 = time.perf_counter()
    law = scene_contact_law(traj)
    r, kind = traj["radius"].values, traj["kind"].values
    med = np.median(np.concatenate([
        contact_forces(traj["x"].values[k], traj["z"].values[k], r, law=law, kind=kind,
                       intruder=_intruder(traj, k)).normal for k in np.linspace(k0, k1, 5).astype(int)]))
    d = float(2 * np.mean(r[kind == 0]))
    fringe_value = 8.0 * med / (np.pi * d * MEAN_FRINGE_ORDER)  # N0 = 8 F / (pi d f_sigma)
    ds = DiskStyle()
    look = {"style": PhotoelasticStyle(fringe_value=float(fringe_value)), "law": law,
            "sensor": Sensor(bit_depth=None, noise=False, vignetting=ds.vignetting, tilt=ds.tilt)}
    out = np.lib.format.open_memmap(path, mode="w+", dtype=np.float16, shape=(last - first + 1,) + cam.shape)
    for n, k in enumerate(range(first, last + 1)):
        out[n] = _photoelastic_frame(look, cam, traj["x"].values[k], traj["z"].values[k], r, traj["angle"].values[k],
                                     np.arange(r.size), kind, _intruder(traj, k), seed=0)
    out.flush()
    meta = {"first": first, "last": last, "steady": [k0, k1], "fringe_value_N_per_m": float(fringe_value),
            "median_contact_force_N": float(med)}
    meta_path.write_text(json.dumps(meta))
    return np.load(path, mmap_mode="r"), meta, cam, time.perf_counter() - t0


def piv_stage(irr, meta, cam, traj, work: Path, r: int, *, noise: float, bits: int, workers: int):
    """PIV FlowField of realisation ``r``: its own camera noise and quantisation on the cached irradiance."""
    from compare.netcdf import open_flowfield
    from piv.run import run_piv
    from synthetic_data.sensor import Sensor, expose
    from synthetic_data.video import write_video_folder

    out = work / f"piv_{r:03d}.nc"
    if out.exists():
        return open_flowfield(out), 0.0
    t0 = time.perf_counter()
    sensor = Sensor(bit_depth=bits, psf_sigma_px=0.0).with_noise(noise, mean_signal=float(np.mean(irr[::8])))
    frames = (expose(np.asarray(irr[n], np.float32), sensor, seed=100_000 * (r + 1) + n) for n in range(irr.shape[0]))
    video = work / f"video_{r:03d}"
    shutil.rmtree(video, ignore_errors=True)
    write_video_folder(video, frames, camera=cam, intruder_radius=float(traj.attrs["intruder_radius"]),
                       bit_depth=bits, fmt="png")
    run_piv(video, out, roi="intruder", workers=workers, triplets=0)
    shutil.rmtree(video, ignore_errors=True)
    return open_flowfield(out), time.perf_counter() - t0


def gain_stage(piv, traj, cam, work: Path) -> dict:
    """:func:`final_pass_gain` at the run's settings and mean disk diameter (cached in ``work``)."""
    d_px = float(2 * np.mean(traj["radius"].values[traj["kind"].values == 0])) / cam.m_per_px
    st = piv.attrs["settings_json"]
    path = work / "final_pass_gain.json"
    if path.exists():
        g = json.loads(path.read_text())
        if g.get("settings_json") == st and abs(g.get("disk_px", -1) - d_px) < 1e-6:
            return g
    t0 = time.process_time()
    gain, err = final_pass_gain(st, d_px)
    g = {"gain": gain, "gain_err": err, "disk_px": d_px, "settings_json": st, "cpu_s": time.process_time() - t0}
    path.write_text(json.dumps(g))
    return g


# ------------------------------------------------------------------------------------------ truth
@njit(cache=True)
def _raster(cols, rows, rad, dcol, drow, dth, cnt, sc, sr):
    """Grain-covered lattice points (row i + 0.5, column j + 0.5 px) and their rigid displacement (px):
    ``d + dth x (p - c)`` with ``dth`` counterclockwise as viewed (rows grow downward)."""
    nz, nx = cnt.shape
    for g in range(cols.size):
        c, r, R = cols[g], rows[g], rad[g]
        j0, j1 = max(0, int(np.ceil(c - R - 0.5))), min(nx - 1, int(np.floor(c + R - 0.5)))
        i0, i1 = max(0, int(np.ceil(r - R - 0.5))), min(nz - 1, int(np.floor(r + R - 0.5)))
        for i in range(i0, i1 + 1):
            dz = i + 0.5 - r
            for j in range(j0, j1 + 1):
                dx = j + 0.5 - c
                if dx * dx + dz * dz <= R * R and cnt[i, j] == 0:
                    cnt[i, j] = 1.0
                    sc[i, j] = dcol[g] + dth[g] * dz
                    sr[i, j] = drow[g] - dth[g] * dx


def _window_sums(img, nc, nr, half):
    """Sums of ``img`` over the lattice points [n - half, n + half) about each node (cols nc, rows nr: int px)."""
    sat = np.zeros((img.shape[0] + 1, img.shape[1] + 1))
    sat[1:, 1:] = np.cumsum(np.cumsum(img, axis=0), axis=1)
    r0 = np.clip(nr - half, 0, img.shape[0])
    r1 = np.clip(nr + half, 0, img.shape[0])
    c0 = np.clip(nc - half, 0, img.shape[1])
    c1 = np.clip(nc + half, 0, img.shape[1])
    return sat[r1, c1] - sat[r0, c1] - sat[r1, c0] + sat[r0, c0]


def window_truth(traj, k, cam, nc, nr, *, window=16, margin_px=2.0, weight=None, predictor_gain=None,
                 predictor_window=32, predictor_step=16, predictor_mask_fraction=0.5):
    """(dcol, drow) px per node of the pair (k, k + 1) as a deforming-window vector with correlation
    averaging sees the DEM grains (module docstring, step 4); NaN where masked or no grain.  ``weight``
    (rows, columns): weigh the grain-covered points by it (e.g. the image's gradient energy) instead of
    alike (area).  ``predictor_gain`` g (1): the final pass measures its residual from the predictor with
    gain g (:func:`final_pass_gain`), so the vector is ``t + (1 - g) (p - t)`` with ``p`` the predictor's
    truth: ``predictor_window`` px windows on the previous pass's ``predictor_step`` px lattice, their
    3 x 3 mean where all nine are at most ``predictor_mask_fraction`` masked (piv.pair.predictor's
    ``_box_filter_complete``), the window alone elsewhere."""
    grains = traj["kind"].values == 0
    x0, z0 = traj["x"].values[k][grains], traj["z"].values[k][grains]
    x1, z1 = traj["x"].values[k + 1][grains], traj["z"].values[k + 1][grains]
    a0, a1 = traj["angle"].values[k][grains], traj["angle"].values[k + 1][grains]
    cm, rm = cam.px_from_m(0.5 * (x0 + x1), 0.5 * (z0 + z1))
    rad = traj["radius"].values[grains] / cam.m_per_px
    shape = cam.shape
    cnt, sc, sr = np.zeros(shape), np.zeros(shape), np.zeros(shape)
    ok = np.isfinite(cm) & np.isfinite(rm) & np.isfinite(x1)
    _raster(cm[ok], rm[ok], rad[ok], ((x1 - x0) / cam.m_per_px)[ok], ((z1 - z0) / cam.m_per_px)[ok],
            (a1 - a0)[ok], cnt, sc, sr)
    half = window // 2
    if weight is not None:
        cnt, sc, sr = cnt * weight, sc * weight, sr * weight
    n = _window_sums(cnt, nc, nr, half)
    with np.errstate(invalid="ignore", divide="ignore"):
        tc = np.where(n > 0, _window_sums(sc, nc, nr, half) / n, np.nan)
        tr = np.where(n > 0, _window_sums(sr, nc, nr, half) / n, np.nan)
    # the intruder's mask (radius + margin, as the PIV masks it) and each window's masked share
    ic, ir = cam.px_from_m(0.5 * (traj["intruder_x"].values[k] + traj["intruder_x"].values[k + 1]),
                           0.5 * (traj["intruder_z"].values[k] + traj["intruder_z"].values[k + 1]))
    Ri = float(traj.attrs["intruder_radius"]) / cam.m_per_px + margin_px
    ii, jj = np.ogrid[: shape[0], : shape[1]]
    masked = (((jj + 0.5 - ic) ** 2 + (ii + 0.5 - ir) ** 2) <= Ri * Ri).astype(float)
    frac = _window_sums(masked, nc, nr, half) / window**2
    own = (frac >= 0.05) & (frac <= 0.25)  # own plane only, not summed into the neighbours'
    use = np.isfinite(tc) & (frac < 0.05)
    wts = {0: 4.0, 1: 2.0, 2: 1.0}
    num_c, num_r, den = np.zeros(tc.shape), np.zeros(tc.shape), np.zeros(tc.shape)
    for di in (-1, 0, 1):
        for dj in (-1, 0, 1):
            w = wts[abs(di) + abs(dj)]
            u = np.roll(np.roll(use, di, 0), dj, 1)
            num_c += w * np.where(u, np.roll(np.roll(np.nan_to_num(tc), di, 0), dj, 1), 0.0)
            num_r += w * np.where(u, np.roll(np.roll(np.nan_to_num(tr), di, 0), dj, 1), 0.0)
            den += w * u
    with np.errstate(invalid="ignore", divide="ignore"):
        out_c = np.where(use & (den > 0), num_c / den, np.nan)
        out_r = np.where(use & (den > 0), num_r / den, np.nan)
    out_c = np.where(own & np.isfinite(tc), tc, out_c)
    out_r = np.where(own & np.isfinite(tr), tr, out_r)
    if predictor_gain is not None:
        pc, pr = _predictor_truth(cnt, sc, sr, masked, nc, nr, predictor_window, predictor_step, predictor_mask_fraction)
        lag = 1.0 - float(predictor_gain)
        out_c = np.where(np.isfinite(pc), out_c + lag * (pc - out_c), out_c)
        out_r = np.where(np.isfinite(pr), out_r + lag * (pr - out_r), out_r)
    return out_c, out_r


def _predictor_truth(cnt, sc, sr, masked, nc, nr, window, step, mask_fraction):
    """The predictor's truth (px) at the nodes: grain-area means over ``window`` px windows, their 3 x 3
    mean over the ``step`` px lattice about each node where all nine windows are at most ``mask_fraction``
    masked (the PIV's predictor filter leaves nodes beside the mask alone), the centre window elsewhere."""
    half = window // 2
    sums = {}
    for dr in (-step, 0, step):
        for dc in (-step, 0, step):
            n = _window_sums(cnt, nc + dc, nr + dr, half)
            f = _window_sums(masked, nc + dc, nr + dr, half) / window**2
            with np.errstate(invalid="ignore", divide="ignore"):
                sums[dr, dc] = (np.where(n > 0, _window_sums(sc, nc + dc, nr + dr, half) / n, np.nan),
                                np.where(n > 0, _window_sums(sr, nc + dc, nr + dr, half) / n, np.nan),
                                f <= mask_fraction)
    full = np.logical_and.reduce([np.isfinite(c) & ok for c, _, ok in sums.values()])
    centre = sums[0, 0]
    with np.errstate(invalid="ignore"):
        mc = np.mean([c for c, _, _ in sums.values()], axis=0)
        mr = np.mean([r for _, r, _ in sums.values()], axis=0)
    return np.where(full, mc, centre[0]), np.where(full, mr, centre[1])


def final_pass_gain(settings_json: str, disk_px: float, *, shift_px=0.25, seeds=(1, 2, 3), shape=(256, 256)):
    """Gain (1) with which the PIV's final pass alone (its window, correlation averaging and peak fit, no
    predictor) measures a uniform sub-pixel shift of photoelastic disks of ``disk_px`` px (2 % noise,
    8 bit; synthetic_data.pairs.photoelastic_pair): the final pass does not undo the overlap weighting
    (PIVSettings.debias "predictor"), which shrinks the residual it measures from the predictor.  Mean over
    ``seeds`` and both components; returns (gain, its standard error)."""
    from piv.pair import correlate_pair
    from piv.settings import PIVSettings
    from synthetic_data.flows import Uniform
    from synthetic_data.pairs import photoelastic_pair

    st = json.loads(settings_json)
    w = int(st["windows"][-1])
    final = PIVSettings(**{**st, "windows": (w,), "iterations": (1,), "first_overlap": None})
    step = max(1, int(round(w * (1.0 - float(st.get("overlap", 0.5))))))
    rows, cols = (a.astype(float) for a in np.mgrid[2 * w:shape[0] - 2 * w:step, 2 * w:shape[1] - 2 * w:step])
    g = []
    for seed in seeds:
        a, b, *_ = photoelastic_pair(Uniform(shift_px, -shift_px), shape, seed=seed, disk_diameter_px=disk_px, noise=0.02)
        res = correlate_pair(a, b, cols=cols, rows=rows, settings=final)
        ok = res.flag == 0
        g += [float(np.mean(res.dcol[ok])) / shift_px, -float(np.mean(res.drow[ok])) / shift_px]
    return float(np.mean(g)), float(np.std(g, ddof=1) / np.sqrt(len(g)))


def gaussian_truth(traj, k, grid, *, width, normalise="local"):
    """(u_x, u_z) m/s per node: the mid-pair grains' displacement velocities coarse-grained by the
    Gaussian kernel of dem.coarse_grain (``width`` m), divided by the local density or rho_bar."""
    from dem.coarse_grain import deposit_frame

    g = traj["kind"].values == 0
    fps = float(traj.attrs.get("output_fps", 2333.0))
    x0, z0, x1, z1 = (traj[v].values[kk][g] for kk in (k, k + 1) for v in ("x", "z"))
    rho, px, pz, _ = deposit_frame(0.5 * (x0 + x1), 0.5 * (z0 + z1), (x1 - x0) * fps, (z1 - z0) * fps,
                                   traj["mass"].values[g], grid, width=width)
    norm = rho if normalise == "local" else float(traj.attrs["rho_bar"])
    with np.errstate(invalid="ignore", divide="ignore"):
        keep = rho > 0.01 * float(traj.attrs["rho_bar"])
        return np.where(keep, px / norm, np.nan), np.where(keep, pz / norm, np.nan)


def truth_arrays(piv, traj, cam, first, widths, work: Path, gain: float):
    """The truths' (u_x, u_z) (m/s; (2, time, z, x)) of every PIV pair: the window truth with the final
    pass's predictor share (``gain``, :func:`final_pass_gain`), the same without it (:data:`FINAL_ONLY`),
    and the Gaussian coarse-grainings ``widths`` {name: (width m, normalisation)}: cached in ``work`` per
    set of pairs."""
    import hashlib

    from compare.field import Grid

    fps = cam.fps
    tb = piv["time_bnds"].values[:, 0] if "time_bnds" in piv else piv["time"].values - 0.5 / fps
    ks = first + np.rint(tb * fps).astype(int)
    key = hashlib.sha256(ks.tobytes() + json.dumps(sorted(widths.items())).encode()
                         + f"gain {gain:.4f}".encode()).hexdigest()[:12]
    path = work / f"truth_{key}.npz"
    names = ["window", FINAL_ONLY] + list(widths)
    if path.exists():
        z = np.load(path)
        return {n: z[f"f{i}"] for i, n in enumerate(names)}, ks
    grid = Grid.from_dataset(piv)
    X, Z = np.meshgrid(piv["x"].values, piv["z"].values)
    nc, nr = (np.rint(a).astype(int) for a in cam.px_from_m(X, Z))
    out = {n: np.full((2, ks.size) + grid.shape, np.nan, np.float32) for n in names}
    for n, k in enumerate(ks):
        for name, g in (("window", gain), (FINAL_ONLY, None)):
            tc, tr = window_truth(traj, int(k), cam, nc, nr, predictor_gain=g)
            out[name][0, n], out[name][1, n] = tc * cam.m_per_px * fps, tr * cam.m_per_px * fps
        for name, (w, norm) in widths.items():
            out[name][0, n], out[name][1, n] = gaussian_truth(traj, int(k), grid, width=w, normalise=norm)
    np.savez(path, **{f"f{i}": out[n] for i, n in enumerate(names)})
    return out, ks


def truth_fields(piv, traj, cam, first, widths, work: Path, gain: float):
    """Truth FlowFields on the PIV's grid and times (:func:`truth_arrays`), with the DEM's intruder track at
    mid-pair, NaN wherever the PIV vector is."""
    from compare.field import Flag, Grid, make_flowfield

    arrays, ks = truth_arrays(piv, traj, cam, first, widths, work, gain)
    grid = Grid.from_dataset(piv)
    fps = cam.fps
    gaps = ~(np.isfinite(piv["u_x"].values) & np.isfinite(piv["u_z"].values))
    ix, iz = (0.5 * (traj[v].values[ks] + traj[v].values[ks + 1]) for v in ("intruder_x", "intruder_z"))
    iv = (traj["intruder_z"].values[ks + 1] - traj["intruder_z"].values[ks]) * fps
    fields = {}
    for name, (ux, uz) in arrays.items():
        ux = np.where(gaps, np.nan, ux)
        uz = np.where(gaps, np.nan, uz)
        flag = np.where(np.isfinite(ux) & np.isfinite(uz), Flag.OK, Flag.OUTSIDE).astype(np.int8)
        fields[name] = make_flowfield(grid, piv["time"].values, ux, uz, source="dem", flag=flag,
                                      intruder_x=ix, intruder_z=iz, intruder_v=iv,
                                      intruder_radius=float(traj.attrs["intruder_radius"]),
                                      smoothing_length=float(piv.attrs["smoothing_length"]))
    return fields


# ------------------------------------------------------------------------------------------ errors
def response_correlation(kernel_half=3):
    """Spatial correlation of the per-vector errors on the PIV lattice as the PIV states it
    (piv.pair.uncertainty.error_correlation, attribute ``u_err_correlation``)."""
    from piv.pair.uncertainty import error_correlation

    return error_correlation(weights=((4.0, 2.0), (2.0, 1.0)), window=16, steps=(8.0, 8.0), half=kernel_half)


# ------------------------------------------------------------------------------------------ one realisation
def _xi_interval(xi, err, z=1.96):
    f = np.exp(z * err / xi) if np.isfinite(err) and xi > 0 else np.nan
    return xi / f, xi * f


def paired(a, truth, rho):
    """The PIV's analysis ``a`` against one truth field: per quantity its value, the truth's, and the
    standard errors of every interval (METHODS): a list of rows."""
    from compare.decompose import _fit_radii, decay_length
    from compare.field import Grid
    from compare.metrics import analyse
    from compare.paired import _functionals, correlated_floor, paired_errors

    st, dec = a.steady, a.decomposition
    R = float(st.attrs["intruder_radius"])
    b = analyse(truth.sel(time=st["time"].values), label="truth", r_over_R=RADII, steady_kwargs={"v_fraction": 0.0})
    st_t = b.steady
    assert np.allclose(st_t["x_rel"].values, st["x_rel"].values) and st_t.sizes["time"] == st.sizes["time"]
    x_rel, z_rel = st["x_rel"].values, st["z_rel"].values
    kw = {"min_points": 8, "min_coverage": 0.6}
    ex, ez = st["A_x_err"].values, st["A_z_err"].values
    _, _, fits = _fit_radii(st["A_x"].values, st["A_z"].values, ex, ez, x_rel, z_rel, RADII * R, **kw)
    vt, _, _ = _fit_radii(st_t["A_x"].values, st_t["A_z"].values, ex, ez, x_rel, z_rel, RADII * R, **kw)
    grid = Grid(float(x_rel[0]), float(z_rel[0]), float(x_rel[1] - x_rel[0]), len(x_rel), len(z_rel))
    Gx, Gz = _functionals(fits, RADII * R, grid)
    sx, sz = st["A_x_err_meas"].values, st["A_z_err_meas"].values
    covs = {"meas_indep": correlated_floor(Gx, sx, grid.shape) + correlated_floor(Gz, sz, grid.shape),
            "meas_corr": correlated_floor(Gx, sx, grid.shape, rho) + correlated_floor(Gz, sz, grid.shape, rho)}
    pe = paired_errors(a, b, kernel=rho)
    rows = []
    nr = len(RADII)
    for j, p in enumerate(PARAMS):
        blk = slice(j * nr, (j + 1) * nr)
        covs.setdefault("paired", np.full((4 * nr, 4 * nr), np.nan))[blk, blk] = pe[p + "_cov"]
        for k, q in enumerate(RADII):
            i = j * nr + k
            rows.append({"quantity": p, "r_over_R": float(q), "piv": float(dec[p].values[k]), "truth": float(vt[p][k]),
                         "se": {"compare": float(dec[p + "_err"].values[k]),
                                **{m: float(np.sqrt(covs[m][i, i])) for m in ("meas_indep", "meas_corr")},
                                "paired": float(pe[p][k])}})
    for key, p, sign in (("xi_ar", "a_r", -1.0), ("xi_br", "b_r", 1.0)):
        j = PARAMS.index(p)
        blk = slice(j * nr, (j + 1) * nr)
        dt = decay_length(RADII, sign * (vt[p] - 1.0), dec[p + "_err"].values)
        dp = decay_length(RADII, sign * (dec[p].values - 1.0), dec[p + "_err"].values)
        se = {"compare": float(dec.attrs[key + "_err"]), "paired": float(pe[key])}
        if "influence" in dp:
            ok = dp["ok"]
            g = dp["influence"][1]
            for name in ("meas_indep", "meas_corr"):
                c = covs[name][blk, blk][np.ix_(ok, ok)]
                se[name] = float(np.sqrt(max(g @ np.nan_to_num(c) @ g, 0.0)))
        rows.append({"quantity": key, "r_over_R": None, "piv": float(dec.attrs[key + "_over_R"]), "truth": float(dt["xi"]),
                     "se": se, "log": True})
    for c, s_m in (("A_x", sx), ("A_z", sz)):
        v, t, e, pa = st[c].values, st_t[c].values, st[c + "_err"].values, pe[c]
        ok = np.isfinite(v) & np.isfinite(t) & np.isfinite(e) & np.isfinite(s_m) & np.isfinite(pa)
        rows.append({"quantity": c, "r_over_R": None, "piv": v[ok].tolist(), "truth": t[ok].tolist(),
                     "se": {"compare": e[ok].tolist(), "meas_indep": s_m[ok].tolist(), "meas_corr": s_m[ok].tolist(),
                            "paired": pa[ok].tolist()}})
    return rows


# ------------------------------------------------------------------------------------------ summary
METHODS = {"compare": "compare's interval (scatter + floor)", "meas_indep": "per-vector errors, nodes independent",
           "meas_corr": "per-vector errors, correlated as the PIV states",
           "paired": "paired: the per-frame difference's scatter, meas_corr as floor (compare.paired)"}
QUANTITIES = PARAMS + ("xi_ar", "xi_br", "A_x", "A_z")


def z_scores(rows, method):
    """z = (PIV - truth) / sigma per quantity (decay lengths on log scale), pooled over the rows; also the
    four fit parameters pooled (``fit parameters``)."""
    out = {q: [] for q in QUANTITIES}
    for r in rows:
        se = r["se"].get(method)
        if se is None:
            continue
        p, t, s = (np.atleast_1d(np.asarray(v, float)) for v in (r["piv"], r["truth"], se))
        with np.errstate(invalid="ignore", divide="ignore"):
            z = np.log(p / t) / (s / p) if r.get("log") else (p - t) / s
        out[r["quantity"]] += z[np.isfinite(z)].tolist()
    out["fit parameters"] = sum((out[q] for q in PARAMS), [])
    return {q: np.array(v) for q, v in out.items()}


def coverage_table(rows_by_truth):
    lines = ["| truth | quantity | n | " + " | ".join(f"{m}: cover, rms z" for m in METHODS) + " |",
             "|---|---|---|" + "---|" * len(METHODS)]
    data = {}
    for tname, rows in rows_by_truth.items():
        zs = {m: z_scores(rows, m) for m in METHODS}
        data[tname] = {}
        for q in QUANTITIES + ("fit parameters",):
            cells, d = [], {}
            for m in METHODS:
                z = zs[m][q]
                cov = float(np.mean(np.abs(z) <= 1.96)) if z.size else float("nan")
                rz = float(np.sqrt(np.mean(z**2))) if z.size else float("nan")
                d[m] = {"n": int(z.size), "coverage": cov, "rms_z": rz, "mean_z": float(np.mean(z)) if z.size else None}
                cells.append(f"{100 * cov:.1f} %, {rz:.2f}" if z.size else "-")
            n = max(d[m]["n"] for m in METHODS)
            data[tname][q] = d
            lines.append(f"| {tname} | {q} | {n} | " + " | ".join(cells) + " |")
    return lines, data


def plot(zs, path):
    """z histograms against the standard normal and p-value histograms (uniform when calibrated)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from scipy import stats

    fig = Figure(figsize=(11, 4.2))
    FigureCanvasAgg(fig)
    ax, bx = fig.add_subplot(1, 2, 1), fig.add_subplot(1, 2, 2)
    edges = np.linspace(-5, 5, 41)
    for label, z in zs.items():
        if z.size:
            ax.hist(np.clip(z, -5, 5), bins=edges, density=True, histtype="step", label=f"{label} (n = {z.size})")
            p = 2 * stats.norm.sf(np.abs(z))
            bx.hist(p, bins=np.linspace(0, 1, 21), density=True, histtype="step", label=label)
    g = np.linspace(-5, 5, 300)
    ax.plot(g, stats.norm.pdf(g), "k--", lw=1, label="N(0, 1)")
    ax.set_xlabel("z = (PIV - truth) / sigma")
    ax.set_ylabel("density")
    ax.legend(fontsize=7)
    bx.axhline(1.0, color="k", ls="--", lw=1)
    bx.set_xlabel("two-sided p-value of |z|")
    bx.set_ylabel("density (1 = uniform)")
    bx.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=130)


def vector_summary(piv, truth, cam):
    """Per-vector figures of one realisation against the window truth, OK vectors at 1.3-3 R from the
    intruder centre, both components: coverage of 1.96 sigma, median |error|, share of |error| > 1 px and
    its share of the summed squared error, and the slope of error on truth (|error| < 1 px; 0 = unbiased)."""
    scale = cam.m_per_px * cam.fps
    X, Z = np.meshgrid(piv["x"].values, piv["z"].values)
    d = np.hypot(X[None] - truth["intruder_x"].values[:, None, None],
                 Z[None] - truth["intruder_z"].values[:, None, None]) / float(piv.attrs["intruder_radius"])
    ok = (piv["flag"].values == 0) & (d > 1.3) & (d < 3.0)
    e, t, s = ([(piv[c].values - truth[c].values)[ok] / scale for c in ("u_x", "u_z")],
               [truth[c].values[ok] / scale for c in ("u_x", "u_z")], [piv[c].values[ok] / scale for c in ("u_x_err", "u_z_err")])
    e, t, s = (np.concatenate(x) for x in (e, t, s))
    keep = np.isfinite(e) & np.isfinite(s)
    e, t, s = e[keep], t[keep], s[keep]
    small = np.abs(e) < 1.0
    return {"n": int(e.size), "coverage_196": float(np.mean(np.abs(e) <= 1.96 * s)), "median_abs_error_px": float(np.median(np.abs(e))),
            "median_sigma_px": float(np.median(s)), "share_above_1px": float(np.mean(~small)),
            "their_share_of_sum_e2": float(np.sum(e[~small] ** 2) / np.sum(e**2)),
            "slope_error_on_truth": float(np.polyfit(t[small], e[small], 1)[0]), "rms_truth_px": float(np.sqrt(np.mean(t**2)))}


def truth_widths(piv, traj):
    """The Gaussian coarse-grainings compared beside the window truth: (width m, normalisation)."""
    from dem.coarse_grain import matched_width, response_width

    d = float(2 * np.mean(traj["radius"].values[traj["kind"].values == 0]))
    w_box, w_resp = matched_width(piv), response_width(piv)
    return {f"Gaussian W/sqrt12 = {w_box * 1e3:.2f} mm, local": (w_box, "local"),
            f"Gaussian response-matched {w_resp * 1e3:.2f} mm, local": (w_resp, "local"),
            f"Gaussian response-matched {w_resp * 1e3:.2f} mm, rho_bar": (w_resp, "rho_bar"),
            f"Gaussian 1 d = {d * 1e3:.2f} mm, rho_bar (CG default)": (d, "rho_bar")}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--work", default=str(WORK / "stats_calibration_piv"))
    ap.add_argument("--realisations", type=int, default=12)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--noise", type=float, default=0.02)
    ap.add_argument("--bits", type=int, default=8)
    ap.add_argument("--quick", action="store_true", help="3 realisations")
    args = ap.parse_args(argv)
    from compare.metrics import analyse

    work = Path(args.work)
    work.mkdir(parents=True, exist_ok=True)
    nreal = 3 if args.quick else args.realisations
    load0 = os.getloadavg()
    cpu0 = time.process_time()
    traj, t_dem = dem_stage(work)
    irr, meta, cam, t_render = render_stage(traj, work)
    rho = response_correlation()
    rows_by_truth, timing, extra = {}, {"dem run (s)": t_dem, "render (s)": t_render, "piv (s)": 0.0}, []
    gain = None
    for r in range(nreal):
        piv, t_piv = piv_stage(irr, meta, cam, traj, work, r, noise=args.noise, bits=args.bits, workers=args.workers)
        timing["piv (s)"] += t_piv
        if gain is None:
            gain = gain_stage(piv, traj, cam, work)
        version = {"rho": rho.tolist(), "gain": round(gain["gain"], 4)}
        cache = work / f"rows_{r:03d}.json"
        if cache.exists() and all(json.loads(cache.read_text()).get(k) == v for k, v in version.items()):
            res = json.loads(cache.read_text())
        else:
            truths = truth_fields(piv, traj, cam, meta["first"], truth_widths(piv, traj), work, gain["gain"])
            a = analyse(piv, label="piv", r_over_R=RADII)
            res = {**version, "rows": {k: paired(a, f, rho) for k, f in truths.items()},
                   "vectors": vector_summary(piv, truths["window"], cam),
                   "vectors_final_only": vector_summary(piv, truths[FINAL_ONLY], cam),
                   "n_pairs": int(piv.sizes["time"]), "n_steady": int(a.steady.sizes["time"]),
                   "valid_share": float(np.mean(np.isfinite(a.steady["A_x"].values)))}
            cache.write_text(json.dumps(res))
        for k, v in res["rows"].items():
            rows_by_truth.setdefault(k, []).extend(v)
        extra.append({kk: res.get(kk) for kk in ("n_pairs", "n_steady", "valid_share", "vectors", "vectors_final_only")})
        print(f"realisation {r} done", flush=True)
    table, data = coverage_table(rows_by_truth)
    zs = z_scores(rows_by_truth["window"], "meas_corr")
    pooled = {"fit parameters (4 x radii)": np.concatenate([zs[q] for q in PARAMS]),
              "decay lengths": np.concatenate([zs[q] for q in ("xi_ar", "xi_br")]),
              "A per node": np.concatenate([zs["A_x"], zs["A_z"]])}
    stem = "stats_calibration_piv_quick" if args.quick else "stats_calibration_piv"
    plot(pooled, RESULTS / f"{stem}.png")
    load1 = os.getloadavg()
    lines = ["# Coverage of 95 % intervals on PIV of a rendered DEM run (paired: the run's own truth)", "",
             f"`nice -n 10 python benchmarks/stats_calibration_piv.py{' --quick' if args.quick else ''} "
             f"--realisations {nreal}`: demo scene ({int((traj['kind'].values == 0).sum())} grains), DEM frames "
             f"{meta['first']}-{meta['last']} rendered once (photoelastic model, dark field, fringe value "
             f"{meta['fringe_value_N_per_m']:.1f} N/m *chosen* so the median contact force, "
             f"{meta['median_contact_force_N'] * 1e3:.1f} mN, gives centre fringe order {MEAN_FRINGE_ORDER}); "
             f"{nreal} realisations of camera noise ({100 * args.noise:.0f} % rms, {args.bits} bit) each through "
             "the PIV (default settings, roi intruder) and compare (fits at r/R = "
             f"{RADII[0]}..{RADII[-1]}). Truth: the DEM grains' mid-pair rigid displacements through the vectors' "
             "window response (module docstring), with the PIV's gaps: `window` with the final pass's share of its "
             f"predictor (final-pass gain g = {gain['gain']:.3f} +- {gain['gain_err']:.3f}, measured by "
             f"`final_pass_gain` on photoelastic pairs of {gain['disk_px']:.1f} px disks, so 1 - g of the predictor's "
             "lag stays in the vectors), `window, final pass alone` without it (the truth of before); the Gaussian "
             "rows coarse-grain the same mid-pair states instead. Cover = fraction of |PIV - truth| <= 1.96 sigma (target 93-97 %); "
             "rms z = rms of (PIV - truth) / sigma (1 when calibrated). Machine: 2 cores shared with other "
             f"jobs; load average before/after {load_text(load0)} / {load_text(load1)}.", "",
             "Methods: " + "; ".join(f"`{k}` {v}" for k, v in METHODS.items()) + ".", ""] + table
    from scipy import stats

    ks = []
    for m in ("meas_corr", "paired"):
        zf = z_scores(rows_by_truth["window"], m)["fit parameters"]
        ks.append(f"{m} {stats.kstest(2 * stats.norm.sf(np.abs(zf)), 'uniform').pvalue:.2g}")
    lines += ["", "Kolmogorov-Smirnov p of the fit parameters' p-values against uniform (window truth; the radii of "
              "one realisation are correlated, so this is optimistic): " + ", ".join(ks) + "."]
    lines += ["", "a_r per radius (window truths, paired intervals): mean over realisations of PIV - truth, its spread "
              "between realisations, the median paired standard error, coverage.", "",
              "| r/R | " + " | ".join(f"{t}: mean, spread, se, cover" for t in ("window", FINAL_ONLY)) + " |",
              "|---|---|---|"]
    per = {t: {} for t in ("window", FINAL_ONLY)}
    for t in per:
        for row in rows_by_truth.get(t, []):
            if row["quantity"] == "a_r":
                per[t].setdefault(row["r_over_R"], []).append((row["piv"] - row["truth"], row["se"]["paired"]))
    for q in RADII:
        cells = []
        for t in per:
            x = np.array(per[t].get(float(q), [(np.nan, np.nan)]), float)
            ok = np.isfinite(x).all(axis=1)
            cells.append(f"{np.mean(x[ok, 0]):+.3f}, {np.std(x[ok, 0]):.3f}, {np.median(x[ok, 1]):.3f}, "
                         f"{100 * np.mean(np.abs(x[ok, 0]) <= 1.96 * x[ok, 1]):.0f} %" if ok.any() else "-")
        lines.append(f"| {q:.2f} | " + " | ".join(cells) + " |")
    for key, tname in (("vectors", "window"), ("vectors_final_only", FINAL_ONLY)):
        vec = [x[key] for x in extra if x.get(key)]
        if not vec:
            continue
        med = {k: float(np.median([v[k] for v in vec])) for k in vec[0]}
        lines += ["", "Per vector against `{}` (OK vectors 1.3-3 R from the intruder centre, both components, median "
                  "over realisations): 1.96 sigma covers {:.1f} %; median |error| {:.3f} px against median sigma {:.3f} px "
                  "(rms truth {:.2f} px); {:.1f} % of the vectors err by more than 1 px and carry {:.0f} % of the summed "
                  "squared error; slope of the error on the truth (|error| < 1 px) {:+.3f} (0 = not shrunk towards "
                  "zero).".format(tname, 100 * med["coverage_196"], med["median_abs_error_px"], med["median_sigma_px"],
                                  med["rms_truth_px"], 100 * med["share_above_1px"],
                                  100 * med["their_share_of_sum_e2"], med["slope_error_on_truth"])]
    lines += ["", f"Pairs per realisation {extra[0]['n_pairs']}, in the steady state {extra[0]['n_steady']}. "
              "Stage times (s, 0 when cached): " + ", ".join(f"{k} {v:.0f}" for k, v in timing.items())
              + f"; this process's CPU {time.process_time() - cpu0:.0f} s (PIV workers not included).", "",
              f"![z and p-value histograms, window truth, meas_corr]({stem}.png)"]
    print(write_results(stem, lines, {"coverage": data, "meta": meta, "timing": timing, "realisations": extra,
                                      "rho": rho.tolist(), "final_pass_gain": {k: v for k, v in gain.items()
                                                                               if k != "settings_json"}},
                        machine=machine_info()))


if __name__ == "__main__":
    main()
