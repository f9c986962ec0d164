"""The comparison report: figures, report.html, fits.nc, summary.json (the only module that plots).

``write_report`` takes FlowFields (one experiment and simulations, or several simulations),
runs :func:`compare.metrics.analyse` on each and :func:`compare.metrics.compare` on all, and
writes into a directory:

- ``report.html``: self-contained (figures embedded as base64 PNG), readable offline;
- ``figures/*.png`` (and ``report.pdf`` with ``pdf=True``, deterministic: no creation date);
- ``fits.nc``: ``a_r, b_r, a_theta, b_theta`` and ``*_err`` on ``(source, r)``, ``r`` in m;
- ``summary.json``: ``{LABEL: {key: number or null, key_ci: [low, high]}}``;
- ``comparison.json``: the verdicts, and the grain-scale fields side by side (``grain_fields``,
  :mod:`compare.grains`) when any input carries them.

Colour maps: magnitudes (``A'_rms``, shear rate) use ``cividis``, whose lightness rises
monotonically so a grey-scale print keeps the ordering.  Signed fields (velocities, ``A``,
``A'``, divergence) use ``PuOr``, whose two ends differ in lightness (dark purple vs. brown-orange)
rather than only in hue as ``RdBu`` does, and the maps of ``A`` carry a dashed zero contour so
the sign survives grey-scale printing (noisy instantaneous maps do not: there it is clutter).
"""

from __future__ import annotations

import base64
import dataclasses
import html
import io
import json
import logging
import math
import re
import warnings
from pathlib import Path

import numpy as np
import xarray as xr

from compare.grains import grain_comparison, grain_variables
from compare.metrics import DIFFER, PARAMETERS, SUMMARY_KEYS, SUMMARY_UNITS, analyse, compare
from compare.netcdf import atomic_path

__all__ = ["write_report", "write_fits", "write_summary", "FIGURE_NAMES"]

log = logging.getLogger(__name__)

SIGNED_CMAP = "PuOr"
MAG_CMAP = "cividis"
FIT_RADII = (1.5, 2.0, 3.0)
FIGURE_NAMES = ("instantaneous", "steady_A", "fluctuation", "A_prime_rms", "kinematics", "fits", "parameters",
                "steady_thirds")


# the report's style, in force (``matplotlib.rc_context``) only while write_report draws and saves
# its figures: the caller's rcParams and backend are left as they were
_RC = {"figure.dpi": 100, "savefig.dpi": 100, "font.size": 9, "svg.hashsalt": "granflow"}


