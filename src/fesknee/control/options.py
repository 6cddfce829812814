"""Controller options from text: ``KEY=VALUE`` settings (the commands' ``--set``), checked against the config.

A controller's options are the fields of its config dataclass (``config.options_class``, declared on
its design function) or, for a design function without one, its keyword parameters. A setting names
one field; a dotted key reaches into a field that is itself a group of options (a dataclass such
as ``actuation`` or ``kalman``) or a mapping (``solver_settings``): ``actuation.frequency=20``.
Values are parsed by the field's type with pydantic (``true``/``false``, integers, numbers,
``none`` where None is allowed, comma-separated tuples ``0,2.4``), in the config's units (angles in
radians), and the whole config is built once, so that its own checks run before any work.
:class:`ControllerSpec` is the result: the name and the options as plain values (what a run
records), and :meth:`ControllerSpec.build` designs it.

>>> spec = ControllerSpec.parse("mpc-q", ["horizon=20", "actuation.frequency=25", "actuation.mode=pulse_width"])
>>> spec.to_json()
{'name': 'mpc-q', 'options': {'horizon': 20, 'actuation': {'frequency': 25.0, 'mode': 'pulse_width'}}}
>>> ControllerSpec.parse("mpc-q", ["horizn=20"])  # doctest: +ELLIPSIS
Traceback (most recent call last):
...
ValueError: --set horizn=20: controller 'mpc-q' has no option 'horizn'; options: horizon, control_horizon, ...
"""

from __future__ import annotations

import dataclasses
import inspect
import json
import types
import typing
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from pydantic import TypeAdapter, ValidationError

from .config import options_class
from .registry import design_function, make_controller

__all__ = ["ControllerSpec", "OptionKey", "option_keys", "parse_settings", "design_options", "option_fields"]


@dataclass(frozen=True)
class OptionKey:
    """One settable key of a controller (a leaf of its options), for the docs and the help.

    Attributes
    ----------
    key : the dotted key, ``actuation.frequency``; ``solver_settings.KEY`` for a mapping's entries
    type_name : the value's type as written in the config
    default : the default value (``repr``)
    owner : the dataclass that documents the key's last part (its ``Attributes`` section), or None
    """

    key: str
    type_name: str
    default: str
    owner: type | None


@dataclass(frozen=True)
class _Field:
    name: str
    type: Any
    default: Any


def option_fields(target: Any) -> dict[str, _Field] | None:
    """The options of a config dataclass, or of a design function's keywords; None: any keyword (``**options``)."""
    if isinstance(target, type) and dataclasses.is_dataclass(target):
        hints = typing.get_type_hints(target)
        out = {}
        for f in dataclasses.fields(target):
            if not f.init:
                continue
            factory = f.default_factory
            default = f.default if f.default is not dataclasses.MISSING else factory() if callable(factory) else None
            tp = hints.get(f.name, Any)
            if _is_group(tp) and isinstance(default, tp):
                tp = type(default)  # a subclass's default (TwoMuscleNMPCWeights for NMPCWeights) has its fields
            out[f.name] = _Field(f.name, tp, default)
        return out
    params = list(inspect.signature(target).parameters.values())[1:]
    if any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params):
        return None
    try:
        hints = typing.get_type_hints(target)
    except (NameError, TypeError):
        hints = {}
    return {
        p.name: _Field(p.name, hints.get(p.name, Any), None if p.default is inspect.Parameter.empty else p.default)
        for p in params
    }


def _spec_target(name: str) -> Any:
    design = design_function(name)
    return options_class(design) or design


def _is_group(tp: Any) -> bool:
    return isinstance(tp, type) and dataclasses.is_dataclass(tp)


def _is_mapping(tp: Any, default: Any) -> bool:
    origin = typing.get_origin(tp) or tp
    return (tp is Any and isinstance(default, Mapping)) or (isinstance(origin, type) and issubclass(origin, Mapping))


