"""The controller protocol: observation, command, explicit state, the ``info`` keys.

A controller is a frozen design with two pure methods::

    state = controller.reset(obs)                       # explicit controller state
    command, state, info = controller.step(state, obs)  # one sample, nothing mutated

and, optionally, their batched forms over N plants in lockstep
(:meth:`BatchController.reset_batch`, :meth:`BatchController.step_batch`);
:func:`as_batch` gives any controller a batched form (a loop over the scalar
step when it has none). Time comes from the simulator: ``obs.t`` and
``obs.period`` are the only clock a controller may read. Angles are radians.

``command`` is ``(quadriceps, hamstrings)`` as :class:`~fesknee.model.stimulation.Stim`
(mA, us, Hz); batched, an array (N, 2, 3) of the same numbers. ``info`` maps the
names of :data:`INFO_KEYS` (and only those) to numbers; batched, to (N,) arrays.
"""

from __future__ import annotations

import dataclasses
import inspect
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Final, Protocol, TypeAlias, runtime_checkable

import numpy as np

from ..model.stimulation import Stim

__all__ = [
    "DEFAULT_PERIOD_S",
    "Command",
    "Observation",
    "Measurement",
    "ObservationBatch",
    "Controller",
    "BatchController",
    "INFO_KEYS",
    "REQUIRED_INFO",
    "as_batch",
    "merge_states",
    "reset_where",
    "reset_each",
    "stack_commands",
    "stack_info",
    "commands_to_array",
    "array_to_commands",
]

DEFAULT_PERIOD_S: Final = 0.01
"""The loop's sample period [s] unless a run says otherwise (100 Hz; a run's own is its description's,
:mod:`fesknee.simulation.run`)."""

Command: TypeAlias = "tuple[Stim, Stim]"  # a string: autosummary cannot document a runtime generic alias
"""Stimulation of (quadriceps, hamstrings)."""

INFO_KEYS: dict[str, str] = {
    "u": "the controller's signed recruitment request before its own clipping [1]: > 0 quadriceps, "
    "< 0 hamstrings, |u| = 1 full recruitment",
    "saturated": "1 when the request reached full recruitment (|u| >= 1, or the QP's upper input bound)",
    "saturated_lower": "1 when a quadriceps-only controller's request was held at alpha = 0 (it wanted flexion)",
    "alpha": "the signed recruitment the controller applied after its own clipping [1] (same sign rule as u)",
    "solver_ok": "1 when the step's optimisation succeeded (always 1 without a solver)",
    "solve_time_ms": "wall time of the step's optimisation [ms] (0 without a solver)",
    "step_time_ms": "wall time of the whole step, a re-linearisation included [ms]",
    "s": "sliding variable [rad/s] (sliding-mode controllers)",
    "disturbance_Nm": "estimated input-disturbance torque [N m] (controllers with a disturbance observer)",
    "feedforward": "the feedforward part of u [1]",
    "slack_rad": "output-constraint slack of an MPC [rad]",
    "qp_iterations": "iterations of the QP solver",
    "relinearized": "1 at a sample where the controller linearised its model again",
    "fallback": "1 while the supervisor replaces the controller's command by its fallback",
    "fitness_estimate": "the controller's estimate of the quadriceps' fitness mu [1] (fatigue-aware controllers)",
    "events": "tuple of 'source:reason' strings (supervisor, envelope); not a number",
}
"""The only ``info`` keys a controller may return, each with one meaning."""

REQUIRED_INFO = ("u", "saturated", "solver_ok", "solve_time_ms")
"""Keys every controller returns at every step."""


@dataclass(frozen=True)
class Observation:
    """What a controller sees at one sample.

    Attributes
    ----------
    t : time [s], from the simulator or the real-time loop
    theta : measured knee flexion angle [rad] (NaN when no valid sample)
    theta_ref : reference angle [rad] (NaN: no reference, stimulate nothing)
    theta_ref_rate : reference rate [rad/s]
    period : sampling period Ts [s]; the step holds its command for this long
    """

    t: float
    theta: float
    theta_ref: float
    theta_ref_rate: float = 0.0
    period: float = DEFAULT_PERIOD_S


