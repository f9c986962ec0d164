"""PIV options: one frozen, validated value object shared by the correlation and the batch runner.

Defaults (docs/physics.md §7) follow common practice for deforming-window PIV
(Scarano 2002; Westerweel & Scarano 2005 for the median test). Every option is
keyword-only and every error message says how to fix the call.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from piv.validate import REPLACEMENTS

__all__ = ["PIVSettings", "SUBPIXEL_METHODS", "DEBIAS_PASSES", "FFT_BACKENDS", "INTERPOLATIONS", "PREDICTOR_FIELDS",
           "REPLACEMENTS"]

SUBPIXEL_METHODS = ("gauss3", "parabolic", "centroid")
DEBIAS_PASSES = ("predictor", "all", "none")
FFT_BACKENDS = ("auto", "scipy", "numpy", "cv2")
INTERPOLATIONS = ("bspline5", "bspline", "cubic", "linear")
PREDICTOR_FIELDS = ("bilinear", "bicubic")
CORRELATION_AVERAGES = ("binomial", "box", "none")
# PIVSettings.for_disks: final window (px) per mean disk diameter (1), as the disks' size is estimated
WINDOW_PER_DIAMETER = 2.4
# PIVSettings.for_photoelastic: the share of the fringes' light kept (fringe_gain, 1), on disks whose
# windows exceed 16 px (chosen on seeds 2000-2001 of benchmarks/piv_photoelastic.py, docs/physics.md §7)
PHOTOELASTIC_GAIN = 0.15


def _tuple_of_ints(name, value):
    if isinstance(value, (int,)) and not isinstance(value, bool):
        value = (value,)
    try:
        out = tuple(int(v) for v in value)
    except TypeError as exc:
        raise ValueError(f"{name}={value!r} must be a sequence of integers, e.g. {name}=(64, 32, 16).") from exc
    if any(float(v) != int(v) for v in value):
        raise ValueError(f"{name}={value!r} must hold whole numbers.")
    return out


@dataclass(frozen=True, kw_only=True)
class PIVSettings:
    """Options of the multipass correlation.

    Parameters
    ----------
    windows : tuple of int
        Interrogation window sizes (px) of the successive passes, non-increasing, each even
        and >= 8 (e.g. ``(64, 32, 16)``). The last one is centred on the output nodes.
    overlap : float
        Window overlap of the intermediate passes (dimensionless, 0 <= overlap < 1);
        the grid step of pass k is ``windows[k] * (1 - overlap)`` px. The final pass is
        evaluated at the caller's window centres.
    first_overlap : float or None
        Overlap of the first pass (dimensionless, in [0, 1)) when there are several passes;
        None = ``overlap``. It only seeds the predictor: 0 (step = window) correlates a quarter
        of the 50 % lattice's windows, 5 % faster per 1024^2 pair with the binned first pass,
        as accurate on particles and disks without an intruder but worse round one (disks
        0.0724 -> 0.0765 px, benchmarks/piv_tradeoff.py), and it loses edge vectors in shears
        of ~0.1 px/px on small images.
    iterations : tuple of int or None
        Correlations per pass (>= 1 each), one entry per window size (None: 3 for each pass
        before the final one, 1 for the final one); later iterations of a pass re-deform the
        images with the refined predictor (only where it curved, see ``refine_threshold``).
        Default (3, 3, 1): next to the intruder the predictor passes converge over their
        iterations, and the final pass follows its predictor. Disks round a moving cylinder,
        RMS error against the truth 0.083 -> 0.072 px, 40 ms more per pair
        (benchmarks/piv_tradeoff.py); against OpenPIV on the same nodes 0.88-0.96 x its error
        with (1, 1, 1), 0.75-0.78 x with (3, 3, 1) (benchmarks/piv_vs_openpiv.py). Elsewhere
        nothing is correlated twice. A second final iteration feeds the final vectors' noise
        back: no more accurate on particles, less on disks.
    refine_threshold : float
        Later iterations of a pass correlate again only the windows where the predictor's change
        since they were last correlated curves by more than this fraction of the window
        (dimensionless: px of distortion per px of window; the second difference along a line
        of three windows, or beside a hole the difference from a neighbour); the others keep
        their vectors. A uniform or linear change only shifts a window's peak, which it
        measures anyway. Default 0.008: 0.26 px for 32 px windows, 0.51 px for 64 px ones;
        round a moving cylinder the same vectors as correlating every window again (0.0724 vs
        0.0723 px on disks) for 2 % more windows than one iteration a pass instead of 47 %, at
        190 ms a pair instead of 580 (benchmarks/piv_tradeoff.py). 0 = every window every
        iteration.
    bin_first_pass : bool
        Correlate the first pass's first iteration (no predictor yet, only seeding it) on 2 x 2
        binned images: a quarter of its FFT work, 21-35 ms less per 1024^2 pair (one core); the
        later passes and iterations work at full resolution. RMS error against the truth on
        the tradeoff's pairs: particles uniform 0.0072 -> 0.0073 px, disks in shear 0.0336 ->
        0.0340, round the cylinder 0.0726 -> 0.0724 (benchmarks/piv_tradeoff.py); disks uniform
        0.0177 -> 0.0184 (piv_vs_openpiv.py). Needs windows divisible by 4, an even step (else
        full resolution) and several passes.
    subpixel : {"gauss3", "parabolic", "centroid"}
        Sub-pixel peak estimator: 3-point Gaussian, 3-point parabola or 3x3 centroid.
    debias : {"predictor", "all", "none"}
        Which passes undo the circular correlation's overlap weighting before the sub-pixel fit
        (piv.pair.find_peaks ``debias``). That weighting shrinks every measured residual
        towards zero, by ~1/3 on 20 px disks in 16 px windows, and the shrinkage compounds
        through the passes: on an exact 2 px shift of disk images the final vectors were biased
        by 0.4 % (−0.008 px). "predictor" (default) corrects the passes that feed the predictor,
        which removes the bias (disks uniform 0.025 → 0.020 px RMS), and leaves the final pass's
        shrinkage, which damps its noise ("all": 0.028 px; benchmarks/piv_tradeoff.py).
    median_threshold : float
        Normalised median test threshold on the norm of the two components' residuals
        (dimensionless, Westerweel & Scarano 2005: ~2). Nodes with fewer than 5 valid neighbours
        are not judged (piv.validate), nor those bordering the mask (or a run of rejected nodes
        touching it) without all 8: with their neighbours on one side, in the intruder's steep
        gradient, the test rejected right vectors (one iteration a pass, against OpenPIV on the
        same nodes: disks round a moving cylinder 0.99 -> 0.92 x its RMS error, mean of 3 pairs;
        particles round 20-40 px cylinders 1.10 -> 0.89 x, mean of 12). 2.5 was 9 % better on
        particles round a moving cylinder and 3-4 % worse on disks there
        (benchmarks/piv_tradeoff.py): 2 stays.
    median_eps : float
        Noise floor of the normalised median test (px, ~0.1).
    min_peak_ratio : float
        Vectors whose first/second correlation peak ratio is below this (dimensionless,
        >= 1; 1 disables the test) are rejected.
    min_peak_height : float
        Vectors whose energy-normalised correlation peak (``PairResult.peak_height``, the
        correlation coefficient at the peak, dimensionless in [0, 1]) is below this are
        rejected: a texture that changes between the frames (photoelastic fringes) lowers it
        for every window at once, which the median test cannot see. 0 disables.
    peak_height_drop : float
        Vectors whose normalised peak is below this fraction (dimensionless, in [0, 1)) of the
        final pass's median, and more than 4 robust standard deviations below it, are rejected
        (the bar scales with the window's unmasked share): windows that see several grains
        moving differently (next to the intruder) correlate worse than their neighbours.
        Rejected vectors with fewer than 5 of 8 good neighbours are dropped (OUTSIDE), not
        replaced. 0 disables.
    max_incoherence : float
        Pair-level test (px; 0 disables): when the median over the final vectors of their
        distance from their neighbours' median exceeds this, every vector of the pair is
        flagged OUTSIDE (``PairResult.incoherence``). Gaussian vector noise of sd s per component
        gives ~1.3 s, so 0.2 px is where > 0.5 % of the vectors would be off by > 0.5 px. Clean
        images give 0.002-0.007 px, noise of 0.4 of full scale 0.19 px; photoelastic fringes that
        change by 0.05-1 order between the frames 0.21-2.0 px, and at 0.1 order 78 % of the
        vectors were off by > 0.5 px with peaks no different from the right ones'
        (benchmarks/piv_stress.py).
    min_texture : float
        Windows whose intensity standard deviation (the smaller of the two frames', whole-pixel
        box) is below this fraction (dimensionless) of the image's are not correlated and are
        flagged OUTSIDE: air above the free surface, the crater behind the intruder. 0 disables.
    highpass : float
        Width sigma (px) of the Gaussian low-pass subtracted from both frames before correlating
        (piv.preprocess.highpass, masked pixels excluded); 0 disables. Mean-removed windows of a
        circular correlation lock onto intensity varying across the window (disk shading, slow
        fringes, illumination): on the real photoelastic photograph (/work/shared/real, green
        channel) rolled by (2, -1) px, 55 % of the pack's vectors were valid without it and 98 %
        (median error 0.007 px) with sigma = 8; on noisy 8-bit particle and disk pairs sigma = 8
        changes the RMS error by -4 to +3 % (4 px: up to +12 % on uniform flows), so 8 px, half
        the final window, is the default.
    fringe_threshold : float
        Robust correlation for textures that change between the frames (photoelastic fringes,
        which follow the contact forces; piv.pair.changes): the pixels whose registered, smoothed
        difference exceeds this many robust standard deviations (plus what the registration error
        leaves on steep edges) are marked as changed, and the pair is correlated again with those
        pixels left out of every window (they do not count towards ``mask_fraction``), when
        ``fringe_detect`` says the texture changed. 0 disables (the plain correlation, one pass
        over the pair). Default 2: thresholds 1.5-3 were tried, 2.5-3 leave more of the fringes
        in, 1.5 marks the disk edges the first field misplaced. On photoelastic renders with the
        contact forces changed by 30 % (2 % noise, 8 bit, 512^2, 3 seeds, uniform / shear /
        cylinder; benchmarks/piv_photoelastic.py) the RMS error drops 0.070-0.080 -> 0.058-0.067 px
        (8 px disks), 0.16-0.19 -> 0.11-0.13 (16 px), and 30 px disks keep their vectors (0.27-0.34
        px; without it those pairs are flagged OUTSIDE as incoherent): 0.33-0.54 x OpenPIV windef's
        error on the same nodes. 2.2-2.6 x the CPU time of one correlation when it runs.
    fringe_detect : float
        When the robust correlation runs (dimensionless share of pixels; 0 = on every pair): the
        final pass's registered frames (both deformed by the predictor) are tested as above, and
        the pair is correlated again without the changed pixels when more than this share of them
        is marked (``PairResult.changed_share``) or the pair is incoherent (``max_incoherence``).
        Gaussian noise alone marks at most its tail beyond 2 sd, 4.6 % (less where the
        registration allowance raises the bar on edges): measured 0.8-4.4 % on unchanged pairs
        (noisy 8/12-bit particle and disk images, photoelastic renders at 0.5-5 % noise, 8-30 px
        disks, round a moving cylinder), 9-19 % under 30 % force change and 6-11 % under 10 % on
        16-30 px disks (8 px: 4-5 %, where the plain correlation is as accurate). 0.06 sits above
        the Gaussian tail. Costs a share of one band in four of the final region, ~3 % of a pair.
        With unchanged forces the robust correlation was 1 % better to 21 % worse than the plain
        one (worst next to a moving intruder), which is why it is chosen per pair.
    fringe_gain : float
        Share (1, in [0, 1]) of the light above the disk bodies' cap kept before correlating
        (piv.preprocess.compress_fringes: each frame's 3 x 3 median, the light above ``cap_sd`` noise sd
        over the gaps' level multiplied by this); 1 (default) = off. Photoelastic fringes follow the
        contact forces while the disks' outlines move only with the grains, so a small gain trades the
        fringes' information (most of a window's at unchanged forces) for force invariance; see
        ``for_photoelastic`` and docs/physics.md §7.
    cap_sd : float
        The cap of ``fringe_gain``, in noise sd (1) of the gaps above their level (>= 0).
    overlap_normalise : bool
        Divide each partly masked window's correlation plane by its good samples' circular overlap
        at every shift (relative to zero shift; Padfield 2012), which removes the pull of a mask
        pattern shared by both windows towards the predictor. Off by default: on photoelastic
        renders with the changed pixels left out (30 % force change, 512^2, seed 1000) it raised
        the RMS error 0.060 -> 0.068 px (8 px disks), 0.112 -> 0.141 (16), 0.277 -> 0.398 (30):
        the pull towards the 32 px predictor damps the final windows' fringe errors. With the
        oracle marks of the true displacement and a bar of 1 sd it cut 0.75 -> 0.10 px (30 px
        disks, unchanged forces). See docs/physics.md §7.
    replace : bool
        Replace rejected vectors of the final pass from their valid neighbours (flag REPLACED;
        see ``replacement``); otherwise they are NaN and flagged OUTSIDE.
    replacement : {"plane", "mean"}
        How (piv.validate.replace_invalid): the inverse-distance weighted least-squares plane
        through the valid nodes of the 5 x 5 neighbourhood, or the mean of the valid 3 x 3
        neighbours. Round the intruder a rejected vector's neighbours sit on one side, in the
        steepest gradient, and their mean lags it: with one iteration a pass and the plain
        median test, particles round a moving cylinder 0.0149 -> 0.0131 px RMS with the plane,
        disks there with 32 px final windows 0.051 -> 0.046 px. With the defaults few vectors
        are rejected there and the two agree to 0.4 % (benchmarks/piv_tradeoff.py). The
        predictor passes fill with the mean (a plane there was no better).
    smooth : bool
        Smooth the final field with a normalised Gaussian of ``smooth_sigma`` nodes.
    smooth_sigma : float
        Smoothing width (grid nodes) when ``smooth`` is set.
    mask_fraction : float
        A window whose masked fraction exceeds this (dimensionless, in [0, 1]) is not
        correlated at all (flag MASKED). Default 0.25: the final windows the intruder's mask
        covers by 5-25 % keep their own correlation plane (no correlation averaging) and, with
        ``mirror_mask``, their good samples centred on the node, so the ring of vectors next to
        the intruder is measured: particles round a cylinder moving 2 px a frame, those nodes
        65 % valid at 0.086 px RMS, disks 70 % at 0.20 px, the other nodes unchanged; at 8 px a
        frame they are 0.3-0.7 px off (a 16 px window there spans displacements several px
        apart). 0.05 (before) left that ring MASKED; with 0.5 every window the intruder's outline
        enters was an outlier on disk images round a moving cylinder (benchmarks/piv_accuracy.py).
    mirror_mask : bool
        Final windows that are partly masked also leave out the point reflection of their masked
        samples about the window centre, so their good samples are centred on the node: across a
        linear gradient the window then measures the flow at its node, not at the centroid of its
        unmasked part (particles next to a 2 px/frame cylinder 0.105 -> 0.086 px RMS; disks 0.18
        -> 0.20). Not applied to the pixels a robust correlation leaves out (``fringe_threshold``).
    predictor_mask_fraction : float
        The same bar for the passes before the last (dimensionless, in [0, 1]), which only feed
        the predictor. Default 0.5 (skip a window whose centre region is masked, as OpenPIV
        does): a half-masked 64 px window still measures the flow beside the intruder, where
        filling the predictor from the neighbours' mean underestimated the strongest
        displacements, so the final pass starts closer to the truth in the first ring round the
        mask. Particles round a moving cylinder, against OpenPIV on the same nodes: 1.18 x its
        RMS error with 0.05, 0.69 x with 0.5 (benchmarks/piv_vs_openpiv.py); ~90 more vectors
        are reported next to the intruder, where the error is largest, which raises the RMS
        over all reported vectors (piv_tradeoff.py gives the share reported).
    deform : bool
        Deform both images symmetrically by the predictor (central difference) before each
        correlation after the first; otherwise windows are only offset by the rounded
        predictor.
    interpolation : {"bspline5", "bspline", "cubic", "linear"}
        Image resampling of the final pass's deformation: quintic B-spline (prefiltered; the
        most accurate), cubic B-spline, Keys cubic convolution, or bilinear (fastest). On
        3 px particles the resampling bias of a uniform shift is ~0.003, 0.010, 0.05 and
        0.045 px (benchmarks/piv_tradeoff.py).
    predictor_interpolation : {"bspline5", "bspline", "cubic", "linear"}
        The same for the earlier passes, which only feed the predictor. The quintic by default:
        one set of spline coefficients serves every pass, and it is both faster and more
        accurate than a cubic predictor pass (on particles 0.0079 -> 0.0070 px for a uniform
        shift: the predictor's resampling bias carries into the final vectors).
    predictor_filter : bool
        Replace each predictor node whose eight neighbours are all measured by their 3 x 3 mean
        before it deforms the next pass (Schrijer & Scarano 2008: unfiltered, the deformation
        feeds the grid-scale noise back and iterations amplify it). Default on: 1-18 % lower RMS
        error on five of the six benchmark cases, +2 % on disks round a moving cylinder
        (benchmarks/piv_tradeoff.py, piv_vs_openpiv.py).
    predictor_field : {"bilinear", "bicubic"}
        How the predictor is interpolated between its lattice nodes for the deformation:
        bilinearly, or through the bicubic interpolating spline of the nodes. Bicubic (default)
        follows curved flow better and passes more of the nodes' noise on; with
        ``correlation_average`` the final vectors average the residuals of 3 x 3 windows, so a
        predictor that lags a curved flow is no longer corrected window by window. Noisy 8-bit
        pairs (1 % photon + read noise), against OpenPIV on the same nodes, mean of 3 pairs,
        binomial averaging with bilinear -> bicubic: 1024^2 particles round a moving cylinder
        0.39 -> 0.32 x its RMS error, disks 0.66 -> 0.66, particles in shear 0.36 -> 0.44, disks
        in shear 0.31 -> 0.33; on 512^2 pairs (the cylinder's gradient twice as steep) particles
        round it 0.81 -> 0.67 (0.77 with neither). Bicubic is kept for the curved flows.
    correlation_average : {"binomial", "box", "none"}
        The final pass's sub-pixel peak is located on the sum of the window's correlation
        plane and its correlated 3 x 3 lattice neighbours' (Meinhart, Wereley & Santiago 2000;
        Hart 2000), weighted 4 / 2 / 1 (centre / edge / corner, "binomial") or evenly ("box");
        the window's own plane still gives the peak ratio and height, and its own vector the
        pair's incoherence. After deformation every plane's peak is its window's residual
        from its own predictor, so the sum averages the residuals with the information of the
        neighbours' pixels: on noisy images the random error, not a bias, limits the 16 px
        windows (no peak locking measured: mean error within 0.002 px at every fractional
        displacement), and with 50 % overlap the sum sees the 32 x 32 px round the node,
        weighted towards its 16 px window: the vectors' spatial response is that of a
        centre-weighted ~24 px window, while the grid keeps its spacing. Noisy 8-bit pairs
        (1 % photon + read noise), 1024^2, against OpenPIV windef on the same nodes, mean of 3
        pairs, none -> binomial (with the bicubic predictor): particles uniform 0.74 -> 0.50 x,
        shear 0.51 -> 0.44, round a cylinder 0.40 -> 0.32; disks 0.70 -> 0.46, 0.70 -> 0.33,
        0.78 -> 0.66; 10-15 % more time per pair (benchmarks/piv_vs_openpiv.py). "box" is
        2-7 % better on uniform and shear flows and 3-10 % worse round the cylinder.
    fft : {"auto", "scipy", "numpy", "cv2"}
        How the FFTs are computed: batched scipy.fft ("auto", the fastest measured on one
        core, see benchmarks/piv_tradeoff.py), batched numpy.fft, or cv2.dft per window.
    """

    windows: tuple = (64, 32, 16)
    overlap: float = 0.5
    first_overlap: float | None = None
    iterations: tuple | None = None
    refine_threshold: float = 0.008
    bin_first_pass: bool = True
    subpixel: str = "gauss3"
    debias: str = "predictor"
    median_threshold: float = 2.0
    median_eps: float = 0.1
    min_peak_ratio: float = 1.2
    min_peak_height: float = 0.3
    peak_height_drop: float = 0.9
    max_incoherence: float = 0.2
    min_texture: float = 0.1
    highpass: float = 8.0
    fringe_threshold: float = 2.0
    fringe_detect: float = 0.08
    fringe_gain: float = 1.0
    cap_sd: float = 1.5
    overlap_normalise: bool = False
    mirror_mask: bool = True
    replace: bool = True
    replacement: str = "plane"
    smooth: bool = False
    smooth_sigma: float = 1.0
    mask_fraction: float = 0.25
    predictor_mask_fraction: float = 0.5
    deform: bool = True
    interpolation: str = "bspline5"
    predictor_interpolation: str = "bspline5"
    predictor_filter: bool = True
    predictor_field: str = "bicubic"
    fft: str = "auto"
    correlation_average: str = "binomial"

    def __post_init__(self):
        windows = _tuple_of_ints("windows", self.windows)
        if not windows:
            raise ValueError("windows must name at least one window size (px), e.g. windows=(64, 32, 16).")
        for w in windows:
            if w < 8 or w % 2:
                raise ValueError(
                    f"windows={windows}: every window size must be an even number of pixels >= 8; "
                    "use e.g. windows=(64, 32, 16)."
                )
        if any(b > a for a, b in zip(windows, windows[1:])):
            raise ValueError(
                f"windows={windows} must not increase from one pass to the next; "
                "sort them from large to small, e.g. windows=(64, 32, 16)."
            )
        if self.iterations is None:  # three for each pass before the final one, which has one
            object.__setattr__(self, "iterations", (3,) * (len(windows) - 1) + (1,))
        iterations = _tuple_of_ints("iterations", self.iterations)
        if len(iterations) == 1 and len(windows) > 1:
            iterations = iterations * len(windows)
        if len(iterations) != len(windows) or any(k < 1 for k in iterations):
            raise ValueError(
                f"iterations={self.iterations} must give one count >= 1 per window size "
                f"({len(windows)} for windows={windows}), e.g. iterations={(1,) * (len(windows) - 1) + (2,)}."
            )
        object.__setattr__(self, "windows", windows)
        object.__setattr__(self, "iterations", iterations)
        overlap = float(self.overlap)
        if not (0.0 <= overlap < 1.0):
            raise ValueError(f"overlap={self.overlap!r} must be in [0, 1), e.g. overlap=0.5 for 50 %.")
        if self.first_overlap is not None:
            fo = float(self.first_overlap)
            if not (0.0 <= fo < 1.0):
                raise ValueError(f"first_overlap={self.first_overlap!r} must be in [0, 1) or None (= overlap).")
            object.__setattr__(self, "first_overlap", fo)
        object.__setattr__(self, "overlap", overlap)
        if self.subpixel not in SUBPIXEL_METHODS:
            raise ValueError(f"subpixel={self.subpixel!r}: choose one of {SUBPIXEL_METHODS}.")
        if self.debias not in DEBIAS_PASSES:
            raise ValueError(f"debias={self.debias!r}: choose one of {DEBIAS_PASSES}.")
        for name in ("interpolation", "predictor_interpolation"):
            if getattr(self, name) not in INTERPOLATIONS:
                raise ValueError(f"{name}={getattr(self, name)!r}: choose one of {INTERPOLATIONS}.")
        if self.predictor_field not in PREDICTOR_FIELDS:
            raise ValueError(f"predictor_field={self.predictor_field!r}: choose one of {PREDICTOR_FIELDS}.")
        if self.replacement not in REPLACEMENTS:
            raise ValueError(f"replacement={self.replacement!r}: choose one of {REPLACEMENTS}.")
        if self.correlation_average not in CORRELATION_AVERAGES:
            raise ValueError(f"correlation_average={self.correlation_average!r}: choose one of {CORRELATION_AVERAGES}.")
        if self.fft not in FFT_BACKENDS:
            raise ValueError(f"fft={self.fft!r}: choose one of {FFT_BACKENDS}.")
        for name, lo in (("median_threshold", 0.0), ("median_eps", 0.0), ("smooth_sigma", 0.0)):
            v = float(getattr(self, name))
            if not v > lo and not (name == "median_eps" and v == 0.0):
                raise ValueError(f"{name}={getattr(self, name)!r} must be a positive number.")
            object.__setattr__(self, name, v)
        ratio = float(self.min_peak_ratio)
        if not ratio >= 1.0:
            raise ValueError(f"min_peak_ratio={self.min_peak_ratio!r} must be >= 1 (1 disables the peak-ratio test).")
        object.__setattr__(self, "min_peak_ratio", ratio)
        for name in ("min_peak_height", "peak_height_drop", "min_texture", "max_incoherence", "refine_threshold",
                     "highpass", "fringe_threshold", "fringe_detect"):
            v = float(getattr(self, name))
            bounded = name in ("min_peak_height", "peak_height_drop")  # fractions of a peak of 1
            hi_ok = v < 1.0 if bounded else np.isfinite(v)
            if not (v >= 0.0 and hi_ok):
                raise ValueError(f"{name}={getattr(self, name)!r} must be >= 0 (0 disables the test)"
                                 + (" and < 1." if bounded else "."))
            object.__setattr__(self, name, v)
        gain, cap = float(self.fringe_gain), float(self.cap_sd)
        if not (0.0 <= gain <= 1.0):
            raise ValueError(f"fringe_gain={self.fringe_gain!r} must be in [0, 1] (1 = off, e.g. 0.1 for photoelastic "
                             "frames whose forces change).")
        if not (np.isfinite(cap) and cap >= 0.0):
            raise ValueError(f"cap_sd={self.cap_sd!r} must be >= 0 noise sd above the gaps' level, e.g. 1.5.")
        object.__setattr__(self, "fringe_gain", gain)
        object.__setattr__(self, "cap_sd", cap)
        for name, eg in (("mask_fraction", 0.05), ("predictor_mask_fraction", 0.5)):
            frac = float(getattr(self, name))
            if not (0.0 <= frac <= 1.0):
                raise ValueError(f"{name}={getattr(self, name)!r} must be in [0, 1], e.g. {eg}.")
            object.__setattr__(self, name, frac)
        for name in ("replace", "smooth", "deform", "predictor_filter", "bin_first_pass", "overlap_normalise",
                     "mirror_mask"):
            object.__setattr__(self, name, bool(getattr(self, name)))

    @classmethod
    def photoelastic(cls, **overrides) -> PIVSettings:
        """The robust second correlation on every pair (``fringe_detect=0``), whether or not its
        texture was seen to change (the default decides per pair); ``overrides`` as keyword options
        (docs/physics.md §7)."""
        return cls(**{"fringe_threshold": 2.0, "fringe_detect": 0.0, **overrides})

    @classmethod
    def for_disks(cls, disk_px: float, **overrides) -> PIVSettings:
        """Settings for photoelastic disks of mean diameter ``disk_px`` (px; e.g.
        ``piv.disk_scale.disk_diameter(frame)``): the final window spans ``WINDOW_PER_DIAMETER``
        diameters (a multiple of 16 px, 16 to 64), after one pass of twice its size, and the robust
        correlation (chosen per pair, as by default) divides its planes by the changed pixels'
        overlap (``overlap_normalise``). Why: under changing contact forces a window's error is its
        fringes' change, which falls with the number of whole disks it holds, not with its pixels;
        a disk moves rigidly, so a window inside one resolves nothing the flow has. Photoelastic
        renders with the forces changed by 30 % (512^2, 2 % noise, 8 bit; docs/physics.md §7): 30 px
        disks 0.29 -> 0.14 px RMS, 16 px disks 0.11 -> 0.07 (errors against each window's own truth).
        Disks under 10 px keep the default windows. Not for flow round an intruder: there the large
        windows span its gradient (16 px disks round a moving cylinder 0.069 -> 0.112 px unchanged).
        The vectors stay on the caller's nodes; their
        spatial response is the larger window's. ``overrides`` as keyword options."""
        d = float(disk_px)
        if not (np.isfinite(d) and d > 0):
            raise ValueError(f"disk_px={disk_px!r} must be a positive diameter (px), e.g. "
                             "piv.disk_scale.disk_diameter(frame).")
        final = 16 * int(min(4, max(1, np.floor(WINDOW_PER_DIAMETER * d / 16.0 + 0.5))))
        if final == 16:
            return cls(**overrides)
        # windows up to half off the image are kept: with 64 px windows the 0.25 bar dropped the two
        # outer rows of nodes (10 % of a 512^2 frame's)
        return cls(**{"windows": (2 * final, final), "overlap_normalise": True, "mask_fraction": 0.5, **overrides})

    @classmethod
    def for_photoelastic(cls, disk_px: float, **overrides) -> PIVSettings:
        """The preset for photoelastic video whose contact forces change between frames: ``for_disks(disk_px)``
        (windows of ~2.4 disk diameters) on frames whose fringes are scaled down to ``PHOTOELASTIC_GAIN`` of
        their light above the disk bodies' cap (``fringe_gain``, piv.preprocess.compress_fringes), with the
        robust correlation on every pair (``fringe_detect = 0``). Why: the fringes follow the forces, the
        disks' outlines only the grains, so the scaled-down frames correlate on what is fixed to the disks
        and the error hardly grows when the forces change (docs/physics.md §7), at the price of the
        fringes' information when they do not. Disks whose windows stay at 16 px (under ~10 px) get
        ``for_disks`` alone: on 8 px disks the cap raised the error at 30 % force change (0.057 -> 0.07 px).
        ``overrides`` as keyword options.

        Experimental, not for real video yet: with unchanged forces it is 2.4-5 x the default's error, and on
        the real photograph moved by a known shift it measured about half the shift (the robust pass's noise
        scale is set by the compressed lit pixels; benchmarks/results/piv_real_preset_quick.md)."""
        base = cls.for_disks(disk_px)
        if base.windows[-1] <= 16:  # disks under ~10 px: their fringes are blobs a cap does not leave out
            return cls.for_disks(disk_px, **overrides)
        return cls.for_disks(disk_px, **{"fringe_gain": PHOTOELASTIC_GAIN, "fringe_detect": 0.0, **overrides})

    def step(self, k: int) -> int:
        """Grid step (px) of intermediate pass ``k``: ``windows[k] * (1 - overlap)``, at least 1
        (``first_overlap`` for the first of several passes)."""
        ov = self.overlap
        if k == 0 and len(self.windows) > 1 and self.first_overlap is not None:
            ov = self.first_overlap
        return max(1, int(round(self.windows[k] * (1.0 - ov))))

    def to_dict(self) -> dict:
        """JSON-able options (provenance, config hashes)."""
        d = asdict(self)
        d["windows"] = list(self.windows)
        d["iterations"] = list(self.iterations)
        return d
