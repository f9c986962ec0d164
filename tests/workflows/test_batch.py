"""`granflow batch`: a tiny campaign (two noisy 8-bit videos, a short DEM scene, a comparison) on a 2-worker
LocalCluster and on a scheduler and workers started as separate processes gives the single-run commands'
outputs; a worker killed mid-batch loses no finished output and the rerun makes only the rest; a changed
input, a bad campaign file and a missing dask are refused in one line."""

import json
import os
import shutil
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from compare.netcdf import open_flowfield
from dem.scene import load_scene
from synthetic_data.camera import Camera
from synthetic_data.workflows.cli import main

pytestmark = pytest.mark.slow
pytest.importorskip("distributed", reason="granflow batch needs the campaign extra (dask.distributed)")

ROOT = Path(__file__).resolve().parents[2]
CAM = Camera(width_px=128, height_px=96, m_per_px=4e-4, origin_px=(64.0, 20.0), fps=2333.0)
PIV_ARGS = ["--windows", "32,16", "--all-frames", "--intruder-radius", "0.005", "-q"]
CAMPAIGN = """
[piv]
windows = [32, 16]
all_frames = true
intruder_radius = 0.005
chunk_pairs = 3            # 9 pairs a video: 3 chunk tasks each

[[video]]
path = "v1"
[[video]]
path = "v2"
"""
WITH_DEM = CAMPAIGN + """
[[scene]]
scene = "tiny.toml"

[[compare]]
piv = "v1"
dem = "tiny"
"""
HOLD_AT = 6  # the worker hook holds the chunk of v2 holding this pair while the hold file exists

# preloaded into the test's `dask worker` processes (the tasks run there, not in the batch process)
HOOK = textwrap.dedent(f"""
    import os, time
    from pathlib import Path
    import piv.run as run
    real = getattr(run.correlate_pairs, "real", run.correlate_pairs)  # a preload may run twice
    def held(plan, pairs, **kw):
        hold = Path(os.environ["GRANFLOW_TEST_HOLD"])
        if hold.exists() and plan.source.path.name == "v2" and kw.get("step", 1) == 1 and {HOLD_AT} in pairs:
            (hold.parent / f"reached-{{os.getpid()}}").touch()
            t0 = time.monotonic()
            while hold.exists() and time.monotonic() - t0 < 120:
                time.sleep(0.05)
        return real(plan, pairs, **kw)
    held.real = real
    run.correlate_pairs = held
""")


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    """Two rendered videos (photon + read noise, 8 bit), the short scene, the campaign files, a packing cache."""
    from synthetic_data.scenes import demo_trajectory
    from synthetic_data.video import render_trajectory

    root = tmp_path_factory.mktemp("batch")
    for i in (1, 2):
        traj = demo_trajectory(10, seed=i, camera=CAM, v0=3.0, intruder_radius=0.005, deceleration=50.0)
        render_trajectory(traj, CAM, root / f"v{i}", seed=i, bit_depth=8)
    text = Path(load_scene("test_small").path).read_text()
    for a, b in (('stop = "rest"', 'stop = "duration"'), ("duration = 0.25", "duration = 0.02"),
                 ("v0 = 1.0", "v0 = 3.0")):  # 47 frames, the intruder's centre a radius deep by the end
        assert a in text
        text = text.replace(a, b)
    (root / "tiny.toml").write_text(text)
    (root / "piv.toml").write_text(CAMPAIGN)
    (root / "campaign.toml").write_text(WITH_DEM)
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("GRANFLOW_CACHE", str(root / "cache"))
        yield root


