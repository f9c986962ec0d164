"""What a run may write, and when: ``-o`` checks, one writer per output (a lock file), fingerprints
of a run's inputs so a resume continues only the run it was, and folders replaced whole.

Shared by ``piv`` and ``dem`` (and the ``synthetic_data`` workflows): every long-running command

- checks its output first (:func:`check_output`): not one of its inputs, not a folder where a file
  is written (nor a file where a folder is);
- holds :func:`output_lock` for the run: ``OUT.lock`` beside the output, created with O_EXCL,
  naming the process, host and start time; a lock left by a process that died is taken over;
- keeps its unfinished work beside the output with a record of what made it
  (:func:`write_record`: the settings, the code, :func:`files_record` of the input files), and on
  resume lists what changed (:func:`config_changes`, :func:`files_changes`) instead of mixing runs.

Errors are :class:`OutputError` (a ``ValueError``: the command line prints it as one line).
"""

from __future__ import annotations

import contextlib
import datetime
import fcntl
import hashlib
import json
import logging
import os
import shutil
import socket
import sys
import tempfile
import time
from pathlib import Path

from compare.netcdf import atomic_path, current_umask

__all__ = ["OutputError", "LockedError", "ResumeError", "check_output", "output_lock", "file_digest",
           "files_record", "add_samples", "files_changes", "config_changes", "code_digest", "read_record",
           "write_record", "staging_folder", "replace_folder"]

log = logging.getLogger(__name__)

SAMPLE_BYTES = 1 << 20  # bytes hashed at each of the start, middle and end of a large file


class OutputError(ValueError):
    """An output that must not be written (it is an input, the wrong kind, or another run's)."""


class LockedError(OutputError):
    """Another process is writing this output."""


class ResumeError(OutputError):
    """``--resume`` with inputs, settings or code other than those of the run being resumed."""


# --------------------------------------------------------------------------------- -o
def _same(a: Path, b: Path) -> bool:
    try:
        if a.exists() and b.exists():
            return os.path.samefile(a, b)
    except OSError:
        pass
    return a.resolve() == b.resolve()


def check_output(path, *, kind: str = "file", inputs=(), flag: str = "-o") -> Path:
    """Refuse an output that is one of the ``inputs`` or the wrong kind of thing on disk.

    ``kind`` is "file" or "folder"; ``inputs`` is an iterable of ``(description, path)`` (None
    paths skipped), e.g. ``[("mask file", "mask.png")]``.  Raises :class:`OutputError` naming both.
    """
    path = Path(path)
    for desc, p in inputs:
        if p is not None and _same(path, Path(p)):
            raise OutputError(f"{flag} {path} is the {desc} {p}: the run would overwrite its own input; "
                              f"write to another {kind}.")
    if kind == "file" and path.is_dir():
        raise OutputError(f"{flag} {path} is an existing folder, but this writes one file: give a file name "
                          f"(e.g. {path / 'out.nc'}).")
    if kind == "folder" and path.exists() and not path.is_dir():
        raise OutputError(f"{flag} {path} is an existing file, but this writes a folder: give a new folder name "
                          "(or one this command wrote before).")
    return path


def _named(path) -> Path:
    """``path``, absolute when it has no name of its own (".", "..", "/x/.."), so that siblings can be named."""
    path = Path(path)
    return path.resolve() if path.name in ("", ".", "..") else path


# ------------------------------------------------------------------------------- locks
_HELD: dict[int, Path] = {}  # fd -> lock file, closed in forked children so a dead parent's lock is free


def _close_in_child():
    for fd in list(_HELD):
        with contextlib.suppress(OSError):
            os.close(fd)
    _HELD.clear()


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_close_in_child)


