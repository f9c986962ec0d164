"""`granflow batch CAMPAIGN.toml`: a campaign of videos, DEM scenes and comparisons run as Dask tasks.

A campaign file (:func:`load_campaign`; the format is in docs/design.md, "Campaigns") lists video
folders or files with their PIV options, DEM scenes with seeds, and the comparisons to make (a PIV
field against the DEM runs of scenes).  It is checked whole before any task runs.  :func:`plan_tasks`
turns it into one task per output, each with a record of what makes it (configuration, code, input
files or the records of the outputs it reads); an output whose record matches is finished and kept, one
made from other inputs is refused, naming the change.  :func:`run_campaign` sends the rest to
``dask.distributed`` (a LocalCluster started and stopped here, or the scheduler at ``--scheduler``):
PIV as a plan, chunks of frame pairs and one writing task (``piv.run.prepare`` / ``correlate_pairs``
/ ``write_pairs``), DEM preparation and runs (``dem.run.run_impact``), rendering of a DEM run
(``render_trajectory``, as ``granflow demo`` does), coarse-graining and compare (the bodies of
``granflow coarse-grain`` and ``granflow compare``).  Each task writes its record, then its output
atomically; there is one task per output.  dask is imported only here, when a batch runs.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import logging
import math
import os
import re
import shutil
import sys
import tomllib
import uuid
import warnings
from dataclasses import dataclass, field
from pathlib import Path

from compare.outputs import (
    check_output,
    code_digest,
    config_changes,
    file_digest,
    files_changes,
    files_record,
    read_record,
    replace_folder,
    staging_folder,
    write_record,
)
from compare.provenance import config_hash, granflow_version

log = logging.getLogger(__name__)

__all__ = ["CampaignError", "BatchError", "TaskError", "load_campaign", "plan_tasks", "run_campaign", "describe",
           "CAMPAIGN_DIR", "WORKER_ENV"]

CAMPAIGN_DIR = Path(__file__).parent / "campaigns"  # shipped campaigns, loaded by name (e.g. "demo")
# one thread per worker process: the worker count is the parallelism, and numba / BLAS threads on top
# of it would oversubscribe the cores
WORKER_ENV = {"NUMBA_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1",
              "MKL_NUM_THREADS": "1"}
INSTALL = "pip install 'granflow[campaign]'"
SUMMARY = ".granflow-batch.json"  # in the output folder: what the last batch ran, kept and failed


class CampaignError(ValueError):
    """A campaign file that cannot be run; the message names the file, the entry and the key, and the fix."""


class BatchError(RuntimeError):
    """Some tasks of a batch failed; the finished outputs are on disk and a rerun does only the rest."""


# ------------------------------------------------------------------------------ the campaign
PIV_KEYS = {  # run_piv options a [[video]] / [piv] may set, and their defaults (granflow piv's)
    "fps": None, "m_per_px": None, "origin_px": None, "intruder_radius": None, "mask": None, "roi": None,
    "preprocess": None, "channel": "gray", "all_frames": False, "triplets": 8, "skip_bad_frames": False,
    "intruder_margin_px": 2.0,
}
# frame pairs per PIV task: ~0.35 s each at 1024^2, a few seconds a task; 8 balanced 2 workers better
# than 16 (1.77 x against 1.64 x 1 worker: benchmarks/results/batch_throughput.md, batch_throughput_chunks16.md)
BATCH_KEYS = {"chunk_pairs": 8}


@dataclass(frozen=True)
class Video:
    """One video: frames at ``path`` (or the DEM run ``render`` rendered), PIV settings and options."""

    name: str
    path: Path | None
    render: str | None
    settings: dict
    options: dict
    chunk_pairs: int


@dataclass(frozen=True)
class SceneRuns:
    """One DEM scene run once per preparation seed."""

    name: str
    scene: object
    seeds: tuple


@dataclass(frozen=True)
class Comparison:
    """A PIV field (the reference) against every run of some scenes, coarse-grained on its grid."""

    name: str
    piv: str
    dem: tuple
    width: object
    pdf: bool


@dataclass(frozen=True)
class Campaign:
    path: Path
    output: Path
    videos: tuple
    scenes: tuple
    comparisons: tuple

    def run_name(self, scene: str, seed: int) -> str:
        return f"{scene}-seed{seed}"


def _settings_keys() -> set:
    from piv.settings import PIVSettings

    return {f.name for f in dataclasses.fields(PIVSettings)}


_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._+-]*$")


def _fail(where: str, text: str):
    raise CampaignError(f"{where}: {text}")


def _name(where, value, key="name"):
    if not isinstance(value, str) or not _NAME.match(value):
        _fail(where, f"{key} = {value!r} must be a file name (letters, digits, . _ + -), e.g. \"run1\".")
    return value


def _unknown(where, table: dict, known):
    import difflib

    bad = sorted(set(table) - set(known))
    if bad:
        near = difflib.get_close_matches(bad[0], known, n=1)
        _fail(where, f"unknown key {bad[0]!r}" + (f" (did you mean {near[0]!r}?)" if near else
                                                 f"; known: {', '.join(sorted(known))}") + ".")


def _path(base: Path, value, where, key):
    if not isinstance(value, str) or not value:
        _fail(where, f"{key} must be a path (a string), relative to the campaign file or absolute.")
    p = Path(value).expanduser()
    return p if p.is_absolute() else base / p


def load_campaign(path, *, output=None) -> Campaign:
    """Read and check a campaign TOML file (or the name of a shipped one, e.g. ``"demo"``).

    ``output`` (the ``-o`` folder) overrides the file's ``output`` key.  Raises :class:`CampaignError`
    naming the file, entry and key at the first problem; nothing runs before the whole file is checked.
    """
    from dem.scene import SceneError, load_scene
    from piv.settings import PIVSettings

    p = Path(path)
    if not p.is_file() and len(p.parts) == 1 and not p.suffix and (CAMPAIGN_DIR / f"{p.name}.toml").exists():
        p = CAMPAIGN_DIR / f"{p.name}.toml"
    if not p.is_file():
        shipped = ", ".join(sorted(q.stem for q in CAMPAIGN_DIR.glob("*.toml")))
        raise CampaignError(f"{p}: no such campaign file (shipped campaigns: {shipped}).")
    try:
        raw = tomllib.loads(p.read_text(encoding="utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise CampaignError(f"{p}: not a valid TOML campaign file ({exc}).") from None
    base = p.resolve().parent
    _unknown(str(p), raw, ("output", "piv", "video", "scene", "compare"))
    if output is None and "output" not in raw:
        raise CampaignError(f"{p}: no output folder: set output = \"DIR\" in the file or pass -o DIR.")
    # absolute: the workers may run elsewhere, in another folder
    out = Path(output).absolute() if output is not None else _path(base, raw["output"], str(p), "output")
    check_output(out, kind="folder", inputs=[("campaign file", p)])

    piv_keys = _settings_keys() | set(PIV_KEYS) | set(BATCH_KEYS)
    defaults = raw.get("piv", {})
    if not isinstance(defaults, dict):
        _fail(f"{p} [piv]", "must be a table of PIV options for every video.")
    _unknown(f"{p} [piv]", defaults, piv_keys)
    for table in ("video", "scene", "compare"):
        if table in raw and not (isinstance(raw[table], list) and all(isinstance(t, dict) for t in raw[table])):
            _fail(str(p), f"{table} must be an array of tables: write [[{table}]] above each entry.")
    if not raw.get("video") and not raw.get("scene"):
        _fail(str(p), "nothing to do: add [[video]] entries (path = FRAMES) and/or [[scene]] entries (scene = NAME).")

    scenes = []
    for i, t in enumerate(raw.get("scene", [])):
        where = f"{p} [[scene]] #{i + 1}"
        _unknown(where, t, ("name", "scene", "seeds"))
        if "scene" not in t:
            _fail(where, "scene = is missing: a shipped scene name (e.g. \"demo\") or a scene TOML path.")
        ref = t["scene"]
        cand = _path(base, ref, where, "scene")
        try:
            sc = load_scene(cand if cand.is_file() else ref)
        except (SceneError, FileNotFoundError) as exc:
            _fail(where, f"scene = {ref!r}: {exc}")
        name = _name(where, t.get("name", sc.name))
        seeds = t.get("seeds", [sc.preparation.seed])
        if not (isinstance(seeds, list) and seeds and all(isinstance(s, int) and not isinstance(s, bool)
                                                          and s >= 0 for s in seeds)):
            _fail(where, f"seeds = {seeds!r} must be a non-empty list of whole numbers >= 0 (preparation seeds).")
        if len(set(seeds)) != len(seeds):
            _fail(where, f"seeds = {seeds!r} lists a seed twice.")
        scenes.append(SceneRuns(name, sc, tuple(seeds)))
    _unique(p, "scene", [s.name for s in scenes])
    by_scene = {s.name: s for s in scenes}

    videos = []
    for i, t in enumerate(raw.get("video", [])):
        where = f"{p} [[video]] #{i + 1}"
        _unknown(where, t, piv_keys | {"name", "path", "render"})
        opts = {**defaults, **t}
        if ("path" in t) == ("render" in t):
            _fail(where, "give path = FRAMES (a folder, multi-page TIFF, video or camera file) or render = SCENE "
                         "(a [[scene]] name, its first seed rendered as `granflow demo` does), one of them.")
        vpath, render = None, None
        if "path" in t:
            vpath = _path(base, t["path"], where, "path")
            default_name = vpath.stem if vpath.suffix else vpath.name
        else:
            render = t["render"]
            if render not in by_scene:
                _fail(where, f"render = {render!r} is not a [[scene]] name of this campaign ({sorted(by_scene)}).")
            default_name = render
        where = f"{where} ({t.get('name', default_name)})"
        name = _name(where, t.get("name", default_name))
        settings = {k: opts[k] for k in _settings_keys() if k in opts}
        if "windows" in settings:
            settings["windows"] = tuple(settings["windows"]) if isinstance(settings["windows"], list) \
                else settings["windows"]
        try:
            PIVSettings(**settings)
        except (TypeError, ValueError) as exc:
            _fail(where, f"PIV settings: {exc}")
        options = {k: opts.get(k, v) for k, v in PIV_KEYS.items()}
        if options["origin_px"] is not None:
            options["origin_px"] = tuple(options["origin_px"])
        if options["mask"] not in (None, "auto"):
            options["mask"] = str(_path(base, options["mask"], where, "mask"))
            if not Path(options["mask"]).is_file():
                _fail(where, f"mask = {options['mask']}: no such file (an image or a JSON polygon), or use \"auto\".")
        chunk = opts.get("chunk_pairs", BATCH_KEYS["chunk_pairs"])
        if not (isinstance(chunk, int) and not isinstance(chunk, bool) and chunk >= 1):
            _fail(where, f"chunk_pairs = {chunk!r} must be a whole number >= 1 (frame pairs per task).")
        videos.append(Video(name, vpath, render, settings, options, chunk))
    _unique(p, "video", [v.name for v in videos])
    by_video = {v.name: v for v in videos}

    comparisons = []
    for i, t in enumerate(raw.get("compare", [])):
        where = f"{p} [[compare]] #{i + 1}"
        _unknown(where, t, ("name", "piv", "dem", "width", "pdf"))
        if t.get("piv") not in by_video:
            _fail(where, f"piv = {t.get('piv')!r} must name a [[video]] of this campaign ({sorted(by_video)}).")
        dem = t.get("dem")
        dem = [dem] if isinstance(dem, str) else dem
        if not (isinstance(dem, list) and dem and all(d in by_scene for d in dem)):
            _fail(where, f"dem = {t.get('dem')!r} must name [[scene]] entries of this campaign ({sorted(by_scene)}), "
                         "a name or a list of names.")
        width = t.get("width", "matched")
        if not (width == "matched" or (isinstance(width, (int, float)) and not isinstance(width, bool)
                                       and width > 0)):
            _fail(where, f"width = {width!r}: give the coarse-graining kernel width in metres (> 0) or \"matched\".")
        pdf = t.get("pdf", False)
        if not isinstance(pdf, bool):
            _fail(where, f"pdf = {pdf!r} must be true or false.")
        name = _name(where, t.get("name", f"{t['piv']}-vs-{'-'.join(dem)}"))
        comparisons.append(Comparison(name, t["piv"], tuple(dem), width, pdf))
    _unique(p, "compare", [c.name for c in comparisons])
    return Campaign(p, out, tuple(videos), tuple(scenes), tuple(comparisons))


def _unique(p, table, names):
    seen = set()
    for n in names:
        if n in seen:
            raise CampaignError(f"{p}: two [[{table}]] entries are named {n!r}: give each its own name = \"...\".")
        seen.add(n)


# ---------------------------------------------------------------------------------- tasks
@dataclass
class Task:
    """One output of the campaign and what makes it.

    ``key`` is its path in the output folder (``piv/NAME.nc``, ``dem/SCENE-seedK.nc``, ``video/NAME``,
    ``coarse/NAME--RUN.nc``, ``compare/NAME``); ``record`` what it is made from (its ``config``, the
    ``code`` that makes it, the ``frames`` it reads or the records of its ``inputs``); ``finished``
    once its output exists with the same record.
    """

    key: str
    kind: str
    output: Path
    record: dict
    deps: tuple = ()
    args: dict = field(default_factory=dict)
    files: list | None = None
    finished: bool = False

    @property
    def hash(self) -> str:
        return config_hash(self.record)

    @property
    def record_path(self) -> Path:
        return record_path(self.output)

    @property
    def marker(self) -> Path:
        """The file whose existence says the output is complete (a video folder: its sidecar, written last)."""
        if self.kind == "render":
            from piv.sidecar import SIDECAR

            return self.output / SIDECAR
        return self.output


def record_path(output: Path) -> Path:
    """Where the record of an output lives: ``.NAME.inputs.json`` beside it."""
    return output.with_name(f".{output.name}.inputs.json")


_CODE: dict = {}


def _code(*packages) -> dict:
    """Version and source digests of the packages a task runs (a changed code is a changed input)."""
    import compare
    import dem
    import piv
    import synthetic_data

    mods = {"compare": compare, "dem": dem, "piv": piv, "synthetic_data": synthetic_data}
    for name in packages:
        if name not in _CODE:  # the library: the workflows (this batch among them) make no pixel
            _CODE[name] = code_digest(Path(mods[name].__file__).parent, exclude=("workflows",))
    return {"granflow": granflow_version(), **{n: _CODE[n] for n in packages}}


def _plain(obj):
    return json.loads(json.dumps(obj, default=str))


def plan_tasks(c: Campaign) -> list[Task]:
    """Every output of the campaign as a :class:`Task`, upstream first, each marked finished or not.

    Raises :class:`CampaignError` when an output on disk was made from other inputs (or by no batch),
    naming the output and what changed, before anything runs.
    """
    from dem.estimate import check_estimate
    from dem.prepare import cached_packing_path
    from piv.frames import open_frames
    from piv.run import input_files, resolve_calibration

    out = c.output
    tasks: dict[str, Task] = {}

    def add(t: Task):
        tasks[t.key] = t

    runs = {}
    for s in c.scenes:
        for seed in s.seeds:
            sc = s.scene.replace(preparation={"seed": seed})
            where = f"{c.path} [[scene]] {s.name} seed {seed}"
            try:
                check_estimate(sc, prepare=cached_packing_path(sc) is None, run=True,
                               override="run it alone with `granflow dem run SCENE --force`")
            except ValueError as exc:
                raise CampaignError(f"{where}: {exc}") from None
            run = c.run_name(s.name, seed)
            key = f"dem/{run}.nc"
            add(Task(key, "dem", out / key, {"config": {"scene": sc.config()}, "code": _code("dem")},
                     args={"scene": sc}))
            runs[run] = key
    for v in c.videos:
        key = f"piv/{v.name}.nc"
        config = {"settings": v.settings, "options": v.options}  # not chunk_pairs: the cut changes no output
        if v.options["mask"] not in (None, "auto"):
            config["mask_digest"] = file_digest(v.options["mask"])
        where = f"{c.path} [[video]] {v.name}"
        if v.path is not None:
            try:
                src = open_frames(v.path, channel=v.options["channel"])
                files = input_files(src)
                cal = resolve_calibration(src.meta, fps=v.options["fps"], m_per_px=v.options["m_per_px"],
                                          origin_px=v.options["origin_px"],
                                          intruder_radius=v.options["intruder_radius"], where=str(v.path))
                n_frames = len(src)
                src.close()
            except (OSError, ValueError) as exc:
                raise CampaignError(f"{where}: path = {v.path}: {exc}") from None
            config["calibration"] = cal
            add(Task(key, "piv", out / key, {"config": config, "code": _code("piv"), "frames": files_record(files)},
                     args={"video": v, "frames": v.path, "n_frames": n_frames}, files=files))
        else:
            run = c.run_name(v.render, next(s for s in c.scenes if s.name == v.render).seeds[0])
            sc = tasks[runs[run]].args["scene"]
            vkey = f"video/{v.name}"
            add(Task(vkey, "render", out / vkey, {"config": {"seed": sc.preparation.seed}, "code":
                     _code("synthetic_data"), "inputs": {runs[run]: tasks[runs[run]].hash}}, deps=(runs[run],),
                     args={"seed": sc.preparation.seed}))
            n_frames = int(math.floor(sc.run.duration * sc.run.output_fps + 1e-9)) + 1  # at most
            add(Task(key, "piv", out / key, {"config": config, "code": _code("piv"),
                                             "inputs": {vkey: tasks[vkey].hash}}, deps=(vkey,),
                     args={"video": v, "frames": out / vkey, "n_frames": n_frames}))
    for cmp in c.comparisons:
        piv_key = f"piv/{cmp.piv}.nc"
        fields, labels = [piv_key], [cmp.piv]
        for sname in cmp.dem:
            for seed in next(s for s in c.scenes if s.name == sname).seeds:
                run = c.run_name(sname, seed)
                key = f"coarse/{cmp.piv}--{run}.nc"
                if key not in tasks:
                    add(Task(key, "coarse-grain", out / key,
                             {"config": {"width": cmp.width, "cutoff": 3.0}, "code": _code("dem", "compare"),
                              "inputs": {runs[run]: tasks[runs[run]].hash, piv_key: tasks[piv_key].hash}},
                             deps=(runs[run], piv_key), args={"width": cmp.width}))
                elif tasks[key].args["width"] != cmp.width:
                    raise CampaignError(f"{c.path} [[compare]] {cmp.name}: width = {cmp.width!r} differs from another "
                                        f"comparison of {cmp.piv} against {run}: give both the same width.")
                fields.append(key)
                labels.append(run)
        key = f"compare/{cmp.name}"
        add(Task(key, "compare", out / key, {"config": {"labels": labels, "pdf": cmp.pdf}, "code": _code("compare"),
                                             "inputs": {f: tasks[f].hash for f in fields}},
                 deps=tuple(fields), args={"labels": labels, "pdf": cmp.pdf}))
    order = list(tasks.values())
    for t in order:
        t.record = _plain(t.record)
    _mark_finished(c, order)
    return order


def _mark_finished(c: Campaign, tasks: list[Task]) -> None:
    """Mark the tasks whose output exists with the same record; refuse outputs made from other inputs,
    naming each first one, what changed, and the outputs made from it (to delete with it)."""
    refused: dict[str, list] = {}  # first refused output -> [why, outputs made from it]
    root: dict[str, str] = {}      # refused output -> the first refused output upstream of it (or itself)
    for t in tasks:
        if not t.marker.exists():
            continue
        old = read_record(t.record_path)
        if old is None:
            root[t.key] = t.key
            refused[t.key] = [f"{t.output} exists but was not written by a batch (no {t.record_path.name}): move it "
                              "away, or write the campaign to another output folder", []]
            continue
        if old == t.record:
            t.finished = True
            continue
        changes = config_changes(old.get("config", {}), t.record["config"])
        changes += config_changes(old.get("code", {}), t.record["code"], what="code")
        if t.files is not None:
            changes += files_changes(old.get("frames", {}), t.files)
        ups = [k for k, h in t.record.get("inputs", {}).items() if old.get("inputs", {}).get(k) != h]
        if ups and not changes and all(u in root for u in ups):
            root[t.key] = root[ups[0]]  # made from a refused output: delete it with that one
            refused[root[t.key]][1].append(str(t.output))
            continue
        changes += [f"{u} is made from other inputs now" for u in ups if u not in root]
        root[t.key] = t.key
        refused[t.key] = [f"{t.output} was made from other inputs ({'; '.join(changes or ['its record differs'])})",
                          []]
    if refused:
        texts = []
        for key, (why, made) in refused.items():
            what = str(c.output / key) + "".join(f" and {m}" for m in made)
            texts.append(f"{why}: restore them, or delete {what} to make {'them' if made else 'it'} again")
        raise CampaignError(f"{c.path}: {'; '.join(texts)}.")


# ---------------------------------------------------------------------------- task bodies
# Each runs on a Dask worker, takes plain arguments (paths, settings, the records) and returns the
# path it wrote; the single-run functions do the work. Writing tasks write their record first: an
# output is finished only when it exists beside a matching record.
class TaskError(RuntimeError):
    """A task failed: its error's type and text, sent back as plain text (a deep traceback, as a
    RecursionError's, can keep Dask from sending the error at all, and the batch would wait forever)."""


