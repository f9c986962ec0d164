"""Diagnostic images of one PIV pair (``granflow piv --try K``): the only module of piv that plots.

Three PNGs: the vector field over the first frame (rejected-and-replaced vectors in red,
masked and outside nodes marked), correlation planes of a few final-pass windows (the
windows offset by the measured displacement, the peak marked), and the distribution of
the displacements (sub-pixel peak locking shows as spikes at whole pixels).  Matplotlib is
used through its object API (no pyplot state, no backend switch).
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from compare.field import Flag
from compare.netcdf import atomic_path

__all__ = ["write_diagnostics", "correlation_plane"]

log = logging.getLogger(__name__)


def correlation_plane(a, b, *, col: float, row: float, window: int, dcol: float = 0.0, drow: float = 0.0):
    """Normalised cross-correlation plane of one window pair.

    Parameters
    ----------
    a, b : 2D arrays
        First and second frame.
    col, row : float
        Window centre (px).
    window : int
        Window size (px).
    dcol, drow : float
        Predicted displacement (px/frame): the window of ``a`` is taken at ``-d/2`` and that
        of ``b`` at ``+d/2`` (rounded to whole pixels), as a symmetric window offset.

    Returns
    -------
    plane : 2D array (window, window)
        Correlation coefficient against displacement; centre = the rounded offset.
    offset : (int, int)
        The whole-pixel (dcol, drow) offset between the two windows (px).
    """
    a = np.asarray(a, np.float64)
    b = np.asarray(b, np.float64)
    h = window // 2
    oc, orow = int(np.rint(dcol)), int(np.rint(drow))
    ca, ra = int(np.rint(col - oc / 2.0)), int(np.rint(row - orow / 2.0))
    cb, rb = ca + oc, ra + orow

    def cut(img, c, r):
        r0, c0 = r - h, c - h
        if r0 < 0 or c0 < 0 or r0 + window > img.shape[0] or c0 + window > img.shape[1]:
            return None
        return img[r0:r0 + window, c0:c0 + window]

    wa, wb = cut(a, ca, ra), cut(b, cb, rb)
    if wa is None or wb is None:
        return np.full((window, window), np.nan), (oc, orow)
    wa = wa - wa.mean()
    wb = wb - wb.mean()
    denom = np.sqrt((wa * wa).sum() * (wb * wb).sum()) or 1.0
    corr = np.fft.irfft2(np.conj(np.fft.rfft2(wa)) * np.fft.rfft2(wb), s=wa.shape)
    return np.fft.fftshift(corr) / denom, (oc, orow)


def _save(fig, path: Path) -> Path:
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    FigureCanvasAgg(fig)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=110)
    return path


def write_diagnostics(a, b, dcol, drow, flag, *, cols, rows, settings, mask=None, outdir, n_planes: int = 4,
                      title: str = "") -> list[Path]:
    """Write the diagnostic PNGs of one pair into ``outdir``; return their paths.

    Parameters
    ----------
    a, b : 2D arrays
        The two frames.
    dcol, drow : 2D arrays (nz, nx)
        Displacement (px/frame), NaN where not measured.
    flag : int8 array (nz, nx)
        compare.field flags.
    cols, rows : 2D arrays (nz, nx)
        Node positions (px).
    settings : PIVSettings
        For the final window size.
    mask : bool image, optional
        Masked pixels (shown shaded).
    outdir : path
        Folder for the PNGs (created).
    n_planes : int
        Number of correlation planes to show.
    title : str
        Figure title prefix.
    """
    from matplotlib.figure import Figure

    outdir = Path(outdir)
    outdir.mkdir(parents=True, exist_ok=True)
    files = []
    img = np.asarray(a, np.float64)
    lo, hi = np.percentile(img, [1, 99.5])

    # 1. vector field
    fig = Figure(figsize=(8, 8), layout="constrained")
    ax = fig.add_subplot(1, 1, 1)
    ax.imshow(img, cmap="gray", vmin=lo, vmax=hi, interpolation="nearest")
    if mask is not None:
        ax.imshow(np.ma.masked_where(~np.asarray(mask, bool), np.ones(img.shape)), cmap="autumn", alpha=0.35,
                  interpolation="nearest")
    mag = np.hypot(dcol, drow)
    scale = 0.5 * float(settings.windows[-1]) / max(float(np.nanpercentile(mag, 95)) if np.isfinite(mag).any()
                                                    else 1.0, 1e-3)
    for value, colour, label in ((Flag.OK, "lime", "ok"), (Flag.REPLACED, "red", "rejected, replaced")):
        sel = flag == value
        if sel.any():
            ax.quiver(cols[sel], rows[sel], dcol[sel] * scale, drow[sel] * scale, color=colour, angles="xy",
                      scale_units="xy", scale=1.0, width=0.002, label=f"{label} ({int(sel.sum())})")
    for value, marker, label in ((Flag.MASKED, "x", "masked"), (Flag.OUTSIDE, ".", "outside")):
        sel = flag == value
        if sel.any():
            ax.plot(cols[sel], rows[sel], marker, color="orange" if value == Flag.MASKED else "cyan",
                    ms=2, ls="none", label=f"{label} ({int(sel.sum())})")
    ax.set_title(f"{title}: vectors x{scale:.1f} (px/frame)")
    ax.set_xlabel("column (px)")
    ax.set_ylabel("row (px)")
    ax.legend(loc="lower right", fontsize=7)
    files.append(_save(fig, outdir / "vectors.png"))

    # 2. correlation planes of a few windows: spread over the valid ones, plus a rejected one
    w = int(settings.windows[-1])
    ok_idx = np.argwhere(flag == Flag.OK)
    bad_idx = np.argwhere(flag == Flag.REPLACED)
    picks = []
    if len(bad_idx):
        picks.append(tuple(bad_idx[len(bad_idx) // 2]))
    if len(ok_idx):
        for q in np.linspace(0, len(ok_idx) - 1, max(n_planes - len(picks), 1)).astype(int):
            picks.append(tuple(ok_idx[q]))
    picks = picks[:max(n_planes, 1)]
    if picks:
        fig = Figure(figsize=(3.2 * len(picks), 3.6), layout="constrained")
        for p, (i, j) in enumerate(picks):
            ax = fig.add_subplot(1, len(picks), p + 1)
            plane, (oc, orow) = correlation_plane(a, b, col=cols[i, j], row=rows[i, j], window=w,
                                                  dcol=dcol[i, j], drow=drow[i, j])
            ext = (oc - w / 2 - 0.5, oc + w / 2 - 0.5, orow + w / 2 - 0.5, orow - w / 2 - 0.5)
            ax.imshow(plane, cmap="viridis", extent=ext, interpolation="nearest")
            ax.plot(dcol[i, j], drow[i, j], "r+", ms=10, mew=1.5)
            state = "replaced" if flag[i, j] == Flag.REPLACED else "ok"
            ax.set_title(f"node ({i},{j}) {state}\nd=({dcol[i, j]:.2f}, {drow[i, j]:.2f}) px", fontsize=8)
            ax.set_xlabel("dcol (px)", fontsize=7)
            ax.set_ylabel("drow (px)", fontsize=7)
        fig.suptitle(f"{title}: correlation planes, {w} px windows (+ = final displacement)", fontsize=9)
        files.append(_save(fig, outdir / "planes.png"))

    # 3. displacement distribution and peak locking
    fig = Figure(figsize=(10, 3.8), layout="constrained")
    measured = flag <= Flag.REPLACED
    for p, (name, d) in enumerate((("dcol", dcol), ("drow", drow))):
        ax = fig.add_subplot(1, 3, p + 1)
        vals = d[measured & np.isfinite(d)]
        if vals.size:
            ax.hist(vals, bins=80, color="steelblue")
        ax.set_xlabel(f"{name} (px/frame)")
        ax.set_ylabel("vectors")
    ax = fig.add_subplot(1, 3, 3)
    vals = np.concatenate([dcol[measured], drow[measured]])
    vals = vals[np.isfinite(vals)]
    if vals.size:
        ax.hist(vals - np.floor(vals), bins=20, range=(0, 1), color="gray")
    ax.set_xlabel("fractional part (px); a pile-up at 0 and 1 = peak locking")
    fig.suptitle(f"{title}: displacements", fontsize=9)
    files.append(_save(fig, outdir / "peaks.png"))
    return files
