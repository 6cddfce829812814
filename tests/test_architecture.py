"""The architecture as tests: no import cycle anywhere, imports run one way, modules <= 800 lines, no
backend switch on import."""

from __future__ import annotations

import ast
import subprocess
import sys
from collections import defaultdict
from pathlib import Path

import pytest

import fesknee

ROOT = Path(fesknee.__file__).resolve().parent

LAYERS = (
    ("_codegen",),
    ("model",),
    ("control",),
    ("safety",),
    ("simulation",),
    ("identification",),
    ("lab",),
    ("studies",),
    ("cli",),
)
"""Packages from the bottom up: a package imports only packages of lower layers (``fesknee`` itself
and its top-level modules excepted: they re-export). Safety sits below simulation: the loop and the
public simulate take the safety chain from below."""


def _module_name(path: Path) -> str:
    parts = path.relative_to(ROOT.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports(path: Path, modules: set[str]) -> set[str]:
    """Every fesknee module ``path`` imports, at top level or inside functions: each imported name
    resolved to the module that holds it (``from . import app`` in a package's module is an import of
    the package's ``__init__`` unless ``app`` is a module of its own)."""
    mod = _module_name(path)
    package = mod.split(".") if path.name == "__init__.py" else mod.split(".")[:-1]
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = ".".join(package[: len(package) - (node.level - 1)] + ([node.module] if node.module else []))
            else:
                base = node.module or ""
            if base.split(".")[0] != "fesknee":
                continue
            for a in node.names:
                out.add(f"{base}.{a.name}" if f"{base}.{a.name}" in modules else base)
        elif isinstance(node, ast.Import):
            out.update(a.name for a in node.names if a.name.split(".")[0] == "fesknee")
    return out


def _graph() -> dict[str, set[str]]:
    files = {_module_name(p): p for p in ROOT.rglob("*.py")}
    graph = defaultdict(set)
    for mod, path in files.items():
        for target in _imports(path, set(files)):
            while target and target not in files:  # "fesknee.model.params.Subject" -> the module
                target = target.rpartition(".")[0]
            if target and target != mod:
                graph[mod].add(target)
    return graph


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan): each holds a cycle."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(set(graph) | {t for ts in graph.values() for t in ts}):
        if v not in index:
            visit(v)
    return out


def _layer(mod: str) -> int | None:
    parts = mod.split(".")
    if len(parts) < 2:
        return None
    for i, layer in enumerate(LAYERS):
        if parts[1] in layer:
            return i
    return None


def test_no_import_cycle_anywhere():
    """No cycle between packages, nor within one (a command module and its package's ``__init__``)."""
    cycles = _cycles(_graph())
    assert not cycles, "import cycles: " + "; ".join(" <-> ".join(c) for c in cycles)


def test_the_cycle_test_finds_a_cycle_within_a_package():
    graph = _graph()
    assert not _cycles(graph)
    graph["fesknee.cli.run"].add("fesknee.cli")  # `from . import app` while cli/__init__ imports run
    assert ["fesknee.cli", "fesknee.cli.run"] in _cycles(graph)
    graph = _graph()
    graph["fesknee.model.params"].add("fesknee.cli.run")  # a long way round
    assert any("fesknee.model.params" in c and "fesknee.cli.run" in c for c in _cycles(graph))


def _against_the_layers(graph: dict[str, set[str]]) -> list[str]:
    bad = []
    for mod, targets in graph.items():
        lm = _layer(mod)
        for t in targets:
            lt = _layer(t)
            if lm is not None and lt is not None and lt >= lm and mod.split(".")[1] != t.split(".")[1]:
                bad.append(f"{mod} -> {t}")
    return sorted(bad)


def test_imports_run_one_way():
    bad = _against_the_layers(_graph())
    assert not bad, "imports against the layers " + str(LAYERS) + ":\n" + "\n".join(bad)


def test_the_layering_test_can_fail():
    """Safety importing the simulation (the lazy import that once held safety above it) is caught."""
    graph = _graph()
    graph["fesknee.safety.faults"].add("fesknee.simulation.loop")
    assert _against_the_layers(graph) == ["fesknee.safety.faults -> fesknee.simulation.loop"]


def test_the_public_simulate_lives_beside_the_loop():
    import fesknee.simulation.simulate as sim

    assert fesknee.simulate_closed_loop is sim.simulate_closed_loop
    assert fesknee.simulate_batch is sim.simulate_batch
    assert not (ROOT / "studies" / "simulate.py").exists()


@pytest.mark.parametrize(
    "package", ["model", "control", "safety", "simulation", "identification", "lab", "studies", "cli"]
)
def test_no_module_over_800_lines(package):
    long = {
        str(p.relative_to(ROOT)): n
        for p in (ROOT / package).rglob("*.py")
        if (n := len(p.read_text().splitlines())) > 800
    }
    assert not long, long


def test_importing_fesknee_switches_no_matplotlib_backend():
    code = (
        "import matplotlib; matplotlib.use('svg'); import pkgutil, importlib, fesknee\n"
        "for m in pkgutil.walk_packages(fesknee.__path__, 'fesknee.'):\n"
        "    importlib.import_module(m.name)\n"
        "assert matplotlib.get_backend() == 'svg', matplotlib.get_backend()\n"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr[-2000:]


@pytest.mark.parametrize("package", ["model", "control", "safety", "simulation", "identification", "lab", "studies"])
def test_each_subpackage_exports_its_public_names_lazily(package):
    """``from fesknee.control import make_controller``: every name in ``__all__`` resolves to a documented
    object of the package's own modules; an unknown name is an AttributeError, not None."""
    import importlib

    mod = importlib.import_module(f"fesknee.{package}")
    assert mod.__all__, package
    for name in mod.__all__:
        obj = getattr(mod, name)
        assert obj is not None and (getattr(obj, "__doc__", None) or isinstance(obj, dict)), name
        home = getattr(obj, "__module__", f"fesknee.{package}")
        assert home.startswith(f"fesknee.{package}"), (name, home)
    assert sorted(dir(mod)) == sorted(mod.__all__)
    with pytest.raises(AttributeError):
        mod.no_such_name  # noqa: B018