def _arms(tp: Any) -> tuple[Any, ...]:
    if typing.get_origin(tp) in (typing.Union, types.UnionType):
        return typing.get_args(tp)
    return (tp,)


def _parse(text: str, tp: Any) -> Any:
    """``text`` as a value of type ``tp`` (pydantic's string rules, plus tuples and None)."""
    arms = _arms(tp)
    if type(None) in arms and text.strip().lower() in ("none", "null"):
        return None
    errors = []
    for arm in arms:
        if arm is type(None):
            continue
        try:
            return _parse_one(text, arm)
        except ValidationError as exc:
            errors.append(str(exc.errors()[0]["msg"]).lower())
        except ValueError as exc:
            errors.append(str(exc))
    names = " or ".join(_type_name(a) if a is not type(None) else "none" for a in arms)
    raise ValueError(f"must be {names} ({'; '.join(errors)}), got {text!r}")


def _parse_one(text: str, tp: Any) -> Any:
    origin = typing.get_origin(tp)
    if origin is tuple:
        args = typing.get_args(tp)
        body = text.strip()
        if body[:1] in "([" and body[-1:] in ")]":
            body = body[1:-1]
        parts = [p.strip() for p in body.split(",")] if body.strip() else []
        homogeneous = len(args) == 2 and args[1] is Ellipsis
        if not homogeneous and len(parts) != len(args):
            raise ValueError(f"needs {len(args)} comma-separated values, got {len(parts)}")
        return tuple(_parse(p, args[0] if homogeneous else args[i]) for i, p in enumerate(parts))
    if tp is Any or tp is object:
        return _literal(text)
    if _is_group(tp):
        raise ValueError("is a group of options: set its fields with a dotted key")
    return TypeAdapter(tp).validate_strings(text.strip())


def _literal(text: str) -> Any:
    """An untyped value (a mapping's entry): JSON if it reads as JSON (numbers, true/false, null, lists), else text."""
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        low = text.strip().lower()
        return {"true": True, "false": False, "none": None}.get(low, text)


def parse_settings(name: str, settings: Sequence[str]) -> dict[str, Any]:
    """``KEY=VALUE`` settings of controller ``name`` as nested plain options, each checked (ValueError naming it).

    The whole config is then built once (:func:`design_options`), so that its checks run as well.
    """
    target = _spec_target(name)
    fields = option_fields(target)
    options: dict[str, Any] = {}
    for item in settings:
        key, sep, text = str(item).partition("=")
        key = key.strip()
        if not sep or not key:
            raise ValueError(f"--set {item}: expected KEY=VALUE (nested keys dotted: actuation.frequency=20)")
        try:
            _assign(name, options, fields, key.split("."), text)
        except ValueError as exc:
            raise ValueError(f"--set {item}: {exc}") from None
    try:
        design_options(name, options)
    except (ValueError, TypeError) as exc:
        raise ValueError(f"--set {' '.join(settings)}: {exc}") from None
    return options


def _assign(name: str, into: dict[str, Any], fields: dict[str, _Field] | None, path: list[str], text: str) -> None:
    head, rest = path[0], path[1:]
    if fields is None:  # a design function taking **options: untyped values
        if rest:
            raise ValueError(f"controller '{name}' takes plain options: '{head}' has no fields")
        into[head] = _literal(text)
        return
    if head not in fields:
        raise ValueError(f"controller '{name}' has no option '{head}'; options: {', '.join(fields)}")
    f = fields[head]
    if _is_group(f.type):
        if not rest:
            sub = ", ".join(f"{head}.{k}" for k in option_fields(f.type) or {})
            raise ValueError(f"'{head}' is a group of options: set {sub}")
        node = into.setdefault(head, {})
        _assign(f"{name}' option '{head}", node, option_fields(f.type), rest, text)
    elif _is_mapping(f.type, f.default):
        if not rest:
            raise ValueError(f"'{head}' is a mapping: set its entries as {head}.KEY=VALUE")
        node = into.setdefault(head, {})
        for part in rest[:-1]:
            node = node.setdefault(part, {})
        node[rest[-1]] = _literal(text)
    else:
        if rest:
            raise ValueError(f"'{head}' is a single value, not a group: set {head}=VALUE")
        into[head] = _parse(text, f.type)


