"""The layering of granflow's packages, read from the source with ``ast`` (lazy imports inside functions included).

- ``compare`` (the FlowField contract and the comparison) imports none of ``piv``, ``dem``, ``synthetic_data``;
- ``piv`` imports neither ``dem`` nor ``synthetic_data``; ``dem`` imports neither ``piv`` nor ``synthetic_data``;
- only ``synthetic_data.workflows`` (the composition layer) imports ``synthetic_data.workflows``;
- the ``synthetic_data`` library outside ``workflows`` takes from the producers only
  :data:`SYNTHETIC_FROM_PRODUCERS`;
- no package module imports the tests (nor the helpers that live beside them).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("piv", "dem", "compare", "synthetic_data")
PRODUCERS = ("piv", "dem")
WORKFLOWS = "synthetic_data.workflows"

# package -> packages it must not import
FORBIDDEN = {
    "compare": ("piv", "dem", "synthetic_data"),
    "piv": ("dem", "synthetic_data"),
    "dem": ("piv", "synthetic_data"),
}

# What the synthetic_data library (outside workflows) needs from the producers, and why:
# - piv.sidecar: synthetic_data.video writes the granflow.json sidecar that piv reads, with piv's one schema.
# compare (the shared contract: FlowFields, trajectories, atomic writes) is not a producer and stays allowed:
# synthetic_data.video renders trajectories and synthetic_data.scenes builds them through compare.trajectory,
# the schema DEM output and grain tracking (piv.grains) share.
SYNTHETIC_FROM_PRODUCERS = ("piv.sidecar",)

# modules that live in tests/ (a bare-name import of one is a test helper leaking into a package)
TEST_MODULES = ("tests",) + tuple(sorted({p.stem for p in (ROOT / "tests").rglob("*.py")} - {"__init__"}))


def _under(name: str, prefix: str) -> bool:
    return name == prefix or name.startswith(prefix + ".")


def module_name(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imports_of(source: str, module: str, *, is_package: bool = False) -> list[tuple[int, str]]:
    """Every module ``source`` imports, anywhere in it (functions too), as ``(line, absolute name)``.

    ``from M import n`` gives ``M.n`` (n may be a submodule); relative imports are resolved against
    ``module``; ``importlib.import_module("...")`` and ``__import__("...")`` with a literal count too.
    """
    package = module.split(".") if is_package else module.split(".")[:-1]
    found = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            found += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package[:len(package) - (node.level - 1)]
                base = ".".join(anchor + ([node.module] if node.module else []))
            found += [(node.lineno, f"{base}.{a.name}") for a in node.names]
        elif isinstance(node, ast.Call) and node.args and isinstance(node.args[0], ast.Constant) \
                and isinstance(node.args[0].value, str):
            f = node.func
            name = f.attr if isinstance(f, ast.Attribute) else f.id if isinstance(f, ast.Name) else ""
            if name in ("import_module", "__import__"):
                found.append((node.lineno, node.args[0].value))
    return found


def violations(module: str, imports) -> list[str]:
    """The rules ``module`` breaks with ``imports`` (from :func:`imports_of`), one line each."""
    top = module.split(".")[0]
    bad = []
    for line, name in imports:
        root = name.split(".")[0]
        if root == top and not _under(name, WORKFLOWS):
            continue
        why = None
        if root in FORBIDDEN.get(top, ()):
            why = f"{top} must not import {root}"
        elif _under(name, WORKFLOWS) and not _under(module, WORKFLOWS):
            why = f"only {WORKFLOWS} imports {WORKFLOWS}"
        elif top == "synthetic_data" and not _under(module, WORKFLOWS) and root in PRODUCERS \
                and not any(_under(name, m) for m in SYNTHETIC_FROM_PRODUCERS):
            why = f"the synthetic_data library takes from the producers only {', '.join(SYNTHETIC_FROM_PRODUCERS)}"
        elif root in TEST_MODULES:
            why = "package code must not import the tests"
        if why:
            bad.append(f"{module}:{line} imports {name}: {why}")
    return bad


def _sources():
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            yield path, module_name(path)


def test_every_package_module_keeps_the_layering():
    checked, bad = 0, []
    for path, module in _sources():
        bad += violations(module, imports_of(path.read_text(), module, is_package=path.name == "__init__.py"))
        checked += 1
    assert checked > 40, f"only {checked} modules found under {ROOT}"
    assert not bad, "import rules broken:\n" + "\n".join(bad)


def test_the_walker_sees_lazy_relative_and_dynamic_imports():
    # a real lazy import (inside a function) in the tree
    cli = ROOT / "synthetic_data" / "workflows" / "cli.py"
    assert "piv.run.run_piv" in {n for _, n in imports_of(cli.read_text(), "synthetic_data.workflows.cli")}
    src = ("import numpy\n"
           "def f():\n    from dem.run import run_impact\n"
           "def g():\n    from ..synthetic_data import workflows\n"
           "def h():\n    import importlib\n    return importlib.import_module('synthetic_data.pairs')\n"
           "from . import correlate\n")
    found = imports_of(src, "piv.fake")
    assert (3, "dem.run.run_impact") in found and (8, "synthetic_data.pairs") in found
    assert (5, "synthetic_data.workflows") in found and (9, "piv.correlate") in found
    assert violations("piv.fake", found) == [
        "piv.fake:3 imports dem.run.run_impact: piv must not import dem",
        "piv.fake:5 imports synthetic_data.workflows: piv must not import synthetic_data",
        "piv.fake:8 imports synthetic_data.pairs: piv must not import synthetic_data",
    ]


@pytest.mark.parametrize("module, name, ok", [
    ("compare.metrics", "piv.frames", False),
    ("compare.metrics", "compare.field.Grid", True),
    ("dem.run", "compare.netcdf.atomic_path", True),
    ("dem.run", "piv.sidecar.SIDECAR", False),
    ("synthetic_data.video", "piv.sidecar.write_sidecar", True),
    ("synthetic_data.video", "piv.run.run_piv", False),
    ("synthetic_data.scenes", "compare.trajectory.make_trajectory", True),
    ("synthetic_data.scenes", "dem.trajectory.make_trajectory", False),
    ("piv.grains.run", "compare.trajectory.write_trajectory", True),
    ("piv.grains.run", "dem.trajectory.write_trajectory", False),
    ("compare.steady", "compare.trajectory.open_trajectory", True),
    ("synthetic_data.scenes", "dem.run.run_impact", False),
    ("synthetic_data.render", "synthetic_data.workflows.demo.demo_camera", False),
    ("synthetic_data.workflows.cli", "synthetic_data.workflows.demo.run_demo", True),
    ("synthetic_data.workflows.demo", "piv.run.run_piv", True),
    ("piv.run", "test_sidecar.helper", False),
    ("dem.scene", "tests.compare.conftest", False),
])
def test_each_rule(module, name, ok):
    assert (violations(module, [(1, name)]) == []) is ok
