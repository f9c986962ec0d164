"""The numba cache of a package goes when any of its sources changes, and stays otherwise."""

from compare.jit_cache import STAMP, drop_stale_cache


def _package(tmp_path):
    pkg = tmp_path / "pkg"
    (pkg / "sub" / "__pycache__").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "sub" / "kernel.py").write_text("x = 1\n")
    (pkg / "sub" / "__pycache__" / "kernel.f-1.py311.nbi").write_bytes(b"index")
    (pkg / "sub" / "__pycache__" / "kernel.f-1.py311.1.nbc").write_bytes(b"code")
    return pkg


def _cached(pkg):
    return sorted(p.name for p in pkg.rglob("*.nb[ic]"))


def test_cache_dropped_only_when_a_source_changes(tmp_path, monkeypatch):
    monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)
    pkg = _package(tmp_path)
    assert drop_stale_cache(str(pkg / "__init__.py"))          # no stamp yet: unknown sources
    assert _cached(pkg) == [] and (pkg / "__pycache__" / STAMP).exists()

    (pkg / "sub" / "__pycache__" / "kernel.f-1.py311.nbi").write_bytes(b"index")   # numba recompiles
    assert not drop_stale_cache(str(pkg / "__init__.py"))      # same sources: the cache stays
    assert _cached(pkg) == ["kernel.f-1.py311.nbi"]

    (pkg / "sub" / "kernel.py").write_text("x = 2\n")          # a callee's file edited
    assert drop_stale_cache(str(pkg / "__init__.py"))
    assert _cached(pkg) == []


def test_user_cache_dir_left_alone(tmp_path, monkeypatch):
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path / "elsewhere"))
    pkg = _package(tmp_path)
    assert not drop_stale_cache(str(pkg / "__init__.py"))
    assert len(_cached(pkg)) == 2
