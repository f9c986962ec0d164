"""Numba's on-disk cache, dropped when any source file of a package changes.

``@njit(cache=True)`` keys a kernel's cached machine code on its *own* file's modification time
and size.  A kernel that calls or inlines a kernel from another file (``piv.pair.windows`` →
``piv.pair.interpolation``, ``dem.stepper`` → ``dem.contact``) keeps its stale code when only the
other file changes, and silently runs the old physics.  :func:`drop_stale_cache` closes that hole
for a whole package: every package with kernels calls it from its ``__init__``; when the hash of
the package's sources differs from the one stamped beside the cache, the package's cache files go.

Cost: hashing a package's sources (~50 files, < 5 ms) once per import.  A read-only install
(numba then caches elsewhere) or ``NUMBA_CACHE_DIR`` (a cache keyed by full path, outside the
tree) is left alone.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
from pathlib import Path

__all__ = ["drop_stale_cache"]

STAMP = "granflow-jit-sources.sha1"


def _sources_hash(package: Path) -> str:
    h = hashlib.sha1()
    for path in sorted(package.rglob("*.py")):
        h.update(str(path.relative_to(package)).encode())
        h.update(path.read_bytes())
    return h.hexdigest()


def drop_stale_cache(package_init: str) -> bool:
    """Remove the numba cache files under the package of ``package_init`` (its ``__file__``) if its
    sources changed since the cache was written; returns whether anything was removed."""
    if os.environ.get("NUMBA_CACHE_DIR"):
        return False
    package = Path(package_init).resolve().parent
    stamp = package / "__pycache__" / STAMP
    digest = _sources_hash(package)
    try:
        if stamp.read_text() == digest:
            return False
    except OSError:
        pass                                            # first import, or the cache was deleted
    removed = False
    try:
        for cached in package.rglob("__pycache__/*.nb[ic]"):
            cached.unlink(missing_ok=True)
            removed = True
        stamp.parent.mkdir(exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=stamp.parent, prefix=f".{STAMP}.")
        with os.fdopen(fd, "w") as f:
            f.write(digest)
        os.chmod(tmp, 0o644)                            # mkstemp's 0600 would hide it from a colleague
        os.replace(tmp, stamp)                          # atomic: a concurrent import reads old or new
    except OSError:                                     # read-only install: numba caches elsewhere
        pass
    return removed
