"""`granflow piv` killed with SIGKILL mid-run resumes to the uninterrupted result; a second writer is refused."""

import json
import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
import xarray as xr

from compare.netcdf import open_flowfield
from synthetic_data.camera import Camera
from synthetic_data.workflows.cli import main

ROOT = Path(__file__).resolve().parents[2]
CAM = Camera(width_px=128, height_px=96, m_per_px=4e-4, origin_px=(64.0, 20.0), fps=2333.0)
ARGS = ["--windows", "32,16", "--all-frames", "--quiet"]

# the `granflow piv` command, with chunks of 2 pairs, stopping at pair HOLD_AT while the file HOLD exists
CHILD = textwrap.dedent("""
    import functools, os, sys, time
    from pathlib import Path
    import piv.run as run
    hold, at = Path(sys.argv[1]), int(sys.argv[2])
    real = run.process_pair
    def held(job):
        if job.k == at:
            (hold.parent / "reached").touch()
            t0 = time.monotonic()
            while hold.exists() and time.monotonic() - t0 < 60:
                time.sleep(0.02)
        return real(job)
    run.process_pair = held
    run.run_piv = functools.partial(run.run_piv, chunk_pairs=2)
    from synthetic_data.workflows.cli import main
    sys.exit(main(sys.argv[3:]))
""")


@pytest.fixture(scope="module")
def video(tmp_path_factory):
    from synthetic_data.scenes import demo_trajectory
    from synthetic_data.video import render_trajectory

    root = tmp_path_factory.mktemp("kill")
    traj = demo_trajectory(8, seed=1, camera=CAM, v0=3.0, intruder_radius=0.005, deceleration=50.0)
    render_trajectory(traj, CAM, root / "video", seed=2)
    assert main(["piv", str(root / "video"), "-o", str(root / "full.nc")] + ARGS) == 0
    return root / "video", root / "full.nc"


def _start(tmp_path, out, video, at, await_marker):
    hold = tmp_path / "hold"
    hold.touch()
    cmd = [sys.executable, "-c", CHILD, str(hold), str(at), "piv", str(video), "-o", str(out)] + ARGS
    proc = subprocess.Popen(cmd, cwd=tmp_path, env={**os.environ, "PYTHONPATH": str(ROOT)},
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    await_marker(proc, tmp_path / "reached", f"pair {at}")
    return proc, hold


def _identical(a, b):
    xr.testing.assert_identical(open_flowfield(a), open_flowfield(b))


def test_kill_9_mid_run_then_resume_is_bit_identical(video, tmp_path, await_marker):
    folder, full = video
    out = tmp_path / "piv.nc"
    proc, _ = _start(tmp_path, out, folder, 5, await_marker)  # pairs 0-3 flushed in two chunks, pair 4 pending
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=30)
    assert proc.returncode == -signal.SIGKILL
    assert not out.exists() and (tmp_path / "piv.nc.parts" / "pairs.nc").exists()
    lock = json.loads((tmp_path / "piv.nc.lock").read_text())
    assert lock["pid"] == proc.pid  # the dead run's lock is left behind, and taken over below
    assert open_flowfield(tmp_path / "piv.nc.parts" / "pairs.nc").sizes["time"] == 4
    assert main(["piv", str(folder), "-o", str(out), "--resume"] + ARGS) == 0
    _identical(out, full)
    assert not (tmp_path / "piv.nc.parts").exists() and not (tmp_path / "piv.nc.lock").exists()


def test_a_second_run_on_the_same_output_is_refused(video, tmp_path, capsys, await_marker):
    folder, full = video
    out = tmp_path / "piv.nc"
    proc, hold = _start(tmp_path, out, folder, 3, await_marker)
    try:
        assert main(["piv", str(folder), "-o", str(out)] + ARGS) == 2
        err = capsys.readouterr().err
        assert f"piv.nc is being written by process {proc.pid} (started " in err
        assert "wait for it or remove" in err and "piv.nc.lock if it is dead" in err and err.count("\n") == 1
        assert main(["piv", str(folder), "-o", str(out), "--resume"] + ARGS) == 2  # nor may a resume join in
    finally:
        hold.unlink()
    _, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 0, stderr[-2000:]
    _identical(out, full)