def _task(fn):
    @functools.wraps(fn)
    def run(*args):
        try:
            return fn(*args)
        except Exception as exc:  # noqa: BLE001 - every error reaches the client as one line
            err = TaskError(f"{type(exc).__name__}: {exc}")
        raise err  # outside the except block: no chained context to send

    return run


@_task
def _prepare(scene):
    from dem.prepare import prepare

    return prepare(scene)


@_task
def _dem_run(scene, output, record, packing):
    from compare.outputs import ResumeError
    from dem.run import run_impact

    output = Path(output)
    write_record(record_path(output), record)
    ckpt = output.with_name(output.name + ".parts") / "checkpoint.npz"
    try:  # an interrupted run of the same scene continues from its checkpoint, bit for bit
        run_impact(scene, output, packing=packing, resume=ckpt.exists(), fresh=not ckpt.exists())
    except ResumeError as exc:  # its parts are another scene's, never a finished output: start over
        log.warning("%s; starting it over", exc)
        run_impact(scene, output, packing=packing, fresh=True)
    return str(output)


@_task
def _render(trajectory, folder, seed, record):
    from dem.trajectory import open_trajectory
    from synthetic_data.video import render_trajectory
    from synthetic_data.workflows.demo import demo_camera

    folder = Path(folder)
    folder.parent.mkdir(parents=True, exist_ok=True)
    go_on = read_record(record_path(folder)) == record  # the frames of a killed render of the same inputs are kept
    write_record(record_path(folder), record)
    traj = open_trajectory(trajectory)
    render_trajectory(traj, demo_camera(traj), folder, seed=seed, resume=go_on, fresh=not go_on)
    return str(folder)