def _read_lock(lock: Path) -> dict | None:
    try:
        info = json.loads(lock.read_text())
        return info if isinstance(info, dict) and isinstance(info.get("pid"), int) else None
    except (OSError, ValueError):
        return None


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _break_if_stale(lock: Path, info: dict | None) -> bool:
    """Remove ``lock`` if the process that made it is gone (this host only); True if it is gone now."""
    if info is not None and info.get("host") != socket.gethostname():
        return False  # another machine's process: only its owner can tell
    try:
        fd = os.open(lock, os.O_RDONLY | os.O_NOFOLLOW | os.O_CLOEXEC)
    except FileNotFoundError:
        return True
    except OSError:
        return False
    try:
        try:  # the owner holds an flock for the whole run: free means no live owner
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            free = True
        except BlockingIOError:
            return False
        except OSError:  # no flock here (some network filesystems): the pid alone decides
            free = info is not None and not _pid_alive(info["pid"])
        if info is None:  # being created this instant, or its writer died before writing it
            free = free and time.time() - os.fstat(fd).st_mtime > 10.0
        if not free:
            return False
        try:
            if os.fstat(fd).st_ino != os.lstat(lock).st_ino:
                return True  # someone replaced it meanwhile: look again
        except FileNotFoundError:
            return True
        os.unlink(lock)
        log.warning("%s: removed a stale lock of process %s (no longer running)", lock,
                    info.get("pid") if info else "?")
        return True
    finally:
        os.close(fd)


def _locked_message(path: Path, lock: Path, info: dict | None) -> str:
    if info is None:
        return (f"{path} is being written by another process ({lock} exists); wait for it or remove {lock} "
                "if no granflow run is writing it.")
    where = "" if info.get("host") == socket.gethostname() else f" on {info.get('host')}"
    return (f"{path} is being written by process {info['pid']}{where} (started {info.get('started', '?')}); "
            f"wait for it or remove {lock} if it is dead.")


@contextlib.contextmanager
def output_lock(path):
    """Hold ``path.lock`` (beside ``path``) while the block runs; :class:`LockedError` if another
    live process holds it.  The lock file holds the pid, host, start time and command."""
    path = _named(path)
    lock = path.with_name(path.name + ".lock")
    lock.parent.mkdir(parents=True, exist_ok=True)
    for _ in range(5):
        try:
            fd = os.open(lock, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_CLOEXEC, 0o666)
        except FileExistsError:
            info = _read_lock(lock)
            if _break_if_stale(lock, info):
                continue
            raise LockedError(_locked_message(path, lock, info)) from None
        break
    else:
        raise LockedError(f"{lock}: could not take the lock (other runs keep creating it); try again.")
    try:
        with contextlib.suppress(OSError):
            fcntl.flock(fd, fcntl.LOCK_EX)  # blocks only while a stale-lock check looks at it
        info = {"pid": os.getpid(), "host": socket.gethostname(),
                "started": datetime.datetime.now().astimezone().isoformat(timespec="seconds"),
                "command": " ".join(sys.argv)}
        os.write(fd, json.dumps(info).encode())
        os.fsync(fd)
    except BaseException:
        os.close(fd)
        with contextlib.suppress(OSError):
            os.unlink(lock)
        raise
    _HELD[fd] = lock
    try:
        yield lock
    finally:
        _HELD.pop(fd, None)
        with contextlib.suppress(OSError):
            if os.fstat(fd).st_ino == os.lstat(lock).st_ino:
                os.unlink(lock)
        os.close(fd)


