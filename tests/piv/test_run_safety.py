"""`piv` never destroys what it did not make, resumes only the run it was, and has one writer per output."""

import json
import os
import shutil

import cv2
import numpy as np
import pytest

from compare.netcdf import open_flowfield
from compare.outputs import LockedError, OutputError, ResumeError, output_lock
from piv.frames import FrameError
from piv.run import run_piv
from piv.settings import PIVSettings
from synthetic_data.flows import Uniform
from synthetic_data.pairs import sequence

SETTINGS = PIVSettings(windows=(32, 16), iterations=(1, 1))
CAL = {"fps": 1000.0, "m_per_px": 1e-4, "origin_px": [40.0, 8.0]}


def _frames(folder, *, seed=4, n=8, fmt="png"):
    frames, _ = sequence(Uniform(1.25, -0.5), n, (64, 80), seed=seed, kind="particles", bit_depth=16)
    folder.mkdir(parents=True, exist_ok=True)
    for k, f in enumerate(frames):
        cv2.imwrite(str(folder / f"frame_{k:05d}.{fmt}"), f)
    (folder / "granflow.json").write_text(json.dumps(CAL))
    return folder


@pytest.fixture(scope="module")
def good(tmp_path_factory):
    """A folder of good frames and the output of a complete run on it."""
    root = tmp_path_factory.mktemp("good")
    folder = _frames(root / "frames")
    out = run_piv(folder, root / "piv.nc", settings=SETTINGS)
    return folder, out


def _copy(good, tmp_path):
    folder, out = good
    shutil.copytree(folder, tmp_path / "frames")
    shutil.copyfile(out, tmp_path / "piv.nc")
    return tmp_path / "frames", tmp_path / "piv.nc", out.read_bytes()


def _same_data(a, b):
    for v in ("u_x", "u_z", "flag", "time", "time_bnds"):
        np.testing.assert_array_equal(a[v].values, b[v].values)


