"""Plumbing shared by the benchmarks: this tree first on sys.path, paths, one-core pinning, timing, results files.

Every benchmark imports it before the granflow packages (``import _common`` resolves because a
script's own folder is on sys.path): it puts the repository root ahead of any installed granflow,
so a benchmark always measures the tree it sits in.  It holds no measurement of its own; each
benchmark keeps its procedure and statistic (fastest, median, mean) and calls these helpers for
the parts that were written again in every file.  Benchmarks import nothing from ``tests/``:
ground truth they share with the tests lives in the packages (``synthetic_data.analytic_fields``).

- paths: ``ROOT`` (the repository), ``BENCH``, ``RESULTS`` (benchmarks/results), ``WORK``
  (benchmarks/_work, git-ignored scratch);
- one core, the one way: ``pin_to_core()`` for this process, ``run_pinned(cmd)`` for a child
  (CPU affinity, as ``taskset -c 0``, and every thread pool at one thread: ``one_thread_env``);
- timing: ``time_calls`` (warm-up call timed apart -- JIT compile or cache load -- then repeats,
  wall and CPU time per call, ``.median`` / ``.fastest``), ``fresh_numba_process`` (cold-cache
  JIT time in a new process);
- results: ``machine_info`` / ``machine_line`` (CPU model, cores, affinity, load, thread count,
  Python / numpy / numba / OpenCV versions, date, commit), ``write_results`` (``results/<stem>.md``
  with the machine line, ``results/<stem>.json``), ``write_json`` / ``read_json`` (atomic),
  ``loadavg`` / ``load_text``, ``fmt_value`` (a table cell).
"""

from __future__ import annotations

import contextlib
import importlib
import json
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # ahead of an installed granflow: measure this tree
BENCH = ROOT / "benchmarks"
RESULTS = BENCH / "results"
WORK = BENCH / "_work"  # scratch (git-ignored): cached videos, resumable runs

# every thread pool a benchmark process may start: numba, OpenMP/BLAS (numpy, LAMMPS), Rust (OpenPIV)
THREAD_VARS = ("NUMBA_NUM_THREADS", "OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS",
               "RAYON_NUM_THREADS")


# -- one core ---------------------------------------------------------------------------------------

def one_thread_env(env: dict | None = None, **extra) -> dict:
    """``env`` (default ``os.environ``) copied, every thread pool at one thread, then ``extra``."""
    out = dict(os.environ if env is None else env)
    out.update({k: "1" for k in THREAD_VARS})
    out.update(extra)
    return out


def pin_to_core(cpu: int = 0) -> None:
    """Pin this process to ``cpu`` (like ``taskset -c 0``) and keep numba/BLAS/cv2 single-threaded.

    The thread variables are only defaulted: a caller's explicit setting wins (and reaches the
    pools only if they have not started yet, so call this before importing the packages).
    """
    for k in THREAD_VARS:
        os.environ.setdefault(k, "1")
    if hasattr(os, "sched_setaffinity"):
        with contextlib.suppress(OSError):
            os.sched_setaffinity(0, {cpu})
    try:
        import cv2

        cv2.setNumThreads(1)
    except ImportError:
        pass


def run_pinned(cmd, cpu: int | None = 0, *, env: dict | None = None, **kwargs) -> subprocess.CompletedProcess:
    """``subprocess.run(cmd, env=env, **kwargs)`` with the child on core ``cpu``: ``taskset -c CPU``
    (Linux; elsewhere the affinity is left as it is) and ``one_thread_env(env)``.  ``cpu=None``:
    not pinned, ``env`` passed unchanged (``None``: this process's environment)."""
    cmd = [str(c) for c in cmd]
    if cpu is None:
        return subprocess.run(cmd, env=env, **kwargs)
    if sys.platform.startswith("linux") and shutil.which("taskset"):
        cmd = ["taskset", "-c", str(cpu), *cmd]
    return subprocess.run(cmd, env=one_thread_env(env), **kwargs)


# -- timing -----------------------------------------------------------------------------------------

class Timed(NamedTuple):
    """What ``time_calls`` measured: seconds per timed call and the warm-up call apart."""

    result: Any  # the last call's return value (the warm-up's when no call was timed)
    wall: np.ndarray  # wall-clock seconds per timed call
    cpu: np.ndarray  # CPU seconds per timed call (the clock given to time_calls)
    first: float  # wall seconds of the warm-up call: JIT compile or cache load, plus one run (nan: none)

    @property
    def median(self) -> float:
        return float(np.median(self.wall))

    @property
    def fastest(self) -> float:  # other tenants of a shared machine only ever add time
        return float(np.min(self.wall))

    @property
    def cpu_median(self) -> float:
        return float(np.median(self.cpu))

    @property
    def cpu_fastest(self) -> float:
        return float(np.min(self.cpu))


def time_calls(fn, repeats: int, *, warm: bool = True, cpu_clock=time.process_time) -> Timed:
    """``repeats`` timed calls of ``fn()`` after one warm-up call (JIT compile or cache load, caches
    hot), timed apart as ``first``; ``cpu_clock``: process or thread CPU time, which contention for
    the core does not inflate.  ``warm=False``: no warm-up call (the caller warmed up otherwise)."""
    result, first = None, float("nan")
    if warm:
        t = time.perf_counter()
        result = fn()
        first = time.perf_counter() - t
    wall, cpu = [], []
    for _ in range(repeats):
        c, t = cpu_clock(), time.perf_counter()
        result = fn()
        wall.append(time.perf_counter() - t)
        cpu.append(cpu_clock() - c)
    return Timed(result, np.array(wall), np.array(cpu), first)