# ------------------------------------------------------------------------ fingerprints
def file_digest(path) -> str:
    """sha256 of a file's size and bytes: the whole file up to 3 MiB, else 1 MiB at its start, middle and end."""
    path = Path(path)
    h = hashlib.sha256()
    size = path.stat().st_size
    h.update(str(size).encode())
    with open(path, "rb") as fh:
        if size <= 3 * SAMPLE_BYTES:
            h.update(fh.read())
        else:
            for at in (0, (size - SAMPLE_BYTES) // 2, size - SAMPLE_BYTES):
                fh.seek(at)
                h.update(fh.read(SAMPLE_BYTES))
    return h.hexdigest()[:20]


def files_record(paths, *, samples=None) -> dict:
    """Names and sizes of the input files in order, and the content digests of a few of them
    (``samples``: indices, default the first, middle and last): fast on thousands of frames,
    and a different input of the same shape differs in its sampled bytes."""
    paths = [Path(p) for p in paths]
    n = len(paths)
    if samples is None:
        samples = sorted({0, n // 2, n - 1}) if n else []
    return {"names": [p.name for p in paths], "sizes": [p.stat().st_size for p in paths],
            "digests": {str(int(i)): file_digest(paths[int(i)]) for i in samples}}


def add_samples(record: dict, paths, indices) -> dict:
    """Add the content digests of ``paths[i]`` for ``indices`` to a :func:`files_record`."""
    paths = [Path(p) for p in paths]
    for i in indices:
        if 0 <= int(i) < len(paths):
            record["digests"][str(int(i))] = file_digest(paths[int(i)])
    return record


def files_changes(old: dict, paths, *, upto: int | None = None, what: str = "frames") -> list[str]:
    """How the files ``paths`` differ from the record ``old``, looking only at indices <= ``upto``
    (the inputs a resumed run has already used; later ones may have been fixed meanwhile)."""
    paths = [Path(p) for p in paths]
    names, sizes = old.get("names", []), old.get("sizes", [])
    if len(names) != len(paths):
        return [f"{what}: {len(names)} file(s) in the run being resumed, {len(paths)} now"]
    last = len(paths) - 1 if upto is None else min(int(upto), len(paths) - 1)
    for i in range(last + 1):
        if i >= len(names) or paths[i].name != names[i]:
            return [f"{what} differ from the run being resumed ({names[i] if i < len(names) else '?'} -> "
                    f"{paths[i].name})"]
        if paths[i].stat().st_size != sizes[i]:
            return [f"{what} differ from the run being resumed ({paths[i].name}: {sizes[i]} -> "
                    f"{paths[i].stat().st_size} bytes)"]
    for key, digest in sorted(old.get("digests", {}).items(), key=lambda kv: int(kv[0])):
        i = int(key)
        if i <= last and file_digest(paths[i]) != digest:
            return [f"{what} differ from the run being resumed ({paths[i].name})"]
    return []


def _flat(d, prefix=""):
    out = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict) and v:
            out.update(_flat(v, key + "."))
        else:
            out[key] = v
    return out


def _show(v) -> str:
    return "(none)" if v is None else json.dumps(v, default=str) if not isinstance(v, str) else v


def config_changes(old: dict, new: dict, *, what: str = "") -> list[str]:
    """``["what key old -> new", ...]`` for every leaf of two nested JSON-able dicts that differs."""
    a, b = _flat(json.loads(json.dumps(old, default=str))), _flat(json.loads(json.dumps(new, default=str)))
    lead = f"{what} " if what else ""
    return [f"{lead}{k} {_show(a.get(k))} -> {_show(b.get(k))}" for k in sorted(set(a) | set(b))
            if a.get(k) != b.get(k)]


def code_digest(package_dir, *, exclude=()) -> str:
    """Short sha1 of a package's Python sources (its code version for resumes: a run is continued
    bit for bit only by the code that started it), leaving out the sub-folders named in ``exclude``."""
    package = Path(package_dir)
    h = hashlib.sha1()
    for p in sorted(package.rglob("*.py")):
        if p.relative_to(package).parts[0] in exclude:
            continue
        h.update(str(p.relative_to(package)).encode())
        h.update(p.read_bytes())
    return h.hexdigest()[:12]


def read_record(path) -> dict | None:
    """The JSON record at ``path``, or None if there is none; :class:`OutputError` if unreadable."""
    path = Path(path)
    if not path.exists():
        return None
    try:
        rec = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise OutputError(f"{path}: the record of the run being resumed is unreadable ({exc}); pass --fresh "
                          "to start over.") from exc
    if not isinstance(rec, dict):
        raise OutputError(f"{path}: the record of the run being resumed is not a JSON object; pass --fresh "
                          "to start over.")
    return rec


def write_record(path, record: dict) -> Path:
    """Write a JSON record atomically."""
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(record, indent=1, default=str))
    return Path(path)


# ----------------------------------------------------------------------- whole folders
def staging_folder(folder) -> Path:
    """A new empty folder beside ``folder`` (unpredictable name, made with the umask's mode) to
    build a replacement for it in; :func:`replace_folder` puts it in place."""
    folder = _named(folder)
    folder.parent.mkdir(parents=True, exist_ok=True)
    stage = Path(tempfile.mkdtemp(prefix=f".{folder.name}.new-", dir=folder.parent))
    os.chmod(stage, 0o777 & ~current_umask())
    return stage


def replace_folder(stage, folder) -> Path:
    """Put the folder ``stage`` in the place of ``folder`` (whose old content is removed after).

    Two renames: should the process die between them, the old content is in ``.NAME.old-*``.
    """
    stage, folder = Path(stage), _named(folder)
    if not folder.exists():
        os.rename(stage, folder)
        return folder
    old = Path(tempfile.mkdtemp(prefix=f".{folder.name}.old-", dir=folder.parent))
    os.rename(folder, old)  # onto the empty folder mkdtemp made
    os.rename(stage, folder)
    shutil.rmtree(old, ignore_errors=True)
    return folder
