"""Design options: one frozen config per controller, unknown options refused (private helpers)."""

from __future__ import annotations

import dataclasses
import math
from typing import Any


def config_from_options(name: str, cls: type, options: dict[str, Any]):
    """``cls(**options)`` after refusing options that are not fields of ``cls`` (ValueError naming them)."""
    known = [f.name for f in dataclasses.fields(cls) if f.init]
    unknown = [k for k in options if k not in known]
    if unknown:
        raise ValueError(f"controller '{name}' has no option(s) {unknown}; options: {known}")
    return cls(**options)


def check_range(name: str, value: Any, lo: float, hi: float, *, open_lo: bool = False) -> None:
    """Refuse ``value`` unless it is a finite number in [lo, hi] (or (lo, hi] with ``open_lo``)."""
    ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
    ok = ok and (value > lo if open_lo else value >= lo) and value <= hi
    if not ok:
        interval = f"({lo:g}, {hi:g}]" if open_lo else f"[{lo:g}, {hi:g}]"
        raise ValueError(f"option {name} must be a finite number in {interval}, got {value!r}")