def fresh_numba_process(script: str, args=(), *, runs: int = 1, pin: int | None = None) -> list[list[float]]:
    """Run ``python -c script *args`` ``runs`` times, each in a fresh process, all sharing one empty
    numba cache (the first run compiles, later ones load what it cached), with this tree and
    benchmarks/ first on PYTHONPATH; return the floats each run printed.  ``pin``: a CPU to pin the
    runs to, one thread per pool (``run_pinned``; None: the environment as it is)."""
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache, PYTHONPATH=os.pathsep.join([str(ROOT), str(BENCH)]))
        cmd = [sys.executable, "-c", script, *map(str, args)]
        out = []
        for _ in range(runs):
            p = run_pinned(cmd, pin, env=env, capture_output=True, text=True, check=True)
            out.append([float(v) for v in p.stdout.split()])
    return out


# -- machine and results ----------------------------------------------------------------------------

def loadavg() -> list[float]:
    """The 1, 5 and 15 min load averages, rounded to 0.01 (the machine is shared: record it)."""
    return [round(x, 2) for x in os.getloadavg()]


def load_text(values) -> str:
    """Load averages as the tables print them: ``(0.51, 0.62, 0.7)``."""
    return str(tuple(round(x, 2) for x in values))


def _cpu_model() -> str:
    with contextlib.suppress(OSError):
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    return platform.processor() or platform.machine()


def _version(module: str) -> str | None:
    try:
        return getattr(importlib.import_module(module), "__version__", "?")
    except ImportError:
        return None


def _commit() -> str | None:
    with contextlib.suppress(OSError, subprocess.CalledProcessError):
        out = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"], capture_output=True,
                             text=True, check=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(ROOT), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, check=True).stdout.strip()
        return out + ("+changes" if dirty else "")
    return None


def machine_info() -> dict:
    """What a figure depends on besides the code: CPU model, cores, the CPUs this process may use,
    load, numba threads, Python / numpy / numba / OpenCV versions, date (UTC) and commit."""
    return {"cores": os.cpu_count(), "cpu_model": _cpu_model(),
            "cpu_affinity": sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None,
            "loadavg": loadavg(), "numba_threads": os.environ.get("NUMBA_NUM_THREADS", "unset"),
            "python": platform.python_version(), "numpy": np.__version__, "numba": _version("numba"),
            "opencv": _version("cv2"), "date_utc": time.strftime("%Y-%m-%d %H:%M:%S", time.gmtime()),
            "commit": _commit()}


def machine_line(info: dict) -> str:
    """``machine_info()`` as the line under a results table."""
    return (f"Machine: {info['cores']} cores ({info['cpu_model']}), this process allowed CPUs "
            f"{info['cpu_affinity']}; load average {', '.join(f'{v:.2f}' for v in info['loadavg'])} when "
            f"written; NUMBA_NUM_THREADS={info['numba_threads']}; Python {info['python']}, numpy "
            f"{info.get('numpy')}, numba {info.get('numba')}, OpenCV {info.get('opencv')}; "
            f"{info.get('date_utc', '?')} UTC, commit {info.get('commit')}.")


def fmt_value(x, fmt: str) -> str:
    """``fmt.format(x)``, or "-" for None and non-finite floats (a table cell)."""
    if x is None or (isinstance(x, float) and not np.isfinite(x)):
        return "-"
    return fmt.format(x)


def read_json(path, default=None):
    """The JSON in ``path``, or ``default`` ({} when not given) if there is no such file."""
    path = Path(path)
    return json.loads(path.read_text()) if path.exists() else ({} if default is None else default)


def write_json(path, data, *, indent=1, default=None) -> Path:
    """Write ``data`` as JSON atomically (a temporary file, then a rename: parallel invocations and
    an interrupted run never leave half a file); makes the folder."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=indent, default=default))
    tmp.replace(path)
    return path


def write_results(stem: str, lines, data=None, *, indent=1, default=None, machine: dict | None = None,
                  results: Path | None = None) -> str:
    """``results/<stem>.md`` from ``lines`` and, if ``data`` is given, ``results/<stem>.json``; returns the
    markdown.  ``machine``: ``machine_info()`` when the figures were just measured (its line goes
    under the table, and into a dict ``data`` as ``"machine"`` unless it has one), or the saved
    ``data["machine"]`` when a table is rewritten from its JSON; None: no machine line.
    ``results``: another folder (a partial run that must not overwrite the table)."""
    results = RESULTS if results is None else Path(results)
    results.mkdir(parents=True, exist_ok=True)
    if data is not None:
        if machine is not None and isinstance(data, dict):
            data.setdefault("machine", machine)
        write_json(results / f"{stem}.json", data, indent=indent, default=default)
    lines = list(lines)
    if machine is not None:
        while lines and not lines[-1]:
            lines.pop()
        lines += ["", machine_line(machine)]
    text = "\n".join(lines)
    (results / f"{stem}.md").write_text(text + "\n")
    return text
