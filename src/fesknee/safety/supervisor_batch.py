"""The supervisor for N plants in lockstep: quiet runs with array operations, the others one by one.

A run is *quiet* at a sample when nothing happens to it: it is under normal control (no fault, no
latch, no soft start), its sample passes every plausibility check, its controller's step returned a
finite command with a successful solve in time, and the stateful envelope would not intervene (the
command is inside the static envelope, rises within the slew limit, and the angle guard is not
touching a channel that stimulates). A quiet run's new state is computed with numpy for all quiet
runs at once; every other run goes through the scalar period
(:meth:`~fesknee.safety.supervisor.Supervisor._step`) with its share of the controller's batched
result. Run i's numbers are therefore :meth:`Supervisor.step`'s for run i alone
(``tests/test_safety_supervisor_batch.py``). Who steps the controller and what is a controller fault are
:mod:`fesknee.safety.supervisor_table`'s rules, the same as the scalar form's.

The wrapped controller is stepped for all N runs at once. A run whose controller must start again
is reset (:func:`~fesknee.control.base.reset_where`); a run that does not call its controller at
this sample is given its last accepted angle, so that a vectorised controller never sees a NaN, and
its result is discarded -- such a run is always reset before it calls its controller again. A
controller that raises fails the step of every run that called it (an injected exception, timed by
``obs.t``, hits every run at once anyway); the deadline applies to each run's share of the batched
step's time.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from ..control.base import ObservationBatch, as_batch, reset_where
from ..model.stimulation import Stim
from .envelope import EnvelopeState
from .response import ResponseState
from .sensor import Measurement, SensorState, check_period, max_age_s
from .supervisor_table import calls, controller_faults

# ``sup`` is a :class:`~fesknee.safety.supervisor.Supervisor` and ``template`` its state: typed Any, since
# importing them here, even for the type checker, would be an import cycle (supervisor imports this module)
Supervisor = Any
SupervisorState = Any

__all__ = ["BatchSupervisorState", "reset_batch", "step_batch"]


def _nan(v: float | None) -> float:
    return math.nan if v is None else float(v)


def _opt(v: float) -> float | None:
    return None if math.isnan(v) else float(v)


def _pair(row: np.ndarray) -> tuple[Stim, Stim]:
    return Stim(*map(float, row[0])), Stim(*map(float, row[1]))


def _row(cmd: tuple[Stim, Stim]) -> list[list[float]]:
    return [[c.current, c.pulse_width, c.frequency] for c in cmd]


@dataclass(frozen=True, eq=False)
class BatchSupervisorState:
    """N supervisors' states as arrays (runs along the first axis); see :class:`SupervisorState`.

    Floats that the scalar state holds as ``None`` are NaN here; commands are (N, 2, 3) arrays.
    """

    template: SupervisorState
    controller: object
    started: np.ndarray
    s_theta: np.ndarray
    s_time: np.ndarray
    s_frozen_since: np.ndarray
    s_received: np.ndarray
    s_jumped: np.ndarray
    e_last: np.ndarray
    e_theta: np.ndarray
    e_counts: tuple[Any, ...]
    last_safe: np.ndarray
    fault: tuple[str, ...]
    fault_periods: np.ndarray
    good: np.ndarray
    latched: np.ndarray
    needs_reset: np.ndarray
    hold: np.ndarray
    onsets: tuple[Any, ...]
    resume: np.ndarray
    info_keys: tuple[str, ...]
    response: tuple[ResponseState, ...] = ()

    def item(self, i: int) -> SupervisorState:
        """Run ``i``'s scalar state (its controller state stays in the batch: ``controller`` is None)."""
        jumped = self.s_jumped[i]
        sensor = SensorState(
            _opt(self.s_theta[i]),
            _opt(self.s_time[i]),
            _opt(self.s_frozen_since[i]),
            _opt(self.s_received[i]),
            None if math.isnan(jumped[0]) else (float(jumped[0]), float(jumped[1])),
        )
        env = EnvelopeState(_pair(self.e_last[i]), self.e_counts[i], _opt(self.e_theta[i]))
        return replace(
            self.template,
            controller=None,
            envelope=env,
            sensor=sensor,
            last_safe=_pair(self.last_safe[i]),
            fault=self.fault[i],
            fault_periods=int(self.fault_periods[i]),
            good=int(self.good[i]),
            latched=bool(self.latched[i]),
            needs_reset=bool(self.needs_reset[i]),
            hold=int(self.hold[i]),
            onsets=self.onsets[i],
            resume=int(self.resume[i]),
            info_keys=self.info_keys,
            response=self.response[i] if self.response else ResponseState(),
        )