@dataclass(frozen=True)
class Measurement(Observation):
    """An observation with the sensor's time stamp of the sample.

    Attributes
    ----------
    sample_time : when the sensor took the sample, on the loop's clock [s]; ``None`` when no
        new sample arrived this period. A plain :class:`Observation` counts as sampled at ``t``.
    earlier : ``(sample_time, theta)`` of the other samples that arrived since the last period,
        oldest first (a chunk read whole; ``theta`` at ``sample_time`` is the newest)
    """

    sample_time: float | None = 0.0
    earlier: tuple[tuple[float, float], ...] = ()


@dataclass(frozen=True)
class ObservationBatch:
    """N observations at one common sample (N plants in lockstep).

    Attributes
    ----------
    t : time [s] (common)
    theta, theta_ref, theta_ref_rate : (N,) arrays [rad, rad, rad/s]
    period : sampling period [s] (common)
    sample_time : (N,) the sensor's time stamps of the samples [s] (NaN: no sample arrived), or
        ``None``: every sample taken at ``t``
    """

    t: float
    theta: np.ndarray
    theta_ref: np.ndarray
    theta_ref_rate: np.ndarray
    period: float = DEFAULT_PERIOD_S
    sample_time: np.ndarray | None = None

    @property
    def n(self) -> int:
        """Number of plants N."""
        return int(np.shape(self.theta)[0])

    def item(self, i: int) -> Observation:
        """Observation ``i`` as a scalar :class:`Observation`."""
        return Observation(
            float(self.t), float(self.theta[i]), float(self.theta_ref[i]), float(self.theta_ref_rate[i]), self.period
        )


@runtime_checkable
class Controller(Protocol):
    """The step protocol (see the module docstring)."""

    name: str

    def reset(self, obs: Observation) -> Any:
        """The controller's state before the first sample."""

    def step(self, state: Any, obs: Observation) -> tuple[Command, Any, dict[str, Any]]:
        """One sample: the command, the next state and the values of :data:`INFO_KEYS`."""


@runtime_checkable
class BatchController(Protocol):
    """A controller stepping N plants at once; plant i's numbers are those of the scalar step.

    Its state holds the runs along the first axis of every array in it (a dataclass or tuple of
    arrays), so that :func:`reset_where` can start some runs again and keep the others.
    """

    @property
    def name(self) -> str:
        """The controller's name (a field or a property)."""

    def reset_batch(self, obs: ObservationBatch) -> Any:
        """The state of N controllers before the first sample."""

    def step_batch(self, state: Any, obs: ObservationBatch) -> tuple[np.ndarray, Any, dict[str, Any]]:
        """One sample of N controllers: commands (N, 2, 3), next state, info of (N,) arrays."""


def commands_to_array(commands: Sequence[Command]) -> np.ndarray:
    """A sequence of N :data:`Command` as an (N, 2, 3) float array (mA, us, Hz)."""
    out = np.zeros((len(commands), 2, 3))
    for i, (q, h) in enumerate(commands):
        out[i, 0] = (q.current, q.pulse_width, q.frequency)
        out[i, 1] = (h.current, h.pulse_width, h.frequency)
    return out


def array_to_commands(a: np.ndarray) -> list[Command]:
    """The inverse of :func:`commands_to_array`."""
    return [(Stim(*map(float, row[0])), Stim(*map(float, row[1]))) for row in np.asarray(a, dtype=float)]


@dataclass(frozen=True)
class _Looped:
    """The batched form of a scalar controller: N scalar steps, one per plant."""

    controller: Any

    @property
    def name(self) -> str:
        return getattr(self.controller, "name", "controller")

    def reset_batch(
        self, obs: ObservationBatch, state: tuple[Any, ...] | None = None, where: np.ndarray | None = None
    ) -> tuple[Any, ...]:
        return reset_each(self.controller, obs, state, where)

    def step_batch(
        self, state: tuple[Any, ...], obs: ObservationBatch
    ) -> tuple[np.ndarray, tuple[Any, ...], dict[str, Any]]:
        cmds: list[Command] = []
        states: list[Any] = []
        infos: list[dict[str, Any]] = []
        for i in range(obs.n):
            cmd, st, info = self.controller.step(state[i], obs.item(i))
            cmds.append(cmd)
            states.append(st)
            infos.append(info)
        return stack_commands(cmds), tuple(states), stack_info(infos)


