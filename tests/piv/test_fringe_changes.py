"""Robust correlation of photoelastic pairs whose fringes change (PIVSettings.fringe_threshold, piv.pair.changes)."""

import warnings

import numpy as np
import pytest

from compare.field import Flag
from piv.pair import correlate_pair
from piv.pair.changes import changed_pixels
from piv.settings import PIVSettings
from synthetic_data.flows import Uniform
from synthetic_data.pairs import photoelastic_pair

N = 256
FLOW = Uniform(dcol=2.37, drow=-1.62)


def _nodes():
    r = 7.5 + 8.0 * np.arange((N - 16) // 8 + 1)
    rows, cols = np.meshgrid(r, r, indexing="ij")
    return cols, rows


def _rms(res, cols, rows):
    tc, tr = np.broadcast_arrays(*FLOW.displacement(cols, rows))
    use = (res.flag == Flag.OK) | (res.flag == Flag.REPLACED)
    return float(np.sqrt(np.mean((res.dcol[use] - tc[use]) ** 2 + (res.drow[use] - tr[use]) ** 2)))


def test_changed_pixels_marks_a_changed_patch_not_the_moving_texture():
    rng = np.random.default_rng(5)
    a = rng.random((128, 128)).astype(np.float32)
    b = np.roll(a, (2, 3), axis=(0, 1)).copy()  # exact whole-pixel motion (drow 2, dcol 3)
    b[60:70, 60:70] += 0.8  # the texture changes here, in frame b's coordinates
    r = 7.5 + 8.0 * np.arange(15)
    rows, cols = np.meshgrid(r, r, indexing="ij")
    marked = changed_pixels(a, b, np.full(cols.shape, 3.0), np.full(cols.shape, 2.0), cols, rows, threshold=2.0)
    # frame a's pixel x shows the point frame b shows at x + (2, 3)
    assert marked[59:66, 58:66].mean() > 0.9
    assert marked[10:50, 10:50].mean() < 0.05


def test_bad_fringe_threshold():
    with pytest.raises(ValueError, match="fringe_threshold"):
        PIVSettings(fringe_threshold=-1.0)
    with pytest.raises(ValueError, match="fringe_detect"):
        PIVSettings(fringe_detect=-0.1)
    assert PIVSettings.photoelastic().fringe_threshold == 2.0
    assert PIVSettings.photoelastic(windows=(32, 16)).windows == (32, 16)
    with pytest.raises(ValueError, match="fringe_gain"):
        PIVSettings(fringe_gain=1.5)
    with pytest.raises(ValueError, match="cap_sd"):
        PIVSettings(cap_sd=-1.0)
    with pytest.raises(ValueError, match="disk_px"):
        PIVSettings.for_photoelastic(0.0)
    assert PIVSettings.for_photoelastic(8.0).fringe_gain == 1.0  # small disks: for_disks alone
    big = PIVSettings.for_photoelastic(30.0)
    assert big.windows == (128, 64) and big.fringe_gain < 1 and big.fringe_detect == 0.0


@pytest.mark.parametrize("force_change, bound", [(0.3, 0.75), (0.0, 1.0)])
def test_changing_fringes_are_detected_and_left_out(force_change, bound):
    """16 px disks, 2 % noise, 8 bit: with the contact forces changed by 30 % between the frames the
    default settings see the changed texture (changed_share above fringe_detect) and correlate again
    without it, which cuts the error (0.17 -> 0.11 px at 512^2, benchmarks/piv_photoelastic.py); with
    unchanged forces they keep the plain correlation, vector for vector."""
    a, b, _ = photoelastic_pair(FLOW, (N, N), seed=41, disk_diameter_px=16.0, force_change=force_change,
                                noise=0.02, bit_depth=8)
    cols, rows = _nodes()
    plain = correlate_pair(a, b, cols=cols, rows=rows, settings=PIVSettings(fringe_threshold=0.0, max_incoherence=0.0))
    auto = correlate_pair(a, b, cols=cols, rows=rows, settings=PIVSettings(max_incoherence=0.0))
    assert auto.robust == (force_change > 0)
    assert (auto.changed_share > 0.06) == (force_change > 0), auto.changed_share
    assert _rms(auto, cols, rows) <= bound * _rms(plain, cols, rows), (_rms(auto, cols, rows), _rms(plain, cols, rows))
    assert np.mean(auto.flag == Flag.OK) > 0.9
    forced = correlate_pair(a, b, cols=cols, rows=rows, settings=PIVSettings.photoelastic(max_incoherence=0.0))
    assert forced.robust


def test_changed_share_of_noise_alone_is_below_the_gaussian_tail():
    """Two registered frames that differ by sensor noise only: the share marked is below the 4.6 %
    that a Gaussian leaves beyond 2 sd (the fringe_detect bar, 6 %, sits above it); a changed patch
    over 20 % of the frame raises it above the bar."""
    from piv.pair.changes import changed_share

    rng = np.random.default_rng(3)
    a = (100 * rng.random((256, 256))).astype(np.float32)
    import cv2

    a = cv2.GaussianBlur(a, (0, 0), 1.5)
    b = a + rng.normal(0, 1.0, a.shape).astype(np.float32)
    assert changed_share(a, b) < 0.046
    c = b.copy()
    c[:, :60] += 3 * np.sin(np.arange(60) / 3.0)[None, :].astype(np.float32) * 4
    assert changed_share(a, c) > 0.06


def _window_truth(truth, cols, rows, window):
    """The disks' motion averaged over the disk pixels of each window (px; NaN over gaps only)."""
    k = np.arange(window) - (window - 1) / 2.0
    C = cols[..., None, None] + k[None, None, None, :] + 0 * k[None, None, :, None]
    R = rows[..., None, None] + k[None, None, :, None] + 0 * k[None, None, None, :]
    dc, dr = truth.displacement(C, R)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # windows over gaps only: NaN
        return np.nanmean(dc.reshape(*cols.shape, -1), -1), np.nanmean(dr.reshape(*cols.shape, -1), -1)


def test_photoelastic_preset_error_hardly_grows_when_the_forces_change():
    """PIVSettings.for_photoelastic on 20 px disks (2 % noise, 8 bit, 256^2, one seed): with the contact
    forces changed by 30 % between the frames the RMS error against each window's disk motion stays within
    1.5 x its error at unchanged forces (the issue's bar; benchmarks/piv_photoelastic.py --acceptance), and
    at 30 % it is below the default's; >= 90 % of the vectors valid."""
    from piv.disk_scale import disk_diameter

    cols, rows = _nodes()
    out = {}
    for f in (0.0, 0.3):
        a, b, truth = photoelastic_pair(FLOW, (N, N), seed=43, disk_diameter_px=20.0, force_change=f, noise=0.02,
                                        bit_depth=8)
        st = PIVSettings.for_photoelastic(disk_diameter(a))
        res = correlate_pair(a, b, cols=cols, rows=rows, settings=st)
        tc, tr = _window_truth(truth, cols, rows, st.windows[-1])
        use = ((res.flag == Flag.OK) | (res.flag == Flag.REPLACED)) & np.isfinite(tc)
        out[f] = (float(np.sqrt(np.mean((res.dcol[use] - tc[use]) ** 2 + (res.drow[use] - tr[use]) ** 2))),
                  float(np.mean(res.flag == Flag.OK)))
        if f:
            dflt = correlate_pair(a, b, cols=cols, rows=rows, settings=PIVSettings())
            dc, dr = _window_truth(truth, cols, rows, 16)
            ok = ((dflt.flag == Flag.OK) | (dflt.flag == Flag.REPLACED)) & np.isfinite(dc)
            default30 = float(np.sqrt(np.mean((dflt.dcol[ok] - dc[ok]) ** 2 + (dflt.drow[ok] - dr[ok]) ** 2)))
    assert out[0.3][0] <= 1.5 * out[0.0][0], out
    assert out[0.3][0] < default30, (out, default30)
    assert out[0.3][1] >= 0.9 and out[0.0][1] >= 0.9, out
