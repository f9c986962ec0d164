"""Output files are written through a safe temporary: never through a planted link, with the umask's mode."""

import os
import tempfile

import numpy as np
import pytest

from compare import netcdf
from compare.netcdf import atomic_path, current_umask, file_mode


@pytest.fixture
def planted_names(monkeypatch):
    """mkstemp's first candidate name is "planted", then "fresh" (as if an attacker guessed the first)."""
    def names():
        yield from ("planted", "fresh", "third")

    monkeypatch.setattr(tempfile, "_get_candidate_names", names)


@pytest.fixture
def umask():
    old = os.umask(0o022)
    yield lambda m: os.umask(m)
    os.umask(old)


def test_a_link_planted_at_the_temporary_name_is_not_followed(tmp_path, planted_names):
    victim = tmp_path / "victim.txt"
    victim.write_text("precious")
    out = tmp_path / "out" / "result.json"
    out.parent.mkdir()
    link = out.parent / ".result.json.planted.tmp"
    link.symlink_to(victim)
    with atomic_path(out) as tmp:
        assert tmp.name == ".result.json.fresh.tmp"
        tmp.write_text("new")
    assert out.read_text() == "new"
    assert victim.read_text() == "precious" and link.is_symlink() and os.readlink(link) == str(victim)


def test_flowfield_and_frame_writers_skip_a_planted_link(tmp_path, planted_names):
    from compare.field import Grid, make_flowfield
    from synthetic_data.video import _write_frame

    victim = tmp_path / "victim.bin"
    victim.write_bytes(b"precious")
    (tmp_path / ".f.nc.planted.tmp").symlink_to(victim)
    ds = make_flowfield(Grid(0.0, 0.0, 1e-3, 3, 2), np.array([0.5]), np.zeros((1, 2, 3), np.float32),
                        np.zeros((1, 2, 3), np.float32), source="dem")
    netcdf.write_flowfield(ds, tmp_path / "f.nc")
    assert netcdf.open_flowfield(tmp_path / "f.nc").sizes["time"] == 1
    # the frame writer used a fixed name (.frame_00000.tmp.tif) before: now mkstemp's, extension kept
    (tmp_path / ".frame_00000.tmp.tif").symlink_to(victim)
    (tmp_path / ".frame_00000.tif.planted.tmp.tif").symlink_to(victim)
    _write_frame(tmp_path / "frame_00000.tif", np.full((4, 5), 7, np.uint16))
    assert victim.read_bytes() == b"precious"
    import cv2

    assert cv2.imread(str(tmp_path / "frame_00000.tif"), cv2.IMREAD_UNCHANGED).dtype == np.uint16


@pytest.mark.parametrize("mask, mode", [(0o022, 0o644), (0o002, 0o664), (0o077, 0o600)])
def test_output_mode_follows_the_umask(tmp_path, umask, mask, mode):
    umask(mask)
    assert current_umask() == mask and file_mode() == mode
    with atomic_path(tmp_path / "a.txt") as tmp:
        tmp.write_text("x")
    assert (tmp_path / "a.txt").stat().st_mode & 0o777 == mode
    with atomic_path(tmp_path / "a.txt", copy_existing=True) as tmp:  # appends too
        with open(tmp, "a") as fh:
            fh.write("y")
    assert (tmp_path / "a.txt").read_text() == "xy" and (tmp_path / "a.txt").stat().st_mode & 0o777 == mode


def test_a_failed_write_leaves_the_old_file_and_no_temporary(tmp_path):
    out = tmp_path / "a.txt"
    out.write_text("old")
    with pytest.raises(RuntimeError), atomic_path(out) as tmp:
        tmp.write_text("half")
        raise RuntimeError("disk on fire")
    assert out.read_text() == "old" and sorted(p.name for p in tmp_path.iterdir()) == ["a.txt"]
    with pytest.raises(IsADirectoryError, match="is a folder"), atomic_path(tmp_path) as tmp:
        pass


def test_a_temporary_swapped_for_a_link_is_not_installed(tmp_path):
    victim = tmp_path / "victim.txt"
    victim.write_text("precious")
    out = tmp_path / "a.txt"
    with pytest.raises(OSError, match="replaced by a link"), atomic_path(out) as tmp:
        tmp.write_text("x")
        tmp.unlink()
        tmp.symlink_to(victim)
    assert not out.exists() and victim.read_text() == "precious" and not list(tmp_path.glob(".a.txt*"))