@pytest.fixture(scope="module")
def reference(inputs):
    """The campaign's outputs made by the single-run commands, one after the other."""
    ref = inputs / "ref"
    for v in ("v1", "v2"):
        assert main(["piv", str(inputs / v), "-o", str(ref / f"{v}.nc")] + PIV_ARGS) == 0
    assert main(["dem", "run", str(inputs / "tiny.toml"), "-o", str(ref / "tiny.nc"), "-q"]) == 0
    assert main(["coarse-grain", str(ref / "tiny.nc"), "-o", str(ref / "cg.nc"), "--like", str(ref / "v1.nc"),
                 "--width", "matched", "-q"]) == 0
    assert main(["compare", str(ref / "v1.nc"), str(ref / "cg.nc"), "-o", str(ref / "report"), "--label", "v1",
                 "--label", "tiny-seed3", "-q"]) == 0
    return ref


@pytest.fixture(scope="module")
def local(inputs):
    out = inputs / "local"
    assert main(["batch", str(inputs / "campaign.toml"), "-o", str(out), "--workers", "2", "-q"]) == 0
    return out


def _data(path):
    with xr.open_dataset(path) as ds:
        return {name: ds[name].values for name in ds.data_vars}


def _same_data(a, b):
    da, db = _data(a), _data(b)
    assert da.keys() == db.keys(), (a, b)
    for name in da:
        np.testing.assert_array_equal(da[name], db[name], err_msg=f"{a}::{name}")


def _same_outputs(out, ref):
    for v in ("v1", "v2"):
        xr.testing.assert_identical(open_flowfield(out / "piv" / f"{v}.nc"), open_flowfield(ref / f"{v}.nc"))
    _same_data(out / "dem" / "tiny-seed3.nc", ref / "tiny.nc")
    _same_data(out / "coarse" / "v1--tiny-seed3.nc", ref / "cg.nc")
    _same_data(out / "compare" / "v1-vs-tiny" / "fits.nc", ref / "report" / "fits.nc")
    summary = [json.loads((d / "summary.json").read_text()) for d in (out / "compare" / "v1-vs-tiny", ref / "report")]
    assert summary[0] == summary[1]


def _stamp(path):
    st = path.stat()
    return st.st_ino, st.st_mtime_ns


def test_local_cluster_batch_gives_the_single_run_outputs(local, reference):
    _same_outputs(local, reference)
    done = json.loads((local / ".granflow-batch.json").read_text())
    assert sorted(done["written"]) == ["coarse/v1--tiny-seed3.nc", "compare/v1-vs-tiny", "dem/tiny-seed3.nc",
                                       "piv/v1.nc", "piv/v2.nc"] and not done["failed"]
    assert not list(local.rglob("*.lock")) and not list(local.rglob("*.parts"))  # one writer each, cleaned up


def test_a_rerun_keeps_every_finished_output(local, inputs, capsys):
    before = {p: _stamp(p) for p in local.rglob("*") if p.is_file() and p.name != ".granflow-batch.json"}
    assert main(["batch", str(inputs / "campaign.toml"), "-o", str(local), "--workers", "2"]) == 0
    assert "0 outputs written, 5 already finished" in capsys.readouterr().out
    assert {p: _stamp(p) for p in before} == before


def test_changed_input_is_refused_naming_the_file_and_what_is_made_from_it(local, inputs, tmp_path, capsys):
    for name in ("v1", "v2", "tiny.toml", "campaign.toml"):
        (shutil.copytree if (inputs / name).is_dir() else shutil.copy)(inputs / name, tmp_path / name)
    shutil.copytree(local, tmp_path / "out")
    args = ["batch", str(tmp_path / "campaign.toml"), "-o", str(tmp_path / "out"), "--dry-run"]
    assert main(args) == 0 and "0 outputs to make" in capsys.readouterr().out  # copied inputs: all finished
    frame = tmp_path / "v1" / "frame_00000.tif"
    import cv2

    img = cv2.imread(str(frame), cv2.IMREAD_UNCHANGED)
    cv2.imwrite(str(frame), 255 - img)
    assert main(args) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "piv/v1.nc was made from other inputs (frames differ" in err
    assert "frame_00000.tif" in err and "coarse/v1--tiny-seed3.nc" in err and "compare/v1-vs-tiny" in err


