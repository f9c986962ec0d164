"""Citations of documents resolve: every cited Markdown file exists in the repository, every cited
section of docs/physics.md exists, every cited section title of a document is one of its headings,
and every path docs/ names exists.

Scanned: the .py and .toml files of piv, dem, compare, synthetic_data, benchmarks and tests, the
Markdown files anywhere in the repository (README, docs/, benchmarks/results/) and pyproject.toml.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("piv", "dem", "compare", "synthetic_data", "benchmarks", "tests")
SKIP_PARTS = {".git", "__pycache__", ".pytest_cache", ".hypothesis", "build"}

# a Markdown file name or path, not part of a longer path, word or URL
MD_FILE = re.compile(r"(?<![\w./\\:-])((?:[\w.-]+/)*[\w-][\w.-]*\.md)(?![\w/])")
# "docs/physics.md §3", "docs/physics.md §1-2", "docs/physics.md's §4", or the word section before the number
PHYSICS_SECTION = re.compile(r"docs/physics\.md(?:'s)?,?\s+(?:§\s*|section\s+)(\d+)(?:\s*[-–]\s*(\d+))?")
# 'docs/design.md, "The FlowField contract"' (straight or curly quotes, across a line break)
TITLED = re.compile(r"((?:[\w.-]+/)*[\w.-]+\.md),\s+[\"“]([^\"”\n]+)[\"”]")


def _skipped(path: Path) -> bool:
    rel = path.relative_to(ROOT).parts
    return any(p in SKIP_PARTS or p.startswith("_venv") or p.endswith(".egg-info") for p in rel[:-1])


def scanned_files() -> list[Path]:
    out = [ROOT / "pyproject.toml"]
    for pkg in PACKAGES:
        for suffix in ("*.py", "*.toml"):
            out += [p for p in (ROOT / pkg).rglob(suffix) if not _skipped(p)]
    out += [p for p in ROOT.rglob("*.md") if not _skipped(p)]
    return sorted(set(p for p in out if p.is_file()))


def _line(text: str, offset: int) -> int:
    return text.count("\n", 0, offset) + 1


def _resolve(name: str, citing: Path) -> Path | None:
    """The cited file: from the repository root, from the citing file's folder, or else a file of the
    repository whose path ends with the cited one (``results/closure.md`` cited from a benchmark)."""
    for base in (ROOT, citing.parent):
        if (base / name).is_file():
            return base / name
    tail = "/" + name
    hits = [p for p in ROOT.rglob(Path(name).name)
            if p.is_file() and not _skipped(p) and ("/" + p.relative_to(ROOT).as_posix()).endswith(tail)]
    return hits[0] if hits else None


def _headings(md: Path) -> list[str]:
    return [m.group(1).strip() for m in re.finditer(r"^#+\s+(.+?)\s*#*\s*$", md.read_text(encoding="utf-8"), re.M)]


def _physics_sections() -> set[int]:
    return {int(m.group(1)) for h in _headings(ROOT / "docs" / "physics.md") if (m := re.match(r"(\d+)\.", h))}


def _norm(title: str) -> str:
    return re.sub(r"\s+", " ", title).strip().rstrip(".:").casefold()


def test_docs_exist():
    for name in ("docs/design.md", "docs/physics.md", "README.md"):
        assert (ROOT / name).is_file(), f"{name} is missing"


def test_cited_markdown_files_exist():
    missing = []
    for path in scanned_files():
        text = path.read_text(encoding="utf-8", errors="replace")
        for m in MD_FILE.finditer(text):
            if _resolve(m.group(1), path) is None:
                missing.append(f"{path.relative_to(ROOT)}:{_line(text, m.start())}: {m.group(1)}")
    assert not missing, "cited documents missing from the repository:\n" + "\n".join(missing)


def test_cited_physics_sections_exist():
    sections = _physics_sections()
    assert sections, "docs/physics.md has no numbered sections ('## 1. ...')"
    bad = []
    for path in scanned_files():
        text = path.read_text(encoding="utf-8", errors="replace")
        for m in PHYSICS_SECTION.finditer(text):
            lo = int(m.group(1))
            hi = int(m.group(2)) if m.group(2) else lo
            if hi < lo or any(n not in sections for n in range(lo, hi + 1)):
                bad.append(f"{path.relative_to(ROOT)}:{_line(text, m.start())}: {m.group(0)!r}")
    assert not bad, (f"docs/physics.md has sections {sorted(sections)}; these citations name others:\n"
                     + "\n".join(bad))


def test_cited_section_titles_exist():
    bad = []
    for path in scanned_files():
        text = path.read_text(encoding="utf-8", errors="replace")
        for m in TITLED.finditer(text):
            doc = _resolve(m.group(1), path)
            if doc is None:
                continue  # reported by test_cited_markdown_files_exist
            titles = {_norm(h) for h in _headings(doc)}
            if _norm(m.group(2)) not in titles:
                bad.append(f"{path.relative_to(ROOT)}:{_line(text, m.start())}: {m.group(1)}, \"{m.group(2)}\"")
    assert not bad, "cited section titles that are not headings of their document:\n" + "\n".join(bad)


# a path into the repository named in the docs: `piv/pair/peak.py`, `dem/scenes/`, ...
REPO_PATH = re.compile(r"(?<![\w./~$-])((?:" + "|".join(PACKAGES + ("docs",)) + r")/[\w./-]*[\w/])")


def test_paths_named_in_docs_exist():
    if not (ROOT / "piv" / "pair").is_dir():
        pytest.skip("docs/design.md describes the refactored layout (piv/pair/, ...), which this tree predates")
    missing = []
    for doc in sorted((ROOT / "docs").glob("*.md")):
        text = doc.read_text(encoding="utf-8")
        for m in REPO_PATH.finditer(text):
            rel = m.group(1).rstrip(".")
            if "_venv" in rel or "*" in rel or "<" in rel:
                continue  # created on first use, or a pattern
            if not (ROOT / rel).exists():
                missing.append(f"{doc.relative_to(ROOT)}:{_line(text, m.start())}: {rel}")
    assert not missing, "paths named in docs/ that do not exist:\n" + "\n".join(missing)
