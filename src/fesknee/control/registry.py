"""Controllers by name: ``make_controller("mpc", model_subject, **options)``.

Each name maps to a design function ``design(model, **options) -> controller``.
The shipped ones are imported on first use; a user's package adds its own with
:func:`register_controller` or through the entry-point group
``fesknee.controllers`` (``name = "package.module:design"``), after which every
command lists and uses them. Unknown names and unknown options raise
:class:`ValueError`.

Examples
--------
>>> "pid" in controller_names()
True
>>> make_controller("pid", None, gain=1)  # doctest: +ELLIPSIS
Traceback (most recent call last):
...
ValueError: controller 'pid' has no option(s) ['gain']; options: ['kp', 'ki', ...]
"""

from __future__ import annotations

import importlib
import inspect
from collections.abc import Callable
from importlib.metadata import entry_points
from typing import Any

from ..model.params import Subject

__all__ = ["register_controller", "controller_names", "make_controller", "design_function", "ENTRY_POINT_GROUP"]

ENTRY_POINT_GROUP = "fesknee.controllers"
"""Entry-point group of users' controllers: ``name = "module:design"``."""

_SHIPPED: dict[str, str] = {
    "hosm": "fesknee.control.hosm:design",
    "hosm-pcl": "fesknee.control.hosm_pcl:design_pcl",
    "hosm-chapter": "fesknee.control.hosm_pcl:design_chapter",
    "mpc": "fesknee.control.mpc:design",
    "nmpc": "fesknee.control.nmpc:design",
    "pp": "fesknee.control.pp:design",
    "pp-classic": "fesknee.control.pp:design_classic",
    "pid": "fesknee.control.pid:design",
    "ilc": "fesknee.control.ilc:design",
    "fatigue-mpc": "fesknee.control.fatigue_mpc:design",
}
"""name -> ``module:function`` of the shipped controllers."""

_REGISTERED: dict[str, Callable[..., Any] | str] = {}
_ENTRY_POINTS_LOADED: list[bool] = []


def register_controller(name: str, design: Callable[..., Any] | str, replace: bool = False) -> None:
    """Make ``design(model, **options)`` available as controller ``name`` to every command.

    Parameters
    ----------
    name : the name used on the command line and by :func:`make_controller`
    design : the design function, or its ``"module:function"`` path (imported on first use)
    replace : allow replacing an existing name (a shipped controller cannot be replaced)
    """
    if not isinstance(name, str) or not name or any(c.isspace() or c == "," for c in name):
        raise ValueError(f"a controller name must be a non-empty word without spaces or commas, got {name!r}")
    if name in _SHIPPED:
        raise ValueError(f"'{name}' is a shipped controller and cannot be replaced")
    if name in _REGISTERED and not replace:
        raise ValueError(f"controller '{name}' is already registered (pass replace=True to replace it)")
    if not (callable(design) or (isinstance(design, str) and ":" in design)):
        raise ValueError(f"design must be a function or a 'module:function' string, got {design!r}")
    _REGISTERED[name] = design


def _load_entry_points() -> None:
    if _ENTRY_POINTS_LOADED:
        return
    _ENTRY_POINTS_LOADED.append(True)
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        if ep.name not in _SHIPPED and ep.name not in _REGISTERED:
            _REGISTERED[ep.name] = ep.value


def controller_names() -> list[str]:
    """Names of every available controller: the shipped ones, then users' (registered or entry points)."""
    _load_entry_points()
    return list(_SHIPPED) + sorted(_REGISTERED)


def design_function(name: str) -> Callable[..., Any]:
    """The design function of controller ``name``."""
    _load_entry_points()
    target = _SHIPPED.get(name, _REGISTERED.get(name))
    if target is None:
        raise ValueError(f"unknown controller '{name}': use one of {', '.join(controller_names())}")
    if callable(target):
        return target
    module, _, attr = target.partition(":")
    try:
        function: Callable[..., Any] = getattr(importlib.import_module(module), attr)
        return function
    except (ImportError, AttributeError) as exc:
        raise ValueError(f"controller '{name}' cannot be loaded from '{target}': {exc}") from None


def make_controller(name: str, model: Subject, **options: Any) -> Any:
    """Design the controller ``name`` on the internal ``model`` parameters.

    Typed ``Any``: a design function (a user's included) returns its own controller class, whose
    extra attributes (``config``, ``step_batch``) callers may read.
    """
    design = design_function(name)
    params = inspect.signature(design).parameters
    accepted = list(params)[1:]
    takes_any = any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params.values())
    unknown = [k for k in options if k not in accepted]
    if unknown and not takes_any:
        raise ValueError(f"controller '{name}' has no option(s) {unknown}; options: {accepted}")
    return design(model, **options)
