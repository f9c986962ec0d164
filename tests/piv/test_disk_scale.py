"""The disks' size measured on a frame (piv.disk_scale) and the settings sized on it (PIVSettings.for_disks)."""

import numpy as np
import pytest

from compare.field import Flag
from piv.disk_scale import disk_diameter
from piv.pair import correlate_pair
from piv.settings import PIVSettings
from synthetic_data.flows import Uniform
from synthetic_data.pairs import photoelastic_pair

N = 256
FLOW = Uniform(dcol=2.37, drow=-1.62)


@pytest.mark.parametrize("disk, seed, rel", [(12.0, 3, 0.35), (12.0, 7, 0.2), (24.0, 3, 0.2), (24.0, 7, 0.2)])
def test_disk_diameter_of_a_photoelastic_frame(disk, seed, rel):
    """Bidisperse dense pack, dark field, 2 % noise, 8 bit, forces changed by 30 %, 384^2: 24 px disks within
    20 % (both frames read 20-21 px), 12 px disks 8-10 px (the shallow first minimum of small disks)."""
    a, b, _ = photoelastic_pair(FLOW, (384, 384), seed=seed, disk_diameter_px=disk, force_change=0.3, noise=0.02,
                                bit_depth=8)
    for f in (a, b):
        assert disk_diameter(f) == pytest.approx(disk, rel=rel)


def test_disk_diameter_bad_input():
    with pytest.raises(ValueError, match="2D grey"):
        disk_diameter(np.zeros((8, 8)))
    with pytest.raises(ValueError, match="no texture"):
        disk_diameter(np.zeros((64, 64)))


def test_for_disks_windows():
    assert PIVSettings.for_disks(8.0) == PIVSettings()
    for d, final in ((16.0, 32), (20.0, 48), (28.0, 64), (200.0, 64)):
        s = PIVSettings.for_disks(d)
        assert s.windows == (2 * final, final) and s.overlap_normalise and s.mask_fraction == 0.5
    assert PIVSettings.for_disks(16.0, windows=(32, 16)).windows == (32, 16)
    with pytest.raises(ValueError, match="disk_px"):
        PIVSettings.for_disks(0.0)


def test_for_disks_under_changing_forces():
    """24 px disks, forces changed by 30 %, 2 % noise, 8 bit: windows of two disks (64 px, against their
    own window's truth, which for a uniform flow is the flow) are at least a third more accurate than the
    default 16 px windows, and at least 95 % of the vectors are valid (the measured size sets 48-64 px
    windows)."""
    a, b, _ = photoelastic_pair(FLOW, (N, N), seed=3, disk_diameter_px=24.0, force_change=0.3, noise=0.02,
                                bit_depth=8)
    r = 7.5 + 8.0 * np.arange((N - 16) // 8 + 1)
    rows, cols = np.meshgrid(r, r, indexing="ij")
    err = {}
    for name, s in (("default", PIVSettings()), ("disks", PIVSettings.for_disks(disk_diameter(a)))):
        res = correlate_pair(a, b, cols=cols, rows=rows, settings=s)
        use = (res.flag == Flag.OK) | (res.flag == Flag.REPLACED)
        err[name] = float(np.sqrt(np.mean((res.dcol[use] - FLOW.dcol) ** 2 + (res.drow[use] - FLOW.drow) ** 2)))
        if name == "disks":
            assert s.windows[-1] >= 48
            assert np.mean(res.flag == Flag.OK) >= 0.95
    assert err["disks"] < 0.67 * err["default"], err