@pytest.mark.parametrize("bad", ["wrong size", "8-bit", "zero bytes", "truncated png"])
def test_a_bad_frame_mid_sequence_keeps_the_previous_output(good, tmp_path, bad):
    folder, out, before = _copy(good, tmp_path)
    f = folder / "frame_00004.png"
    if bad == "wrong size":
        cv2.imwrite(str(f), np.zeros((32, 80), np.uint16))
    elif bad == "8-bit":
        cv2.imwrite(str(f), np.zeros((64, 80), np.uint8))
    elif bad == "zero bytes":
        f.write_bytes(b"")
    else:
        f.write_bytes(f.read_bytes()[: f.stat().st_size // 2])
    with pytest.raises(FrameError, match="frame_00004.png"):
        run_piv(folder, out, settings=SETTINGS)  # a rerun without --resume over a good output
    assert out.read_bytes() == before
    assert not (tmp_path / "piv.nc.lock").exists()
    # the pairs before the bad frame wait beside it; a rerun without --resume or --fresh is refused
    with pytest.raises(OutputError, match=r"piv.nc.parts/ holds 3 finished pairs .*--resume.*--fresh"):
        run_piv(folder, out, settings=SETTINGS)
    assert out.read_bytes() == before


def test_resume_after_fixing_a_later_frame_gives_the_uninterrupted_result(good, tmp_path):
    folder, out, before = _copy(good, tmp_path)
    orig = (folder / "frame_00005.png").read_bytes()
    (folder / "frame_00005.png").write_bytes(b"")
    with pytest.raises(FrameError):
        run_piv(folder, tmp_path / "new.nc", settings=SETTINGS, chunk_pairs=2)
    (folder / "frame_00005.png").write_bytes(orig)  # fixed: a frame no finished pair used
    run_piv(folder, tmp_path / "new.nc", settings=SETTINGS, chunk_pairs=2, resume=True)
    _same_data(open_flowfield(tmp_path / "new.nc"), open_flowfield(out))
    assert not (tmp_path / "new.nc.parts").exists()


def test_resume_with_a_different_input_of_the_same_shape_is_refused(good, tmp_path):
    folder, _, _ = _copy(good, tmp_path)
    (folder / "frame_00006.png").write_bytes(b"")
    with pytest.raises(FrameError):
        run_piv(folder, tmp_path / "o.nc", settings=SETTINGS, chunk_pairs=2)
    other = _frames(tmp_path / "other", seed=5)  # same names, sizes may even match: content differs
    for p in other.iterdir():
        shutil.copyfile(p, folder / p.name)
    with pytest.raises(ResumeError, match=r"cannot resume .*o.nc: frames differ from the run being resumed "
                                          r"\(frame_0000\d.png.*--fresh"):
        run_piv(folder, tmp_path / "o.nc", settings=SETTINGS, resume=True)
    # other settings are named too
    with pytest.raises(ResumeError, match=r"settings.iterations \[1, 1\] -> \[1, 2\]"):
        run_piv(folder, tmp_path / "o.nc", settings=PIVSettings(windows=(32, 16), iterations=(1, 2)), resume=True)
    with pytest.raises(ResumeError, match=r"fps 1000.0 -> 500.0"):
        run_piv(folder, tmp_path / "o.nc", settings=SETTINGS, fps=500.0, resume=True)
    run_piv(folder, tmp_path / "o.nc", settings=SETTINGS, fresh=True)  # --fresh starts over
    assert open_flowfield(tmp_path / "o.nc").sizes["time"] == 7


def test_output_that_is_an_input_or_a_folder_is_refused(good, tmp_path):

    folder, _, _ = _copy(good, tmp_path)
    frame = folder / "frame_00002.png"
    before = frame.read_bytes()
    with pytest.raises(OutputError, match=r"-o .*frame_00002.png is the input frame .*frame_00002.png"):
        run_piv(folder, frame, settings=SETTINGS)
    assert frame.read_bytes() == before
    mask = tmp_path / "mask.png"
    cv2.imwrite(str(mask), np.zeros((64, 80), np.uint8))
    with pytest.raises(OutputError, match=r"is the mask file .*mask.png"):
        run_piv(folder, mask, settings=SETTINGS, mask=mask)
    with pytest.raises(OutputError, match=r"is the input folder"):
        run_piv(folder, folder, settings=SETTINGS)
    with pytest.raises(OutputError, match=r"is the sidecar"):
        run_piv(folder, folder / "granflow.json", settings=SETTINGS)
    (tmp_path / "adir").mkdir()
    with pytest.raises(OutputError, match=r"adir is an existing folder, but this writes one file"):
        run_piv(folder, tmp_path / "adir", settings=SETTINGS)


def test_cli_errors_are_one_line(good, tmp_path, capsys):
    from synthetic_data.workflows.cli import main

    folder, _, _ = _copy(good, tmp_path)
    (tmp_path / "adir").mkdir()
    for argv, want in [(["-o", str(tmp_path / "adir")], "is an existing folder"),
                       (["-o", str(folder / "frame_00001.png")], "is the input frame"),
                       (["-o", str(tmp_path / "x.nc"), "--resume", "--fresh"], "not both")]:
        assert main(["piv", str(folder), "--windows", "32,16", "--quiet"] + argv) == 2
        err = capsys.readouterr().err
        assert err.startswith("granflow piv: error: ") and want in err and err.count("\n") == 1, err


def test_a_second_writer_is_refused_and_a_dead_ones_lock_taken_over(good, tmp_path):
    folder, out, before = _copy(good, tmp_path)
    with output_lock(out):
        with pytest.raises(LockedError, match=rf"piv.nc is being written by process {os.getpid()} \(started .*\); "
                                              r"wait for it or remove .*piv.nc.lock if it is dead"):
            run_piv(folder, out, settings=SETTINGS)
    assert out.read_bytes() == before
    # a lock left by a process that died (its pid is free) is stale: taken over
    import socket
    import subprocess
    import sys

    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    (tmp_path / "piv.nc.lock").write_text(json.dumps({"pid": int(dead.stdout), "host": socket.gethostname(),
                                                      "started": "earlier"}))
    run_piv(folder, out, settings=SETTINGS)
    assert not (tmp_path / "piv.nc.lock").exists()


@pytest.mark.parametrize("mask, mode", [(0o022, 0o644), (0o002, 0o664)])
def test_the_output_gets_the_users_umask(good, tmp_path, mask, mode):
    folder, _, _ = _copy(good, tmp_path)
    old = os.umask(mask)
    try:
        out = run_piv(folder, tmp_path / "deep" / "piv.nc", settings=SETTINGS, chunk_pairs=2)
    finally:
        os.umask(old)
    assert out.stat().st_mode & 0o777 == mode and out.parent.stat().st_mode & 0o777 == 0o777 & ~mask
    assert sorted(p.name for p in out.parent.iterdir()) == ["piv.nc"]  # no parts, lock or temporaries left
