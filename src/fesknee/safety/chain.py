"""The safety chain: what stands between a controller and the muscle, in simulation and on a leg.

:func:`safety_chain` wraps any controller so that its commands pass the stimulation envelope:

- ``"supervised"`` -- the :class:`~fesknee.safety.supervisor.Supervisor` of the real-time loop:
  sensor plausibility, fault fallback, the stateful envelope (slew limit, knee-angle guard);
- ``"envelope"`` -- the stateless envelope only (:class:`Enveloped`): the limits of current, pulse
  width, frequency, charge and the co-contraction rule, nothing else -- the chapter's studies, which
  know no supervisor.

Both follow the controller protocol (scalar and batched), so the one loop
(:func:`fesknee.simulation.loop.run_loop`) runs them like any controller.

Examples
--------
>>> from fesknee.model.params import load_subject
>>> from fesknee.control.registry import make_controller
>>> from fesknee.control.base import Observation
>>> s = load_subject("healthy")
>>> c = safety_chain(make_controller("pid", s), s, "envelope")
>>> obs = Observation(t=0.0, theta=1.5, theta_ref=0.8)
>>> (q, h), _, info = c.step(c.reset(obs), obs)
>>> q.current <= 100.0, info["events"]
(True, ())
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ..control.base import Command, Observation, ObservationBatch, as_batch
from ..model.params import Subject
from .envelope import Envelope
from .supervisor import Supervisor, SupervisorConfig

__all__ = ["SAFETY_MODES", "DEFAULT_SAFETY", "Enveloped", "safety_chain", "check_safety"]

SAFETY_MODES = ("supervised", "envelope")
"""The safety chains :func:`safety_chain` builds."""

DEFAULT_SAFETY = "supervised"
"""The chain a run gets when it names none: the supervisor of ``fesknee run``, so that a simulation runs
what the real loop runs."""


def check_safety(mode: str) -> str:
    """``mode`` if it names a safety chain (:data:`SAFETY_MODES`), else :class:`ValueError`: the one rule,
    which every boundary (the Python API, the studies, the sweeps, the command line) calls once."""
    if mode not in SAFETY_MODES:
        raise ValueError(f"unknown safety chain '{mode}': use one of {', '.join(SAFETY_MODES)}")
    return mode


@dataclass(frozen=True)
class Enveloped:
    """``controller`` with every command passed through ``envelope.apply`` (stateless).

    ``info`` is the controller's, plus ``events``: the envelope's interventions.
    """

    controller: Any
    envelope: Envelope

    @property
    def name(self) -> str:
        """The wrapped controller's name."""
        return getattr(self.controller, "name", "controller")

    def reset(self, obs: Observation) -> Any:
        """The wrapped controller's state."""
        return self.controller.reset(obs)

    def step(self, state: Any, obs: Observation) -> tuple[Command, Any, dict[str, Any]]:
        """The wrapped step, its command made safe."""
        cmd, state, info = self.controller.step(state, obs)
        safe, events = self.envelope.apply(cmd)
        return safe, state, {**info, "events": events}

    def reset_batch(self, obs: ObservationBatch) -> Any:
        """The wrapped controller's batched state."""
        return as_batch(self.controller).reset_batch(obs)

    def step_batch(self, state: Any, obs: ObservationBatch) -> tuple[np.ndarray, Any, dict[str, Any]]:
        """The wrapped batched step, every command made safe."""
        cmds, state, info = as_batch(self.controller).step_batch(state, obs)
        safe, events = self.envelope.apply_batch(cmds)
        return safe, state, {**info, "events": events}


def safety_chain(
    controller: Any,
    subject: Subject,
    mode: str = DEFAULT_SAFETY,
    envelope: Envelope | None = None,
    config: SupervisorConfig | None = None,
) -> Supervisor | Enveloped:
    """``controller`` behind the safety chain ``mode`` (one of :data:`SAFETY_MODES`).

    Parameters
    ----------
    controller : any controller (:mod:`fesknee.control.base`)
    subject : whose clinical limits the envelope takes (the plant's subject)
    mode : ``"supervised"`` (the real-time loop's supervisor) or ``"envelope"`` (envelope only)
    envelope : the envelope (default: :meth:`Envelope.from_subject` of ``subject``)
    config : the supervisor's configuration (``"supervised"`` only)
    """
    check_safety(mode)
    envelope = envelope or Envelope.from_subject(subject)
    if mode == "envelope":
        if config is not None:
            raise ValueError("a supervisor configuration needs mode='supervised'")
        return Enveloped(controller, envelope)
    return Supervisor(controller, envelope, config or SupervisorConfig())