def design_options(name: str, options: Mapping[str, Any]) -> dict[str, Any]:
    """Nested plain options as the keyword arguments of the design: groups as their dataclass (over its
    default), the config built once to run its checks (ValueError)."""
    target = _spec_target(name)
    fields = option_fields(target)
    out = _build_groups(fields, options)
    if options_class(design_function(name)) is not None:
        from .config import config_from_options

        config_from_options(name, target, out)
    return out


def _build_groups(fields: dict[str, _Field] | None, options: Mapping[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in options.items():
        f = None if fields is None else fields.get(key)
        if f is not None and _is_group(f.type) and isinstance(value, Mapping):
            base: Any = f.default if dataclasses.is_dataclass(f.default) else f.type()
            try:
                out[key] = dataclasses.replace(base, **_build_groups(option_fields(f.type), value))
            except ValueError as exc:
                raise ValueError(f"{key}: {exc}") from None
        elif f is not None and _is_mapping(f.type, f.default) and isinstance(value, Mapping):
            out[key] = {**dict(f.default or {}), **value}
        else:
            out[key] = value
    return out


def option_keys(name: str) -> list[OptionKey]:
    """Every settable key of controller ``name``, groups flattened (dotted), in the config's order."""
    target = _spec_target(name)
    owner = target if isinstance(target, type) else None
    return _keys(option_fields(target), owner, "")


def _keys(fields: dict[str, _Field] | None, owner: type | None, prefix: str) -> list[OptionKey]:
    if fields is None:
        return [OptionKey(f"{prefix}KEY", "any", "", owner)]
    out = []
    for f in fields.values():
        if _is_group(f.type):
            out += _keys(option_fields(f.type), f.type, f"{prefix}{f.name}.")
        elif _is_mapping(f.type, f.default):
            out.append(OptionKey(f"{prefix}{f.name}.KEY", "mapping", repr(dict(f.default or {})), owner))
        else:
            out.append(OptionKey(f"{prefix}{f.name}", _type_name(f.type), repr(f.default), owner))
    return out


def _type_name(tp: Any) -> str:
    if tp is Any:
        return "any"
    text = getattr(tp, "__name__", None) if typing.get_origin(tp) is None else None
    return text or str(tp).replace("typing.", "")


@dataclass(frozen=True)
class ControllerSpec:
    """A controller by name with its options: what a run designs and records.

    Attributes
    ----------
    name : a registered controller (:func:`~fesknee.control.registry.controller_names`)
    options : the options as plain nested values (groups as mappings), as given: empty for the defaults
    """

    name: str
    options: Mapping[str, Any] = field(default_factory=dict)

    @classmethod
    def parse(cls, name: str, settings: Sequence[str] = ()) -> ControllerSpec:
        """The controller ``name`` with ``KEY=VALUE`` ``settings``, checked (ValueError naming the setting)."""
        return cls(name, parse_settings(name, settings))

    def build(self, model: Any) -> Any:
        """The controller designed on ``model`` (:func:`~fesknee.control.registry.make_controller`)."""
        return make_controller(self.name, model, **design_options(self.name, self.options))

    def to_json(self) -> dict[str, Any]:
        """``{"name": ..., "options": {...}}`` with plain values (tuples as lists when dumped)."""
        return {"name": self.name, "options": json.loads(json.dumps(self.options, default=_plain))}


def _plain(value: Any) -> Any:
    if isinstance(value, complex):
        return str(value)
    raise TypeError(f"not a plain value: {value!r}")