def test_campaign_errors_name_the_entry_and_the_fix(inputs, tmp_path, capsys):
    cases = [
        ("[[video]]\npath = 'v1'\nwindws = [32]\n", "[[video]] #1: unknown key 'windws' (did you mean 'windows'?)"),
        ("[[video]]\npath = 'nowhere'\n", "[[video]] nowhere: path = "),
        ("[[video]]\npath = 'v1'\n[[compare]]\npiv = 'v1'\ndem = 'x'\n", "[[compare]] #1: dem = 'x' must name"),
        ("[[video]]\npath = 'v1'\n[[video]]\npath = 'v1'\n", "two [[video]] entries are named 'v1'"),
        ("[[scene]]\nscene = 'tiny.toml'\nseeds = [1, 1]\n", "seeds = [1, 1] lists a seed twice"),
        ("[[video]]\npath = 'v1'\nwindows = [31]\n", "PIV settings"),
        ("[vido]\n", "unknown key 'vido' (did you mean 'video'?)"),
    ]
    for text, expected in cases:
        f = inputs / "bad.toml"
        f.write_text(text)
        assert main(["batch", str(f), "-o", str(tmp_path / "out"), "--dry-run"]) == 2, text
        err = capsys.readouterr().err
        assert expected in err and err.count("\n") == 1 and str(f) in err, (text, err)
    assert not (tmp_path / "out").exists()


def test_shipped_demo_campaign_checks_and_batch_needs_dask_only_to_run(tmp_path, capsys, monkeypatch):
    assert main(["batch", "demo", "-o", str(tmp_path / "demo"), "--dry-run"]) == 0
    line = capsys.readouterr().out
    assert "5 outputs to make (dem/demo-seed" in line and "video/demo, piv/demo.nc" in line
    from synthetic_data.workflows import batch

    monkeypatch.setitem(sys.modules, "distributed", None)
    with pytest.raises(ImportError, match=r"pip install 'granflow\[campaign\]'"):
        batch._distributed()


# --------------------------------------------------------------- a scheduler and workers of their own
@pytest.fixture(scope="module")
def cluster(inputs):
    """`dask scheduler` and two `dask worker` processes on 127.0.0.1 (no nanny: a killed worker stays dead),
    each worker with the hold hook preloaded."""
    from distributed import Client

    work = inputs / "cluster"
    work.mkdir()
    (work / "hook.py").write_text(HOOK)
    env = {**os.environ, "PYTHONPATH": str(ROOT), "NUMBA_NUM_THREADS": "1", "GRANFLOW_TEST_HOLD": str(work / "hold"),
           # one task at a time per worker: nothing queues behind the held task
           "DASK_DISTRIBUTED__SCHEDULER__WORKER_SATURATION": "1.0"}
    def dask(cmd, *args):  # `dask scheduler` / `dask worker`, by the interpreter running the tests
        return subprocess.Popen([sys.executable, "-m", f"distributed.cli.dask_{cmd}", *args], env=env, cwd=work,
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)

    procs = [dask("scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard", "--scheduler-file",
                  str(work / "scheduler.json"))]
    try:
        t0 = time.monotonic()
        while not (work / "scheduler.json").exists():
            assert time.monotonic() - t0 < 60 and procs[0].poll() is None, "the dask scheduler did not start"
            time.sleep(0.1)
        address = json.loads((work / "scheduler.json").read_text())["address"]
        procs += [dask("worker", address, "--nthreads", "1", "--no-nanny", "--host", "127.0.0.1", "--no-dashboard",
                       "--preload", str(work / "hook.py")) for _ in range(2)]
        with Client(address, timeout="30s") as client:
            client.wait_for_workers(2, timeout=120)
        yield address, work, procs
    finally:
        for p in reversed(procs):
            if p.poll() is None:
                p.terminate()
        for p in procs:
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()