@_task
def _piv_plan(frames, settings, options, after=None):
    from piv.frames import open_frames
    from piv.run import prepare
    from piv.settings import PIVSettings

    opts = {k: v for k, v in options.items() if k not in ("channel", "skip_bad_frames")}
    return prepare(open_frames(frames, channel=options["channel"]), settings=PIVSettings(**settings), **opts)


@_task
def _piv_chunk(plan, index, size, skip_bad_frames):
    from piv.run import correlate_pairs

    pairs = plan.pairs[index * size:(index + 1) * size]
    return correlate_pairs(plan, pairs, bad_frames="flag" if skip_bad_frames else "raise")


@_task
def _piv_triplets(plan):
    from piv.run import correlate_pairs, triplet_pairs

    return correlate_pairs(plan, triplet_pairs(plan), step=2, bad_frames="drop")


@_task
def _piv_write(plan, triplets, chunks, output, record):
    from piv.run import write_pairs

    output = Path(output)
    output.parent.mkdir(parents=True, exist_ok=True)
    write_record(record_path(output), record)
    write_pairs(plan, [o for chunk in chunks for o in chunk], output, triplets=triplets)
    plan.source.close()
    return str(output)


@_task
def _coarse_grain(trajectory, piv, output, width, record):
    from synthetic_data.workflows.cli import coarse_grain_file

    output = Path(output)
    output.parent.mkdir(parents=True, exist_ok=True)
    write_record(record_path(output), record)
    coarse_grain_file(trajectory, output, like=piv, width=width)
    return str(output)


