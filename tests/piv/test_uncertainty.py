"""Per-vector PIV uncertainty (piv/pair/uncertainty.py): the kernel against Monte Carlo, coverage of the
true error on a small realistic render, and the uncertainty of replaced vectors."""

import numpy as np
import pytest

from compare.field import Flag
from piv.pair import correlate_pair
from piv.pair.fft import correlate_windows
from piv.pair.peak import find_peaks
from piv.pair.uncertainty import error_correlation, scatter_uncertainty, window_uncertainty
from piv.settings import PIVSettings
from synthetic_data.flows import Uniform
from synthetic_data.pairs import particle_image_pair, photoelastic_pair


def _speckle(rng, n, w, shift):
    """n windows of a smooth random texture (5 px blobs) and the same texture moved by ``shift`` (px)."""
    from scipy import ndimage

    big = ndimage.gaussian_filter(rng.standard_normal((n, w + 16, w + 16)), (0, 1.2, 1.2))
    a = big[:, 8:8 + w, 8:8 + w]
    b = ndimage.shift(big, (0, shift[0], shift[1]), order=5, mode="wrap")[:, 8:8 + w, 8:8 + w]
    return a.astype(np.float32), b.astype(np.float32)


def test_window_uncertainty_matches_the_error_of_the_peak_under_white_noise():
    rng = np.random.default_rng(11)
    w, n = 16, 1000
    a, b = _speckle(rng, n, w, (0.0, 0.0))  # a new texture per window, as windows of one image
    for level in (0.05, 0.3):
        sd = a.std(axis=(1, 2), keepdims=True)
        na = a + level * sd * rng.standard_normal(a.shape).astype(np.float32)
        nb = b + level * sd * rng.standard_normal(b.shape).astype(np.float32)
        planes = correlate_windows(na, nb)
        dr, dc, _, _ = find_peaks(planes)
        sr, sc = window_uncertainty(na, nb, planes, sel=np.arange(n), nx=n, ny=1)
        # the predicted variance is the measured one, and 1 sigma covers 68 %
        assert np.sqrt(np.mean(sr ** 2)) == pytest.approx(np.sqrt(np.mean(dr ** 2)), rel=0.1)
        assert np.sqrt(np.mean(sc ** 2)) == pytest.approx(np.sqrt(np.mean(dc ** 2)), rel=0.1)
        assert 0.62 < np.mean(np.abs(dr) < sr) < 0.74
    # without noise the windows match exactly: no uncertainty
    planes = correlate_windows(a[:4], b[:4])
    assert np.all(window_uncertainty(a[:4], b[:4], planes, sel=np.arange(4), nx=4, ny=1)[0] < 1e-4)


def test_scatter_of_a_linear_field_is_zero_and_of_white_errors_their_size():
    ny, nx = 30, 30
    r, c = np.mgrid[0:ny, 0:nx].astype(float)
    good = np.ones((ny, nx), bool)
    lin = scatter_uncertainty(0.1 * r + 0.02 * c, -0.03 * c, good)
    assert np.nanmax(lin) < 1e-9
    rng = np.random.default_rng(2)
    s = scatter_uncertainty(0.05 * rng.standard_normal((ny, nx)), 0.05 * rng.standard_normal((ny, nx)), good)
    assert np.nanmedian(s) == pytest.approx(0.05, rel=0.2)


def _coverage(res, tc, tr, flag=Flag.OK):
    ok = res.flag == flag
    e = np.concatenate([(res.dcol - tc)[ok], (res.drow - tr)[ok]])
    s = np.concatenate([res.dcol_err[ok], res.drow_err[ok]])
    z = np.abs(e) / s
    return float(np.mean(z < 1.0)), float(np.mean(z < 1.96)), int(ok.sum())


