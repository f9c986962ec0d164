"""Multipass correlation on image pairs with a known displacement (synthetic_data.pairs)."""

import pickle

import numpy as np
import pytest

from compare.field import Flag
from piv.pair import PairResult, correlate_pair, find_peaks
from piv.settings import PIVSettings
from synthetic_data.flows import SimpleShear, Uniform
from synthetic_data.pairs import disk_image_pair, particle_image_pair

N = 256


def _nodes(start=16.0, stop=240.0, step=8.0):
    r = np.arange(start, stop + 1e-9, step)
    rows, cols = np.meshgrid(r, r, indexing="ij")
    return cols, rows


def _errors(res, flow, cols, rows):
    tc, tr = flow.displacement(cols, rows)
    return res.dcol - tc, res.drow - tr


@pytest.mark.parametrize("dcol, drow", [(0.37, -1.62), (-2.81, 0.5), (5.25, 3.9)])
def test_uniform_subpixel_shift_particles(dcol, drow):
    flow = Uniform(dcol=dcol, drow=drow)
    a, b = particle_image_pair(flow, (N, N), seed=11)
    cols, rows = _nodes()
    res = correlate_pair(a, b, cols=cols, rows=rows, settings=PIVSettings())
    ec, er = _errors(res, flow, cols, rows)
    rms = np.sqrt(np.mean(ec ** 2 + er ** 2))
    assert rms < 0.05, rms
    assert abs(np.mean(ec)) < 0.02 and abs(np.mean(er)) < 0.02
    assert np.mean(res.flag == Flag.OK) > 0.99
    assert np.all(res.peak_ratio[res.flag == Flag.OK] >= 1.2)


def test_uniform_shift_disks():
    flow = Uniform(dcol=1.3, drow=-0.6)
    a, b = disk_image_pair(flow, (N, N), seed=5)
    cols, rows = _nodes()
    res = correlate_pair(a, b, cols=cols, rows=rows, settings=PIVSettings())
    ec, er = _errors(res, flow, cols, rows)
    assert np.sqrt(np.mean(ec ** 2 + er ** 2)) < 0.05


def test_simple_shear():
    flow = SimpleShear(rate=0.02, center_row=127.5)
    a, b = particle_image_pair(flow, (N, N), seed=2)
    cols, rows = _nodes()
    res = correlate_pair(a, b, cols=cols, rows=rows, settings=PIVSettings())
    ec, er = _errors(res, flow, cols, rows)
    assert np.sqrt(np.mean(ec ** 2 + er ** 2)) < 0.05
    # the gradient itself: fitted slope of dcol against row
    slope = np.polyfit(rows.ravel(), res.dcol.ravel(), 1)[0]
    assert slope == pytest.approx(0.02, abs=5e-4)


def test_deformation_beats_single_pass_in_shear():
    """Multipass with deformation is more accurate than one pass of the final window size."""
    flow = SimpleShear(rate=0.08, center_row=127.5)
    a, b = particle_image_pair(flow, (N, N), seed=4)
    cols, rows = _nodes()
    multi = correlate_pair(a, b, cols=cols, rows=rows, settings=PIVSettings())
    # one 16 px pass in this shear scatters enough that the pair-level test would drop it whole
    single = correlate_pair(a, b, cols=cols, rows=rows,
                            settings=PIVSettings(windows=(16,), iterations=(1,), max_incoherence=0.0))
    assert single.incoherence > multi.incoherence
    e_multi = np.sqrt(np.nanmean(np.sum(np.square(_errors(multi, flow, cols, rows)), axis=0)))
    e_single = np.sqrt(np.nanmean(np.sum(np.square(_errors(single, flow, cols, rows)), axis=0)))
    assert e_multi < 0.5 * e_single


@pytest.mark.parametrize("origin, step", [((16.3, 17.5), 8.0), ((16.25, 16.6), 7.5)])
def test_fractional_centres_are_honoured(origin, step):
    """Vectors belong to the exact fractional centres (whole and fractional lattice steps).

    In a shear dcol = rate (row - 127.5) the fitted zero crossing locates the windows: a
    half-pixel misplacement would move it by 0.5 px.
    """
    flow = SimpleShear(rate=0.1, center_row=127.5)
    a, b = particle_image_pair(flow, (N, N), seed=8)
    c = origin[0] + step * np.arange(26)
    r = origin[1] + step * np.arange(26)
    rows, cols = np.meshgrid(r, c, indexing="ij")
    res = correlate_pair(a, b, cols=cols, rows=rows, settings=PIVSettings())
    ec, er = _errors(res, flow, cols, rows)
    assert np.sqrt(np.mean(ec ** 2 + er ** 2)) < 0.05
    slope, intercept = np.polyfit(rows.ravel(), res.dcol.ravel(), 1)
    assert slope == pytest.approx(0.1, abs=1e-3)
    assert -intercept / slope == pytest.approx(127.5, abs=0.1)


def test_masked_windows_are_not_correlated():
    flow = Uniform(dcol=1.2, drow=0.7)
    a, b = particle_image_pair(flow, (N, N), seed=3)
    cols, rows = _nodes()
    mask = np.zeros((N, N), bool)
    mask[:, :128] = True                                 # left half
    single = PIVSettings(windows=(16,), iterations=(1,), mask_fraction=0.5)
    res = correlate_pair(a, b, cols=cols, rows=rows, settings=single, mask=mask)
    # a 16 px window at column c covers c-7.5 .. c+7.5: masked fraction > 0.5 iff c < 128
    expected_masked = cols < 128
    assert np.array_equal(res.flag == Flag.MASKED, expected_masked)
    assert res.n_correlated == int((~expected_masked).sum())
    assert np.all(np.isnan(res.dcol[expected_masked])) and np.all(np.isnan(res.peak_ratio[expected_masked]))
    # the default (0.05) also skips the windows the mask enters by one column (fraction 1/16)
    strict = correlate_pair(a, b, cols=cols, rows=rows, settings=PIVSettings(windows=(16,), iterations=(1,)),
                            mask=mask)
    assert np.array_equal(strict.flag == Flag.MASKED, cols < 128 + 7)
    # multipass: every pass skips its masked windows
    full = correlate_pair(a, b, cols=cols, rows=rows, settings=PIVSettings())
    half = correlate_pair(a, b, cols=cols, rows=rows, settings=PIVSettings(), mask=mask)
    assert half.n_correlated < 0.6 * full.n_correlated
    ok = half.flag == Flag.OK
    ec, er = _errors(half, flow, cols, rows)
    assert ok.sum() > 0.4 * ok.size
    assert np.sqrt(np.mean(ec[ok] ** 2 + er[ok] ** 2)) < 0.08


