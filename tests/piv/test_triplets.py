"""The triplet residual: a truth-free accuracy figure written by every PIV run (piv.consistency)."""

import json

import cv2
import numpy as np
import pytest

from compare.field import Flag
from compare.netcdf import open_flowfield
from piv.consistency import pick_triplets, residual_field
from piv.run import run_piv
from piv.settings import PIVSettings
from synthetic_data.flows import Uniform
from synthetic_data.pairs import sequence

FPS, MPP, SHIFT = 1000.0, 1e-4, (1.25, -0.5)  # Hz, m/px, px/frame


@pytest.fixture(scope="module")
def noisy(tmp_path_factory):
    folder = tmp_path_factory.mktemp("noisy")
    frames, _ = sequence(Uniform(*SHIFT), 10, (160, 160), seed=11, kind="particles", bit_depth=8)
    for k, f in enumerate(frames):
        cv2.imwrite(str(folder / f"frame_{k:05d}.png"), f)
    (folder / "granflow.json").write_text(json.dumps({"fps": FPS, "m_per_px": MPP, "origin_px": [0.0, 0.0]}))
    return folder


def test_pick_triplets_needs_both_pairs_and_spreads_over_the_run():
    assert pick_triplets([0, 1, 2, 5, 6], 10) == [0, 1, 5]
    assert pick_triplets(range(100), 3) == [0, 49, 98]
    assert pick_triplets([0, 2, 4], 5) == [] and pick_triplets(range(5), 0) == []


def test_residual_is_zero_for_consistent_fields_and_skips_unmeasured_nodes():
    d = np.full((2, 3), 1.5)
    ok, bad = np.zeros((2, 3), np.int8), np.zeros((2, 3), np.int8)
    bad[0, 0] = Flag.REPLACED
    rms, n = residual_field([((d, -d, ok), (d, -d, ok), (2 * d + 0.3, -2 * d - 0.4, bad))])
    assert n == 5 and np.isnan(rms[0, 0])
    np.testing.assert_allclose(rms[~np.isnan(rms)], 0.5)  # |(-0.3, 0.4)|


def test_run_writes_a_residual_that_tracks_the_true_error(noisy, tmp_path):
    ds = open_flowfield(run_piv(noisy, tmp_path / "o.nc", settings=PIVSettings(windows=(32, 16)), triplets=4))
    res = ds["triplet_residual"]
    assert res.attrs["units"] == "m s-1" and res.dims == ("z", "x")
    assert list(ds.attrs["triplet_first_frames"]) == [0, 2, 5, 7]
    ok = ds["flag"].values == Flag.OK
    err = np.hypot(ds["u_x"].values[ok] / (MPP * FPS) - SHIFT[0], ds["u_z"].values[ok] / (MPP * FPS) - SHIFT[1])
    true_rms = np.sqrt(np.mean(err ** 2))
    ratio = ds.attrs["triplet_residual_rms"] / (MPP * FPS) / true_rms
    # r = e12 + e23 - e13: sqrt(3) for independent errors of one size; measured 1.6 here
    assert 1.0 < ratio < 2.5, ratio
    assert json.loads(ds.attrs["attribute_units"])["triplet_residual_rms"] == "m s-1"


def test_no_triplets_when_asked_and_a_resumed_finished_run_still_gets_them(noisy, tmp_path):
    plain = open_flowfield(run_piv(noisy, tmp_path / "plain.nc", settings=PIVSettings(windows=(32,)), triplets=0))
    assert "triplet_residual" not in plain and "triplet_residual_rms" not in plain.attrs
    # a run that died after its last pair, before the residual: --resume adds it and finishes
    out = tmp_path / "died.nc"
    parts = out.with_name(out.name + ".parts")
    import piv.run as run

    real = run._add_triplet_residual
    run._add_triplet_residual = lambda *a, **k: (_ for _ in ()).throw(KeyboardInterrupt())
    try:
        with pytest.raises(KeyboardInterrupt):
            run_piv(noisy, out, settings=PIVSettings(windows=(32,)), triplets=2)
    finally:
        run._add_triplet_residual = real
    assert (parts / "pairs.nc").exists() and not out.exists()
    ds = open_flowfield(run_piv(noisy, out, settings=PIVSettings(windows=(32,)), triplets=2, resume=True))
    assert "triplet_residual" in ds and ds.sizes["time"] == 9 and not parts.exists()
