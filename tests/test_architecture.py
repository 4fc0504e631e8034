"""The package's import graph (docs/ARCHITECTURE.md): no cycles, studies never reach the optimiser, and
every module imports only its own layer or the layers below. Reads the sources (AST), imports nothing."""

from __future__ import annotations

import ast
import functools
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parent.parent / "reflexjax"

#: layers from the bottom up; a module may import its own layer and the layers below it
LAYERS: dict[str, tuple[str, ...]] = {
    "base": ("reflexjax", "errors", "runfolder", "progress", "gait"),
    "model core": ("muscle", "delay", "spinal", "supraspinal", "params", "metabolic"),
    "world": ("body", "dynamics", "ground", "terrain", "scenario", "sensors", "config"),
    "rollout": ("rollout", "cost"),
    "evaluation": ("evaluate",),
    "studies": ("studies",),
    "optimiser": ("checkpoint", "optimize", "sweep"),
    "command line": ("cli",),
}
#: modules that must never import the optimiser (they sit below it)
NO_OPTIMIZER = ("evaluate", "studies")
OPTIMIZER = ("optimize", "sweep")


def _name(path: Path) -> str:
    """``reflexjax/studies/push.py`` → ``studies.push``; ``reflexjax/__init__.py`` → ``reflexjax``."""
    parts = path.relative_to(PKG).with_suffix("").parts
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts) or "reflexjax"


def _imports(path: Path, modules: set[str]) -> set[str]:
    """Every ``reflexjax`` module ``path`` imports, at module level or inside a function."""
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        names: list[str] = []
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level > 0:
            raise AssertionError(f"{path}: relative import (use absolute reflexjax imports)")
        for n in names:
            if n == "reflexjax":
                out.add("reflexjax")
            elif n.startswith("reflexjax."):
                mod = n.removeprefix("reflexjax.")
                if mod in modules:
                    out.add(mod)
    out.discard(_name(path))
    return out


@functools.cache
def import_graph() -> dict[str, frozenset[str]]:
    """Module → the package modules it imports (names relative to ``reflexjax``)."""
    files = sorted(PKG.rglob("*.py"))
    modules = {_name(f) for f in files}
    return {_name(f): frozenset(_imports(f, modules)) for f in files}


def _layer(mod: str) -> int:
    top = mod.split(".")[0]
    for i, members in enumerate(LAYERS.values()):
        if mod in members or top in members:
            return i
    raise AssertionError(f"reflexjax/{mod}: in no layer of tests/test_architecture.py (add it, and to ARCHITECTURE.md)")


def _cycle(graph: dict[str, frozenset[str]] | dict[str, set[str]]) -> list[str] | None:
    """One import cycle of ``graph`` (a package's import of its own modules counts), or None."""
    state: dict[str, int] = {}  # 1 = on the path, 2 = done
    path: list[str] = []

    def visit(m: str) -> list[str] | None:
        state[m] = 1
        path.append(m)
        for d in sorted(graph.get(m, ())):
            if state.get(d) == 1 and not (m.startswith(f"{d}.") or d == "reflexjax"):
                return path[path.index(d) :] + [d]
            if d not in state and (found := visit(d)):
                return found
        path.pop()
        state[m] = 2
        return None

    for m in sorted(graph):
        if m not in state and (found := visit(m)):
            return found
    return None


def test_every_module_has_a_layer():
    for mod in import_graph():
        _layer(mod)


def test_no_import_cycle():
    cycle = _cycle(import_graph())
    assert cycle is None, "import cycle: " + " -> ".join(cycle or [])


def test_studies_do_not_import_the_optimizer():
    bad = [
        f"{m} imports {d}"
        for m, deps in import_graph().items()
        if m.split(".")[0] in NO_OPTIMIZER
        for d in deps
        if d.split(".")[0] in OPTIMIZER
    ]
    assert not bad, bad


def test_layers():
    bad = [
        f"{m} ({list(LAYERS)[_layer(m)]}) imports {d} ({list(LAYERS)[_layer(d)]})"
        for m, deps in import_graph().items()
        for d in deps
        if _layer(d) > _layer(m)
    ]
    assert not bad, bad


def test_module_table_lists_every_module():
    """docs/ARCHITECTURE.md's module table has a row for every module of the package."""
    doc = (PKG.parent / "docs" / "ARCHITECTURE.md").read_text(encoding="utf-8")
    rows = {line.split("|")[1].strip().strip("`") for line in doc.splitlines() if line.startswith("| `")}
    missing = [str(f.relative_to(PKG)) for f in sorted(PKG.rglob("*.py")) if str(f.relative_to(PKG)) not in rows]
    assert not missing, missing


@pytest.mark.parametrize(
    "source, expect",
    [
        ({"a": {"b"}, "b": {"a"}}, ["a", "b", "a"]),
        ({"a": {"b"}, "b": {"c"}, "c": set()}, None),
    ],
)
def test_cycle_finder(source, expect):
    assert _cycle(source) == expect
