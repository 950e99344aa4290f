"""The package's import structure: no import circle, and no module importing a layer above its own.

Every ``import`` in ``src/dualest`` (at module level or inside a function: a lazy import hides a
circle, it does not remove it) is read with ``ast`` and resolved to the module it names.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src"
PKG = SRC / "dualest"

# Lowest first; a module may import its own layer's modules and any below.
LAYERS = [
    {"_version", "errors", "choice", "schedule"},
    {"data", "sensors", "systems", "sweep"},
    {"rom", "filters"},
    {"estimators"},
    {"tuning", "evaluate", "online", "plots"},
    {"pipeline"},
    {"selection", "identifiability"},
    {"model_io"},
    {"model", "estimates_io"},
    {"study"},
    {"experiments"},
    {"cli", "__main__", ""},  # "" is the package root, dualest/__init__.py
]


def _modules() -> dict[str, Path]:
    out = {}
    for f in PKG.rglob("*.py"):
        parts = f.relative_to(SRC).with_suffix("").parts
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        out[name] = f
    return out


def _imports(name: str, path: Path, modules: dict) -> set[str]:
    """The ``dualest`` modules that ``name`` imports (``from pkg import sub`` resolves to the submodule)."""
    is_pkg = path.name == "__init__.py"
    package = name if is_pkg else name.rpartition(".")[0]
    deps = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            deps |= {a.name for a in node.names if a.name.split(".")[0] == "dualest"}
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            if target.split(".")[0] != "dualest":
                continue
            for a in node.names:
                sub = f"{target}.{a.name}"
                deps.add(sub if sub in modules else target)
    deps = {d for d in deps if d in modules}
    return deps - {name}


def _layer(module: str) -> int:
    top = module.split(".")[1] if "." in module else ""
    for i, names in enumerate(LAYERS):
        if top in names:
            return i
    raise AssertionError(f"module {module} is in no layer: add it to LAYERS")


def _graph():
    modules = _modules()
    return {m: _imports(m, p, modules) for m, p in modules.items()}


def test_every_module_is_in_a_layer():
    for m in _modules():
        _layer(m)


def test_no_module_imports_a_layer_above_its_own():
    bad = [f"{m} (layer {_layer(m)}) imports {d} (layer {_layer(d)})"
           for m, deps in _graph().items() for d in sorted(deps) if _layer(d) > _layer(m)]
    assert not bad, "\n".join(bad)


def test_no_import_circle():
    graph = _graph()
    # A package's __init__ importing its own submodules is how a package is assembled, not a circle
    # through it: the edge from a submodule to its own package's __init__ is what would close one.
    state, stack, circles = {}, [], []

    def visit(m):
        state[m] = 1
        stack.append(m)
        for d in sorted(graph[m]):
            if state.get(d) == 1:
                circles.append(stack[stack.index(d):] + [d])
            elif d not in state:
                visit(d)
        stack.pop()
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m)
    assert not circles, "import circles:\n" + "\n".join(" -> ".join(c) for c in circles)


def test_the_checker_sees_a_planted_circle(tmp_path, monkeypatch):
    """The test can fail: a two-module circle through a lazy import is found."""
    pkg = tmp_path / "dualest"
    (pkg / "rom").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "rom" / "__init__.py").write_text("")
    (pkg / "rom" / "a.py").write_text("from . import b\n")
    (pkg / "rom" / "b.py").write_text("def f():\n    from .a import x\n")
    (pkg / "pipeline.py").write_text("")
    (pkg / "errors.py").write_text("from .pipeline import run\n")
    monkeypatch.setattr(__import__(__name__), "SRC", tmp_path)
    monkeypatch.setattr(__import__(__name__), "PKG", pkg)
    with pytest.raises(AssertionError, match="rom.a -> dualest.rom.b -> dualest.rom.a"):
        test_no_import_circle()
    with pytest.raises(AssertionError, match="dualest.errors .layer 0. imports dualest.pipeline"):
        test_no_module_imports_a_layer_above_its_own()
