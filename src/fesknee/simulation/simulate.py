"""Simulating a controller on a plant: the one loop behind the safety chain, with its faults.

:func:`simulate_closed_loop` (one plant) and :func:`simulate_batch` (N plants in lockstep) are the
Python API's boundary: they describe the run once (:func:`fesknee.simulation.run.describe`: every
argument checked) and :func:`run_description` runs it -- the chain built by
:func:`fesknee.simulation.chain.build_chain`, the injected faults in the loop's sensor, controller and
link -- in :func:`fesknee.simulation.loop.run_loop`. By default the chain is
the supervisor of ``fesknee run`` (``safety="supervised"``: sensor checks, fault fallback, slew limit,
knee-angle guard, envelope), so that a simulation runs what the real loop runs; ``safety="envelope"``
is the stateless envelope alone (the chapter's unsupervised studies). Every command passes the
envelope. Angles are radians.

Examples
--------
>>> from fesknee.model.params import load_subject
>>> from fesknee.control.registry import make_controller
>>> s = load_subject("healthy")
>>> run = simulate_closed_loop(s, make_controller("pid", s), lambda t: 1.2, duration=1.0)
>>> len(run.result.time)
101
"""

from __future__ import annotations

import inspect
import math
from collections.abc import Callable, Sequence
from typing import Any

from .chain import CONTROLLER_FAULTS, chain_of
from .closed_loop import ClosedLoopRun
from .loop import LoopResult, run_loop
from .plants import Plant
from .run import RunDescription, describe

__all__ = ["simulate_closed_loop", "simulate_batch", "run_description", "CONTROLLER_FAULTS"]


def simulate_batch(
    plants: Sequence[Plant], controller: Any, reference: Callable[[float], float], duration: float, **options: Any
) -> LoopResult:
    """Run ``controller`` behind the safety chain on N ``plants`` in lockstep: :func:`run_description` of
    :func:`~fesknee.simulation.run.describe` (every argument checked there, once).

    Parameters
    ----------
    plants : N plant subjects (the controller was designed on its own model)
    controller : a controller (:mod:`fesknee.control.base`), or a ready
        :class:`~fesknee.safety.supervisor.Supervisor`
    reference : t [s] -> reference angle [rad]
    duration : simulated time [s]
    **options : :func:`~fesknee.simulation.run.describe`'s keywords (``theta0``, ``period``, ``torque``,
        ``reference_rate``, ``safety``, ``envelope``, ``supervisor``, ``noise_deg``, ``quantization_deg``,
        ``seeds``, ``method``, ``faults``, ``frequency``)

    Returns
    -------
    LoopResult
    """
    return run_description(describe(plants, controller, reference, duration, **options))


def run_description(desc: RunDescription) -> LoopResult:
    """Run the checked description ``desc`` in the one loop, behind its chain
    (:func:`~fesknee.simulation.chain.chain_of`)."""
    chain = chain_of(desc)
    return run_loop(
        list(desc.plants),
        chain.controller,
        desc.reference,
        desc.duration,
        theta0=list(desc.theta0),
        period=desc.period,
        torque=desc.torque,
        reference_rate=desc.reference_rate,
        sensor=chain.sensor,
        link=chain.link,
        seeds=list(desc.seeds),
        method=desc.method,
    )


def simulate_closed_loop(
    plant: Plant,
    controller: Any,
    reference: Callable[[float], float],
    duration: float,
    *,
    theta0: float = math.pi / 2,
    seed: int = 0,
    **options: Any,
) -> ClosedLoopRun:
    """Run ``controller`` behind the safety chain on one ``plant``: :func:`simulate_batch` with N = 1.

    ``seed`` is the measurement noise's seed; every other option is :func:`simulate_batch`'s.
    """
    if "seeds" in options:
        raise TypeError("simulate_closed_loop takes seed=, not seeds=")
    unknown = set(options) - _OPTIONS
    if unknown:
        raise TypeError(f"simulate_closed_loop() got unexpected keyword argument(s) {sorted(unknown)}")
    return simulate_batch([plant], controller, reference, duration, theta0=theta0, seeds=seed, **options).run(0)


_OPTIONS = set(inspect.signature(describe).parameters) - {
    "plants",
    "controller",
    "reference",
    "duration",
    "theta0",
    "seeds",
}
"""The options :func:`simulate_closed_loop` passes on (``describe``'s keywords but its own ``seed``)."""
