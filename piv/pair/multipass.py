"""The multipass driver: :func:`correlate_pair` runs the passes of one image pair (screen the
windows, correlate them with the predictor, validate, feed the next pass) and returns a
:class:`PairResult`.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, replace

import numpy as np

from compare.field import Flag
from piv.pair.deformation import PredictorMode
from piv.pair.interpolation import Interp, _spline_coefficients
from piv.pair.lattice import _clusters, _final_lattice, _is_whole, _lattices, _region_buffers
from piv.pair.peak import Subpixel
from piv.pair.predictor import _box_filter_complete, _refined_predictor, _windows_to_refine
from piv.pair.screening import _image_std, _mask_counts, _masked_fraction, _texture_tables, _window_std
from piv.pair.uncertainty import replaced_uncertainty, scatter_uncertainty
from piv.pair.validation import _good_neighbours, _validate_pass
from piv.pair.windows import _correlate_set, window_sigma
from piv.settings import PIVSettings
from piv.validate import replace_invalid, smooth_field

__all__ = ["PairResult", "correlate_pair"]

log = logging.getLogger(__name__)

# neighbour weights [|di|, |dj|] of PIVSettings.correlation_average (the window itself at [0, 0])
_AVERAGE = {"binomial": ((4.0, 2.0), (2.0, 1.0)), "box": ((1.0, 1.0), (1.0, 1.0))}
# windows more masked than this keep their own correlation plane (no correlation averaging): beside the
# intruder the residuals change from window to window (particles round a 2 px/frame cylinder, windows
# 5-25 % masked: 0.14 px RMS with the 3 x 3 sum, 0.09 px without)
_AVERAGE_MASKED = 0.05


@dataclass(frozen=True)
class PairResult:
    """Result of :func:`correlate_pair` on the caller's nodes (shape (nz, nx)).

    Attributes
    ----------
    dcol, drow : float arrays
        Displacement (px per frame pair; ``drow`` downward), NaN where not measured.
    flag : int8 array
        compare.field.Flag OK / REPLACED / MASKED / OUTSIDE.
    peak_ratio : float array
        First/second correlation peak of the last correlation (dimensionless), NaN where masked.
    n_correlated : int
        Windows actually correlated, summed over all passes and iterations.
    n_rejected : int
        Final vectors that failed validation (replaced or dropped).
    peak_height : float array or None
        Correlation peak of the last correlation normalised by the windows' energies,
        ``max corr / sqrt(sum a'^2 sum b'^2)`` (dimensionless, <= 1; 1 = identical windows), NaN
        where masked: comparable between windows and pairs.
    n_blank : int
        Final windows without texture (``settings.min_texture``): not correlated, flagged OUTSIDE.
    incoherence : float
        Median over the final vectors of their distance from their neighbours' median (px; the
        normalised median test's residual): zero on a smooth field, ~0.01 px on clean images.
        Above ``settings.max_incoherence`` every vector of the pair is flagged OUTSIDE.
    correlated : tuple of (int, int)
        (FFT size px, windows) of every correlation of the pair, pass by pass and iteration by
        iteration (``n_correlated`` is the sum of the counts; a binned first pass is at half size).
    dcol_err, drow_err : float arrays
        Standard uncertainty (1 sigma, px) of ``dcol``, ``drow`` (piv.pair.uncertainty; a replaced
        vector's from its neighbours, :func:`piv.pair.uncertainty.replaced_uncertainty`), NaN where
        ``dcol`` is.
    changed_share : float
        Share (1) of the registered frames' pixels whose texture changed between the frames
        (piv.pair.changes.changed_share; NaN when not measured: ``fringe_threshold = 0``).
    robust : bool
        Whether the pair was correlated again without the changed pixels (``settings.fringe_detect``).
    """

    dcol: np.ndarray
    drow: np.ndarray
    flag: np.ndarray
    peak_ratio: np.ndarray
    n_correlated: int
    n_rejected: int = 0
    peak_height: np.ndarray | None = None
    n_blank: int = 0
    incoherence: float = float("nan")
    correlated: tuple = ()
    dcol_err: np.ndarray | None = None
    drow_err: np.ndarray | None = None
    changed_share: float = float("nan")
    robust: bool = False


def _check_images(a, b, mask):
    a = np.asarray(a)
    b = np.asarray(b)
    if a.ndim != 2 or b.ndim != 2:
        raise ValueError(f"a and b must be 2D grey images, got shapes {a.shape} and {b.shape}; "
                         "convert colour frames to grey.")
    if a.shape != b.shape:
        raise ValueError(f"a and b must have the same shape, got {a.shape} and {b.shape}.")
    if a.dtype.kind not in "uif" or b.dtype.kind not in "uif":
        raise ValueError(f"a and b must be numeric images, got dtypes {a.dtype} and {b.dtype}.")
    a = np.ascontiguousarray(a, dtype=np.float32)
    b = np.ascontiguousarray(b, dtype=np.float32)
    if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))):
        raise ValueError("a and b contain NaN or inf pixels; replace them (e.g. by 0) and mask them instead.")
    if mask is not None:
        mask = np.asarray(mask)
        if mask.shape != a.shape:
            raise ValueError(f"mask has shape {mask.shape} but the images are {a.shape}; "
                             "give a mask of the image size.")
        mask = np.ascontiguousarray(mask, dtype=np.bool_)
    return a, b, mask


def correlate_pair(a, b, *, cols, rows, settings: PIVSettings, mask=None) -> PairResult:
    """Displacement field of one image pair at the given window centres.

    Parameters
    ----------
    a, b : 2D arrays (H, W)
        First and second frame (any intensity units; converted to float32, not modified).
    cols, rows : float arrays (nz, nx)
        Column and row (px) of the final-pass window centres, a regular lattice
        (``Grid.node_pixels``); fractional positions are honoured exactly.
    settings : PIVSettings
        Window sequence, overlap, iterations, sub-pixel estimator and validation options.
    mask : bool array (H, W), optional
        True on pixels to ignore (intruder, static mask). Windows whose masked fraction
        (off-image pixels count as masked) exceeds ``settings.mask_fraction`` (in the
        predictor passes ``settings.predictor_mask_fraction``) are not correlated; masked
        pixels of the other windows are zeroed after mean subtraction.

    Returns
    -------
    PairResult
        ``dcol, drow`` (px per frame pair, NaN where not measured), ``flag``, ``peak_ratio``,
        ``n_correlated``, ``n_rejected``, ``peak_height``, ``n_blank``.
    """
    if not isinstance(settings, PIVSettings):
        raise ValueError(f"settings must be a piv.settings.PIVSettings, got {type(settings).__name__}.")
    a, b, mask = _check_images(a, b, mask)
    raw_a, raw_b = a, b  # texture is judged on the frames as recorded: a high-pass lends air a ramp
    if settings.fringe_gain < 1.0:  # photoelastic fringes scaled down (PIVSettings.fringe_gain)
        from piv.preprocess import compress_fringes

        a, b = compress_fringes([a, b], gain=settings.fringe_gain, cap_sd=settings.cap_sd, mask=mask)
    if settings.highpass > 0:
        from piv.preprocess import highpass_frames

        a, b = highpass_frames([a, b], sigma=settings.highpass, mask=mask)
    if settings.fringe_threshold > 0:
        # a first field registers the frames; where its texture changed (fringes: a share of the
        # registered frames' pixels beyond what noise marks, settings.fringe_detect, or a pair too
        # incoherent to keep) the pixels that changed are left out of every window of a second
        # correlation (not counted as masked)
        from piv.pair.changes import changed_pixels

        coeffs = {}  # the frames' spline coefficients, for both correlations
        first = _correlate(a, b, raw_a, raw_b, cols, rows, settings, mask, None, detect=True, coeffs=coeffs)
        share = first.changed_share
        if _goes_robust(settings, share, first.incoherence):
            ignore = changed_pixels(a, b, first.dcol, first.drow, cols, rows,
                                    threshold=settings.fringe_threshold, mask=mask)
            if ignore is not None:
                second = _correlate(a, b, raw_a, raw_b, cols, rows, settings, mask, ignore, coeffs=coeffs)
                return _flag_incoherent(replace(second, changed_share=share, robust=True), settings)
            # no first vector to register with: nothing to leave out (the first's uncertainties were skipped)
        return _flag_incoherent(first, settings)
    return _flag_incoherent(_correlate(a, b, raw_a, raw_b, cols, rows, settings, mask, None), settings)


def _goes_robust(settings, share, incoherence):
    """Whether a pair is correlated again without its changed pixels: its texture changed (a share of
    ``settings.fringe_detect`` or more of its registered pixels, 0 = always) or it is incoherent."""
    return (settings.fringe_detect == 0.0 or share > settings.fringe_detect
            or (settings.max_incoherence > 0.0 and incoherence > settings.max_incoherence))


def _flag_incoherent(res, settings):
    """``res`` with every vector flagged OUTSIDE when its pair's incoherence exceeds
    ``settings.max_incoherence``: most vectors disagree with their neighbours, the pair measures
    noise (a texture that changes between the frames, e.g. photoelastic fringes). No local test
    sees it, since good and bad vectors then have the same peaks: the whole pair is flagged."""
    if not (settings.max_incoherence > 0.0 and res.incoherence > settings.max_incoherence):
        return res
    log.warning("neighbouring vectors disagree by %.2f px (median) > max_incoherence=%.2f px: every vector "
                "of this pair flagged OUTSIDE (does the texture change between the frames?)",
                res.incoherence, settings.max_incoherence)
    masked = res.flag == Flag.MASKED
    nan = np.full(res.flag.shape, np.nan)
    errs = {} if res.dcol_err is None else {"dcol_err": nan.copy(), "drow_err": nan.copy()}
    return replace(res, dcol=nan, drow=nan.copy(), flag=np.where(masked, Flag.MASKED, Flag.OUTSIDE).astype(np.int8),
                   n_rejected=int(res.flag.size - masked.sum() - res.n_blank), **errs)


def _correlate(a, b, raw_a, raw_b, cols, rows, settings, mask, ignore, detect=False, coeffs=None):
    """correlate_pair on checked (and high-passed) frames, without the pair-level incoherence test;
    ``ignore``: pixels left out of the windows like masked ones but not counted in a window's masked
    fraction (None: none). ``detect``: measure the final pass's ``changed_share``, and when it sends the
    pair to the robust correlation (_goes_robust) skip the uncertainties of this one, which is dropped
    (NaN errors). ``coeffs``: a dict of the frames' B-spline coefficients per order, filled as needed."""
    shape = a.shape
    final = _final_lattice(cols, rows, shape)
    use_mask = mask is not None or ignore is not None
    if ignore is None:
        mask_arr = mask if mask is not None else np.zeros((1, 1), dtype=np.bool_)
    else:
        mask_arr = ignore if mask is None else (ignore | mask)
    bad = _mask_counts(mask) if mask is not None else np.zeros((shape[0] + 1, shape[1] + 1), dtype=np.int64)
    # the kernels take the codes as plain ints (PIVSettings has validated the names)
    method = int(Subpixel[settings.subpixel.upper()])
    kind = int(Interp[settings.interpolation.upper()])
    kind_pred = int(Interp[settings.predictor_interpolation.upper()])
    npass = len(settings.windows)
    lats = _lattices(final, settings, shape)
    sat = None
    if settings.min_texture > 0.0:
        sat, gr, gc = _texture_tables(raw_a, raw_b, lats, settings.windows)
        ref_std = _image_std(raw_a, raw_b, mask)
    coeffs = {} if coeffs is None else coeffs  # B-spline coefficients per order, once per pair when first needed
    a_s = b_s = None
    # predictor on its lattice: (dcol, drow) arrays and the lattice
    pu = np.zeros((1, 1))
    pv = np.zeros((1, 1))
    plat = final
    have_pred = False
    correlated = []  # (FFT size px, windows) of each correlation
    for k, w in enumerate(settings.windows):
        last_pass = k == npass - 1
        lat = lats[k]
        rr, cc = lat.centres()
        rflat = np.ascontiguousarray(rr.ravel())
        cflat = np.ascontiguousarray(cc.ravel())
        frac = np.empty(rflat.size)
        _masked_fraction(bad, rflat, cflat, w, frac)
        bar = settings.mask_fraction if last_pass else settings.predictor_mask_fraction
        skip = (frac > bar).reshape(lat.ny, lat.nx)
        blank = np.zeros_like(skip)
        if sat is not None:
            sd = np.empty(rflat.size)
            _window_std(sat, gr, gc, rflat, cflat, w, sd)
            # windows without texture: not correlated, OUTSIDE in the result (MASKED wins)
            blank = (sd < settings.min_texture * ref_std).reshape(lat.ny, lat.nx) & ~skip
            skip = skip | blank
        active = np.flatnonzero(~skip.ravel())
        aligned = _is_whole(lat.sr) and _is_whole(lat.sc) and active.size > 0
        if aligned:
            region = _region_buffers(lat, active, w)
        applied = None  # (drow, dcol) predictor each active window was last correlated with
        raw = None  # that correlation's (du, dv, ratio, height) over the lattice, before validation
        raw_err = None  # the last pass's (column, row) standard errors (px) over the lattice, likewise
        for it in range(settings.iterations[k]):
            last = last_pass and it == settings.iterations[k] - 1
            if not have_pred:
                mode = int(PredictorMode.NONE)
            else:
                mode = int(PredictorMode.DEFORM if settings.deform else PredictorMode.OFFSET)
            pick = None  # later iterations: only the windows whose predictor has moved
            if raw is not None and mode == PredictorMode.DEFORM and settings.refine_threshold > 0.0:
                pick = _windows_to_refine(pu, pv, plat, lat, rflat[active], cflat[active], active, applied,
                                          settings.refine_threshold * w)
                if pick.all():
                    pick = None
                elif not pick.any() and not last_pass:
                    break  # nothing moved: the predictor stays as it is
            sel = active if pick is None else active[pick]
            n = sel.size
            # the last pass resamples with settings.interpolation, earlier ones (which only feed
            # the predictor) with settings.predictor_interpolation; PredictorMode.NONE / OFFSET read whole pixels
            if mode != PredictorMode.DEFORM:
                kk = int(Interp.LINEAR)
            else:
                kk = kind if last_pass else kind_pred
            if kk in (Interp.BSPLINE, Interp.BSPLINE5):
                order = 3 if kk == Interp.BSPLINE else 5
                if order not in coeffs:
                    coeffs[order] = (_spline_coefficients(a, order), _spline_coefficients(b, order))
                a_s, b_s = coeffs[order]
            ia, ib = (a_s, b_s) if kk in (Interp.BSPLINE, Interp.BSPLINE5) else (a, b)
            debias = settings.debias == "all" or (settings.debias == "predictor" and not last_pass)
            pr, pc, energy, ddr, ddc, p1, p2, odr, odc = (np.empty(n) for _ in range(9))
            sig_r, sig_c = np.full(n, np.nan), np.full(n, np.nan)  # final vectors' standard errors (px)
            if not aligned or n == 0:
                groups = [(np.arange(n), None)]
            elif pick is None:
                groups = [(np.arange(n), region)]
            else:  # a few windows: each cluster of them is deformed over its own bounding region
                groups = [(pos, _region_buffers(lat, sel[pos], w)) for pos in _clusters(sel, lat)]
            later = []  # (positions, job) of deferred uncertainties (``detect``, final iteration only: windows
            # an earlier iteration's refinement leaves alone keep that iteration's errors)
            for pos, where in groups:
                stats = {"defer": detect and last} if last_pass else None
                out = _correlate_set(ia, ib, a, b, mask_arr, use_mask, lat, w, sel[pos], rflat, cflat,
                                     where, mode, kk, pu, pv, plat, method, debias, settings.fft,
                                     binned=settings.bin_first_pass and k == 0 and npass > 1,
                                     average=_AVERAGE.get(settings.correlation_average) if last else None,
                                     normalise=settings.overlap_normalise,
                                     mirror=settings.mirror_mask and last_pass and ignore is None,
                                     solo=frac[sel[pos]] > _AVERAGE_MASKED, stats=stats)
                if stats is not None:
                    if "later" in stats:
                        later.append((pos, stats["later"]))
                    else:
                        sig_r[pos], sig_c[pos] = stats["sigma"]
                for dst, x in zip((pr, pc, energy, ddr, ddc, p1, p2), out[:7]):
                    dst[pos] = x
                odr[pos], odc[pos] = out[8] if out[8] is not None else out[3:5]
            correlated.append((out[7], n))
            with np.errstate(invalid="ignore", divide="ignore"):
                ok = (energy > 0) & (p1 > 0)
                ratio_a = np.where(ok, p1 / np.maximum(p2, 1e-12 * np.abs(p1)), 0.0)
                ratio_a = np.where(ok & (p2 <= 0), np.inf, ratio_a)
            if pick is None:
                du, dv, ratio, height = (np.full(lat.ny * lat.nx, np.nan) for _ in range(4))
                applied = (pr, pc)
            else:  # the other windows keep their last correlation
                du, dv, ratio, height = (x.copy() for x in raw)
                applied[0][pick] = pr
                applied[1][pick] = pc
            du[sel] = np.where(ok, pc + ddc, np.nan)
            dv[sel] = np.where(ok, pr + ddr, np.nan)
            ratio[sel] = ratio_a
            with np.errstate(invalid="ignore", divide="ignore"):
                # energy normalisation: peak heights comparable between windows and pairs
                height[sel] = np.where(energy > 0, p1 / energy, 0.0)
            raw = (du.copy(), dv.copy(), ratio.copy(), height.copy())
            if last_pass:  # windows not correlated again keep their last correlation's errors
                raw_err = np.full((2, lat.ny * lat.nx), np.nan) if pick is None else raw_err.copy()
                raw_err[0, sel], raw_err[1, sel] = sig_c, sig_r
            du = du.reshape(lat.ny, lat.nx)
            dv = dv.reshape(lat.ny, lat.nx)
            ratio = ratio.reshape(lat.ny, lat.nx)
            height = height.reshape(lat.ny, lat.nx)
            rejected, weak, residual = _validate_pass(du, dv, ratio, height, skip, blank,
                                                      frac.reshape(lat.ny, lat.nx), settings, last)
            if last and settings.correlation_average != "none":
                # the pair's incoherence is judged on each window's own correlation: the averaged
                # vectors are smooth even where the texture changed between the frames
                ou, ov = raw[0].copy(), raw[1].copy()
                ou[sel] = np.where(ok, pc + odc, np.nan)
                ov[sel] = np.where(ok, pr + odr, np.nan)
                residual = _validate_pass(ou.reshape(lat.ny, lat.nx), ov.reshape(lat.ny, lat.nx), ratio, height,
                                          skip, blank, frac.reshape(lat.ny, lat.nx), settings, last)[2]
            if last:
                extra = {}
                if detect:
                    from piv.pair.changes import changed_share

                    if aligned and pick is None and mode == PredictorMode.DEFORM:
                        # the region holds both frames deformed by the predictor
                        extra["changed_share"] = changed_share(region[3], region[4], region[5],
                                                               threshold=settings.fringe_threshold)
                log.debug("pair done: %d windows correlated, %d of %d final vectors rejected, %d masked",
                          sum(m for _, m in correlated), int(rejected.sum()), rejected.size, int(skip.sum()))
                dropped = False  # this result gives way to the robust correlation: no uncertainties
                if later:
                    dropped = _goes_robust(settings, extra.get("changed_share", float("nan")), _incoherence(residual))
                    if not dropped:
                        for pos, job in later:
                            sig_r[pos], sig_c[pos] = window_sigma(job)
                        raw_err[0, sel], raw_err[1, sel] = sig_c, sig_r
                err = raw_err.reshape(2, lat.ny, lat.nx)
                if not dropped:
                    # the larger of the windows' own statistics and their neighbours' scatter (docs/physics.md §7)
                    if settings.correlation_average != "none":
                        own_u, own_v = ou.reshape(lat.ny, lat.nx), ov.reshape(lat.ny, lat.nx)
                    else:
                        own_u, own_v = du, dv
                    sc = scatter_uncertainty(own_u, own_v, np.isfinite(own_u) & np.isfinite(own_v) & ~skip,
                                             weights=_AVERAGE.get(settings.correlation_average), window=w,
                                             steps=(lat.sr, lat.sc))
                    err = np.fmax(err, np.where(np.isfinite(err), sc, np.nan))
                return replace(_finish(du, dv, ratio, rejected, weak, skip, blank, settings, correlated, height,
                                       residual, err), **extra)
            # predictor for the next correlation: every node filled (masked ones too)
            if settings.predictor_filter:
                du, dv = _box_filter_complete(du, dv, ~(rejected | skip))
            fu, fv, left = replace_invalid(du, dv, rejected | skip)
            if left.all():
                fu = np.zeros_like(fu)
                fv = np.zeros_like(fv)
            else:
                fu[left] = np.nanmean(fu)
                fv[left] = np.nanmean(fv)
            pu, pv, plat = (fu, fv, lat) if settings.predictor_field == "bilinear" else _refined_predictor(fu, fv, lat)
            have_pred = True
    raise AssertionError("unreachable: the last pass returns")


def _incoherence(residual):
    """The pair's incoherence (px): the median of its vectors' residuals against their neighbours."""
    judged = residual[np.isfinite(residual)]
    return float(np.median(judged)) if judged.size else float("nan")


def _finish(du, dv, ratio, rejected, weak, skip, blank, settings, correlated, height, residual, err):
    flag = np.full(du.shape, Flag.OK, dtype=np.int8)
    incoherence = _incoherence(residual)  # judged by _flag_incoherent
    n_rejected = int(rejected.sum())
    if settings.replace and n_rejected:
        # weak peaks come in clusters (next to the intruder, under changing fringes) where the
        # neighbours' mean is no better: those are dropped (OUTSIDE). A weak vector with at
        # least 5 of 8 good neighbours (a spot that spoils the 2 x 2 windows sharing its pixels
        # at 50 % overlap) is an isolated failure and is replaced like the others
        weak = weak & (_good_neighbours(~rejected & ~skip & np.isfinite(du)) < 5)
        # next to the mask a replacement extrapolates from one side, in the steepest gradient
        # of the flow round the intruder: dropped too
        weak = weak | (rejected & (_good_neighbours(skip & ~blank) > 0))
        du = np.where(weak, np.nan, du)
        dv = np.where(weak, np.nan, dv)
        du, dv, left = replace_invalid(du, dv, rejected & ~weak, method=settings.replacement)
        err = replaced_uncertainty(err, rejected & ~weak & ~left, ~rejected & ~skip, residual)
        flag[rejected] = Flag.REPLACED
        flag[left | weak] = Flag.OUTSIDE
    else:
        du = np.where(rejected, np.nan, du)
        dv = np.where(rejected, np.nan, dv)
        flag[rejected] = Flag.OUTSIDE
    flag[skip] = Flag.MASKED
    flag[blank] = Flag.OUTSIDE
    if settings.smooth:
        du, dv = smooth_field(du, dv, sigma=settings.smooth_sigma)
    hidden = (flag == Flag.MASKED) | (flag == Flag.OUTSIDE)
    du = np.where(hidden, np.nan, du)
    dv = np.where(hidden, np.nan, dv)
    ratio = np.where(skip, np.nan, ratio)
    err = np.where(hidden, np.nan, err)
    return PairResult(dcol=du, drow=dv, flag=flag, peak_ratio=ratio, n_correlated=int(sum(m for _, m in correlated)),
                      n_rejected=n_rejected, peak_height=np.where(skip, np.nan, height),
                      n_blank=int(blank.sum()), incoherence=incoherence, correlated=tuple(correlated),
                      dcol_err=err[0], drow_err=err[1])
