"""`granflow demo` (the whole batch: DEM, render, PIV, coarse-graining, report) killed with SIGKILL in
the middle of its PIV stage resumes to the outputs of an uninterrupted demo."""

import json
import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from dem.scene import load_scene
from synthetic_data.workflows.cli import main

ROOT = Path(__file__).resolve().parents[2]

# the demo, held for good halfway through PIV (after the pairs of its first chunk are on disk)
CHILD = textwrap.dedent("""
    import sys, time
    from pathlib import Path
    import piv.run as run
    def hold(real):
        def held(*a, **k):
            out = real(*a, **k)
            Path(sys.argv[1], "reached").touch()
            time.sleep(120)
            return out
        return held
    run.write_flowfield, run.append_flowfield = hold(run.write_flowfield), hold(run.append_flowfield)
    from synthetic_data.workflows.cli import main
    sys.exit(main(sys.argv[2:]))
""")

@pytest.fixture(scope="module")
def short_scene(tmp_path_factory):
    root = tmp_path_factory.mktemp("demo_kill")
    text = Path(load_scene("test_small").path).read_text()
    text = text.replace('stop = "rest"', 'stop = "duration"').replace("duration = 0.25", "duration = 0.06")
    (root / "short.toml").write_text(text)
    return root / "short.toml"


def _data(path):
    with xr.open_dataset(path) as ds:
        return {name: ds[name].values for name in ds.data_vars}


def test_demo_killed_mid_piv_resumes_to_the_uninterrupted_outputs(short_scene, tmp_path, monkeypatch, await_marker):
    import piv.run

    if not (hasattr(piv.run, "write_flowfield") and hasattr(piv.run, "append_flowfield")):
        pytest.fail("piv.run no longer writes its chunks through write/append_flowfield: update CHILD's hold")
    monkeypatch.setenv("GRANFLOW_CACHE", str(tmp_path / "cache"))
    args = ["demo", "--scene", str(short_scene), "--workers", "1", "--quiet"]
    assert main(args + ["-o", str(tmp_path / "full")]) == 0

    out = tmp_path / "cut"
    proc = subprocess.Popen([sys.executable, "-c", CHILD, str(tmp_path)] + args + ["-o", str(out)], cwd=tmp_path,
                            env={**os.environ, "PYTHONPATH": str(ROOT)}, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    await_marker(proc, tmp_path / "reached", "its first PIV chunk", poll=0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=30)
    assert (out / "dem_trajectory.nc").exists() and not (out / "piv.nc").exists()

    assert main(args + ["-o", str(out)]) == 2                 # an interrupted demo is not started over
    assert main(args + ["-o", str(out), "--resume"]) == 0
    for rel in ("dem_trajectory.nc", "piv.nc", "dem.nc", "report/fits.nc"):
        a, b = _data(out / rel), _data(tmp_path / "full" / rel)
        assert a.keys() == b.keys(), rel
        for name in a:
            np.testing.assert_array_equal(a[name], b[name], err_msg=f"{rel}::{name}")
    frames = sorted((tmp_path / "full" / "video").glob("frame_*"))
    assert frames and all((out / "video" / f.name).read_bytes() == f.read_bytes() for f in frames)
    summary = [json.loads((d / "report" / "summary.json").read_text()) for d in (out, tmp_path / "full")]
    assert summary[0] == summary[1]
