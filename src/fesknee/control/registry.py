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

import inspect
from collections.abc import Callable
from typing import Any

from .._plugins import Registry
from ..model.params import Subject

__all__ = [
    "register_controller",
    "controller_names",
    "shipped_names",
    "make_controller",
    "design_function",
    "ENTRY_POINT_GROUP",
    "CONTROLLERS",
]

ENTRY_POINT_GROUP = "fesknee.controllers"
"""Entry-point group of users' controllers: ``name = "module:design"``."""

_SHIPPED: dict[str, str] = {
    "hosm": "fesknee.control.hosm:design",
    "hosm-pcl": "fesknee.control.hosm_pcl:design_pcl",
    "hosm-chapter": "fesknee.control.hosm_pcl:design_chapter",
    "mpc": "fesknee.control.mpc_two:design",
    "mpc-q": "fesknee.control.mpc:design",
    "nmpc": "fesknee.control.nmpc:design_two",
    "nmpc-q": "fesknee.control.nmpc:design",
    "pp": "fesknee.control.pp_two:design",
    "pp-q": "fesknee.control.pp:design",
    "pp-classic": "fesknee.control.pp:design_classic",
    "pid": "fesknee.control.pid:design",
    "ilc": "fesknee.control.ilc:design",
    "fatigue-mpc": "fesknee.control.fatigue_mpc:design",
}
"""name -> ``module:function`` of the shipped controllers."""

CONTROLLERS = Registry("controller", ENTRY_POINT_GROUP, _SHIPPED)
"""The controllers' registry (:class:`fesknee._plugins.Registry`)."""


def register_controller(name: str, design: Callable[..., Any] | str, replace: bool = False) -> None:
    """Make ``design(model, **options)`` available as controller ``name`` to every command.

    Parameters
    ----------
    name : the name used on the command line and by :func:`make_controller` (:data:`fesknee._plugins.NAME_RULE`)
    design : the design function, or its ``"module:function"`` path (imported on first use)
    replace : allow replacing an existing name (a shipped controller cannot be replaced)
    """
    CONTROLLERS.register(name, design, replace)


def shipped_names() -> list[str]:
    """Names of the controllers fesknee ships (not users')."""
    return list(_SHIPPED)


def controller_names() -> list[str]:
    """Names of every available controller: the shipped ones, then users' (registered or entry points)."""
    return CONTROLLERS.names()


def design_function(name: str) -> Callable[..., Any]:
    """The design function of controller ``name``."""
    return CONTROLLERS.load(name)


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
