"""`dem run` keeps the finished parts of an interrupted run, resumes only the run it was, loads no pickles."""

import json

import numpy as np
import pytest

import dem.prepare as prep
from compare.outputs import LockedError, OutputError, ResumeError, output_lock
from dem.run import load_checkpoint, run_impact
from dem.scene import load_scene


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    cache = tmp_path_factory.mktemp("packings")
    sc = load_scene("test_small").replace(run={"stop": "duration", "duration": 0.004, "frames_per_chunk": 3})
    return sc, prep.prepare(sc, cache_dir=cache), cache


def test_an_interrupted_run_is_not_discarded_without_fresh(small, tmp_path):
    sc, pk, cache = small
    out = tmp_path / "traj.nc"
    run_impact(sc, out, packing=pk, max_frames=4)  # "interrupted": parts and a checkpoint stay
    parts = sorted((tmp_path / "traj.nc.parts").glob("part_*.nc"))
    assert len(parts) == 2
    stamp = [p.stat().st_mtime_ns for p in parts]
    with pytest.raises(OutputError, match=r"traj.nc.parts/ holds 2 finished part\(s\) of an interrupted run: "
                                          r"pass --resume to continue it, or --fresh to discard them"):
        run_impact(sc, out, packing=pk)
    assert [p.stat().st_mtime_ns for p in parts] == stamp and not out.exists()
    run_impact(sc, out, packing=pk, fresh=True)
    assert out.exists() and not (tmp_path / "traj.nc.parts").exists()


def test_resume_after_editing_the_scene_is_refused_naming_the_change(small, tmp_path):
    sc, pk, cache = small
    out = tmp_path / "traj.nc"
    run_impact(sc, out, packing=pk, max_frames=3)
    with pytest.raises(ResumeError, match=r"cannot resume .*traj.nc: scene contact.e_n 0.5 -> 0.7. Resume "
                                          r"with the scene.*--fresh"):
        run_impact(sc.replace(contact={"e_n": 0.7}), out, cache_dir=cache, resume=True)
    with pytest.raises(ResumeError, match=r"scene intruder.v0 1.0 -> 2.0"):
        run_impact(sc.replace(intruder={"v0": 2.0}), out, cache_dir=cache, resume=True)
    # another packing of the same scene: named too
    other = prep.Packing(pk.pos, pk.radius, pk.mass, pk.kind, pk.vel, pk.omega, {**pk.attrs, "hash": "other"})
    with pytest.raises(ResumeError, match=r"packing \w+ -> other"):
        run_impact(sc, out, packing=other, resume=True)
    run_impact(sc, out, packing=pk, resume=True)  # the same scene resumes
    assert out.exists()


def test_a_checkpoint_holding_a_pickle_is_refused(small, tmp_path):
    sc, pk, cache = small
    out = tmp_path / "traj.nc"
    run_impact(sc, out, packing=pk, max_frames=3)
    ckpt = tmp_path / "traj.nc.parts" / "checkpoint.npz"
    meta, st = load_checkpoint(ckpt)
    assert meta["frame"] == 3 and meta["inputs"]["scene"]["contact"]["e_n"] == 0.5
    np.savez(ckpt, meta=np.array(json.dumps(meta)), evil=np.array([{"run": "code"}], dtype=object), **st)
    with pytest.raises(OutputError, match=r"checkpoint.npz: holds a pickled Python object.*--fresh"):
        run_impact(sc, out, packing=pk, resume=True)
    ckpt.write_bytes(b"not a zip")
    with pytest.raises(OutputError, match=r"checkpoint.npz: not a readable granflow checkpoint"):
        run_impact(sc, out, packing=pk, resume=True)


def test_output_that_is_the_scene_or_a_folder_or_locked_is_refused(small, tmp_path):
    sc, pk, cache = small
    toml = tmp_path / "s.toml"
    toml.write_text((prep.Path(load_scene("test_small").path)).read_text())
    before = toml.read_bytes()
    with pytest.raises(OutputError, match=r"-o .*s.toml is the scene file .*s.toml"):
        run_impact(toml, toml, packing=pk)
    assert toml.read_bytes() == before
    with pytest.raises(OutputError, match="is an existing folder"):
        run_impact(sc, tmp_path, packing=pk)
    with output_lock(tmp_path / "t.nc"):
        with pytest.raises(LockedError, match=r"t.nc is being written by process \d+"):
            run_impact(sc, tmp_path / "t.nc", packing=pk)