def reset_batch(sup: Supervisor, obs: ObservationBatch) -> BatchSupervisorState:
    """N supervisors before the first period (each one :meth:`Supervisor.reset`)."""
    n = obs.n
    nan = np.full(n, math.nan)
    template = sup.reset(obs.item(0))
    counts = template.envelope.counts
    return BatchSupervisorState(
        template=template,
        controller=None,
        started=np.zeros(n, bool),
        s_theta=nan.copy(),
        s_time=nan.copy(),
        s_frozen_since=nan.copy(),
        s_received=nan.copy(),
        s_jumped=np.full((n, 2), math.nan),
        e_last=np.zeros((n, 2, 3)),
        e_theta=nan.copy(),
        e_counts=(counts,) * n,
        last_safe=np.zeros((n, 2, 3)),
        fault=("",) * n,
        fault_periods=np.zeros(n, int),
        good=np.zeros(n, int),
        latched=np.zeros(n, bool),
        needs_reset=np.ones(n, bool),
        hold=np.zeros(n, int),
        onsets=((),) * n,
        resume=np.zeros(n, int),
        info_keys=(),
        response=(ResponseState(),) * n if sup.config.response is not None else (),
    )


def _measurement(obs: ObservationBatch, ts: np.ndarray, i: int) -> Measurement:
    return Measurement(
        t=float(obs.t),
        theta=float(obs.theta[i]),
        theta_ref=float(obs.theta_ref[i]),
        theta_ref_rate=float(obs.theta_ref_rate[i]),
        period=obs.period,
        sample_time=_opt(ts[i]),
    )


def _quiet_samples(
    sup: Supervisor, st: BatchSupervisorState, theta: np.ndarray, ts: np.ndarray, obs: ObservationBatch
) -> tuple[np.ndarray, np.ndarray]:
    """(plausible and fresh for sure, the new frozen-since stamps): the fast form of :func:`check_period`
    for a period with one new sample."""
    cfg = sup.config.sensor
    lo, hi = cfg.angle_range_deg
    last = np.fmax(st.s_received, st.s_time)
    with np.errstate(invalid="ignore"):
        deg = np.degrees(theta)
        stamp_ok = np.isfinite(ts) & (np.isnan(last) | (ts > last))
        stamp_ok &= obs.t - ts <= max_age_s(cfg, obs.period) + 1e-9
        theta_ok = np.isfinite(theta) & (deg >= lo) & (deg <= hi)
        allowed = cfg.max_rate_deg_s * (ts - st.s_time) + cfg.jump_margin_deg
        jump_ok = np.isnan(st.s_jumped[:, 0]) & (
            np.isnan(st.s_theta) | (np.abs(deg - np.degrees(st.s_theta)) <= allowed)
        )
    same = ~np.isnan(st.s_theta) & (theta == st.s_theta) & ~np.isnan(st.s_frozen_since)
    since = np.where(same, st.s_frozen_since, ts)
    ok = stamp_ok & theta_ok & jump_ok
    if cfg.max_frozen_s is not None:
        with np.errstate(invalid="ignore"):
            ok &= ~(same & (ts - since >= cfg.max_frozen_s))
    return ok, since


