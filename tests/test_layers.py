"""The package's layers, read from the code's own imports: downward only, and no module imports one that
imports it back (lazy imports inside functions and imports for type checking count too)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parents[1] / "src" / "ecocruise"
#: Lowest first; a layer may import the ones before it (``plant`` and ``optimal`` are side by side).
LAYERS = ("model", ("plant", "optimal"), "control", "tuning", "evaluation", "interop", "cli")
RANK = {name: i for i, layer in enumerate(LAYERS) for name in ((layer,) if isinstance(layer, str) else layer)}


def _module_name(path: Path) -> str:
    parts = path.relative_to(PKG.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports(path: Path) -> set[str]:
    """Every ecocruise module that ``path`` imports, at any depth of its code."""
    name = _module_name(path)
    package = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[:len(base) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            if not mod.startswith("ecocruise"):
                continue
            # ``from . import _x`` imports the module _x, not what the package's face holds
            subs = {f"{mod}.{a.name}" for a in node.names}
            out.update(subs if subs <= _ALL else {mod})
        elif isinstance(node, ast.Import):
            out.update(a.name for a in node.names if a.name.startswith("ecocruise"))
    return {m for m in out if m in _ALL and m != name}


_ALL = {_module_name(p) for p in PKG.rglob("*.py")}
MODULES = {_module_name(p): p for p in sorted(PKG.rglob("*.py"))}
GRAPH = {m: _imports(p) for m, p in MODULES.items()}


def _layer(module: str) -> str | None:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 and parts[1] in RANK else None


def test_every_module_lives_in_a_layer_or_is_a_private_helper() -> None:
    loose = [m for m in MODULES if _layer(m) is None and m not in ("ecocruise", "ecocruise.__main__")
             and not m.split(".")[-1].startswith("_")]
    assert loose == []


def test_imports_only_go_downward() -> None:
    upward = []
    for m, deps in GRAPH.items():
        here = _layer(m)
        for d in deps:
            there = _layer(d)
            if here is None:
                # the private helpers below every layer import no layer; the package's face may import any
                if m not in ("ecocruise", "ecocruise.__main__") and there is not None:
                    upward.append((m, d))
            elif there is not None and RANK[there] > RANK[here]:
                upward.append((m, d))
            elif there is not None and there != here and RANK[there] == RANK[here]:
                upward.append((m, d))  # plant and optimal know nothing of each other
    assert upward == []


def test_no_module_imports_one_that_imports_it_back() -> None:
    # Tarjan's strongly connected components: any component of two or more modules is a circle.
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    circles: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in GRAPH[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                circles.append(sorted(comp))

    for v in GRAPH:
        if v not in index:
            visit(v)
    assert circles == []


@pytest.mark.parametrize("path", sorted(PKG.rglob("*.py")), ids=lambda p: str(p.relative_to(PKG)))
def test_no_module_passes_a_thousand_lines(path: Path) -> None:
    assert len(path.read_text().splitlines()) <= 1000


def test_the_public_api_resolves_and_each_face_exports_what_it_lists() -> None:
    import importlib

    import ecocruise

    missing = [n for n in ecocruise.__all__ if not hasattr(ecocruise, n)]
    for layer in RANK:
        face = importlib.import_module(f"ecocruise.{layer}")
        missing += [f"{layer}.{n}" for n in face.__all__ if not hasattr(face, n)]
        assert face.__doc__ and "import" in face.__doc__.lower(), f"ecocruise.{layer} must say what it may import"
    assert missing == []


@pytest.mark.parametrize("path", sorted((PKG.parents[1] / "examples").glob("*.py")), ids=lambda p: p.name)
def test_the_examples_import_what_exists(path: Path) -> None:
    import importlib

    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("ecocruise"):
            module = importlib.import_module(node.module)
            assert all(hasattr(module, a.name) for a in node.names), (node.module, [a.name for a in node.names])
        elif isinstance(node, ast.Import):
            for a in node.names:
                if a.name.startswith("ecocruise"):
                    importlib.import_module(a.name)
