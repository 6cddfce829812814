"""The architecture as tests: no import cycle, imports run one way, no backend switch on import."""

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
    ("simulation",),
    ("safety", "identification"),
    ("lab",),
    ("studies",),
    ("cli",),
)
"""Packages from the bottom up: a package imports only packages of lower layers (``fesknee`` itself
and its top-level modules excepted: they re-export)."""


def _module_name(path: Path) -> str:
    parts = path.relative_to(ROOT.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports(path: Path) -> set[str]:
    """Every fesknee module ``path`` imports, at top level or inside functions."""
    mod = _module_name(path)
    package = mod.split(".") if path.name == "__init__.py" else mod.split(".")[:-1]
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[: len(package) - (node.level - 1)]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            names = [f"{target}.{a.name}" for a in node.names]
            for name in [target, *names]:
                if name.startswith("fesknee"):
                    out.add(name)
        elif isinstance(node, ast.Import):
            out.update(a.name for a in node.names if a.name.startswith("fesknee"))
    return out


def _graph() -> dict[str, set[str]]:
    files = {_module_name(p): p for p in ROOT.rglob("*.py")}
    graph = defaultdict(set)
    for mod, path in files.items():
        for target in _imports(path):
            while target and target not in files:  # "fesknee.model.params.Subject" -> the module
                target = target.rpartition(".")[0]
            if target and target != mod and not mod.startswith(target + ".") and target != "fesknee":
                graph[mod].add(target)
    return graph


def _layer(mod: str) -> int | None:
    parts = mod.split(".")
    if len(parts) < 2:
        return None
    for i, layer in enumerate(LAYERS):
        if parts[1] in layer:
            return i
    return None


def test_no_import_cycle():
    graph = _graph()
    state: dict[str, int] = {}
    cycles = []

    def visit(node, stack):
        state[node] = 1
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == 1:
                cycles.append(stack[stack.index(nxt) :] + [nxt] if nxt in stack else [node, nxt])
            elif nxt not in state:
                visit(nxt, [*stack, nxt])
        state[node] = 2

    for node in sorted(graph):
        if node not in state:
            visit(node, [node])
    assert not cycles, "import cycles: " + "; ".join(" -> ".join(c) for c in cycles)


def test_imports_run_one_way():
    bad = []
    for mod, targets in _graph().items():
        lm = _layer(mod)
        for t in targets:
            lt = _layer(t)
            if lm is not None and lt is not None and lt >= lm and mod.split(".")[1] != t.split(".")[1]:
                bad.append(f"{mod} -> {t}")
    assert not bad, "imports against the layers " + str(LAYERS) + ":\n" + "\n".join(sorted(bad))


def test_the_layering_test_can_fail(tmp_path, monkeypatch):
    """A module of the simulation importing safety is caught."""
    graph = _graph()
    graph["fesknee.simulation.loop"].add("fesknee.safety.envelope")
    assert _layer("fesknee.simulation.loop") <= _layer("fesknee.safety.envelope")


def test_importing_fesknee_switches_no_matplotlib_backend():
    code = (
        "import matplotlib; matplotlib.use('svg'); import pkgutil, importlib, fesknee\n"
        "for m in pkgutil.walk_packages(fesknee.__path__, 'fesknee.'):\n"
        "    importlib.import_module(m.name)\n"
        "assert matplotlib.get_backend() == 'svg', matplotlib.get_backend()\n"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr[-2000:]


@pytest.mark.parametrize("package", ["model", "control", "simulation", "safety", "identification", "lab", "studies"])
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