def test_masked_pixels_are_ignored_inside_windows():
    """A bright static object under the mask does not pull the vectors of partly masked windows."""
    flow = Uniform(dcol=2.4, drow=-1.1)
    a, b = particle_image_pair(flow, (N, N), seed=6)
    mask = np.zeros((N, N), bool)
    mask[100:156, 100:156] = True
    a = a.copy()
    b = b.copy()
    a[mask] = 5.0                                         # a static bright block, not moving
    b[mask] = 5.0
    cols, rows = _nodes()
    res = correlate_pair(a, b, cols=cols, rows=rows, settings=PIVSettings(mask_fraction=0.5), mask=mask)
    measured = res.flag != Flag.MASKED
    near = measured & (np.abs(cols - 128) < 40) & (np.abs(rows - 128) < 40)
    assert near.sum() > 10
    ec, er = _errors(res, flow, cols, rows)
    assert np.sqrt(np.mean(ec[near] ** 2 + er[near] ** 2)) < 0.15


def test_decorrelated_spot_is_flagged_and_replaced():
    """A noise spot spoils the 3 x 3 windows around it: all are rejected; the rim (>= 5 good
    neighbours) is replaced by interpolation close to the truth, the centre, whose neighbours
    are rejected too, is dropped (OUTSIDE, NaN) rather than invented; without replacement all
    of them are dropped."""
    flow = Uniform(dcol=1.5, drow=2.0)
    a, b = particle_image_pair(flow, (N, N), seed=9)
    rng = np.random.default_rng(0)
    b = b.copy()
    b[120:128, 120:128] = rng.uniform(0, float(b.max()), (8, 8))  # noise: no match in a
    cols, rows = _nodes()
    res = correlate_pair(a, b, cols=cols, rows=rows, settings=PIVSettings())
    centre = (cols == 120) & (rows == 120)
    corner = (cols == 112) & (rows == 112)
    assert res.flag[centre][0] == Flag.OUTSIDE and np.isnan(res.dcol[centre][0])
    assert res.flag[corner][0] == Flag.REPLACED
    assert res.n_rejected >= 9
    # replaced by interpolation of valid neighbours: close to the truth
    assert abs(res.dcol[corner][0] - 1.5) < 0.2 and abs(res.drow[corner][0] - 2.0) < 0.2
    assert np.sum(res.flag != Flag.OK) <= 9
    off = correlate_pair(a, b, cols=cols, rows=rows, settings=PIVSettings(replace=False))
    assert off.flag[corner][0] == Flag.OUTSIDE and np.isnan(off.dcol[corner][0])


def test_decorrelated_patch_is_dropped_not_invented():
    """A noise patch spoiling a 4 x 4 block of windows: their normalised peaks fall below the
    pass's median and the block's inside has no good neighbours, so those vectors are dropped
    (OUTSIDE, NaN) rather than interpolated; the windows clear of the patch stay OK."""
    flow = Uniform(dcol=1.5, drow=2.0)
    a, b = particle_image_pair(flow, (N, N), seed=9)
    rng = np.random.default_rng(0)
    b = b.copy()
    b[120:136, 120:136] = rng.uniform(0, float(b.max()), (16, 16))
    cols, rows = _nodes()
    res = correlate_pair(a, b, cols=cols, rows=rows, settings=PIVSettings())
    centre = (cols == 128) & (rows == 128)
    assert res.flag[centre][0] == Flag.OUTSIDE and np.isnan(res.dcol[centre][0])
    clear = (np.abs(cols - 128) > 24) | (np.abs(rows - 128) > 24)
    assert np.all(res.flag[clear] == Flag.OK)
    ec, er = _errors(res, flow, cols, rows)
    assert np.nanmax(np.hypot(ec, er)) < 0.3  # what is reported is right


def test_fully_masked_pair_correlates_nothing():
    a, b = particle_image_pair(Uniform(dcol=1.0), (128, 128), seed=2)
    cols, rows = _nodes(16, 112, 8)
    res = correlate_pair(a, b, cols=cols, rows=rows, settings=PIVSettings(), mask=np.ones((128, 128), bool))
    assert res.n_correlated == 0 and np.all(res.flag == Flag.MASKED) and np.all(np.isnan(res.drow))


def test_peak_height_is_energy_normalised():
    flow = Uniform(dcol=1.7, drow=-0.4)
    a, b = particle_image_pair(flow, (128, 128), seed=13)
    cols, rows = _nodes(16, 112, 8)
    same = correlate_pair(a, a, cols=cols, rows=rows, settings=PIVSettings())
    assert np.allclose(same.peak_height, 1.0, atol=1e-4)
    moved = correlate_pair(a, b, cols=cols, rows=rows, settings=PIVSettings())
    assert np.all((moved.peak_height > 0.5) & (moved.peak_height <= 1.0 + 1e-6))
    noisy = correlate_pair(a, a + np.random.default_rng(0).normal(0, a.std(), a.shape).astype(np.float32),
                           cols=cols, rows=rows, settings=PIVSettings())
    assert np.nanmedian(noisy.peak_height) < np.nanmedian(moved.peak_height)


def test_blank_images_do_not_crash():
    a = np.zeros((128, 128), np.float32)
    cols, rows = _nodes(16, 112, 16)
    res = correlate_pair(a, a, cols=cols, rows=rows, settings=PIVSettings())
    assert np.all(res.flag == Flag.OUTSIDE)
    assert np.all(np.isnan(res.dcol))


def test_pure_and_picklable():
    flow = Uniform(dcol=0.8, drow=0.3)
    a, b = particle_image_pair(flow, (128, 128), seed=1)
    a0, b0 = a.copy(), b.copy()
    cols, rows = _nodes(16, 112, 8)
    s = PIVSettings()
    r1 = correlate_pair(a, b, cols=cols, rows=rows, settings=s)
    r2 = correlate_pair(a, b, cols=cols, rows=rows, settings=pickle.loads(pickle.dumps(s)))
    assert np.array_equal(a, a0) and np.array_equal(b, b0)
    assert np.array_equal(r1.dcol, r2.dcol, equal_nan=True) and r1.n_correlated == r2.n_correlated
    r3 = pickle.loads(pickle.dumps(r1))
    assert isinstance(r3, PairResult) and np.array_equal(r3.flag, r1.flag)
    assert r1.dcol.shape == cols.shape and r1.flag.dtype == np.int8


