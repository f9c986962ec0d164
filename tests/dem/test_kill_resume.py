"""`granflow dem run` killed with SIGKILL mid-run resumes to the uninterrupted trajectory, bit for bit."""

import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

import dem.prepare as prep
from dem.scene import load_scene
from dem.trajectory import open_trajectory
from synthetic_data.workflows.cli import main

ROOT = Path(__file__).resolve().parents[2]

# `granflow dem run`, stopping for good right after writing part HOLD_AT (before its checkpoint): the
# nastiest moment to die, a part on disk that the checkpoint does not know about
CHILD = textwrap.dedent("""
    import sys, time
    from pathlib import Path
    import dem.run as run
    at = int(sys.argv[1])
    real = run._write_part
    def held(path, *a, **k):
        real(path, *a, **k)
        if path.name == f"part_{at:05d}.nc":
            (path.parent.parent / "reached").touch()
            time.sleep(60)
    run._write_part = held
    from synthetic_data.workflows.cli import main
    sys.exit(main(sys.argv[2:]))
""")


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    root = tmp_path_factory.mktemp("dem_kill")
    text = Path(load_scene("test_small").path).read_text()
    text = text.replace('stop = "rest"', 'stop = "duration"').replace("duration = 0.25", "duration = 0.006")
    text = text.replace("frames_per_chunk = 20", "frames_per_chunk = 3")
    (root / "short.toml").write_text(text)
    sc = load_scene(root / "short.toml")
    assert sc.run.duration == 0.006 and sc.run.frames_per_chunk == 3
    prep.prepare(sc, cache_dir=root / "cache")  # the subprocesses find the bed in the cache
    return root / "short.toml", root / "cache"


def test_kill_9_mid_run_then_resume_is_bit_identical(scene, tmp_path, await_marker):
    toml, cache = scene
    args = ["dem", "run", str(toml), "--cache-dir", str(cache), "--quiet"]
    assert main(args + ["-o", str(tmp_path / "full.nc")]) == 0
    out = tmp_path / "traj.nc"
    proc = subprocess.Popen([sys.executable, "-c", CHILD, "1"] + args + ["-o", str(out)], cwd=tmp_path,
                            env={**os.environ, "PYTHONPATH": str(ROOT)}, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    await_marker(proc, tmp_path / "reached", "part 1")
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=30)
    parts = tmp_path / "traj.nc.parts"
    assert sorted(p.name for p in parts.glob("part_*.nc")) == ["part_00000.nc", "part_00001.nc"]
    assert not out.exists() and (tmp_path / "traj.nc.lock").exists()
    # without --resume the finished parts are not thrown away
    assert main(args + ["-o", str(out)]) == 2 and len(list(parts.glob("part_*.nc"))) == 2
    assert main(args + ["-o", str(out), "--resume"]) == 0
    a, b = open_trajectory(out, load=True), open_trajectory(tmp_path / "full.nc", load=True)
    assert set(a.data_vars) == set(b.data_vars) and a.sizes == b.sizes
    for name in a.data_vars:
        np.testing.assert_array_equal(a[name].values, b[name].values, err_msg=name)
    assert not parts.exists() and not (tmp_path / "traj.nc.lock").exists()