def _figure(**kwargs):
    """A Figure on its own Agg canvas (object API: no pyplot state, no backend switch)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(**kwargs)
    FigureCanvasAgg(fig)
    return fig


def _subplots(*args, figsize, **fig_kw):
    """``pyplot.subplots(*args, figsize=..., **fig_kw)`` without pyplot: (figure, axes)."""
    fig = _figure(figsize=figsize, **fig_kw)
    return fig, fig.subplots(*args)


def _safe(label: str) -> str:
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in label)


def _plot_text(label: str) -> str:
    """``label`` as matplotlib is to draw it: unchanged when it is plain text or valid mathtext, else
    with its ``$`` escaped so that it is drawn literally.

    A label such as ``$\\alpha`` or ``$x^$`` is not mathtext matplotlib can parse, and the error
    came from deep inside ``savefig`` as a multi-line parser message; an odd number of ``$`` is
    drawn literally already but could pair up with another label's in a combined title.
    """
    if "$" not in label:
        return label
    from matplotlib import cbook
    from matplotlib.mathtext import MathTextParser

    if cbook.is_math_text(label):
        try:
            MathTextParser("path").parse(label)
            return label
        except ValueError:
            pass
    return re.sub(r"(?<!\\)\$", r"\\$", label)


def _signed_map(ax, x, z, f, title, *, R=None, vlim=None, unit="1", zero_contour=False):
    fin = np.isfinite(f)
    if vlim is None:
        vlim = float(np.nanpercentile(np.abs(f[fin]), 99)) if fin.any() else 1.0
        vlim = vlim if vlim > 0 else 1.0
    m = ax.pcolormesh(x, z, f, cmap=SIGNED_CMAP, vmin=-vlim, vmax=vlim, shading="nearest")
    if zero_contour and fin.sum() > 4 and np.nanmin(f) < 0 < np.nanmax(f):
        ax.contour(x, z, np.where(fin, f, np.nan), levels=[0.0], colors="k", linestyles="--", linewidths=0.6)
    _decorate(ax, title, R)
    ax.figure.colorbar(m, ax=ax, label=unit, shrink=0.85)


def _mag_map(ax, x, z, f, title, *, R=None, unit="1", vmax=None):
    fin = np.isfinite(f)
    if vmax is None:
        vmax = float(np.nanpercentile(f[fin], 99)) if fin.any() else 1.0
    m = ax.pcolormesh(x, z, f, cmap=MAG_CMAP, vmin=0, vmax=vmax if vmax > 0 else 1.0, shading="nearest")
    _decorate(ax, title, R)
    ax.figure.colorbar(m, ax=ax, label=unit, shrink=0.85)


def _decorate(ax, title, R):
    ax.set_aspect("equal")
    if not ax.yaxis_inverted():
        ax.invert_yaxis()  # z points down
    ax.set_title(title)
    if R is not None:
        import matplotlib.patches as mp

        ax.add_patch(mp.Circle((0, 0), R, fill=False, color="k", lw=0.8))


def _box_axes(ax):
    ax.set_xlabel("x - x0 (m)")
    ax.set_ylabel("z - z0 (m, down)")


def _fig_instantaneous(a, k):
    ds = a.field
    st = a.steady
    t = st["time"].values[k]
    i = int(np.argmin(np.abs(ds["time"].values - t)))
    v = float(ds["intruder_v"].values[i])
    R = st.attrs["intruder_radius"]
    fig, axs = _subplots(1, 2, figsize=(10, 4.2), constrained_layout=True)
    xc, zc = float(ds["intruder_x"].values[i]), float(ds["intruder_z"].values[i])
    for ax, comp, name in ((axs[0], "u_z", "u_z / v (down +)"), (axs[1], "u_x", "u_x / v (right +)")):
        _signed_map(ax, ds["x"].values, ds["z"].values, ds[comp].values[i] / v, f"{name}, t = {t * 1e3:.2f} ms",
                    vlim=1.0)
        x0, x1 = xc + st["x_rel"].values[[0, -1]]
        z0, z1 = zc + st["z_rel"].values[[0, -1]]
        ax.plot([x0, x1, x1, x0, x0], [z0, z0, z1, z1, z0], color="r", lw=1.0, label="co-moving box")
        import matplotlib.patches as mp

        ax.add_patch(mp.Circle((xc, zc), R, fill=False, color="k", lw=0.8))
        ax.set_xlabel("x (m)")
        ax.set_ylabel("z (m, down)")
        ax.legend(loc="lower right", fontsize=7)
    fig.suptitle(f"{a.label}: instantaneous field (v = {v:.3g} m/s)")
    return fig


def _fig_steady(a):
    st = a.steady
    R = st.attrs["intruder_radius"]
    fig, axs = _subplots(1, 2, figsize=(10, 4.4), constrained_layout=True)
    for ax, comp, name in ((axs[0], "A_z", "A_z (down +)"), (axs[1], "A_x", "A_x (right +)")):
        _signed_map(ax, st["x_rel"].values, st["z_rel"].values, st[comp].values, name, R=R, vlim=1.0,
                    zero_contour=True)
        _box_axes(ax)
    fig.suptitle(f"{a.label}: steady field A = <u / v> over {st.attrs['n_selected']} frames")
    return fig


def _fig_fluct(a, k):
    st = a.steady
    R = st.attrs["intruder_radius"]
    fig, axs = _subplots(1, 2, figsize=(10, 4.4), constrained_layout=True)
    for ax, comp, name in ((axs[0], "Ap_z", "A'_z"), (axs[1], "Ap_x", "A'_x")):
        _signed_map(ax, st["x_rel"].values, st["z_rel"].values, st[comp].values[k], name, R=R)
        _box_axes(ax)
    fig.suptitle(f"{a.label}: fluctuation A' = u / v - A at t = {st['time'].values[k] * 1e3:.2f} ms")
    return fig


def _fig_rms(a):
    st = a.steady
    R = st.attrs["intruder_radius"]
    fig, axs = _subplots(1, 2, figsize=(10, 4.2), constrained_layout=True)
    _mag_map(axs[0], st["x_rel"].values, st["z_rel"].values, st["Ap_rms"].values, "A'_rms", R=R)
    X, Z = np.meshgrid(st["x_rel"].values, st["z_rel"].values)
    ben = st["beneath"].values
    if ben.any():
        axs[0].contour(X, Z, ben.astype(float), levels=[0.5], colors="w", linewidths=1.0)
    _box_axes(axs[0])
    t_ms = st["time"].values * 1e3
    ax = axs[1]
    ax.plot(t_ms, st["Ap_beneath"].values, "k--", lw=2, label="spatial mean of |A'| beneath")
    styles = ("-", "-.", ":")
    for p in range(st.sizes["probe"]):
        zr = float(st["probe_z_rel"].values[p]) / R
        ax.plot(t_ms, st["probe_Ap_z"].values[:, p], styles[p % 3], lw=1,
                label=f"A'_z at z - z0 = {zr:.2g}R")
    tau = st.attrs["correlation_time_s"]
    ax.set_xlabel("t (ms)")
    ax.set_ylabel("A' (1)")
    ax.set_title("correlation time " + (f"{tau * 1e3:.2f} ms" if np.isfinite(tau) else "not resolved"))
    ax.axhline(0, color="0.5", lw=0.5)
    ax.legend(fontsize=7)
    fig.suptitle(f"{a.label}: fluctuations")
    return fig


def _fig_kin(a):
    kin = a.kinematics
    R = kin.attrs["intruder_radius"]
    fig, axs = _subplots(1, 2, figsize=(10, 4.4), constrained_layout=True)
    x, z = kin["x_rel"].values, kin["z_rel"].values
    _mag_map(axs[0], x, z, kin["shear_rate"].values, "shear rate (d1 - d2)/2 of A", R=R, unit="1/m")
    sh = kin["shear_rate"].values
    vlim = float(np.nanpercentile(sh[np.isfinite(sh)], 99)) if np.isfinite(sh).any() else 1.0
    _signed_map(axs[1], x, z, kin["divergence"].values, "divergence tr D of A", R=R, unit="1/m",
                vlim=vlim if vlim > 0 else 1.0)
    for ax in axs:
        _box_axes(ax)
    w = kin.attrs["divergence_zero_within_noise"]
    verdict = "zero within noise" if w == 1 else "not zero within noise" if w == 0 else "noise unknown"
    fig.suptitle(f"{a.label}: rms div / rms shear = {kin.attrs['divergence_rms_over_shear_rms']:.3g}; "
                 f"divergence {verdict} (rms {kin.attrs['divergence_rms']:.3g} vs noise "
                 f"{kin.attrs['divergence_noise_rms']:.3g} 1/m, p = {kin.attrs['divergence_zero_p']:.2g})")
    return fig


def _fig_fits(a):
    dec = a.decomposition
    th = dec["theta"].values
    fig, axs = _subplots(1, 2, figsize=(10, 4), constrained_layout=True)
    styles = ("-", "--", ":")
    for n, q in enumerate(FIT_RADII):
        k = int(np.argmin(np.abs(dec["r_over_R"].values - q)))
        qq = float(dec["r_over_R"].values[k])
        for ax, data, pa, pb, fn in ((axs[0], "f_r", "a_r", "b_r", np.cos),
                                     (axs[1], "f_theta", "a_theta", "b_theta", np.sin)):
            line, = ax.plot(th, dec[data].values[k], styles[n], lw=1.5, label=f"data r = {qq:.2g}R")
            a_, b_ = float(dec[pa].values[k]), float(dec[pb].values[k])
            if np.isfinite(a_):
                bb = b_ if np.isfinite(b_) else 1.0
                ax.plot(th, a_ * fn(bb * th), styles[n], color="k", lw=0.8,
                        label=f"fit a = {a_:.2f}, b = {b_:.2f}" if np.isfinite(b_) else f"fit a = {a_:.2f}, b n/a")
    axs[0].set_ylabel("f_r = cos(theta) - A_r (1)")
    axs[1].set_ylabel("f_theta = A_theta + sin(theta) (1)")
    for ax in axs:
        ax.set_xlabel("theta (rad, counterclockwise from down)")
        ax.legend(fontsize=7)
    fig.suptitle(f"{a.label}: fits at r = 1.5R, 2R, 3R")
    return fig


def _param_axes(fig):
    axs = fig.subplots(2, 2)
    return axs.ravel()


def _plot_params(axs, analyses, *, with_decay=True):
    markers = ("o", "x", "^", "*", "s", "d")
    for n, a in enumerate(analyses):
        dec = a.decomposition
        q = dec["r_over_R"].values
        for ax, p in zip(axs, PARAMETERS):
            ax.errorbar(q, dec[p].values, yerr=dec[p + "_err"].values, fmt=markers[n % 6], ms=4, lw=0.8,
                        capsize=1.5, label=a.label, fillstyle="none")
    for ax, p in zip(axs, PARAMETERS):
        ax.axhline(1.0, color="0.5", lw=0.5)
        ax.set_xlabel("r / R")
        ax.set_ylabel(f"{p} (1)")
    axs[2].legend(fontsize=7, loc="upper right")
    if not with_decay:
        return
    # semi-log insets of 1 - a_r and b_r - 1 with the decay fits
    # a_r usually rises and b_r falls with r: their empty corners are lower and upper right
    for ax, p, sign, key, box in ((axs[0], "a_r", -1, "ar", [0.52, 0.07, 0.45, 0.4]),
                                  (axs[1], "b_r", 1, "br", [0.52, 0.55, 0.45, 0.4])):
        ins = ax.inset_axes(box)
        for n, a in enumerate(analyses):
            dec = a.decomposition
            q = dec["r_over_R"].values
            y = sign * (dec[p].values - 1.0)
            pos = y > 0
            ins.semilogy(q[pos], y[pos], markers[n % 6], ms=3, fillstyle="none")
            xi, C = dec.attrs[f"xi_{key}_over_R"], dec.attrs[f"C_{key}"]
            if np.isfinite(xi) and np.isfinite(C) and C > 0:
                ins.semilogy(q, C * np.exp(-(q - 1) / xi), "k-", lw=0.7)
        ins.set_title("1 - a_r (log)" if p == "a_r" else "b_r - 1 (log)", fontsize=7)
        ins.set_xlabel("r / R", fontsize=6)
        ins.tick_params(labelsize=6)


def _fig_params(analyses, title):
    fig = _figure(figsize=(10, 7.5), constrained_layout=True)
    axs = _param_axes(fig)
    _plot_params(axs, analyses)
    fig.suptitle(title)
    return fig


def _fig_thirds(a):
    st = a.steady
    R = st.attrs["intruder_radius"]
    j = int(np.argmin(np.abs(st["x_rel"].values)))
    fig, ax = _subplots(figsize=(6, 4), constrained_layout=True)
    names = ("early (fastest)", "middle", "late (slowest)")
    for b, name in enumerate(names):
        lo, hi = st["thirds_v_min"].values[b], st["thirds_v_max"].values[b]
        ax.plot(st["z_rel"].values / R, st["A_thirds_z"].values[b, :, j], ("-", "--", ":")[b],
                label=f"{name}: v {lo:.3g}-{hi:.3g} m/s, n = {int(st['thirds_n'].values[b])}")
    ax.plot(st["z_rel"].values / R, st["A_z"].values[:, j], "k-", lw=0.6, label="all frames")
    ax.set_xlabel("(z - z0) / R on the axis")
    ax.set_ylabel("A_z (1)")
    ax.set_title(f"{a.label}: dynamic steady state, A over thirds of v")
    ax.legend(fontsize=7)
    return fig


def _fig_grains(analyses, names):
    """Time-mean maps of the grain fields (rows) of every input that carries them (columns)."""
    from compare.field import GRAIN_VARS

    have = [a for a in analyses if any(v in a.field.variables for v in names)]
    fig = _figure(figsize=(4.2 * len(have), 3.4 * len(names)), constrained_layout=True)
    axs = fig.subplots(len(names), len(have), squeeze=False)
    for i, v in enumerate(names):
        for j, a in enumerate(have):
            ax = axs[i][j]
            if v not in a.field.variables:
                ax.set_axis_off()
                ax.set_title(f"{a.label}: no {v}")
                continue
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)   # all-NaN nodes stay NaN
                m = np.nanmean(np.asarray(a.field[v].values, float), axis=0)
            x, z = a.field["x"].values, a.field["z"].values
            title, unit = f"{a.label}: {v} (time mean)", GRAIN_VARS[v][0]
            if v == "spin":
                _signed_map(ax, x, z, m, title, unit=unit)
            else:
                _mag_map(ax, x, z, m, title, unit=unit)
    return fig


def _png(fig) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", metadata={"Software": None})
    fig.set_layout_engine("none")  # keep the solved layout for the PDF page: no second solve
    return buf.getvalue()


def write_fits(analyses, path) -> Path:
    """``fits.nc``: the four parameters and standard errors on ``(source, r)`` (r in m), atomically."""
    R = [float(a.decomposition.attrs["intruder_radius"]) for a in analyses]
    q = analyses[0].decomposition["r_over_R"].values
    data = {}
    for p in PARAMETERS:
        for suf, ln in (("", p), ("_err", f"standard error of {p}")):
            data[p + suf] = (("source", "r"), np.stack([a.decomposition[p + suf].values for a in analyses]),
                             {"units": "1", "long_name": ln})
    data["r_m"] = (("source", "r"), np.outer(R, q), {"units": "m", "long_name": "radius of each source's fit"})
    data["source_intruder_radius"] = ("source", np.array(R), {"units": "m", "long_name": "intruder radius"})
    for key, pre in (("xi_ar_over_R", "xi_ar"), ("xi_br_over_R", "xi_br")):
        for name, ln in ((key, f"decay length {pre}"), (pre + "_ci_low", f"{pre} 95 % interval, low"),
                         (pre + "_ci_high", f"{pre} 95 % interval, high")):
            data[name] = ("source", np.array([float(a.decomposition.attrs[name]) for a in analyses]),
                          {"units": "R", "long_name": ln})
    ds = xr.Dataset(
        data,
        coords={"source": ("source", np.array([a.label for a in analyses], dtype=object),
                           {"long_name": "input label"}),
                "r": ("r", q * R[0], {"units": "m", "long_name": "distance from the intruder centre"}),
                "r_over_R": ("r", q, {"units": "1"})},
        attrs={"intruder_radius": R[0], "intruder_radius_units": "m", "Conventions": "CF-1.10",
               "title": "granflow decomposition fits",
               "note": "fits per radius of f_r = a_r cos(b_r theta), f_theta = a_theta sin(b_theta theta); "
                       + ("all sources share intruder_radius" if np.allclose(R, R[0]) else
                          "sources have different radii: r is for the first source, r_m gives each one's")},
    )
    enc = {v: {"_FillValue": np.nan} for v in ds.data_vars}
    with atomic_path(path) as tmp:
        ds.to_netcdf(tmp, engine="netcdf4", format="NETCDF4", encoding=enc)
    return Path(path)


def measurement_quality(ds) -> dict:
    """What a field says of its own accuracy: the fraction of measured vectors among the nodes not
    outside the data (1), and for PIV the truth-free triplet residual (m s-1, piv.consistency; None
    when the run did not compute it) with its size relative to the rms speed of the measured vectors."""
    flag = ds["flag"].values if "flag" in ds else np.where(np.isfinite(ds["u_x"].values), 0, 3)
    inside = flag != 3  # Flag.OUTSIDE
    valid = float((flag == 0).sum() / inside.sum()) if inside.any() else None
    res = ds.attrs.get("triplet_residual_rms")
    rel = None
    if res is not None:
        ok = flag == 0
        speed = float(np.sqrt(np.mean(ds["u_x"].values[ok] ** 2 + ds["u_z"].values[ok] ** 2))) if ok.any() else 0.0
        rel = float(res) / speed if speed > 0 else None
    return {"valid_fraction": valid, "triplet_residual_rms": None if res is None else float(res),
            "triplet_residual_relative": rel}


def write_summary(analyses, path, comp=None) -> Path:
    """``summary.json``: ``{LABEL: {key: number or null, key_ci: [low, high]}}``, atomically, plus each
    field's :func:`measurement_quality` and, with the comparison ``comp``, each non-reference input's
    ``verdicts``: ``{"family": verdict, "alpha", "reference", "tests": {quantity: {p, p_holm, verdict,
    effect, smallest_detectable}}}`` (compare.metrics.compare)."""
    out = {a.label: {k: a.summary.get(k) for k in SUMMARY_KEYS} for a in analyses}
    for a in analyses:
        for k in SUMMARY_KEYS:
            if a.summary.get(k + "_ci") is not None:
                out[a.label][k + "_ci"] = a.summary[k + "_ci"]
        out[a.label].update(measurement_quality(a.field))
    if comp is not None and "family" in comp:
        fam = comp["family"]
        for lab, verdict in fam["verdict"].items():
            out[lab]["verdicts"] = _json_clean({
                "family": verdict, "alpha": fam["alpha"], "reference": comp["reference"],
                "tests": {t["quantity"]: {k: t[k] for k in ("p", "p_holm", "verdict", "effect", "smallest_detectable")}
                          for t in fam["tests"] if t["label"] == lab}})
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(out, indent=2, allow_nan=False))
    return Path(path)


def _json_clean(o):
    if isinstance(o, dict):
        return {k: _json_clean(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_json_clean(v) for v in o]
    if isinstance(o, (float, np.floating)):
        return float(o) if math.isfinite(o) else None
    if isinstance(o, np.integer):
        return int(o)
    return o


def _fmt(v, ci=None):
    if v is None:
        return "<em>not computed</em>"
    s = f"{v:.4g}"
    if ci and None not in ci:
        s += f" [{ci[0]:.3g}, {ci[1]:.3g}]"
    return s


def _grain_html(grains, e):
    """The report's grain-field section: per variable, each input's mean and its difference from the reference."""
    parts = ["<h2>Grain-scale fields</h2><table><tr><th>quantity (unit)</th><th>source</th><th>mean</th>"
             "<th>nodes with data</th><th>rms difference from the reference</th><th>relative</th>"
             "<th>correlation</th><th>compared on</th></tr>"]
    for v, g in grains.items():
        for r in g["rows"]:
            rel = "-" if r["relative_rms_difference"] is None else f"{100 * r['relative_rms_difference']:.3g} %"
            cor = "-" if r["correlation"] is None else f"{r['correlation']:.3f}"
            mean = "<em>not carried</em>" if r["mean"] is None else f"{r['mean']:.4g}"
            dif = "-" if r["rms_difference"] is None else f"{r['rms_difference']:.3g}"
            parts.append(f"<tr><td>{e(v)} ({e(g['unit'])})</td><td>{e(r['label'])}</td><td>{mean}</td>"
                         f"<td>{r['nodes']}</td><td>{dif}</td><td>{rel}</td><td>{cor}</td>"
                         f"<td>{e(r['compared_on'] or '-')}</td></tr>")
    parts.append("</table><p>granular_temperature: |v &minus; u|&sup2;/2 per unit mass about the local mean at each "
                 "grain; d2min: Falk&ndash;Langer non-affine motion per neighbour over the field's d2min_lag; "
                 "contact_pressure: &Sigma; R F / 2 coarse-grained (N/m; the image side's F from G&sup2; through "
                 "its calibration). docs/physics.md &sect;9.</p>")
    return parts


def _html(analyses, comp, figures, *, title, grains=None):
    e = html.escape
    parts = [f"<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'><title>{e(title)}</title>",
             "<style>body{font-family:sans-serif;max-width:1100px;margin:auto;padding:1em}"
             "table{border-collapse:collapse;margin:0.5em 0}td,th{border:1px solid #999;padding:2px 6px;"
             "font-size:90%}img{max-width:100%;display:block;margin:0.5em 0}.differ{font-weight:bold}"
             "</style></head><body>", f"<h1>{e(title)}</h1>",
             "<p>Inputs: "
             f"{', '.join(e(a.label) + ' (' + e(str(a.field.attrs.get('source', '?'))) + ')' for a in analyses)}."
             f" Reference for differences: <b>{e(comp['reference'])}</b>.</p>"]
    groups = [a for a in analyses if len(a.members) > 1]
    if groups:
        parts.append("<h2>Ensembles</h2><p>A group is the mean of its runs; its uncertainties are the spread between "
                     "them (standard deviation / &radic;k, k &minus; 1 degrees of freedom), and its maps show "
                     "its first run's fluctuations.</p><table><tr><th>group</th><th>runs</th>" +
                     "".join(f"<th>spread of {e(k)}</th>" for k in ("xi_ar_over_R", "A_prime_rms_beneath",
                                                                    "max_shear_rate_over_v", "penetration_depth_m")) +
                     "</tr>")
        for a in groups:
            parts.append(f"<tr><td>{e(a.label)}</td><td>{e(', '.join(a.members))}</td>" +
                         "".join(f"<td>{_fmt(a.spread.get(k))}</td>" for k in
                                 ("xi_ar_over_R", "A_prime_rms_beneath", "max_shear_rate_over_v",
                                  "penetration_depth_m")) + "</tr>")
        parts.append("</table>")
    fam = comp.get("family", {})
    if fam.get("tests"):
        parts.append(f"<h2>Verdicts</h2><p>One family of {fam['n_tests']} tests (everything below that has a "
                     f"p-value), Holm-controlled: the chance that this report says 'differ' anywhere when the flows "
                     f"are equal is at most {fam['alpha']:g}. 'Smallest detectable' is the difference this data "
                     f"would detect with {100 * fam['power']:.0f} % power at the family's strictest level "
                     f"{fam['detectable_at']:.2g} (curves: a uniform shift; A: an rms |dA|; decay lengths: in R). "
                     "Overall: " + "; ".join(f"<b>{e(k)}</b>: {e(v)}" for k, v in fam["verdict"].items()) + ".</p>"
                     "<table><tr><th>source</th><th>quantity</th><th>effect</th><th>smallest detectable</th>"
                     "<th>p</th><th>p (Holm)</th><th>verdict</th></tr>")
        for t in sorted(fam["tests"], key=lambda t: t["p_holm"]):
            cls = " class='differ'" if t["verdict"] == DIFFER else ""
            q = t["quantity"] + (" (paired)" if t.get("paired") else "")
            parts.append(f"<tr><td>{e(t['label'])}</td><td>{e(q)}</td><td>{_fmt(t['effect'])}</td>"
                         f"<td>{_fmt(t['smallest_detectable'])}</td><td>{t['p']:.3g}</td><td>{t['p_holm']:.3g}</td>"
                         f"<td{cls}>{e(t['verdict'])}</td></tr>")
        parts.append("</table><p>Effects: scalars the difference from the reference (decay lengths the ratio minus 1), "
                     "curves the rms of the differences over their standard errors, A the rms |dA| over the box.</p>")
        if fam.get("paired"):
            parts.append("<p>(paired): " + ", ".join(e(x) for x in fam["paired"]) + " and the reference are one "
                         "realisation (the same grains): these tests use the error of their per-frame difference, in "
                         "which the grains' common fluctuations cancel, with the measured field's per-vector errors "
                         "as a floor (docs/physics.md §5, 'Paired errors').</p>")
    parts.append("<h2>Summary</h2><table><tr><th>quantity (unit)</th>" +
                 "".join(f"<th>{e(a.label)}</th>" for a in analyses) + "<th>verdict vs reference</th></tr>")
    for key in SUMMARY_KEYS:
        rows = comp["scalars"][key]
        verdicts = "; ".join(f"{e(r['label'])}: {e(r['verdict'])}" + (f" (p Holm {r['p_holm']:.2g})" if "p_holm" in r
                                                                      else "")
                             for r in rows if r["verdict"] != "reference")
        parts.append(f"<tr><td>{e(key)} ({e(SUMMARY_UNITS[key])})</td>" +
                     "".join(f"<td>{_fmt(r['value'], r['ci'])}</td>" for r in rows) + f"<td>{verdicts}</td></tr>")
    parts.append("</table><p>Brackets: 95 % confidence intervals from the noise of the time mean, following its "
                 "correlation in space and time (docs/physics.md §5). A verdict needs an uncertainty on both sides; "
                 "otherwise it reads 'not judged'.</p>")
    parts.append("<h2>Measurement quality</h2><table><tr><th>source</th><th>measured vectors (of nodes with data)</th>"
                 "<th>triplet residual rms (m/s)</th><th>relative to rms speed</th></tr>")
    for a in analyses:
        q = measurement_quality(a.field)
        res = "not computed" if q["triplet_residual_rms"] is None else f"{q['triplet_residual_rms']:.3g}"
        rel = "-" if q["triplet_residual_relative"] is None else f"{100 * q['triplet_residual_relative']:.2g} %"
        vf = "-" if q["valid_fraction"] is None else f"{100 * q['valid_fraction']:.1f} %"
        parts.append(f"<tr><td>{e(a.label)}</td><td>{vf}</td><td>{res}</td><td>{rel}</td></tr>")
    parts.append("</table><p>The triplet residual |d(1&rarr;2) + d(2&rarr;3) &minus; d(1&rarr;3)| needs no truth: "
                 "for independent errors of one size it is &radic;3 times the error of one vector.</p>")
    if grains:
        parts += _grain_html(grains, e)
    if len(analyses) > 1:
        parts.append("<h2>Fit parameters against r/R</h2><table><tr><th>parameter</th><th>source</th>"
                     "<th>sum (d/&sigma;)&sup2; / radii (effective)</th><th>p</th><th>p (Holm)</th>"
                     "<th>rms | max |difference|</th><th>smallest detectable shift</th><th>verdict</th></tr>")
        for p, rows in comp["curve_verdicts"].items():
            for r in rows:
                have = r["chi2"] is not None
                chi = f"{r['chi2']:.3g} / {r['dof']} ({r['nu']:.2g})" if have else "-"
                pv = f"{r['p']:.3g}" if have else "-"
                ph = f"{r['p_holm']:.3g}" if "p_holm" in r else "-"
                md = f"{r['rms_diff']:.3g} | {r['max_abs_diff']:.3g}" if have else "-"
                cls = " class='differ'" if r["verdict"] == DIFFER else ""
                parts.append(f"<tr><td>{p}</td><td>{e(r['label'])}</td><td>{chi}</td><td>{pv}</td><td>{ph}</td>"
                             f"<td>{md}</td><td>{_fmt(r.get('mdd'))}</td><td{cls}>{e(r['verdict'])}</td></tr>")
        parts.append("</table><p>Adjacent radii share nodes: the test of a curve counts the correlation between "
                     "its radii (effective number in brackets).</p><h2>RMS difference of A over the box</h2><table>"
                     "<tr><th>source</th><th>RMS |dA|</th><th>expected from noise</th><th>p</th><th>p (Holm)</th>"
                     "<th>smallest detectable</th><th>verdict</th></tr>")
        for r in comp["A_rms_difference"]:
            pv = f"{r['p']:.3g}" if r.get("p") is not None else "-"
            ph = f"{r['p_holm']:.3g}" if "p_holm" in r else "-"
            parts.append(f"<tr><td>{e(r['label'])}</td><td>{_fmt(r['rms'])}</td><td>{_fmt(r['noise_rms'])}</td>"
                         f"<td>{pv}</td><td>{ph}</td><td>{_fmt(r.get('mdd'))}</td><td>{e(r['verdict'])}</td></tr>")
        parts.append("</table>")
    parts.append("<h2>What could not be computed</h2>")
    anyp = False
    for a in analyses:
        if a.problems:
            anyp = True
            parts.append(f"<p><b>{e(a.label)}</b></p><ul>" + "".join(f"<li>{e(p)}</li>" for p in a.problems) + "</ul>")
    if not anyp:
        parts.append("<p>Everything was computed for every input.</p>")
    parts.append("<h2>Steady-state test</h2><table><tr><th>source</th><th>pair of thirds (by v)</th>"
                 "<th>RMS |A_i - A_j|</th><th>expected from noise</th></tr>")
    for a in analyses:
        st = a.steady
        for p, name in enumerate(st["pair"].values):
            parts.append(f"<tr><td>{e(a.label)}</td><td>{e(str(name))}</td>"
                         f"<td>{_fmt(_json_clean(float(st['thirds_rms_diff'].values[p])))}</td>"
                         f"<td>{_fmt(_json_clean(float(st['thirds_noise_rms'].values[p])))}</td></tr>")
    parts.append("</table><h2>Figures</h2>")
    for name, caption, png in figures:
        b64 = base64.b64encode(png).decode("ascii")
        parts.append(f"<figure><img class='fig' alt='{e(name)}' src='data:image/png;base64,{b64}'>"
                     f"<figcaption>{e(caption)}</figcaption></figure>")
    parts.append("<p id='selfcheck'>figures: checking...</p><script>window.addEventListener('load',function(){"
                 "var im=document.querySelectorAll('img.fig'),ok=0;for(var i=0;i<im.length;i++)"
                 "{if(im[i].complete&&im[i].naturalWidth>0)ok++;}var p=document.getElementById('selfcheck');"
                 "p.textContent='figures loaded: '+ok+' of '+im.length;p.setAttribute('data-loaded',ok);"
                 "p.setAttribute('data-total',im.length);});</script></body></html>")
    return "".join(parts)


def write_report(fields, out_dir, *, labels=None, pdf: bool = False, grain_mass=None,
                 require_same_grid: bool = True, steady_kwargs=None, progress: bool = False,
                 member_labels=None, paired=None) -> Path:
    """Analyse and compare FlowFields and write the report directory.

    Parameters
    ----------
    fields : list of xarray.Dataset, or of lists of them
        FlowFields (the first is the reference, e.g. the experiment); a list is a group of runs
        (experiments, DEM seeds) compared as one ensemble (compare/ensemble.py): its mean, judged
        against the spread between its runs.
    member_labels : list of (list of str or None), optional
        The runs' labels within each group (default ``LABEL[i]``).
    out_dir : path
        Output directory (created).
    labels : list of str
        One per field (default ``field0``, ``field1``...; the CLI passes the file stems).
    pdf : bool
        Also write ``report.pdf`` (deterministic: no creation date in its metadata).
    grain_mass : float, optional
        Grain mass (kg) for the inertial number (default per field, see :func:`compare.metrics.analyse`).
    require_same_grid : bool
        Fields must share one grid (checked); False compares curves against r/R only.
    steady_kwargs : dict, optional
        Options of :func:`compare.steady.steady_state`.
    paired : list of str, optional
        Labels of inputs that are one realisation with the reference (PIV of a rendered DEM run and that
        run's coarse-graining at the PIV's times, on its grid): their curves, decay lengths and ``A`` are
        judged with the errors of the pair (compare.paired), in which the grains' common fluctuations
        cancel.  Default: the inputs whose attribute ``realisation`` equals the reference's.

    Returns
    -------
    Path
        ``out_dir / "report.html"``.
    """
    fields = [list(f) if isinstance(f, (list, tuple)) else f for f in fields]
    if not fields:
        raise ValueError("write_report needs at least one FlowField.")
    labels = list(labels) if labels is not None else [f"field{k}" for k in range(len(fields))]
    if len(labels) != len(fields):
        raise ValueError(f"{len(labels)} labels for {len(fields)} fields: give one --label per input.")
    if len(set(labels)) != len(labels):
        raise ValueError(f"labels {labels} are not unique; give each input its own --label.")
    out_dir = Path(out_dir)
    (out_dir / "figures").mkdir(parents=True, exist_ok=True)
    if member_labels is None:
        member_labels = [[f"{lab}[{i}]" for i in range(len(f))] if isinstance(f, list) else None
                         for lab, f in zip(labels, fields)]
    runs = [(lab, ds) for lab, f, ml in zip(labels, fields, member_labels)
            for lab, ds in (zip(ml, f) if isinstance(f, list) else [(lab, f)])]
    if require_same_grid and len(runs) > 1:  # fail before the slow part
        from compare.field import check_same_grid

        for lab, ds in runs[1:]:
            check_same_grid(runs[0][1], ds, names=(runs[0][0], lab))
    it = runs
    if progress:
        from tqdm.auto import tqdm

        it = tqdm(runs, desc="analyse", unit="field")
    done = {lab: analyse(ds, label=lab, grain_mass=grain_mass, steady_kwargs=steady_kwargs) for lab, ds in it}
    from compare.ensemble import ensemble

    analyses = [ensemble([done[m] for m in ml], label=lab) if isinstance(f, list) else done[lab]
                for lab, f, ml in zip(labels, fields, member_labels)]
    comp = compare(analyses, require_same_grid=require_same_grid)
    comp = _pair_verdicts(comp, fields, labels, analyses, paired)
    import matplotlib

    with matplotlib.rc_context(_RC):
        figures = _draw_figures(analyses, out_dir, pdf=pdf)
    write_fits(analyses, out_dir / "fits.nc")
    write_summary(analyses, out_dir / "summary.json", comp)
    cj = {k: v for k, v in comp.items() if k != "curves"}
    cj["problems"] = {a.label: a.problems for a in analyses}
    grains = grain_comparison(fields, labels)
    if grains:
        cj["grain_fields"] = grains
    with atomic_path(out_dir / "comparison.json") as tmp:
        tmp.write_text(json.dumps(_json_clean(cj), indent=2, allow_nan=False))
    page = _html(analyses, comp, figures, title="granflow comparison: " + ", ".join(labels), grains=grains)
    with atomic_path(out_dir / "report.html") as tmp:
        tmp.write_text(page, encoding="utf-8")
    log.info("wrote %s", out_dir / "report.html")
    return out_dir / "report.html"


def _paired_labels(fields, labels, paired):
    """The inputs judged as one realisation with the reference (:func:`write_report`'s ``paired``)."""
    if paired is not None:
        unknown = sorted(set(paired) - set(labels[1:]))
        if unknown:
            raise ValueError(f"paired={unknown}: not the label of an input other than the reference "
                             f"({labels[0]}); choose among {labels[1:]}.")
        return list(paired)
    ref = fields[0]
    tag = None if isinstance(ref, list) else ref.attrs.get("realisation")
    return [lab for lab, f in zip(labels[1:], fields[1:])
            if tag and not isinstance(f, list) and f.attrs.get("realisation") == tag]


def _pair_verdicts(comp, fields, labels, analyses, paired):
    """``comp`` with the paired inputs judged by the errors of their pair (compare.paired)."""
    from compare.paired import is_measured, paired_errors, paired_reference, paired_verdicts

    for lab in _paired_labels(fields, labels, paired):
        k = labels.index(lab)
        if isinstance(fields[0], list) or isinstance(fields[k], list):
            raise ValueError(f"paired={lab!r}: an ensemble is not one realisation; pair single runs.")
        ref_measured = is_measured(fields[0])
        if not (ref_measured or is_measured(fields[k])):
            msg = (f"{labels[0]} and {lab}: a paired comparison needs one measured field (with u_x_err, e.g. the "
                   "PIV) and the reference of the same grains.")
            if paired is not None:
                raise ValueError(msg)
            log.warning("%s judged unpaired", msg)
            continue
        mi, oi = (0, k) if ref_measured else (k, 0)
        a = analyses[mi]
        try:
            other = paired_reference(fields[mi], fields[oi])
        except ValueError as exc:
            if paired is not None:
                raise
            log.warning("%s: judged unpaired although of the reference's realisation: %s", lab, exc)
            continue
        b = analyse(other.sel(time=a.steady["time"].values), label=labels[oi] + " (paired)",
                    r_over_R=a.decomposition["r_over_R"].values, steady_kwargs={"v_fraction": 0.0})
        comp = paired_verdicts(comp, lab, a, b, paired_errors(a, b), a_is_reference=ref_measured)
        log.info("%s judged against %s with the errors of the pair", lab, labels[0])
    return comp


def _draw_figures(analyses, out_dir, *, pdf):
    """Draw every figure, write ``figures/*.png`` (and ``report.pdf``); [(name, caption, png bytes)]."""
    figs = []
    # the figures draw each label as matplotlib text (mathtext allowed when it parses); names and captions keep it
    shown = [dataclasses.replace(a, label=_plot_text(a.label)) for a in analyses]
    for a, p in zip(analyses, shown):
        k = a.steady.sizes["time"] // 2
        lab = _safe(a.label)
        figs += [
            (f"{lab}_instantaneous", f"{a.label}: instantaneous u_z/v and u_x/v with the co-moving box",
             _fig_instantaneous(p, k)),
            (f"{lab}_steady_A", f"{a.label}: the steady field A", _fig_steady(p)),
            (f"{lab}_fluctuation", f"{a.label}: A' at one frame", _fig_fluct(p, k)),
            (f"{lab}_A_prime_rms", f"{a.label}: A'_rms map (white: region beneath) and time series", _fig_rms(p)),
            (f"{lab}_kinematics", f"{a.label}: shear rate and divergence of A", _fig_kin(p)),
            (f"{lab}_fits", f"{a.label}: data and fits at r = 1.5R, 2R, 3R", _fig_fits(p)),
            (f"{lab}_parameters", f"{a.label}: a_r, b_r, a_theta, b_theta against r/R",
             _fig_params([p], f"{p.label}: fit parameters (insets: semi-log 1 - a_r and b_r - 1 with decay fits)")),
            (f"{lab}_steady_thirds", f"{a.label}: A_z on the axis over thirds of the speed range", _fig_thirds(p)),
        ]
    names = grain_variables([a.field for a in analyses])
    if names:
        figs.append(("grain_fields", "Grain-scale fields (time means): " + ", ".join(names),
                     _fig_grains(shown, names)))
    if len(analyses) > 1:
        figs.append(("overlay_parameters", "All inputs: fit parameters against r/R",
                     _fig_params(shown, "fit parameters: " + " vs ".join(p.label for p in shown))))
    figures = []
    for name, caption, fig in figs:
        png = _png(fig)
        with atomic_path(out_dir / "figures" / f"{name}.png") as tmp:
            tmp.write_bytes(png)
        figures.append((name, caption, png))
    if pdf:
        from matplotlib.backends.backend_pdf import PdfPages

        with atomic_path(out_dir / "report.pdf") as tmp:
            with PdfPages(tmp, metadata={"CreationDate": None, "ModDate": None, "Producer": "granflow",
                                         "Creator": "granflow compare"}) as pp:
                for _, _, fig in figs:
                    pp.savefig(fig)
    return figures