def test_no_deformation_mode_runs_and_is_less_accurate():
    flow = SimpleShear(rate=0.05, center_row=127.5)
    a, b = particle_image_pair(flow, (N, N), seed=12)
    cols, rows = _nodes()
    e = {}
    for deform in (True, False):
        res = correlate_pair(a, b, cols=cols, rows=rows, settings=PIVSettings(deform=deform))
        ec, er = _errors(res, flow, cols, rows)
        e[deform] = np.sqrt(np.nanmean(ec ** 2 + er ** 2))
    assert e[True] < e[False]


# ------------------------------------------------------------------ sub-pixel estimators
def _circular_gaussian(w, drow, dcol, sigma=1.2, height=1.0):
    k = np.arange(w)
    k = np.where(k < w // 2, k, k - w)
    r, c = np.meshgrid(k, k, indexing="ij")
    return height * np.exp(-((r - drow) ** 2 + (c - dcol) ** 2) / (2 * sigma ** 2))


@pytest.mark.parametrize("drow, dcol", [(0.3, -0.45), (-3.2, 2.49), (0.0, 0.0)])
def test_gauss3_is_exact_on_gaussian_peaks(drow, dcol):
    plane = _circular_gaussian(32, drow, dcol)
    r, c, p1, _ = find_peaks(plane, method="gauss3")
    assert r == pytest.approx(drow, abs=1e-6) and c == pytest.approx(dcol, abs=1e-6)
    assert p1 == pytest.approx(plane.max())


@pytest.mark.parametrize("drow, dcol", [(0.3, -0.45), (-2.2, 1.49)])
def test_debias_undoes_the_overlap_weighting(drow, dcol):
    """A circular correlation at shift s overlaps (w - |s|) / w of the window per axis: a Gaussian
    peak weighted so is pulled towards zero; debias=True recovers it exactly."""
    w = 16
    k = np.arange(w)
    k = np.where(k < w // 2, k, k - w)
    tri = (w - np.abs(k)) / w
    plane = _circular_gaussian(w, drow, dcol, sigma=2.0) * tri[:, None] * tri[None, :]
    r0, c0, _, _ = find_peaks(plane, method="gauss3")
    r1, c1, _, _ = find_peaks(plane, method="gauss3", debias=True)
    assert abs(r0) < abs(drow) - 0.01 and abs(c0) < abs(dcol) - 0.01  # pulled towards zero
    assert r1 == pytest.approx(drow, abs=1e-9) and c1 == pytest.approx(dcol, abs=1e-9)


def test_debiased_predictor_removes_the_bias_of_an_exact_shift():
    """Disk images shifted by exactly (2, -2) px (b = a rolled): with the predictor passes debiased
    the mean error is ~0 (measured -0.0002 px); without, the passes' shrinkage compounds (-0.008 px)."""
    a, _ = disk_image_pair(Uniform(dcol=2.0, drow=-2.0), (N, N), seed=200, noise=False)
    b = np.roll(a, (-2, 2), axis=(0, 1))
    cols, rows = _nodes(start=40.0, stop=216.0)
    bias = {}
    for db in ("predictor", "none"):
        res = correlate_pair(a, b, cols=cols, rows=rows, settings=PIVSettings(debias=db))
        ok = np.isfinite(res.dcol)
        bias[db] = (np.mean(res.dcol[ok]) - 2.0, np.mean(res.drow[ok]) + 2.0)
    assert max(abs(x) for x in bias["predictor"]) < 0.003
    assert bias["none"][0] < -0.004 and bias["none"][1] > 0.004


def test_parabolic_is_exact_on_parabolas_and_biased_on_gaussians():
    k = np.arange(16)
    k = np.where(k < 8, k, k - 16).astype(float)
    r, c = np.meshgrid(k, k, indexing="ij")
    plane = 100.0 - (r - 0.3) ** 2 - (c + 0.2) ** 2
    dr, dc, _, _ = find_peaks(plane, method="parabolic")
    assert dr == pytest.approx(0.3, abs=1e-9) and dc == pytest.approx(-0.2, abs=1e-9)
    g = _circular_gaussian(16, 0.3, 0.0, sigma=0.8)
    dr_p = find_peaks(g, method="parabolic")[0]
    assert abs(dr_p - 0.3) > 1e-3  # the parabola does not fit a narrow Gaussian exactly


def test_centroid_symmetric_and_signed():
    g = _circular_gaussian(16, 0.0, 0.0)
    assert find_peaks(g, method="centroid")[0] == pytest.approx(0.0, abs=1e-12)
    g = _circular_gaussian(16, 0.25, -0.25)
    dr, dc, _, _ = find_peaks(g, method="centroid")
    assert 0.0 < dr < 0.5 and -0.5 < dc < 0.0


def test_peak_ratio_and_wraparound():
    plane = _circular_gaussian(32, 2.0, 3.0, height=1.0) + _circular_gaussian(32, -9.0, -10.0, height=0.5)
    dr, dc, p1, p2 = find_peaks(plane)
    assert (dr, dc) == (pytest.approx(2.0, abs=1e-6), pytest.approx(3.0, abs=1e-6))
    assert p1 / p2 == pytest.approx(2.0, rel=1e-3)
    # a peak at the wrap-around (displacement -1 in both) is found across the edge
    plane = _circular_gaussian(16, -0.6, -0.8)
    dr, dc, _, _ = find_peaks(plane)
    assert dr == pytest.approx(-0.6, abs=1e-6) and dc == pytest.approx(-0.8, abs=1e-6)


def _second_peak_brute(plane, r=2):
    """The definition: the highest sample >= its 8 neighbours (wrapping) outside the first peak's
    (2r+1)^2 neighbourhood."""
    h, w = plane.shape
    bi, bj = np.unravel_index(np.argmax(plane), plane.shape)
    best = -np.inf
    for i in range(h):
        for j in range(w):
            if min(abs(i - bi), h - abs(i - bi)) <= r and min(abs(j - bj), w - abs(j - bj)) <= r:
                continue
            nb = plane[np.ix_([(i - 1) % h, i, (i + 1) % h], [(j - 1) % w, j, (j + 1) % w])]
            if plane[i, j] >= nb.max():
                best = max(best, plane[i, j])
    return best


def test_second_peak_is_the_highest_local_maximum_outside_the_first():
    """On noisy planes (many local maxima, plateaus from 8-bit-like rounding, shoulders past the
    exclusion zone) the second peak equals the brute-force definition."""
    rng = np.random.default_rng(7)
    for size in (8, 16, 33):
        planes = np.stack([_circular_gaussian(size, rng.uniform(-3, 3), rng.uniform(-3, 3), height=1.0)
                           + 0.3 * np.round(rng.standard_normal((size, size)) * 4) / 4 for _ in range(20)])
        _, _, _, second = find_peaks(planes.astype(np.float32))
        want = [_second_peak_brute(p.astype(np.float32)) for p in planes]
        assert np.array_equal(second, want)


def test_find_peaks_batched_matches_single():
    planes = np.stack([_circular_gaussian(16, 0.1 * k, -0.2 * k) for k in range(5)])
    dr, dc, _, _ = find_peaks(planes)
    assert np.allclose(dr, 0.1 * np.arange(5), atol=1e-6) and np.allclose(dc, -0.2 * np.arange(5), atol=1e-6)


# ------------------------------------------------------------------ bad input
@pytest.mark.parametrize("kwargs, words", [
    (dict(windows=(32, 64)), "must not increase"),
    (dict(windows=(64, 31)), "even number"),
    (dict(windows=(4,)), ">= 8"),
    (dict(overlap=1.0), "[0, 1)"),
    (dict(overlap=-0.1), "[0, 1)"),
    (dict(iterations=(1, 2)), "one count >= 1 per window size"),
    (dict(iterations=(1, 0, 1)), "one count >= 1 per window size"),
    (dict(subpixel="spline"), "choose one of"),
    (dict(min_peak_ratio=0.5), ">= 1"),
    (dict(mask_fraction=1.5), "[0, 1]"),
    (dict(predictor_mask_fraction=-0.1), "predictor_mask_fraction"),
    (dict(interpolation="sinc"), "choose one of"),
])
def test_bad_settings_say_how_to_fix(kwargs, words):
    with pytest.raises(ValueError) as err:
        PIVSettings(**kwargs)
    assert words in str(err.value)


def test_settings_to_dict_round_trip():
    s = PIVSettings(windows=[48, 24], iterations=[1, 3], overlap=0.75)
    d = s.to_dict()
    assert d["windows"] == [48, 24] and d["iterations"] == [1, 3]
    assert PIVSettings(**d) == s
    assert s.step(0) == 12 and s.step(1) == 6


def test_bad_correlate_inputs_say_how_to_fix():
    a = np.zeros((64, 64), np.float32)
    cols, rows = _nodes(16, 48, 8)
    s = PIVSettings(windows=(16,), iterations=(1,))
    cases = [
        (dict(a=a, b=np.zeros((64, 65), np.float32)), "same shape"),
        (dict(a=np.zeros((64, 64, 3)), b=np.zeros((64, 64, 3))), "2D grey"),
        (dict(cols=cols + 100), "inside the 64x64 image"),
        (dict(cols=cols[:, :3]), "same shape"),
        (dict(cols=cols + np.random.default_rng(0).uniform(0, 1, cols.shape)), "regular lattice"),
        (dict(mask=np.zeros((32, 32), bool)), "mask has shape"),
        (dict(settings={"windows": (16,)}), "PIVSettings"),
        (dict(a=np.full((64, 64), np.nan)), "NaN"),
    ]
    for override, words in cases:
        kw = dict(a=a, b=a, cols=cols, rows=rows, settings=s, mask=None)
        kw.update(override)
        if "cols" in override and override["cols"].shape != rows.shape:
            words = "one shape"
        with pytest.raises(ValueError) as err:
            correlate_pair(kw.pop("a"), kw.pop("b"), **kw)
        assert words in str(err.value), (override.keys(), str(err.value))
    with pytest.raises(ValueError, match="exceeds"):
        correlate_pair(a, a, cols=cols, rows=rows, settings=PIVSettings(windows=(128, 16), iterations=(1, 1)))


def test_windows_without_texture_are_outside_and_not_correlated():
    """Air above a packing (dark, sensor noise only): those windows are flagged OUTSIDE (NaN)
    before any correlation, so fewer windows are correlated; the grains keep their accuracy."""
    flow = Uniform(dcol=1.2, drow=0.8)
    a, b = disk_image_pair(flow, (N, N), seed=3)
    a, b = a.copy(), b.copy()
    rng = np.random.default_rng(1)
    a[:96] = 0.02 + rng.normal(0, 0.005, (96, N))
    b[:96] = 0.02 + rng.normal(0, 0.005, (96, N))
    cols, rows = _nodes()
    res = correlate_pair(a, b, cols=cols, rows=rows, settings=PIVSettings())
    off = correlate_pair(a, b, cols=cols, rows=rows, settings=PIVSettings(min_texture=0.0))
    air = rows + 12 < 96                       # windows (and their displaced samples) in the air
    assert air.sum() > 150
    assert np.all(res.flag[air] == Flag.OUTSIDE) and np.all(np.isnan(res.dcol[air]))
    assert res.n_blank >= air.sum() and off.n_blank == 0
    assert res.n_correlated < off.n_correlated - air.sum()    # the air is not correlated in any pass
    grains = rows - 7.5 > 96 + 8
    ec, er = _errors(res, flow, cols, rows)
    assert np.mean(res.flag[grains] == Flag.OK) > 0.9
    assert np.sqrt(np.nanmean(ec[grains] ** 2 + er[grains] ** 2)) < 0.05


def test_low_peak_height_is_rejected():
    """Frames whose texture changed (photoelastic fringes, 0.2 orders): no vector whose
    normalised peak is below min_peak_height is reported OK, and raising the bar drops more."""
    flow = Uniform(dcol=1.6, drow=1.2)
    a, b = disk_image_pair(flow, (N, N), seed=5, fringe_order=(0.5, 0.7))
    cols, rows = _nodes()
    off = dict(peak_height_drop=0.0, max_incoherence=0.0)  # the peak test alone
    lo = correlate_pair(a, b, cols=cols, rows=rows, settings=PIVSettings(min_peak_height=0.0, **off))
    hi = correlate_pair(a, b, cols=cols, rows=rows, settings=PIVSettings(min_peak_height=0.5, **off))
    assert np.all(hi.peak_height[hi.flag == Flag.OK] >= 0.5)
    assert np.sum(hi.flag == Flag.OK) < np.sum(lo.flag == Flag.OK)
    assert np.sum(lo.flag[lo.peak_height < 0.5] == Flag.OK) > 0   # the test had something to catch


def test_bicubic_predictor_follows_curved_flow():
    """Round a moving cylinder (potential flow, 6 px at the surface) the bicubic predictor field
    is more accurate than the bilinear one on the nodes both measure, and a uniform shift is
    measured as well either way."""
    from synthetic_data.flows import CylinderFlow

    flow = CylinderFlow(radius=30.0, speed=6.0, center=(127.5, 127.5))
    a, b = particle_image_pair(flow, (N, N), seed=3)
    r, c = np.indices((N, N))
    mask = np.zeros((N, N), bool)
    for cc, rc in flow.cylinder_positions():
        mask |= np.hypot(c - cc, r - rc) < flow.radius + 1
    cols, rows = _nodes()
    out = {k: correlate_pair(a, b, cols=cols, rows=rows, mask=mask, settings=PIVSettings(predictor_field=k))
           for k in ("bilinear", "bicubic")}
    both = np.isfinite(out["bilinear"].dcol) & np.isfinite(out["bicubic"].dcol)
    rms = {k: np.sqrt(np.mean(np.sum(np.square(_errors(v, flow, cols, rows)), axis=0)[both])) for k, v in out.items()}
    assert rms["bicubic"] < 0.95 * rms["bilinear"]   # 0.053 vs 0.059 px (30 % at R = 80 px, 1024²)
    flow = Uniform(dcol=2.3, drow=-1.4)
    a, b = particle_image_pair(flow, (N, N), seed=3)
    res = correlate_pair(a, b, cols=cols, rows=rows, settings=PIVSettings(predictor_field="bicubic"))
    assert np.sqrt(np.nanmean(np.sum(np.square(_errors(res, flow, cols, rows)), axis=0))) < 0.03


def _cylinder_case(pair, seed=3):
    from synthetic_data.flows import CylinderFlow

    flow = CylinderFlow(radius=30.0, speed=6.0, center=(127.5, 127.5))
    a, b = pair(flow, (N, N), seed=seed)
    r, c = np.indices((N, N))
    mask = np.zeros((N, N), bool)
    for cc, rc in flow.cylinder_positions():
        mask |= np.hypot(c - cc, r - rc) < flow.radius + 1
    return flow, a, b, mask


def test_refinement_correlates_again_only_where_the_predictor_curves():
    """Later iterations of a predictor pass re-correlate the windows whose predictor's change curves:
    on a uniform shift none (the vectors are those of one iteration a pass), round a moving
    cylinder those near it, with the vectors of re-correlating every window, and on disks there the
    converged predictor beats a single iteration a pass."""
    cols, rows = _nodes()
    flow = Uniform(dcol=2.3, drow=-1.4)
    a, b = particle_image_pair(flow, (N, N), seed=3)
    once = correlate_pair(a, b, cols=cols, rows=rows, settings=PIVSettings(iterations=(1, 1, 1)))
    refined = correlate_pair(a, b, cols=cols, rows=rows, settings=PIVSettings())
    assert refined.n_correlated == once.n_correlated
    assert np.array_equal(refined.dcol, once.dcol, equal_nan=True)
    flow, a, b, mask = _cylinder_case(disk_image_pair)
    out = {name: correlate_pair(a, b, cols=cols, rows=rows, mask=mask, settings=PIVSettings(**kw))
           for name, kw in (("once", dict(iterations=(1, 1, 1))), ("every", dict(refine_threshold=0.0)),
                            ("refined", dict()))}
    both = np.all([np.isfinite(r.dcol) for r in out.values()], axis=0)
    rms = {k: np.sqrt(np.mean(np.sum(np.square(_errors(r, flow, cols, rows)), axis=0)[both])) for k, r in out.items()}
    assert out["once"].n_correlated < out["refined"].n_correlated < out["every"].n_correlated - 200
    assert abs(rms["refined"] - rms["every"]) < 0.03 * rms["every"]
    assert rms["refined"] < 0.95 * rms["once"]                          # 0.210 vs 0.227 px


def test_binned_first_pass_seeds_as_well():
    """The first correlation on 2 x 2 binned images (block means, a masked pixel masks its block)
    gives the same final field to a few thousandths of a pixel on a uniform shift and a shear."""
    from piv.pair.deformation import _bin2

    x = np.random.default_rng(1).random((6, 8)).astype(np.float32)
    assert np.allclose(_bin2(x), x.reshape(3, 2, 4, 2).mean(axis=(1, 3)), atol=1e-6)
    cols, rows = _nodes()
    for flow in (Uniform(dcol=2.3, drow=-1.4), SimpleShear(rate=0.02, center_row=128.0)):
        a, b = particle_image_pair(flow, (N, N), seed=4)
        err = {}
        for binned in (True, False):
            res = correlate_pair(a, b, cols=cols, rows=rows, settings=PIVSettings(bin_first_pass=binned))
            ec, er = _errors(res, flow, cols, rows)
            err[binned] = np.sqrt(np.mean(ec ** 2 + er ** 2))
        assert err[True] < 0.03 and abs(err[True] - err[False]) < 0.005, err


def test_curvature_test_of_the_predictor_change():
    """_curved flags a change that curves (second difference) or, beside a hole, steps; a linear
    change is a shift and a tilt the window's peak measures anyway, also along the lattice edge."""
    from piv.pair.predictor import _curved

    r, c = np.indices((7, 9)).astype(float)
    out = np.empty(r.shape, bool)
    _curved(0.3 * c + 0.2 * r, 0.1 * r, 0.25, out)
    assert not out.any()
    bump = np.where((r == 3) & (c == 4), 0.5, 0.0)
    _curved(bump, 0.0 * bump, 0.25, out)
    assert out[3, 4] and out[3, 3] and out[2, 4] and not out[0, 0]   # the bump and its neighbours
    hole = 0.3 * c
    hole[3, 4] = np.nan
    _curved(hole, 0.0 * hole, 0.25, out)
    assert out[3, 3] and out[2, 4] and not out[0, 0] and not out[3, 4]   # steps of 0.3 px beside it


def test_nodes_beside_holes_that_reach_the_mask():
    """The nodes the median test judges only with a full neighbourhood: those bordering the mask or
    a run of rejected nodes touching it, not those beside an isolated rejected node."""
    from piv.pair.validation import _beside_mask_holes

    holes = np.zeros((8, 8), bool)
    holes[0:3, 0:3] = True                             # the mask and a rejected node touching it
    holes[2, 3] = True
    holes[6, 6] = True                                 # an isolated rejected node
    masked = np.zeros_like(holes)
    masked[0:3, 0:3] = True
    beside = _beside_mask_holes(holes, masked)
    assert beside[3, 3] and beside[1, 4] and beside[3, 0]
    assert not beside[5, 5] and not beside[holes].any()
    assert _beside_mask_holes(holes, np.zeros_like(holes)) is None


def test_changing_fringes_flag_the_whole_pair():
    """Fringes that change by 0.1 order between the frames: most vectors are wrong and look like
    the right ones, so the pair-level incoherence test flags all of them; the same disks with
    fixed fringes, or particle images under heavy noise, keep their vectors. (Without the second,
    robust correlation, fringe_threshold = 0, which the default would try first.)"""
    flow = Uniform(dcol=1.6, drow=1.2)
    cols, rows = _nodes()
    a, b = disk_image_pair(flow, (N, N), seed=5, fringe_order=(0.5, 0.6))
    res = correlate_pair(a, b, cols=cols, rows=rows, settings=PIVSettings(fringe_threshold=0.0))
    assert res.incoherence > 0.2
    assert np.all(res.flag == Flag.OUTSIDE) and np.all(np.isnan(res.dcol))
    raw = correlate_pair(a, b, cols=cols, rows=rows, settings=PIVSettings(max_incoherence=0.0))
    ec, er = _errors(raw, flow, cols, rows)
    reported = raw.flag <= Flag.REPLACED
    assert np.mean(np.hypot(ec, er)[reported] > 0.5) > 0.3   # what the test catches is real
    a, b = disk_image_pair(flow, (N, N), seed=5, fringe_order=(0.5, 0.5))
    still = correlate_pair(a, b, cols=cols, rows=rows, settings=PIVSettings())
    assert still.incoherence < 0.05 and np.mean(still.flag == Flag.OK) > 0.95
    a, b = particle_image_pair(flow, (N, N), seed=5, noise=0.2)
    noisy = correlate_pair(a, b, cols=cols, rows=rows, settings=PIVSettings())
    assert 0.03 < noisy.incoherence < 0.2 and np.mean(noisy.flag == Flag.OK) > 0.9


@pytest.mark.parametrize("kw", [{"min_peak_height": 1.0}, {"peak_height_drop": -0.1}, {"min_texture": -1.0},
                                {"first_overlap": 1.0}, {"max_incoherence": -0.1},
                                {"predictor_field": "spline"}, {"replacement": "median"}])
def test_new_settings_are_validated(kw):
    with pytest.raises(ValueError):
        PIVSettings(**kw)


def test_first_overlap_sets_the_first_step_only():
    s = PIVSettings(first_overlap=0.0)
    assert (s.step(0), s.step(1)) == (64, 16)
    assert PIVSettings().step(0) == 32


@pytest.mark.parametrize("order, kind", [(3, 1), (5, 3)])
def test_symmetric_spline_deformation_matches_the_general_sampler(order, kind):
    """The fast symmetric kernels (b's weights = a's reversed) give the general sampler's
    values, including clamped border samples and masked pixels."""
    from piv.pair.deformation import _deform_dense, _deform_dense3, _deform_dense5
    from piv.pair.interpolation import _spline_coefficients

    rng = np.random.default_rng(21)
    a = rng.random((96, 80)).astype(np.float32)
    b = rng.random((96, 80)).astype(np.float32)
    ca, cb = _spline_coefficients(a, order), _spline_coefficients(b, order)
    pu = 1.3 + rng.normal(0, 1.5, (6, 5))
    pv = -0.7 + rng.normal(0, 1.5, (6, 5))
    mask = np.zeros(a.shape, bool)
    mask[40:50, 30:45] = True
    fast = _deform_dense3 if order == 3 else _deform_dense5
    out = []
    for f in ("general", "fast"):
        da = np.empty(a.shape, np.float32)
        db, good = np.empty_like(da), np.empty_like(da)
        if f == "general":
            _deform_dense(ca, cb, mask, True, 0.0, 0.0, 96, 80, pu, pv, 7.5, 7.5, 16.0, 16.0, True, kind, da, db, good)
        else:
            fast(ca, cb, mask, True, 0.0, 0.0, 96, 80, pu, pv, 7.5, 7.5, 16.0, 16.0, da, db, good)
        out.append((da, db, good))
    assert np.allclose(out[0][0], out[1][0], atol=1e-5) and np.allclose(out[0][1], out[1][1], atol=1e-5)
    assert np.array_equal(out[0][2], out[1][2]) and 0 < out[0][2].sum() < out[0][2].size


def test_row_predictor_is_the_bilinear_field():
    """The per-row predictor equals bilinear interpolation of the lattice at every pixel,
    including the extrapolated cells past the edge nodes."""
    from piv.pair.predictor import _bilinear_grid, _lattice_weights, _row_half_predictor

    rng = np.random.default_rng(4)
    pu, pv = rng.normal(0, 3, (5, 7)), rng.normal(0, 3, (5, 7))
    r0, c0, s = 9.5, 4.5, 12.0
    nc = 110
    ix, fx = _lattice_weights(-3.0, nc, c0, s, 7)
    hr, hc = np.empty(nc), np.empty(nc)
    for qr in (-5.0, 0.0, 30.0, 61.0):
        iy, fy = _lattice_weights(qr, 1, r0, s, 5)
        _row_half_predictor(pu, pv, iy[0], min(iy[0] + 1, 4), fy[0], ix, fx, hr, hc)
        for j in range(nc):
            gr, gc = (qr - r0) / s, (-3.0 + j - c0) / s
            assert hr[j] == pytest.approx(0.5 * _bilinear_grid(pv, gc, gr), abs=1e-12)
            assert hc[j] == pytest.approx(0.5 * _bilinear_grid(pu, gc, gr), abs=1e-12)


@pytest.mark.parametrize("shape", [(37, 53), (40, 16), (5, 300)])
def test_row_prefilter_is_the_column_prefilter_transposed(shape):
    """Blocked row filtering gives the column filter of the transpose bit for bit, and the
    spline through the coefficients interpolates the pixels."""
    from piv.pair.interpolation import (
        _GAIN,
        _POLES,
        _prefilter_cols,
        _prefilter_rows,
        _spline5_clamped,
        _spline_coefficients,
    )

    x = np.random.default_rng(8).random(shape).astype(np.float32)
    for order in (3, 5):
        poles = np.array(_POLES[order])
        rows = np.empty(shape)
        _prefilter_rows(x, rows, poles, _GAIN[order])
        cols = np.ascontiguousarray(x.T, dtype=np.float64)
        _prefilter_cols(cols, poles, _GAIN[order])
        assert np.array_equal(rows, cols.T)
    c = _spline_coefficients(x, 5)
    vals = [_spline5_clamped(c, float(i), float(j)) for i in range(4, shape[0] - 4) for j in range(4, shape[1] - 4)]
    assert np.allclose(vals, x[4:-4, 4:-4].ravel(), atol=1e-4)


def test_window_extraction_and_energy_match_numpy():
    """_extract_windows: all-good windows copied as they are (the correlation zeroes their mean),
    windows with bad samples mean-subtracted over the good ones and zeroed elsewhere. The
    correlation's energies (Parseval on the half spectra) = sqrt(Ea Eb) about the good samples'
    mean, and its planes the circular correlation of the mean-free windows. Against numpy."""
    from piv.pair.fft import _bad_columns, _extract_windows, correlate_windows

    rng = np.random.default_rng(11)
    h, wd = 70, 90
    for w in (16, 15):                                           # even and odd half spectra
        da = rng.random((h, wd), dtype=np.float32) * 100
        db = rng.random((h, wd), dtype=np.float32) * 100
        good = np.ones((h, wd), np.float32)
        good[20:35, 40:52] = 0.0                                 # a masked patch
        good[rng.random((h, wd)) < 0.01] = 0.0                   # and scattered bad samples
        r_start = rng.integers(0, h - w, 40)
        c_start = rng.integers(0, wd - w, 40)
        wa = np.empty((40, w, w), np.float32)
        wb = np.empty_like(wa)
        _extract_windows(da, db, good, _bad_columns(good), r_start, c_start, w, wa, wb)
        energy = np.empty(40)
        planes = correlate_windows(wa, wb, energy=energy)
        n_masked = 0
        for k in range(40):
            sl = np.s_[r_start[k]:r_start[k] + w, c_start[k]:c_start[k] + w]
            g = good[sl] > 0
            xa, xb = da[sl].astype(float), db[sl].astype(float)
            za, zb = np.where(g, xa - xa[g].mean(), 0.0), np.where(g, xb - xb[g].mean(), 0.0)
            assert energy[k] == pytest.approx(np.sqrt(np.sum(za ** 2) * np.sum(zb ** 2)), rel=1e-4)
            ref = np.real(np.fft.ifft2(np.conj(np.fft.fft2(za)) * np.fft.fft2(zb)))
            np.testing.assert_allclose(planes[k], ref, atol=2e-4 * np.abs(ref).max())
            if g.all():
                assert np.array_equal(wa[k], da[sl]) and np.array_equal(wb[k], db[sl])
            else:
                n_masked += 1
                np.testing.assert_allclose(wa[k], za, atol=2e-3)
                np.testing.assert_allclose(wb[k], zb, atol=2e-3)
        assert 5 < n_masked < 40                                # both paths were exercised


def test_correlation_reads_strided_window_views_in_place():
    """A strided view (rows, cols, w, w) of an image's windows gives the planes and energies of
    the same windows copied into a stack, on every backend."""
    from piv.pair import correlate_windows

    rng = np.random.default_rng(13)
    a = rng.random((80, 96), dtype=np.float32)
    b = np.roll(a, (1, 2), axis=(0, 1))
    va = np.lib.stride_tricks.sliding_window_view(a, (16, 16))[8:57:8, 4:77:8]
    vb = np.lib.stride_tricks.sliding_window_view(b, (16, 16))[8:57:8, 4:77:8]
    sa, sb = va.reshape(-1, 16, 16).copy(), vb.reshape(-1, 16, 16).copy()
    e_ref = np.empty(len(sa))
    p_ref = correlate_windows(sa, sb, energy=e_ref)
    assert np.unravel_index(np.argmax(p_ref[0]), (16, 16)) == (1, 2)
    for fft in ("scipy", "numpy", "cv2"):
        e = np.empty(len(sa))
        np.testing.assert_allclose(correlate_windows(va, vb, fft=fft, energy=e), p_ref, rtol=1e-4, atol=1e-4)
        np.testing.assert_allclose(e, e_ref, rtol=1e-5)


def test_batches_cover_every_window_once_and_view_only_clean_runs():
    from piv.pair.lattice import _batches

    ny, nx = 9, 7
    skip = np.zeros((ny, nx), bool)
    skip[3, 2:5] = True                                          # a masked patch in row 3
    active = np.flatnonzero(~skip.ravel())
    r, c = active // nx, active % nx
    clean = (c > 0) & (c < nx - 1)                               # edge windows sample off the image
    clean[r == 6] &= c[r == 6] != 3                              # row 6: a bad sample mid-row
    for chunk in (1, 5, 14, 100):
        seen = np.zeros(active.size, int)
        for idx, view in _batches(active, nx, clean, chunk):
            seen[idx] += 1
            assert idx.size <= max(chunk, nx)
            if view is not None:
                nrows, ncols = view
                r0, c0 = r[idx[0]], c[idx[0]]
                assert idx.size == nrows * ncols and clean[idx].all()
                np.testing.assert_array_equal(r[idx], np.repeat(np.arange(r0, r0 + nrows), ncols))
                np.testing.assert_array_equal(c[idx], np.tile(np.arange(c0, c0 + ncols), nrows))
                assert 3 not in r[idx] and 6 not in r[idx]
        assert np.all(seen == 1)


def test_texture_tables_give_each_windows_std():
    """Block summed-area tables on the gcd of the box edges (8 x 8 here) give every window's std
    of either frame as numpy does, windows cut by the image edge included; a lattice off the
    8 px blocks falls back to blocks of 1 px with the same answer."""
    from piv.pair.lattice import _Lattice
    from piv.pair.screening import _block_moments, _texture_tables, _window_std

    rng = np.random.default_rng(12)
    a = rng.random((64, 80), dtype=np.float32) * 100
    b = rng.random((64, 80), dtype=np.float32) * 100
    sat = _block_moments(a, b, 1, 1)
    for q, x in enumerate((a, a.astype(float) ** 2, b, b.astype(float) ** 2)):
        ref = np.zeros((65, 81))
        ref[1:, 1:] = np.cumsum(np.cumsum(np.asarray(x, float), axis=0), axis=1)
        np.testing.assert_allclose(sat[q], ref, rtol=1e-12, atol=1e-9)
    for r0, expect in ((7.5, 8), (6.5, 1)):                      # on and off the 8 px blocks
        lats = [_Lattice(r0, r0 + 8.0, 8.0, 8.0, 8, 9), _Lattice(15.5, 15.5, 16.0, 16.0, 4, 5)]
        sat, gr, gc = _texture_tables(a, b, lats, (16, 32))
        assert (gr, gc) == (expect, expect)
        for lt, w in zip(lats, (16, 32)):
            rr, cc = lt.centres()
            sd = np.empty(rr.size)
            _window_std(sat, gr, gc, np.ascontiguousarray(rr.ravel()), np.ascontiguousarray(cc.ravel()), w, sd)
            for k, (r, c) in enumerate(zip(rr.ravel(), cc.ravel())):
                i0, j0 = int(np.floor(r - (w - 1) / 2 + 0.5)), int(np.floor(c - (w - 1) / 2 + 0.5))
                box = np.s_[max(i0, 0):i0 + w, max(j0, 0):j0 + w]
                assert sd[k] == pytest.approx(min(a[box].std(), b[box].std()), rel=1e-6)


def test_predictor_filter_keeps_linear_fields_and_damps_grid_noise():
    from piv.pair.predictor import _box_filter_complete

    r, c = np.indices((20, 24)).astype(float)
    u, v = 0.3 * c - 0.2 * r + 1.0, 0.1 * c
    good = np.ones(u.shape, bool)
    good[8, 10] = False                                          # a rejected vector
    fu, fv = _box_filter_complete(u, v, good)
    np.testing.assert_allclose(fu, u, atol=1e-12)               # a linear field passes unchanged
    np.testing.assert_allclose(fv, v, atol=1e-12)
    rng = np.random.default_rng(5)
    nu = rng.standard_normal(u.shape)
    fu, _ = _box_filter_complete(u + nu, v, good)
    near = np.zeros(u.shape, bool)
    near[7:10, 9:12] = True                                      # the rejected node and its neighbours
    near[0, :] = near[-1, :] = near[:, 0] = near[:, -1] = True  # and the edges
    assert np.array_equal(fu[near], (u + nu)[near])             # one-sided neighbourhoods left alone
    assert np.var((fu - u)[~near]) < 0.2 * np.var(nu[~near])    # 3x3 mean: noise variance / 9


def test_correlation_averaging_cuts_the_random_error_of_noisy_integer_frames():
    """On noisy 8-bit frames the final vectors' error is random; summing each window's correlation
    plane with its 3 x 3 neighbours' for the sub-pixel peak cuts it (by about a third), without a
    bias, on a uniform shift and in a simple shear (the residuals after deformation are averaged,
    so a linear gradient costs nothing)."""
    cols, rows = _nodes()
    for flow in (Uniform(dcol=2.37, drow=-1.62), SimpleShear(rate=0.02, center_row=127.5)):
        a, b = particle_image_pair(flow, (N, N), seed=11, noise=0.012, bit_depth=8)
        rms, bias = {}, {}
        for avg in ("none", "binomial"):
            res = correlate_pair(a, b, cols=cols, rows=rows, settings=PIVSettings(correlation_average=avg))
            ec, er = _errors(res, flow, cols, rows)
            rms[avg] = np.sqrt(np.nanmean(ec ** 2 + er ** 2))
            bias[avg] = np.hypot(np.nanmean(ec), np.nanmean(er))
        assert rms["binomial"] < 0.8 * rms["none"], rms
        assert bias["binomial"] < 0.3 * rms["binomial"], (bias, rms)


def test_texture_is_judged_against_the_bed_not_its_dark_surroundings():
    """A textured bed inside dark, flat surroundings (a pack seen through a polariscope, no mask): the
    reference texture is the bed's std, not the whole frame's, which the surroundings' darker mean
    inflates; faint windows of the bed then stay above 0.1 of it."""
    from piv.pair.screening import _image_std

    rng = np.random.default_rng(4)
    frame = 2.0 + rng.normal(0, 0.5, (256, 256))
    bed = 60.0 + 18.0 * rng.standard_normal((160, 160))
    frame[48:208, 48:208] = bed
    ref = _image_std(frame, frame, None)
    assert abs(ref - bed.std()) < 0.1 * bed.std() < frame.std() - bed.std()


def test_vectors_up_to_the_intruders_edge():
    """Particles round a cylinder moving 2 px a frame (noisy 8-bit frames): the final windows that
    the cylinder's mask covers by 5-25 % are correlated (mask_fraction 0.25; before, 0.05 left them
    MASKED) and most are valid; with their own correlation planes and the mirrored mask they stay
    within 0.2 px RMS of the flow at their nodes."""
    from piv.pair.screening import _mask_counts, _masked_fraction
    from synthetic_data.flows import CylinderFlow

    n = 256
    flow = CylinderFlow(radius=30.0, speed=2.0, center=(127.5, 127.5))
    a, b = particle_image_pair(flow, (n, n), seed=11, noise=0.01, bit_depth=8)
    yy, xx = np.indices((n, n))
    mask = np.zeros((n, n), dtype=bool)
    for cc, rc in flow.cylinder_positions():
        mask |= np.hypot(xx - cc, yy - rc) < flow.radius + 1
    cols, rows = _nodes()
    res = correlate_pair(a, b, cols=cols, rows=rows, settings=PIVSettings(), mask=mask)
    old = correlate_pair(a, b, cols=cols, rows=rows, settings=PIVSettings(mask_fraction=0.05), mask=mask)
    frac = np.empty(cols.size)
    _masked_fraction(_mask_counts(mask), rows.ravel().copy(), cols.ravel().copy(), 16, frac)
    ring = ((frac > 0.05) & (frac <= 0.25)).reshape(cols.shape)
    assert ring.sum() >= 8 and np.all(old.flag[ring] == Flag.MASKED)
    ok = ring & (res.flag == Flag.OK)
    assert ok.sum() > 0.6 * ring.sum()
    ec, er = _errors(res, flow, cols, rows)
    assert np.sqrt(np.mean(ec[ok] ** 2 + er[ok] ** 2)) < 0.2, (ok.sum(), ring.sum(), np.hypot(ec, er)[ok])
    bulk = frac.reshape(cols.shape) <= 0.05
    eo, ro = _errors(old, flow, cols, rows)
    both = bulk & (res.flag == Flag.OK) & (old.flag == Flag.OK)
    assert np.sqrt(np.mean(ec[both] ** 2 + er[both] ** 2)) < 1.05 * np.sqrt(np.mean(eo[both] ** 2 + ro[both] ** 2))
