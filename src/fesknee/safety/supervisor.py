"""The supervisor: any controller wrapped with sensor checks, fault fallback and the envelope.

:class:`Supervisor` follows the controller protocol of :mod:`fesknee.control.base`
(``reset(obs)``, pure ``step(state, obs) -> (command, state, info)``), so
:func:`~fesknee.simulation.closed_loop.simulate_closed_loop` and the real-time
loop run it like any controller. Each period:

1. every sample of the period is checked, and the newest accepted one must be fresh
   (:func:`fesknee.safety.sensor.check_period`); between samples the newest accepted sample is
   held while it is younger than the age bound; with a :class:`~fesknee.safety.response.ResponseCheck`
   the angle must also respond to the stimulation (``sensor:unresponsive``);
2. if the sample is usable, the wrapped controller steps on the newest accepted sample; its step is a fault when it
   raises (``controller:exception``), returns a malformed or non-finite command
   (``controller:non_finite``), reports a failed solve -- ``info["solver_ok"]``
   other than 1, or a non-finite ``u``/``alpha`` even when the solver says success
   (``controller:solver_failure``) -- or takes longer than the
   deadline (``controller:overrun``; the late command is discarded);
3. on a fault the **fallback** replaces the command: the last safe command is held
   for ``hold_periods`` (sensor faults) or ``controller_hold_periods`` (controller
   faults), then its current decays linearly to zero over ``ramp_periods``;
4. the controller resumes after ``recovery_periods`` plausible samples in a row
   after a sensor fault, at the next good step after a controller fault, and is
   reset when it does (its state -- an integrator, a warm start -- was built on
   samples or commands that no longer match what reached the muscle); the
   fallback is latched (lasts until :meth:`Supervisor.reset`) when ``latch`` is
   set, or when ``max_fault_onsets`` faults began within ``fault_window``
   seconds (an intermittent sensor or controller is declared failed:
   ``supervisor:latched``), or at once on a fault of ``latch_on`` (a frozen or
   unresponsive sensor is not trusted again); after a fault, control resumes with a soft start
   (``resume_periods``: the charge per phase rises gradually);
5. whatever was chosen passes the stateful envelope
   (:meth:`fesknee.safety.envelope.Envelope.step`), with the last plausible angle.

``info`` carries the controller's numeric values, ``fallback`` (1.0 during a
fallback) and ``events``, a tuple of ``"source:reason"`` strings: each fault when
it is detected, ``supervisor:recovered`` when control resumes, and every
intervention of the envelope.

Examples
--------
>>> from fesknee.model.params import load_subject
>>> from fesknee.control.registry import make_controller
>>> from fesknee.control.base import Observation
>>> from fesknee.safety.envelope import Envelope
>>> s = load_subject("healthy")
>>> sup = Supervisor(make_controller("pid", s), Envelope.from_subject(s))
>>> obs = Observation(t=0.0, theta=1.5, theta_ref=0.8)
>>> state = sup.reset(obs)
>>> cmd, state, info = sup.step(state, obs)
>>> info["fallback"], info["events"]
(0.0, ('quadriceps:slew_limit',))
>>> cmd, state, info = sup.step(state, Observation(t=0.01, theta=float("nan"), theta_ref=0.8))
>>> info["fallback"], info["events"], cmd[0].current == state.last_safe[0].current
(1.0, ('sensor:non_finite',), True)
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any, TypeGuard

import numpy as np

from ..control.base import Observation, ObservationBatch
from ..model.stimulation import OFF, Stim
from .envelope import Command, Envelope, EnvelopeState
from .response import ResponseCheck, ResponseState, observe
from .sensor import Measurement, SensorConfig, SensorState, check_period
from .supervisor_table import SOLVER_KEYS, calls, controller_faults

if TYPE_CHECKING:  # the batch module imports this one
    from .supervisor_batch import BatchSupervisorState

_CallController = Callable[["SupervisorState", Observation], tuple[Any, Any, dict[str, Any], str]]

_COMMAND_FAULTS = ("non_finite", "malformed", "negative")


@dataclass(frozen=True)
class SupervisorConfig:
    """How the supervisor reacts to faults (see the module docstring).

    Attributes
    ----------
    sensor : the plausibility limits of the angle sensor
    hold_periods : after a sensor fault, hold the last safe command for at most this many periods
    controller_hold_periods : the same after a controller fault (0: start decaying at once)
    ramp_periods : then decay the current linearly to zero over this many periods
    recovery_periods : plausible samples in a row before the controller resumes
    deadline : the controller's time budget per step [s]; ``None``: one period; ``math.inf``: unchecked
    latch : keep the fallback (to zero) after the first fault until :meth:`Supervisor.reset`
    max_fault_onsets : this many fault onsets within ``fault_window`` latch the fallback (``None``: never)
    fault_window : [s]
    resume_periods : soft start after a fault: for this many periods the charge per phase of each
        channel may rise by at most 1/``resume_periods`` of the envelope's charge limit per period
        (0: no soft start)
    response : the rule that the angle responds to the stimulation (``None``: not checked)
    latch_on : fault reasons that latch the fallback at once
    """

    sensor: SensorConfig = field(default_factory=SensorConfig)
    hold_periods: int = 5
    controller_hold_periods: int = 0
    ramp_periods: int = 20
    recovery_periods: int = 3
    deadline: float | None = None
    latch: bool = False
    max_fault_onsets: int | None = 3
    fault_window: float = 1.0
    resume_periods: int = 50
    response: ResponseCheck | None = None
    latch_on: tuple[str, ...] = ("sensor:frozen", "sensor:unresponsive")

    def __post_init__(self) -> None:
        for name in ("hold_periods", "controller_hold_periods", "recovery_periods", "resume_periods"):
            if not (isinstance(getattr(self, name), int) and getattr(self, name) >= 0):
                raise ValueError(f"{name} must be an integer >= 0, got {getattr(self, name)}")
        if not (isinstance(self.ramp_periods, int) and self.ramp_periods >= 1):
            raise ValueError(f"ramp_periods must be an integer >= 1, got {self.ramp_periods}")
        if self.deadline is not None and not self.deadline > 0:
            raise ValueError(f"deadline must be > 0 s, got {self.deadline}")


@dataclass(frozen=True)
class SupervisorState:
    """Everything the supervisor carries from one period to the next.

    Attributes
    ----------
    controller : the wrapped controller's state (``None`` until a plausible sample)
    envelope : the stateful envelope's state
    sensor : the last accepted sample
    last_safe : the last command delivered under normal control (the base of the fallback)
    fault : the active fault (``""`` under normal control)
    fault_periods : periods spent in the current fallback
    good : plausible samples in a row since the fault
    latched : the fallback is latched
    needs_reset : the controller must be reset before it steps again (after a sensor fault)
    hold : hold periods of the current fallback (set by the fault that started it)
    onsets : times [s] of the recent fault onsets (within ``fault_window``)
    resume : periods since control resumed after a fault, during the soft start (0: none)
    info_keys : the controller's info keys seen so far (filled with NaN in a fallback)
    response : the response check's window (:mod:`fesknee.safety.response`)
    """

    controller: Any
    envelope: EnvelopeState
    sensor: SensorState = SensorState()
    last_safe: Command = (OFF, OFF)
    fault: str = ""
    fault_periods: int = 0
    good: int = 0
    latched: bool = False
    needs_reset: bool = False
    hold: int = 0
    onsets: tuple[float, ...] = ()
    resume: int = 0
    info_keys: tuple[str, ...] = ()
    response: ResponseState = ResponseState()


def decay(command: Command, periods: int, hold: int, ramp: int) -> Command:
    """``command`` held ``hold`` periods, then its current decayed linearly to zero over ``ramp``.

    >>> [decay((Stim(60.0, 300.0, 40.0), OFF), k, hold=2, ramp=4)[0].current for k in range(7)]
    [60.0, 60.0, 45.0, 30.0, 15.0, 0.0, 0.0]
    """
    k = periods - hold + 1
    factor = 1.0 if k <= 0 else max(0.0, 1.0 - k / ramp)
    out = []
    for s in command:
        out.append(Stim(s.current * factor, s.pulse_width, s.frequency) if s.on and factor > 0 else OFF)
    return out[0], out[1]


def _driving(obs: Observation, sensor: SensorState) -> Observation:
    """``obs`` with the newest accepted sample (this period's, or the one held) as its angle."""
    theta = sensor.theta if sensor.theta is not None else obs.theta
    if isinstance(obs, Measurement):
        if obs.theta == theta and obs.sample_time == sensor.sample_time and not obs.earlier:
            return obs
        return replace(obs, theta=theta, sample_time=sensor.sample_time, earlier=())
    return obs if obs.theta == theta else replace(obs, theta=theta)


def _number(v: object) -> TypeGuard[float]:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


@dataclass(frozen=True)
class Supervisor:
    """``controller`` behind sensor checks, fault fallback and the stateful ``envelope``.

    Parameters
    ----------
    controller : any object following the controller protocol
    envelope : the stimulation envelope
    config : the reactions to faults
    clock : the clock [s] timing the controller's step for the deadline check; by default the
        thread's CPU time, so that the check sees the controller's own overrun and not the
        preemption of a loaded machine (the real-time loop counts wall-clock deadline misses)
    """

    controller: Any
    envelope: Envelope
    config: SupervisorConfig = field(default_factory=SupervisorConfig)
    clock: Callable[[], float] = time.thread_time

    @property
    def name(self) -> str:
        """The wrapped controller's name."""
        return getattr(self.controller, "name", "controller")

    def reset(self, obs: Observation) -> SupervisorState:
        """Start again: the controller is reset on the first plausible sample."""
        return SupervisorState(controller=None, envelope=self.envelope.reset(), needs_reset=True)

    def _call(self, state: SupervisorState, obs: Observation) -> tuple[Command | None, Any, dict[str, Any], str]:
        """The controller's step: (command, new controller state, info, fault reason or '')."""
        ctrl_state = state.controller
        try:
            if state.needs_reset or ctrl_state is None:
                ctrl_state = self.controller.reset(obs)
            start = self.clock()
            cmd, new_state, info = self.controller.step(ctrl_state, obs)
        except Exception:  # noqa: BLE001 -- any failure of the controller is a fault, never a crash
            return None, ctrl_state, {}, "controller:exception"
        elapsed = self.clock() - start
        info = dict(info) if isinstance(info, dict) else {}
        cmd, reason = self._judge(cmd, info, elapsed, obs.period)
        return cmd, new_state, info, reason

    def deadline(self, period: float) -> float:
        """The controller's time budget per step [s] at the loop's ``period``."""
        return self.config.deadline if self.config.deadline is not None else period

    def _judge(self, cmd: Any, info: dict[str, Any], elapsed: float, period: float) -> tuple[Command | None, str]:
        """(the command, or None, and the fault reason or '') of a controller step that returned: the
        one rule, :func:`controller_faults`, on this one result (a command the envelope cannot read as
        two stimulations of numbers, and a value of ``info`` that is no number, as NaN)."""
        _, ev = self.envelope.apply(cmd)
        if any(e.split(":")[1] in _COMMAND_FAULTS for e in ev):
            row = np.full((1, 2, 3), math.nan)
        else:
            row = np.array([[[s.current, s.pulse_width, s.frequency] for s in cmd]], dtype=float)
        values = {k: np.array([float(info[k]) if _number(info[k]) else math.nan]) for k in SOLVER_KEYS if k in info}
        reason = str(controller_faults(row, values, elapsed, self.deadline(period))[0])
        return (None if reason else cmd), reason

    def _soft_start(self, command: Command, last: Command) -> Command:
        """``command`` with each channel's charge per phase at most last's + max_charge / resume_periods."""
        safe, _ = self.envelope.apply(command)
        out = []
        for s, prev, q_max in zip(safe, last, self.envelope.max_charge, strict=True):
            if not s.on:
                out.append(s)
                continue
            q_prev = prev.current * prev.pulse_width * 1e-3 if prev.on else 0.0
            q_cap = q_prev + q_max / self.config.resume_periods
            if s.current * s.pulse_width * 1e-3 > q_cap:
                s = Stim(q_cap * 1e3 / s.pulse_width, s.pulse_width, s.frequency)
            out.append(s)
        return out[0], out[1]

    def step(self, state: SupervisorState, obs: Observation) -> tuple[Command, SupervisorState, dict[str, Any]]:
        """One period (see the module docstring)."""
        return self._step(state, obs, self._call)

    def _step(
        self, state: SupervisorState, obs: Observation, call_controller: _CallController
    ) -> tuple[Command, SupervisorState, dict[str, Any]]:
        """:meth:`step`, the controller called as ``call_controller(state, obs)`` (see :meth:`_call`)."""
        cfg = self.config
        ok, sensor, sensor_reason, fresh = check_period(cfg.sensor, state.sensor, obs)
        if ok and cfg.response is not None and state.response.unresponsive:
            ok, sensor_reason = False, "sensor:unresponsive"
        events: list[str] = []
        cmd: Command | None = None
        info: dict[str, Any] = {}
        reason = sensor_reason
        ctrl_state, needs_reset = state.controller, state.needs_reset or bool(sensor_reason)
        in_fault = bool(state.fault) or state.latched
        good_a, call_a = calls(
            cfg.recovery_periods, ok, fresh, state.good, state.latched, in_fault, state.fault.startswith("controller:")
        )
        good, call = int(good_a), bool(call_a)
        if call:
            cmd, new_ctrl, info, reason = call_controller(state, _driving(obs, sensor))
            # after a failed step the controller restarts from reset: its state (an integrator
            # that kept integrating, a warm start) no longer matches what reached the muscle
            ctrl_state, needs_reset = new_ctrl, bool(reason)
        keys = tuple(dict.fromkeys(state.info_keys + tuple(k for k in info if k != "events")))
        values: dict[str, Any] = {}
        for k in keys:
            v = info.get(k, math.nan)
            values[k] = float(v) if _number(v) else math.nan
        onsets, latched = state.onsets, state.latched or (cfg.latch and cmd is None)
        latch_now = cmd is None and reason in cfg.latch_on and not latched
        resume = 0
        if cmd is not None:
            fault, periods, hold = "", 0, 0
            if in_fault:
                events.append("supervisor:recovered")
            if cfg.resume_periods and (in_fault or state.resume):
                resume = 0 if state.resume >= cfg.resume_periods else state.resume + 1
            chosen = self._soft_start(cmd, state.envelope.last) if resume else cmd
        else:
            reason = reason or state.fault or "supervisor:latched"
            if reason != state.fault:
                events.append(reason)
            if latch_now:
                latched = True
                events.append("supervisor:latched")
            if not in_fault:
                onsets = tuple(x for x in onsets if x > obs.t - cfg.fault_window) + (obs.t,)
                if cfg.max_fault_onsets is not None and len(onsets) >= cfg.max_fault_onsets and not state.latched:
                    latched = True
                    events.append("supervisor:latched")
            fault = reason
            periods = state.fault_periods + 1 if in_fault else 0
            if in_fault:
                hold = state.hold
            else:
                hold = cfg.controller_hold_periods if fault.startswith("controller:") else cfg.hold_periods
            chosen = decay(state.last_safe, periods, hold, cfg.ramp_periods)
        safe, env_state, env_events = self.envelope.step(state.envelope, chosen, sensor.theta)
        events += env_events
        response = state.response
        if cfg.response is not None:
            response = observe(cfg.response, response, obs.t, safe, sensor.theta)
        new = SupervisorState(
            controller=ctrl_state,
            envelope=env_state,
            sensor=sensor,
            last_safe=safe if cmd is not None else state.last_safe,
            fault=fault,
            fault_periods=periods,
            good=good if fault else 0,
            latched=latched,
            needs_reset=needs_reset,
            hold=hold,
            onsets=onsets,
            resume=resume,
            info_keys=keys,
            response=response,
        )
        values["fallback"] = 1.0 if cmd is None else 0.0
        values["events"] = tuple(events)
        return safe, new, values

    # -- N plants in lockstep ---------------------------------------------------------------------

    def reset_batch(self, obs: ObservationBatch) -> BatchSupervisorState:
        """N supervisors' states (see :meth:`reset` and :mod:`fesknee.safety.supervisor_batch`)."""
        from .supervisor_batch import reset_batch

        return reset_batch(self, obs)

    def step_batch(
        self, state: BatchSupervisorState, obs: ObservationBatch
    ) -> tuple[np.ndarray, BatchSupervisorState, dict[str, Any]]:
        """One period for N plants: run i's numbers are :meth:`step`'s for run i alone."""
        from .supervisor_batch import step_batch

        return step_batch(self, state, obs)