@pytest.mark.parametrize("images", ["particles", "disks"])
def test_intervals_cover_the_true_error_on_noisy_8_bit_renders(images):
    shape = (192, 192)
    flow = Uniform(dcol=2.37, drow=-1.62)
    if images == "particles":
        a, b = particle_image_pair(flow, shape, seed=3, noise=0.02, bit_depth=8)
    else:
        a, b, _ = photoelastic_pair(flow, shape, seed=3, disk_diameter_px=12, noise=0.02, bit_depth=8)
    c = 7.5 + 8 * np.arange(22)
    cols, rows = np.meshgrid(c, c)
    res = correlate_pair(a, b, cols=cols, rows=rows, settings=PIVSettings())
    one, two, n = _coverage(res, 2.37, -1.62)
    assert n > 300
    assert 0.55 < one < 0.88 and 0.88 < two <= 1.0, (one, two)


def test_replaced_vectors_carry_their_neighbours_and_the_fills_error():
    shape = (192, 192)
    flow = Uniform(dcol=1.3, drow=0.7)
    a, b = particle_image_pair(flow, shape, seed=5, noise=0.02, bit_depth=8)
    rng = np.random.default_rng(1)
    b = b.copy()
    for r0, c0 in rng.integers(24, 160, (12, 2)):  # blank spots: their windows fail and are replaced
        b[r0:r0 + 6, c0:c0 + 6] = rng.integers(0, 255, (6, 6))
    c = 7.5 + 8 * np.arange(22)
    cols, rows = np.meshgrid(c, c)
    res = correlate_pair(a, b, cols=cols, rows=rows, settings=PIVSettings())
    rep = res.flag == Flag.REPLACED
    ok = res.flag == Flag.OK
    assert rep.sum() >= 3
    assert np.isfinite(res.dcol_err[rep]).all() and np.isfinite(res.drow_err[rep]).all()
    # a fill is no better than the measurements it comes from
    assert np.median(res.dcol_err[rep]) >= 0.9 * np.median(res.dcol_err[ok])
    e = np.hypot(res.dcol[rep] - 1.3, res.drow[rep] - 0.7)
    s = np.hypot(res.dcol_err[rep], res.drow_err[rep])
    assert np.mean(e < 2.45 * s) >= 0.8  # the 95 % circle of two components


def test_neighbouring_vectors_errors_correlate_as_their_shared_pixels():
    # 50 % overlap and 4 / 2 / 1 correlation averaging: the stated correlation of the errors at lags of
    # 1, 2, 3 nodes (0.75, 0.30, 0.05 per axis) is the measured one of real vectors on noisy 8-bit images
    rho = error_correlation(((4.0, 2.0), (2.0, 1.0)), window=16, steps=(8.0, 8.0), half=3)
    assert rho[3, 3] == 1.0 and rho[3, 4] == pytest.approx(0.75) and rho[3, 5] == pytest.approx(0.30)
    assert rho[4, 4] == pytest.approx(0.75 ** 2) and rho.sum() == pytest.approx(3.2 ** 2)
    c = 7.5 + 8 * np.arange(31)
    rows, cols = np.meshgrid(c, c, indexing="ij")
    errs = []
    for seed in (0,):
        a, b = particle_image_pair(Uniform(dcol=1.3, drow=-0.7), (256, 256), seed=seed, noise=0.05, bit_depth=8)
        res = correlate_pair(a, b, cols=cols, rows=rows, settings=PIVSettings())
        for e in (res.dcol - 1.3, res.drow + 0.7):
            e = np.where(res.flag == Flag.OK, e, np.nan)[2:-2, 2:-2]
            errs.append(e - np.nanmean(e))

    def corr(li, lj):
        num = den = 0.0
        for e in errs:
            x, y = e[: e.shape[0] - li, : e.shape[1] - lj], e[li:, lj:]
            ok = np.isfinite(x) & np.isfinite(y)
            num += np.sum(x[ok] * y[ok])
            den += np.sqrt(np.sum(x[ok] ** 2) * np.sum(y[ok] ** 2))
        return num / den

    for li, lj in ((0, 1), (1, 0), (1, 1), (0, 2), (2, 0), (0, 3)):
        assert corr(li, lj) == pytest.approx(rho[3 + li, 3 + lj], abs=0.08), (li, lj)
    # without averaging the vectors share only their windows' pixels: 0.5 at one node, none at two
    alone = error_correlation(None, window=16, steps=(8.0, 8.0), half=2)
    assert alone[2, 3] == pytest.approx(0.5) and alone[2, 4] == 0.0
