"""Pre-processing steps: each removes what it claims, and helps the correlation where it should."""

import numpy as np
import pytest

from piv.pair import correlate_pair
from piv.preprocess import background, clahe, highpass, normalize_intensity, subtract_background
from piv.settings import PIVSettings
from synthetic_data.flows import Uniform
from synthetic_data.pairs import particle_image_pair


def _static_pattern(shape, seed=0):
    rng = np.random.default_rng(seed)
    r, c = np.indices(shape)
    return (0.3 + 0.2 * np.sin(c / 9.0) * np.cos(r / 13.0) + 0.05 * rng.random(shape)).astype(np.float32)


def test_background_min_and_median_recover_static_pattern():
    shape = (64, 64)
    bg = _static_pattern(shape)
    frames = [bg + particle_image_pair(Uniform(dcol=3.0 * k, drow=0.0), shape, seed=k, density=0.02)[0]
              for k in range(9)]
    assert np.abs(background(frames, method="min") - bg).max() < 0.05
    med = background(np.stack(frames), method="median")
    assert np.median(np.abs(med - bg)) < 0.02


def test_background_removal_unlocks_the_correlation():
    """A strong static background pulls the displacement to zero; removing it restores the shift."""
    shape = (128, 128)
    rng = np.random.default_rng(7)
    bg = _static_pattern(shape) + rng.random(shape).astype(np.float32)   # fine static texture (dust, scratches)
    flow = Uniform(dcol=2.3, drow=-1.4)
    seq = [particle_image_pair(flow, shape, seed=s) for s in range(6)]
    frames = [bg + a for a, _ in seq] + [bg + b for _, b in seq]
    a, b = frames[0], frames[6]
    rows, cols = np.meshgrid(np.arange(24, 105, 8.0), np.arange(24, 105, 8.0), indexing="ij")
    s = PIVSettings(windows=(32, 16), iterations=(1, 2), fringe_threshold=0.0)  # the plain correlation
    # raw vectors kept (max_incoherence=0), to see the pull; by default the pair is dropped whole
    raw = correlate_pair(a, b, cols=cols, rows=rows, settings=PIVSettings(windows=(32, 16), iterations=(1, 2),
                                                                          max_incoherence=0.0))
    assert correlate_pair(a, b, cols=cols, rows=rows, settings=s).incoherence > s.max_incoherence
    bgest = background(frames, method="min")
    clean = correlate_pair(subtract_background(a, bgest), subtract_background(b, bgest), cols=cols, rows=rows,
                           settings=s)
    err_raw = np.nanmean(np.hypot(raw.dcol - 2.3, raw.drow + 1.4))
    err_clean = np.nanmean(np.hypot(clean.dcol - 2.3, clean.drow + 1.4))
    assert err_clean < 0.1 < err_raw


def test_highpass_removes_illumination_gradient():
    r, c = np.indices((96, 96))
    ramp = (0.01 * c + 0.005 * r).astype(np.float32)
    out = highpass(ramp, sigma=4.0)
    assert np.abs(out[20:-20, 20:-20]).max() < 1e-4
    a, _ = particle_image_pair(Uniform(), (96, 96), seed=3)
    hp = highpass(a + ramp, sigma=4.0)
    assert np.corrcoef(hp[20:-20, 20:-20].ravel(), highpass(a, sigma=4.0)[20:-20, 20:-20].ravel())[0, 1] > 0.999


def test_clahe_raises_local_contrast_of_a_dim_half():
    a, _ = particle_image_pair(Uniform(), (128, 128), seed=4)
    dim = a.copy()
    dim[:, :64] *= 0.05                               # one half badly lit
    out = clahe(dim, clip_limit=2.0, tile_px=32)
    assert out.dtype == np.float32 and 0.0 <= out.min() and out.max() <= 1.0
    ratio_in = dim[:, :64].std() / dim[:, 64:].std()
    ratio_out = out[:, :64].std() / out[:, 64:].std()
    assert ratio_out > 5 * ratio_in