def stack_commands(cmds: Sequence[Any]) -> np.ndarray:
    """N commands as an (N, 2, 3) array; a malformed command becomes NaN (which every envelope turns off)."""
    out = np.zeros((len(cmds), 2, 3))
    for i, cmd in enumerate(cmds):
        try:
            q, h = cmd
            out[i, 0] = (q.current, q.pulse_width, q.frequency)
            out[i, 1] = (h.current, h.pulse_width, h.frequency)
        except (TypeError, ValueError, AttributeError):
            out[i] = np.nan  # a malformed command: non-finite, which every envelope turns off
    return out


def stack_info(infos: list[dict[str, Any]]) -> dict[str, Any]:
    """N ``info`` dicts as one dict of (N,) arrays (NaN where a run lacks a key); ``events`` as N tuples."""
    keys = list(dict.fromkeys(k for info in infos for k in info))
    out: dict[str, Any] = {}
    for k in keys:
        if k == "events":
            out[k] = [tuple(info.get(k, ())) for info in infos]
        else:
            out[k] = np.array([_number(info.get(k, np.nan)) for info in infos], dtype=float)
    return out


def _number(v: Any) -> float:
    try:
        return float(v)
    except (TypeError, ValueError):
        return float("nan")


def merge_states(where: np.ndarray, new: Any, old: Any) -> Any:
    """The batched state with runs ``where`` from ``new`` and the others from ``old``.

    Arrays are merged along their first axis; dataclasses and tuples field by field; anything else
    (a number, a string) must be the same in both and is kept.
    """
    where = np.asarray(where, dtype=bool)
    if isinstance(new, np.ndarray):
        mask = where.reshape((-1,) + (1,) * (new.ndim - 1))
        return np.where(mask, new, old)
    if dataclasses.is_dataclass(new) and not isinstance(new, type):
        return dataclasses.replace(
            old,
            **{
                f.name: merge_states(where, getattr(new, f.name), getattr(old, f.name))
                for f in dataclasses.fields(new)
                if f.init
            },
        )
    if isinstance(new, tuple):
        return type(new)(merge_states(where, a, b) for a, b in zip(new, old, strict=True))
    return old


def reset_where(controller: BatchController, obs: ObservationBatch, state: Any, where: np.ndarray) -> Any:
    """``state`` with the runs ``where`` started again from ``obs`` (the others unchanged).

    Uses the controller's ``reset_batch(obs, state=..., where=...)`` when it has one, else
    :func:`merge_states` of a fresh ``reset_batch(obs)`` into ``state``.
    """
    try:
        params: Mapping[str, inspect.Parameter] = inspect.signature(controller.reset_batch).parameters
    except (TypeError, ValueError):
        params = {}
    if "where" in params:
        return controller.reset_batch(obs, state=state, where=where)  # type: ignore[call-arg]  # checked above
    return merge_states(where, controller.reset_batch(obs), state)


def reset_each(controller: Any, obs: ObservationBatch, state: Any = None, where: Any = None) -> tuple[Any, ...]:
    """The batched reset of a controller whose batched state is a tuple of its N scalar states.

    Without ``state`` and ``where``: the N scalar resets; with them, ``state`` with the runs ``where``
    reset and the others kept (what :func:`reset_where` asks of a ``reset_batch`` taking ``where``).
    """
    if state is None or where is None:
        return tuple(controller.reset(obs.item(i)) for i in range(obs.n))
    return tuple(controller.reset(obs.item(i)) if w else st for i, (st, w) in enumerate(zip(state, where, strict=True)))


def as_batch(controller: Any) -> BatchController:
    """``controller`` itself when it steps batches, else a loop over its scalar step."""
    if hasattr(controller, "step_batch") and hasattr(controller, "reset_batch"):
        batch: BatchController = controller
        return batch
    return _Looped(controller)
