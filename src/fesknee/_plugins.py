"""One plugin registry for every kind of plugin: controllers, sensors, stimulators.

A :class:`Registry` maps names to objects of one kind -- a controller's design function, a sensor's
factory, a stimulator's driver -- from three sources, in this order: the shipped ones (given as
``"module:attribute"`` paths, imported on first use), users' registered ones
(:meth:`Registry.register`), and the entry points of the registry's group in installed packages.
A shipped name cannot be replaced; a registered one only on purpose (``replace=True``). One name rule
for every kind: :data:`NAME_RULE`.

Examples
--------
>>> r = Registry("gadget", "fesknee.gadgets", {"plain": "builtins:len"})
>>> r.register("my-gadget", lambda x: 2 * x)
>>> r.names(), r.load("plain")("abc"), r.load("my-gadget")(4)
(['plain', 'my-gadget'], 3, 8)
>>> r.register("My Gadget", len)
Traceback (most recent call last):
...
ValueError: a gadget name is a lowercase word (letters, digits, '-', '_'; a letter first), got 'My Gadget'
"""

from __future__ import annotations

import importlib
import re
from collections.abc import Callable, Mapping
from importlib.metadata import entry_points
from typing import Any

__all__ = ["Registry", "NAME_RULE"]

NAME_RULE = re.compile(r"[a-z][a-z0-9_-]*")
"""What a plugin's name may be: a lowercase word of letters, digits, ``-`` and ``_``, a letter first
(it is typed on the command line, inside sensor specs and comma-separated lists)."""


class Registry:
    """Names -> plugins of one ``kind`` (see the module docstring).

    Parameters
    ----------
    kind : what the plugins are, for messages (``"controller"``, ``"sensor"``, ``"stimulator"``)
    group : the entry-point group of users' packages (``name = "module:attribute"``)
    shipped : name -> ``"module:attribute"`` of the shipped plugins, in the order they are listed
    """

    def __init__(self, kind: str, group: str, shipped: Mapping[str, str]):
        self.kind, self.group = kind, group
        self._shipped = dict(shipped)
        self._registered: dict[str, Callable[..., Any] | str] = {}
        self._entry_points_loaded = False

    def check_name(self, name: object) -> str:
        """``name`` if it follows :data:`NAME_RULE`, else :class:`ValueError`."""
        if not (isinstance(name, str) and NAME_RULE.fullmatch(name)):
            raise ValueError(
                f"a {self.kind} name is a lowercase word (letters, digits, '-', '_'; a letter first), got {name!r}"
            )
        return name

    def register(self, name: str, target: Callable[..., Any] | str, replace: bool = False) -> None:
        """Make ``target`` (a callable or its ``"module:attribute"`` path) available as ``name``."""
        self.check_name(name)
        if name in self._shipped:
            raise ValueError(f"'{name}' is a shipped {self.kind} and cannot be replaced")
        if name in self._registered and not replace:
            raise ValueError(f"{self.kind} '{name}' is already registered (pass replace=True to replace it)")
        if not (callable(target) or (isinstance(target, str) and ":" in target)):
            raise ValueError(f"a {self.kind} must be a function or a 'module:function' string, got {target!r}")
        self._registered[name] = target

    def _load_entry_points(self) -> None:
        if self._entry_points_loaded:
            return
        self._entry_points_loaded = True
        for ep in entry_points(group=self.group):
            if ep.name not in self._shipped and ep.name not in self._registered:
                self._registered[ep.name] = ep.value

    def names(self) -> list[str]:
        """Every available name: the shipped ones in order, then users' (registered or entry points) sorted."""
        self._load_entry_points()
        return list(self._shipped) + sorted(self._registered)

    def __contains__(self, name: object) -> bool:
        return name in self.names()

    def unknown(self, name: str) -> ValueError:
        """The error for a name nobody registered (it lists the available ones)."""
        return ValueError(f"unknown {self.kind} '{name}': use one of {', '.join(self.names())}")

    def load(self, name: str) -> Callable[..., Any]:
        """The plugin ``name``, imported on first use (:meth:`unknown` when there is none)."""
        self._load_entry_points()
        target = self._shipped.get(name, self._registered.get(name))
        if target is None:
            raise self.unknown(name)
        if callable(target):
            return target
        module, _, attr = target.partition(":")
        try:
            plugin: Callable[..., Any] = getattr(importlib.import_module(module), attr)
            return plugin
        except (ImportError, AttributeError) as exc:
            raise ValueError(f"{self.kind} '{name}' cannot be loaded from '{target}': {exc}") from None