@_task
def _compare(fields, labels, folder, pdf, record):
    from synthetic_data.workflows.cli import compare_files

    folder = Path(folder)
    folder.parent.mkdir(parents=True, exist_ok=True)
    write_record(record_path(folder), record)
    for stale in folder.parent.glob(f".{folder.name}.new-*"):  # left by a killed task (one writer per output)
        shutil.rmtree(stale, ignore_errors=True)
    stage = staging_folder(folder)  # the report folder is replaced whole, never half-written
    try:
        compare_files(list(fields), stage, labels=list(labels), pdf=pdf)
        replace_folder(stage, folder)
    finally:
        shutil.rmtree(stage, ignore_errors=True)
    return str(folder)


# ---------------------------------------------------------------------------------- running
def _distributed():
    try:
        import distributed
    except ImportError:
        raise ImportError(f"granflow batch runs its tasks with dask.distributed, which is not installed: "
                          f"{INSTALL}.") from None
    return distributed


def _submit_all(client, tasks: list[Task], token: str) -> tuple[list, dict]:
    """Submit every unfinished task (PIV as plan, chunks, triplets and a writer); (all futures, writer
    future of each output key)."""
    futures, writers, where = [], {}, {}

    def ref(key):  # an upstream's future, or its finished output's path
        return writers.get(key, where.get(key))

    def submit(fn, *args, name):
        f = client.submit(fn, *args, key=f"{name}-{token}", pure=False)
        futures.append(f)
        return f

    prepared = {}
    for t in tasks:
        where[t.key] = str(t.output)
        if t.finished:  # its dependents read it from disk
            continue
        if t.kind == "dem":
            from dem.prepare import packing_hash

            sc = t.args["scene"]
            h = packing_hash(sc)
            if h not in prepared:
                prepared[h] = submit(_prepare, sc, name=f"prepare-{sc.name}-{h}")
            writers[t.key] = submit(_dem_run, sc, str(t.output), t.record, prepared[h], name=f"dem-{t.key}")
        elif t.kind == "render":
            writers[t.key] = submit(_render, ref(t.deps[0]), str(t.output), t.args["seed"], t.record,
                                    name=f"render-{t.key}")
        elif t.kind == "piv":
            v = t.args["video"]
            after = ref(t.deps[0]) if t.deps else None
            frames = str(t.args["frames"])
            plan = submit(_piv_plan, frames, v.settings, v.options, after, name=f"piv-plan-{t.key}")
            n_chunks = max(1, math.ceil((t.args["n_frames"] - 1) / v.chunk_pairs))
            chunks = [submit(_piv_chunk, plan, i, v.chunk_pairs, v.options["skip_bad_frames"],
                             name=f"piv-chunk-{t.key}-{i}") for i in range(n_chunks)]
            trip = submit(_piv_triplets, plan, name=f"piv-triplets-{t.key}")
            writers[t.key] = submit(_piv_write, plan, trip, chunks, str(t.output), t.record, name=f"piv-write-{t.key}")
        elif t.kind == "coarse-grain":
            writers[t.key] = submit(_coarse_grain, ref(t.deps[0]), ref(t.deps[1]), str(t.output), t.args["width"],
                                    t.record, name=f"coarse-grain-{t.key}")
        elif t.kind == "compare":
            writers[t.key] = submit(_compare, [ref(d) for d in t.deps], t.args["labels"], str(t.output),
                                    t.args["pdf"], t.record, name=f"compare-{t.key}")
    return futures, writers