def test_batch_on_a_separately_started_scheduler_gives_identical_outputs(cluster, inputs, local, reference):
    address, *_ = cluster
    out = inputs / "sched"
    assert main(["batch", str(inputs / "campaign.toml"), "-o", str(out), "--scheduler", address, "-q"]) == 0
    _same_outputs(out, reference)
    for rel in ("piv/v1.nc", "piv/v2.nc", "dem/tiny-seed3.nc", "coarse/v1--tiny-seed3.nc"):
        _same_data(out / rel, local / rel)


def test_a_failing_task_fails_only_what_is_made_from_it(cluster, inputs, reference, capsys):
    address, *_ = cluster
    shutil.copytree(inputs / "v2", inputs / "v3")
    frame = inputs / "v3" / "frame_00005.tif"
    frame.write_bytes(frame.read_bytes()[:200])  # truncated
    (inputs / "bad_frame.toml").write_text("[piv]\nwindows = [32, 16]\nall_frames = true\n"
                                           "[[video]]\npath = 'v1'\n[[video]]\npath = 'v3'\n")
    out = inputs / "bad_frame"
    assert main(["batch", str(inputs / "bad_frame.toml"), "-o", str(out), "--scheduler", address, "-q"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "1 of 2 outputs failed, first piv/v3.nc: FrameError: frame 5" in err, err
    xr.testing.assert_identical(open_flowfield(out / "piv" / "v1.nc"), open_flowfield(reference / "v1.nc"))
    assert not (out / "piv" / "v3.nc").exists()


def test_worker_killed_mid_batch_keeps_finished_outputs_and_the_rerun_makes_only_the_rest(cluster, inputs,
                                                                                           reference, await_marker):
    address, work, procs = cluster
    worker_pids = {p.pid for p in procs[1:] if p.poll() is None}
    assert len(worker_pids) == 2
    out = inputs / "killed"
    hold = work / "hold"
    hold.touch()
    cmd = [sys.executable, "-m", "synthetic_data.workflows.cli", "batch", str(inputs / "piv.toml"), "-o", str(out),
           "--scheduler", address, "-q"]
    batch = subprocess.Popen(cmd, cwd=inputs, env={**os.environ, "PYTHONPATH": str(ROOT)}, stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True)
    try:
        t0 = time.monotonic()
        # v2 held on one worker, v1 finished by the other
        while not list(work.glob("reached-*")) or not (out / "piv" / "v1.nc").exists():
            if batch.poll() is not None or time.monotonic() - t0 > 240:
                pytest.fail(f"the batch did not reach v2's pair {HOLD_AT}: {batch.communicate()[1][-2000:]}")
            time.sleep(0.05)
        (first,) = work.glob("reached-*")
        held = int(first.name.split("-")[1])
        assert held in worker_pids
        stamp = _stamp(out / "piv" / "v1.nc")
        os.kill(held, signal.SIGKILL)  # the worker correlating v2's pairs dies
        first.unlink()
        other = (worker_pids - {held}).pop()
        await_marker(batch, work / f"reached-{other}", "the held chunk moved to the other worker")
        batch.send_signal(signal.SIGKILL)  # then the batch itself: v2 is left unfinished
        batch.wait(timeout=30)
    finally:
        hold.unlink(missing_ok=True)
        if batch.poll() is None:
            batch.kill()
    assert not (out / "piv" / "v2.nc").exists() and _stamp(out / "piv" / "v1.nc") == stamp
    xr.testing.assert_identical(open_flowfield(out / "piv" / "v1.nc"), open_flowfield(reference / "v1.nc"))
    assert main(["batch", str(inputs / "piv.toml"), "-o", str(out), "--scheduler", address, "-q"]) == 0
    done = json.loads((out / ".granflow-batch.json").read_text())
    assert done["kept"] == ["piv/v1.nc"] and done["written"] == ["piv/v2.nc"]
    assert _stamp(out / "piv" / "v1.nc") == stamp
    xr.testing.assert_identical(open_flowfield(out / "piv" / "v2.nc"), open_flowfield(reference / "v2.nc"))