def _quiet_envelope(sup: Supervisor, st: BatchSupervisorState, cmds: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """True where :meth:`Envelope.step` would pass ``cmds`` unchanged, without an event."""
    env = sup.envelope
    d = env.device
    inside = env.inside_batch(cmds)
    on = cmds[:, :, 0] > 0  # inside the envelope a channel is either off (zeros) or fully on
    last_on = np.all(st.e_last > 0, axis=2)
    base_i = np.where(last_on, st.e_last[:, :, 0], 0.0)
    base_pw = np.maximum(np.where(last_on, st.e_last[:, :, 1], d.min_pulse_width), d.min_pulse_width)
    rise_ok = (cmds[:, :, 0] <= base_i + env.max_current_step) & (cmds[:, :, 1] <= base_pw + env.max_pulse_width_step)
    deg = np.degrees(theta)
    prev = np.degrees(st.e_theta)
    ahead = np.where(np.isnan(prev), deg, deg + (deg - prev) * env.guard_lookahead)
    lo, hi = env.angle_range_deg
    guard_q = np.minimum(deg, ahead) < lo
    guard_h = np.maximum(deg, ahead) > hi
    guarded = np.stack([guard_q, guard_h], axis=1)
    return np.asarray(inside & np.all(~on | (rise_ok & ~guarded), axis=1), dtype=bool)


def step_batch(
    sup: Supervisor, st: BatchSupervisorState, obs: ObservationBatch
) -> tuple[np.ndarray, BatchSupervisorState, dict[str, Any]]:
    """One period of N supervisors (see the module docstring)."""
    cfg = sup.config
    n = obs.n
    inner = as_batch(sup.controller)
    theta = np.asarray(obs.theta, dtype=float)
    ts = np.full(n, float(obs.t)) if obs.sample_time is None else np.asarray(obs.sample_time, dtype=float)
    faulted = np.array([bool(f) for f in st.fault])
    ctrl_fault = np.array([f.startswith("controller:") for f in st.fault])
    in_fault = faulted | st.latched
    sample_quiet, frozen = _quiet_samples(sup, st, theta, ts, obs)
    if cfg.response is not None:  # the response window is kept run by run: the scalar period for all
        sample_quiet[:] = False
    # who calls the controller: exactly the scalar rule, with the scalar check where the fast one is unsure
    ok, fresh, drive = sample_quiet.copy(), sample_quiet.copy(), theta.copy()
    for i in np.flatnonzero(~sample_quiet):
        item = st.item(int(i))
        ok_i, sen, _, fresh_i = check_period(cfg.sensor, item.sensor, _measurement(obs, ts, int(i)))
        if ok_i and cfg.response is not None and item.response.unresponsive:
            ok_i = False
        ok[i], fresh[i] = ok_i, fresh_i
        drive[i] = math.nan if sen.theta is None else sen.theta
    good, call = calls(cfg.recovery_periods, ok, fresh, st.good, st.latched, in_fault, ctrl_fault)
    fallback_theta = np.where(np.isfinite(st.s_theta), st.s_theta, np.where(np.isfinite(theta), theta, math.pi / 2))
    inner_obs = ObservationBatch(
        obs.t, np.where(call, drive, fallback_theta), obs.theta_ref, obs.theta_ref_rate, obs.period
    )
    ctrl = st.controller
    need = call & (st.needs_reset | ~st.started)
    if ctrl is None:
        ctrl = inner.reset_batch(inner_obs)
    elif need.any():
        ctrl = reset_where(inner, inner_obs, ctrl, need)
    started = st.started | need
    raised = False
    cmds = np.zeros((n, 2, 3))
    info: dict[str, Any] = {}
    start = sup.clock()
    try:
        cmds, new_ctrl, info = inner.step_batch(ctrl, inner_obs)
        cmds = np.asarray(cmds, dtype=float).reshape(n, 2, 3)
    except Exception:  # noqa: BLE001 -- any failure of the controller is a fault, never a crash
        raised, new_ctrl = True, ctrl
    elapsed = (sup.clock() - start) / n
    info = {k: v for k, v in info.items() if k != "events"}
    keys = tuple(dict.fromkeys(st.info_keys + tuple(info)))
    if raised:
        reasons = np.full(n, "controller:exception")
    else:
        reasons = controller_faults(cmds, info, elapsed, sup.deadline(obs.period))
    ctrl_ok = reasons == ""
    state_quiet = ~in_fault & (st.resume == 0)
    quiet = sample_quiet & state_quiet & call & ctrl_ok
    quiet &= _quiet_envelope(sup, st, cmds, np.where(quiet, theta, 0.0))
    q = quiet
    # quiet runs, all at once
    out = np.where(q[:, None, None], cmds, 0.0)
    values: dict[str, Any] = {}
    for k in keys:
        v = np.asarray(info[k], dtype=float) if k in info else np.full(n, math.nan)
        values[k] = np.where(call, v, math.nan) if not raised else np.full(n, math.nan)
    new = dict(
        controller=new_ctrl,
        started=started,
        s_theta=np.where(q, theta, st.s_theta),
        s_time=np.where(q, ts, st.s_time),
        s_frozen_since=np.where(q, frozen, st.s_frozen_since),
        s_received=np.where(q, ts, st.s_received),
        s_jumped=st.s_jumped.copy(),
        e_last=np.where(q[:, None, None], cmds, st.e_last),
        e_theta=np.where(q, theta, st.e_theta),
        last_safe=np.where(q[:, None, None], cmds, st.last_safe),
        fault_periods=np.where(q, 0, st.fault_periods),
        good=np.where(q, 0, st.good),
        latched=st.latched.copy(),
        needs_reset=np.where(q, False, st.needs_reset),
        hold=np.where(q, 0, st.hold),
        resume=np.where(q, 0, st.resume),
    )
    e_counts, fault, onsets, responses = list(st.e_counts), list(st.fault), list(st.onsets), list(st.response)
    fallback = np.zeros(n)
    events: list[tuple[str, ...]] = [()] * n
    # every other run: the scalar period with its share of the batched result
    for i in np.flatnonzero(~q):
        info_i = {} if raised else {k: float(info[k][i]) for k in info}
        reason = str(reasons[i])
        result = (None if reason else _pair(cmds[i]), None, info_i, reason)
        safe, s_new, vals = sup._step(
            replace(st.item(int(i)), info_keys=keys), _measurement(obs, ts, int(i)), lambda *_, r=result: r
        )
        out[i] = _row(safe)
        sen, env = s_new.sensor, s_new.envelope
        new["s_theta"][i], new["s_time"][i] = _nan(sen.theta), _nan(sen.sample_time)
        new["s_frozen_since"][i] = _nan(sen.frozen_since)
        new["s_received"][i] = _nan(sen.received)
        new["s_jumped"][i] = sen.jumped if sen.jumped is not None else (math.nan, math.nan)
        new["e_last"][i], new["e_theta"][i], e_counts[i] = _row(env.last), _nan(env.theta), env.counts
        new["last_safe"][i] = _row(s_new.last_safe)
        fault[i], onsets[i] = s_new.fault, s_new.onsets
        for k in ("fault_periods", "good", "latched", "needs_reset", "hold", "resume"):
            new[k][i] = getattr(s_new, k)
        for k in keys:
            values[k][i] = vals.get(k, math.nan)
        fallback[i] = vals["fallback"]
        events[i] = vals["events"]
        if responses:
            responses[i] = s_new.response
    values["fallback"] = fallback
    values["events"] = events
    state = BatchSupervisorState(
        template=st.template,
        e_counts=tuple(e_counts),
        fault=tuple(fault),
        onsets=tuple(onsets),
        info_keys=keys,
        response=tuple(responses),
        **new,
    )
    return out, state, values