def _dashboard(client, *, local: bool) -> str | None:
    import importlib.util

    if local and importlib.util.find_spec("bokeh") is None:  # the address would serve nothing
        return None
    try:
        if "dashboard" in client.scheduler_info().get("services", {}):
            return client.dashboard_link
    except Exception:  # noqa: BLE001 - a scheduler that does not say: no address to show
        pass
    return None


def run_campaign(campaign, *, output=None, scheduler: str | None = None, workers: int | None = None,
                 progress: bool = False, dry_run: bool = False) -> dict:
    """Run a campaign (a :class:`Campaign` or its file) and return what it did.

    Parameters
    ----------
    campaign : Campaign or path
        The campaign, or its TOML file (or a shipped campaign's name).
    output : path, optional
        The output folder (overrides the file's ``output``).
    scheduler : str, optional
        Address of a running Dask scheduler (``tcp://host:8786``); its workers must see the same files.
        Default: a LocalCluster of ``workers`` processes with one thread each, started and stopped here.
    workers : int, optional
        Worker processes of the LocalCluster (default the number of cores).
    progress : bool
        A tqdm bar over the tasks, and the dashboard address printed once (stderr).
    dry_run : bool
        Check the campaign and say what would run, without running it.

    Returns
    -------
    dict with ``output`` (folder), ``kept`` (outputs already finished), ``written`` (outputs made now)
    and ``failed`` ({output: error}); also written to ``OUTPUT/.granflow-batch.json``.
    Raises :class:`BatchError` when a task failed (after every other task has finished).
    """
    c = campaign if isinstance(campaign, Campaign) else load_campaign(campaign, output=output)
    tasks = plan_tasks(c)
    kept = [t.key for t in tasks if t.finished]
    todo = [t for t in tasks if not t.finished]
    summary = {"output": str(c.output), "kept": kept, "written": [], "failed": {}}
    if dry_run:
        return {**summary, "todo": [t.key for t in todo]}
    if not todo:
        log.info("%s: every output is finished (%d kept)", c.output, len(kept))
        write_record(c.output / SUMMARY, summary)
        return summary
    if workers is not None and (int(workers) != workers or workers < 1):
        raise ValueError(f"--workers {workers!r}: give a whole number of worker processes >= 1.")
    distributed = _distributed()
    c.output.mkdir(parents=True, exist_ok=True)
    cluster = None
    try:
        if scheduler is None:
            n = int(workers or os.cpu_count() or 1)
            with warnings.catch_warnings():  # "port 8787 is in use, using another": the address is printed
                warnings.simplefilter("ignore", UserWarning)
                cluster = distributed.LocalCluster(n_workers=n, threads_per_worker=1, processes=True, env=WORKER_ENV,
                                                   dashboard_address=":8787" if progress else None,
                                                   silence_logs=logging.INFO if log.isEnabledFor(logging.DEBUG)
                                                   else logging.CRITICAL)  # a failed task is reported below
            client = distributed.Client(cluster)
        else:
            try:
                client = distributed.Client(scheduler, timeout="20s")
            except (OSError, TimeoutError) as exc:
                raise OSError(f"--scheduler {scheduler}: no Dask scheduler answers there ({exc}); start one "
                              "(`dask scheduler`, then `dask worker ADDRESS --nthreads 1`) or leave "
                              "--scheduler out to run on a LocalCluster.") from None
        with client:
            _run(client, c, tasks, summary, progress, local=scheduler is None)
    finally:
        if cluster is not None:
            cluster.close()
        write_record(c.output / SUMMARY, summary)
    if summary["failed"]:
        first, msg = next(iter(summary["failed"].items()))
        raise BatchError(f"{len(summary['failed'])} of {len(todo)} outputs failed, first {first}: {msg.rstrip('.')}. "
                         f"The {len(summary['written']) + len(kept)} finished outputs are kept in {c.output}; "
                         "fix the cause and rerun to make only the rest.")
    return summary


