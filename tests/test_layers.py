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


# ---------------------------------------------------------------------------------------------------
# The vehicle is always passed: no default vehicle below the evaluation layer
# ---------------------------------------------------------------------------------------------------

#: The layers whose functions and dataclasses take the vehicle without a default.
NO_VEHICLE_DEFAULT_LAYERS = ("model", "plant", "optimal", "control", "tuning")
#: Modules not checked (none: every module of those layers is).
NO_VEHICLE_DEFAULT_EXCLUDED: set[str] = set()
#: The configuration fields, built with no arguments, whose default is the built-in registry's paper vehicle
#: (``field(default_factory=...)`` reading ``builtin_vehicle("paper-escape")``); a factory anywhere else fails.
REGISTRY_DEFAULTS = {("ecocruise.tuning._dataset_units", "DatasetSpec", "params")}
#: Calls that build a built-in vehicle (``VehicleParams()`` is the paper's car).
_VEHICLE_BUILDERS = {"VehicleParams", "ford_escape_2015", "builtin_vehicle", "load_vehicle"}


def _name(node: ast.AST) -> str | None:
    """The name a Name or an Attribute ends with (``FORD_ESCAPE_2015``, ``model.FORD_ESCAPE_2015``)."""
    return node.id if isinstance(node, ast.Name) else node.attr if isinstance(node, ast.Attribute) else None


def _names_a_vehicle(expr: ast.AST) -> bool:
    """Whether ``expr`` mentions ``FORD_ESCAPE_2015`` or calls a builder of a built-in vehicle, at any depth."""
    return any(_name(n) == "FORD_ESCAPE_2015" or (isinstance(n, ast.Call) and _name(n.func) in _VEHICLE_BUILDERS)
               for n in ast.walk(expr))


def _reads_the_registry(factory: ast.AST) -> bool:
    """Whether a ``default_factory`` builds its vehicle with ``builtin_vehicle`` and names no constant."""
    nodes = list(ast.walk(factory))
    return (any(isinstance(n, ast.Call) and _name(n.func) == "builtin_vehicle" for n in nodes)
            and not any(_name(n) == "FORD_ESCAPE_2015" for n in nodes))


def _vehicle_defaults(tree: ast.AST, module: str) -> list[str]:
    """``module:line what`` for every default of a function (lambdas included) or a class field that is a vehicle."""
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef | ast.Lambda):
            a = node.args
            named = a.posonlyargs + a.args
            pairs = [*zip(named[len(named) - len(a.defaults):], a.defaults, strict=True),
                     *((k, d) for k, d in zip(a.kwonlyargs, a.kw_defaults, strict=True) if d is not None)]
            name = getattr(node, "name", "<lambda>")
            found += [f"{module}:{d.lineno} {name}({arg.arg}=...)" for arg, d in pairs if _names_a_vehicle(d)]
        elif isinstance(node, ast.ClassDef):
            for stmt in node.body:
                if not (isinstance(stmt, ast.AnnAssign) and isinstance(stmt.target, ast.Name) and stmt.value):
                    continue
                value = stmt.value
                keywords = value.keywords if isinstance(value, ast.Call) and _name(value.func) == "field" else []
                factory = [k.value for k in keywords if k.arg == "default_factory"]
                if factory and (module, node.name, stmt.target.id) in REGISTRY_DEFAULTS:
                    rest = [k.value for k in keywords if k.arg != "default_factory"]
                    if _reads_the_registry(factory[0]) and not any(_names_a_vehicle(v) for v in rest):
                        continue  # the sanctioned registry default of a configuration object
                # a builder itself as the factory (``default_factory=VehicleParams``) builds a built-in too
                if _names_a_vehicle(value) or any(_name(f) in _VEHICLE_BUILDERS for f in factory):
                    found.append(f"{module}:{stmt.lineno} {node.name}.{stmt.target.id}")
    return found


def test_no_function_or_dataclass_below_the_evaluation_layer_defaults_to_a_vehicle() -> None:
    """A call that forgets the vehicle must fail, not compute with the paper's car: no function or dataclass field in
    the model, plant, optimal, control or tuning layers defaults to ``FORD_ESCAPE_2015`` or builds a built-in
    vehicle as its default. The built-ins live in one registry (:func:`ecocruise.model.builtin_vehicle`) that the CLI
    and the configurations read."""
    found = []
    for module, path in MODULES.items():
        if _layer(module) in NO_VEHICLE_DEFAULT_LAYERS and module not in NO_VEHICLE_DEFAULT_EXCLUDED:
            found += _vehicle_defaults(ast.parse(path.read_text()), module)
    assert found == []


def test_the_vehicle_default_check_sees_each_form() -> None:
    """The check itself: every form of a vehicle default is seen, a required vehicle or a None is not."""
    src = """
def a(v, params=FORD_ESCAPE_2015): ...
def b(v, *, vehicle=model.FORD_ESCAPE_2015): ...
def c(v, converter=FORD_ESCAPE_2015.powertrain.converter): ...
def d(v, params=VehicleParams()): ...
def e(v, params=builtin_vehicle("paper-escape")): ...
f = lambda v, params=FORD_ESCAPE_2015: v
def ok(v, params, grade=0.0, vehicle=None, *, plant=None): ...
@dataclass
class Spec:
    params: VehicleParams = FORD_ESCAPE_2015
    other: VehicleParams = field(default_factory=lambda: builtin_vehicle("paper-escape"))
    plain: VehicleParams
"""
    found = {f.split(" ", 1)[1] for f in _vehicle_defaults(ast.parse(src), "m")}
    assert found == {"a(params=...)", "b(vehicle=...)", "c(converter=...)", "d(params=...)", "e(params=...)",
                     "<lambda>(params=...)", "Spec.params", "Spec.other"}
    # The registry's factory is a default only where a configuration is allowed one.
    registry = "field(default_factory=lambda: builtin_vehicle('paper-escape'))"
    config = f"class DatasetSpec:\n    params: VehicleParams = {registry}\n"
    assert _vehicle_defaults(ast.parse(config), "ecocruise.tuning._dataset_units") == []
    assert _vehicle_defaults(ast.parse(config), "ecocruise.tuning._other") != []
    for other in ("FORD_ESCAPE_2015", "field(default_factory=lambda: FORD_ESCAPE_2015)",
                  "field(default_factory=VehicleParams)"):
        assert _vehicle_defaults(ast.parse(config.replace(registry, other)), "ecocruise.tuning._dataset_units") != []