def test_normalize_intensity_local_statistics():
    a, _ = particle_image_pair(Uniform(), (128, 128), seed=5)
    r, c = np.indices(a.shape)
    lit = a * (0.2 + 0.8 * c / 127.0).astype(np.float32) + 0.1
    z = normalize_intensity(lit, method="meanstd", size_px=31)
    left, right = z[20:-20, 16:48], z[20:-20, 80:112]
    assert abs(left.mean()) < 0.2 and abs(right.mean()) < 0.2
    assert left.std() == pytest.approx(right.std(), rel=0.25)
    mm = normalize_intensity(lit, method="minmax", size_px=31)
    assert mm.min() >= 0.0 and mm.max() <= 1.0
    assert mm[:, :40].max() > 0.8 and mm[:, -40:].max() > 0.8  # both halves span the range


def test_inputs_are_not_modified():
    a, _ = particle_image_pair(Uniform(), (64, 64), seed=6)
    a0 = a.copy()
    for f in (lambda x: highpass(x), lambda x: clahe(x), lambda x: normalize_intensity(x),
              lambda x: subtract_background(x, np.zeros_like(x))):
        f(a)
    assert np.array_equal(a, a0)


@pytest.mark.parametrize("call, words", [
    (lambda: background([]), "empty"),
    (lambda: background([np.zeros((4, 4)), np.zeros((5, 4))]), "different shapes"),
    (lambda: background(np.zeros((3, 4, 4)), method="mean"), "'min' or 'median'"),
    (lambda: subtract_background(np.zeros((4, 4)), np.zeros((4, 5))), "same video"),
    (lambda: highpass(np.zeros((4, 4, 3))), "2D grey"),
    (lambda: highpass(np.zeros((8, 8)), sigma=0), "positive"),
    (lambda: clahe(np.zeros((8, 8)), tile_px=2), ">= 8"),
    (lambda: normalize_intensity(np.zeros((8, 8)), method="zscore"), "'minmax' or 'meanstd'"),
    (lambda: highpass(np.full((8, 8), np.nan)), "NaN"),
])
def test_bad_inputs(call, words):
    with pytest.raises(ValueError) as err:
        call()
    assert words in str(err.value)


def test_compress_fringes_keeps_the_silhouettes_and_scales_the_fringes():
    """Gaps at 30 counts (noise 2), disk bodies at 40, a bright fringe at 150: the gaps' level and noise
    are found, the cap sits 1.5 sd above the gaps, the light above it is scaled by the gain and a
    gain of 1 returns the 3 x 3 median frame."""
    from piv.preprocess import compress_fringes, gap_level

    rng = np.random.default_rng(2)
    img = np.full((128, 128), 40.0)
    img[:, :26] = 30.0  # the gaps: a fifth of the frame
    img[40:60, 60:100] = 150.0  # a fringe
    img = img + rng.normal(0.0, 2.0, img.shape)
    level, noise = gap_level(img)
    assert level == pytest.approx(30.0, abs=2.0) and noise == pytest.approx(2.0, rel=0.35)
    out, = compress_fringes([img], gain=0.1)
    cap = level + 1.5 * noise
    assert np.median(out[50, 70:90]) == pytest.approx(cap + 0.1 * (150.0 - cap), abs=1.0)
    assert np.median(out[:, 5:20]) == pytest.approx(30.0, abs=1.0)  # the gaps as they were
    same, = compress_fringes([img], gain=1.0)
    import cv2

    assert np.allclose(same, cv2.medianBlur(img.astype(np.float32), 3))


@pytest.mark.parametrize("kw, words", [({"gain": 1.5}, "gain"), ({"gain": 0.1, "cap_sd": -1.0}, "cap_sd")])
def test_compress_fringes_bad_arguments(kw, words):
    from piv.preprocess import compress_fringes

    with pytest.raises(ValueError, match=words):
        compress_fringes([np.zeros((32, 32))], **kw)