def _run(client, c: Campaign, tasks: list[Task], summary: dict, progress: bool, local: bool) -> None:
    from tqdm import tqdm

    distributed = _distributed()
    link = _dashboard(client, local=local)
    if progress:
        print(f"granflow batch: dashboard {link}" if link else
              "granflow batch: no dashboard (pip install 'bokeh>=3.1' for one)", file=sys.stderr)
    futures, writers = _submit_all(client, tasks, uuid.uuid4().hex[:8])
    by_future = {f.key: k for k, f in writers.items()}
    bar = tqdm(total=len(futures), desc="batch", unit="task", disable=not progress)
    try:
        for f in distributed.as_completed(futures):
            bar.update(1)
            key = by_future.get(f.key)
            if key is None:
                continue
            if f.status == "finished":
                summary["written"].append(key)
                log.info("wrote %s", c.output / key)
            else:
                exc = f.exception()
                summary["failed"][key] = (str(exc) if isinstance(exc, TaskError) else f"{type(exc).__name__}: {exc}"
                                          if exc is not None else f.status)
                log.error("%s failed: %s", c.output / key, summary["failed"][key])
    except BaseException:
        client.cancel(futures)
        raise
    finally:
        bar.close()


def describe(summary: dict) -> str:
    """One line saying what a batch did."""
    if "todo" in summary:
        return (f"granflow batch: {len(summary['todo'])} outputs to make ({', '.join(summary['todo']) or 'none'}), "
                f"{len(summary['kept'])} finished, in {summary['output']}")
    return (f"granflow batch: {len(summary['written'])} outputs written, {len(summary['kept'])} already finished, "
            f"in {summary['output']}")

