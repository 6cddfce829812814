"""Designs before the clock starts: a controller's re-linearisations for the reference's operating points.

MPC re-linearises and PP re-designs its gains when the reference moves to a new operating angle
(3-5 ms on a quiet machine, 40 ms on a loaded one: past the dead-man's budget, which after a period's
start is about one period). The reference of a run is known in advance, so :func:`prefetch_designs`
builds those designs during the warm-up, before the clock starts: for every distinct reference value at
the loop's sample times, in time order, up to ``max_designs`` (the cache keeps 256) and ``max_s`` of
building. It only *builds* cache entries through the controller's own memoised design methods --
``linearization(op, period)`` (MPC) or ``gains(op, period)`` (PP), at ``operating_angle(ref)`` /
``operating_point(ref)`` -- and never steps the controller: an entry depends only on its key
(:class:`~fesknee.control.design_cache.DesignCache`), so the loop's results are the same, only earlier.

A reference made of steps (a scenario's, a constant after its ramp) has a handful of operating points:
all are built. One that moves continuously (a sine, a minimum-jerk movement) has a new one every
period; only its first ``max_designs`` are built, and the controller re-designs the rest in the loop. A
thread building them ahead of the loop was tried and refused: scipy's LAPACK wrappers hold the GIL, so
the loop waited for it (a dead-man trip at 4.65 s of ``mpc-steps``, building the 60 deg design 1.5 s
ahead).

Examples
--------
>>> import math
>>> from fesknee.model.params import load_subject
>>> from fesknee.control.registry import make_controller
>>> c = make_controller("mpc", load_subject("healthy"))
>>> steps = lambda t: math.radians(45.0 if t < 2 else 60.0)
>>> prefetch_designs(c, steps, period=0.01, periods=400), len(c.cache)
(2, 2)
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import Any

__all__ = ["prefetch_designs", "designer", "MAX_DESIGNS", "MAX_S"]

MAX_DESIGNS = 200
"""Designs built at most before the clock starts (the controllers' caches keep 256)."""
MAX_S = 5.0
"""Longest time spent building them [s]."""


def designer(controller: Any) -> Callable[[float, float], Any] | None:
    """``build(theta_ref, period)`` for a controller with memoised designs, else ``None``."""
    inner = getattr(controller, "controller", controller)  # a supervisor's controller
    if hasattr(inner, "linearization") and hasattr(inner, "operating_angle"):
        return lambda ref, period: inner.linearization(inner.operating_angle(ref), period)
    if hasattr(inner, "gains") and hasattr(inner, "operating_point"):
        return lambda ref, period: inner.gains(inner.operating_point(ref), period)
    return None


def prefetch_designs(
    controller: Any,
    reference: Callable[[float], float],
    period: float,
    periods: int,
    max_designs: int = MAX_DESIGNS,
    max_s: float = MAX_S,
) -> int:
    """Build the designs of ``reference``'s (run time [s] -> [rad]) values at ``k * period`` for
    ``k < periods`` (see the module docstring); returns how many were built."""
    build = designer(controller)
    if build is None:
        return 0
    seen: set[float] = set()
    end = time.monotonic() + max_s
    for k in range(periods):
        ref = float(reference(k * period))
        if not math.isfinite(ref) or ref in seen:
            continue
        if len(seen) >= max_designs or time.monotonic() > end:
            break
        seen.add(ref)
        build(ref, period)
    return len(seen)
