"""Meta-tests: every public module, class and function of fesknee is documented."""

from __future__ import annotations

import importlib
import inspect
import pkgutil

import fesknee


def _modules():
    for info in pkgutil.walk_packages(fesknee.__path__, "fesknee."):
        yield importlib.import_module(info.name)


def test_every_public_object_has_a_docstring():
    missing = []
    for mod in _modules():
        if not (mod.__doc__ or "").strip():
            missing.append(mod.__name__)
        for name, obj in vars(mod).items():
            if name.startswith("_") or getattr(obj, "__module__", None) != mod.__name__:
                continue
            if (inspect.isfunction(obj) or inspect.isclass(obj)) and not (obj.__doc__ or "").strip():
                missing.append(f"{mod.__name__}.{name}")
    assert not missing, "undocumented: " + ", ".join(missing)
