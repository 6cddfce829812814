"""Controller options as one frozen, validated config dataclass per controller.

A design function ``design(model, **options)`` builds its controller's config
from keyword arguments with :func:`config_from_options`: the dataclass's
fields are the options and their defaults (the one place they are written),
its ``__post_init__`` validates them once, and an unknown option is refused
with the list of accepted ones. Angles are radians, times seconds.

>>> from dataclasses import dataclass
>>> @dataclass(frozen=True)
... class Example:
...     gain: float = 1.0
>>> config_from_options("example", Example, {"gain": 2.0})
Example(gain=2.0)
>>> config_from_options("example", Example, {"gian": 2.0})
Traceback (most recent call last):
...
ValueError: controller 'example' has no option(s) ['gian']; options: ['gain']
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from typing import Any, TypeVar

_C = TypeVar("_C")
_F = TypeVar("_F", bound=Callable[..., Any])

_OPTIONS_ATTR = "fesknee_options_class"

__all__ = [
    "config_from_options",
    "takes_options",
    "options_class",
    "check_positive",
    "check_nonnegative",
    "check_int",
    "check_angle_bounds",
    "check_range",
]


def config_from_options(name: str, cls: type[_C], options: dict[str, Any]) -> _C:
    """``cls(**options)`` after refusing options that are not fields of ``cls`` (ValueError)."""
    fields = [f.name for f in dataclasses.fields(cls) if f.init]  # type: ignore[arg-type]  # a dataclass
    unknown = [k for k in options if k not in fields]
    if unknown:
        raise ValueError(f"controller '{name}' has no option(s) {unknown}; options: {fields}")
    return cls(**options)


def takes_options(cls: type) -> Callable[[_F], _F]:
    """Declare that a design function's options are the fields of the config dataclass ``cls``.

    What :mod:`fesknee.control.options` checks ``--set KEY=VALUE`` against and the docs list.

    >>> from dataclasses import dataclass
    >>> @dataclass(frozen=True)
    ... class Example:
    ...     gain: float = 1.0
    >>> @takes_options(Example)
    ... def design(model, **options):
    ...     return config_from_options("example", Example, options)
    >>> options_class(design).__name__
    'Example'
    """

    def mark(design: _F) -> _F:
        setattr(design, _OPTIONS_ATTR, cls)
        return design

    return mark


def options_class(design: Callable[..., Any]) -> type | None:
    """The config dataclass declared by :func:`takes_options` on ``design``, or None."""
    found = getattr(design, _OPTIONS_ATTR, None)
    return found if isinstance(found, type) else None


def _number(name: str, v: Any) -> float:
    try:
        x = float(v)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number, got {v!r}") from None
    if not math.isfinite(x):
        raise ValueError(f"{name} must be finite, got {v!r}")
    return x


def check_positive(name: str, v: Any) -> float:
    """``v`` as a float if finite and > 0, else ValueError naming ``name``."""
    x = _number(name, v)
    if not x > 0:
        raise ValueError(f"{name} must be > 0, got {v!r}")
    return x


def check_nonnegative(name: str, v: Any) -> float:
    """``v`` as a float if finite and >= 0, else ValueError naming ``name``."""
    x = _number(name, v)
    if not x >= 0:
        raise ValueError(f"{name} must be >= 0, got {v!r}")
    return x


def check_int(name: str, v: Any, lo: int, hi: int | None = None) -> int:
    """``v`` if it is an integer in [lo, hi], else ValueError naming ``name`` and the range."""
    if isinstance(v, bool) or not isinstance(v, int) and not (hasattr(v, "__index__") and not isinstance(v, float)):
        raise ValueError(f"{name} must be an integer, got {v!r}")
    n = int(v)
    if n < lo or (hi is not None and n > hi):
        raise ValueError(f"{name} must be an integer in [{lo}, {'inf' if hi is None else hi}], got {n}")
    return n


def check_angle_bounds(name: str, bounds: Any) -> tuple[float, float]:
    """``(low, high)`` [rad], finite with low < high, else ValueError naming ``name``."""
    try:
        lo, hi = bounds
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a pair (low, high) in rad, got {bounds!r}") from None
    lo, hi = _number(name, lo), _number(name, hi)
    if not lo < hi:
        raise ValueError(f"{name} must be (low, high) in rad with low < high, got {bounds!r}")
    if abs(lo) > 2 * math.pi or abs(hi) > 2 * math.pi:
        raise ValueError(f"{name} is in radians and must lie within [-2 pi, 2 pi], got {bounds!r} (degrees?)")
    return lo, hi


def check_range(name: str, v: Any, lo: float, hi: float, *, open_lo: bool = False) -> float:
    """``v`` as a float if finite and in [lo, hi] ((lo, hi] with ``open_lo``), else ValueError naming both."""
    if isinstance(v, bool):
        raise ValueError(f"{name} must be a number, got {v!r}")
    x = _number(name, v)
    if not ((x > lo if open_lo else x >= lo) and x <= hi):
        interval = f"({lo:g}, {hi:g}]" if open_lo else f"[{lo:g}, {hi:g}]"
        raise ValueError(f"{name} must be within {interval}, got {v!r}")
    return x
