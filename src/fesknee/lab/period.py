"""One period of the wall-clock loop as data: :class:`PeriodRecord`, and what an observer provides.

The loop (:func:`fesknee.lab.realtime.run_realtime`) fills one frozen record per period, after the
command was sent, and hands it to each observer (the recording, the live view, an LSL outlet).
:attr:`PeriodRecord.columns` is the period as named numbers, units in the names (the recording's
columns). A new quantity is a new field and its column here; the observers need no change.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from functools import cached_property
from typing import Any, Protocol, runtime_checkable

from ..control.base import INFO_KEYS, Measurement

__all__ = ["PeriodRecord", "Observer", "Prepares", "Syncs", "INFO_COLUMNS", "columns_of"]

INFO_COLUMNS = tuple(k for k in INFO_KEYS if k != "events")
"""The numeric ``info`` keys recorded every period (NaN when the controller did not give one)."""


@dataclass(frozen=True)
class PeriodRecord:
    """What one period of the wall-clock loop did.

    Attributes
    ----------
    k : period index
    t : run time of the period [s]
    jitter_ms : start - scheduled start [ms]
    start, t_read, t_step, t_sent : clock times [s] of the period's start, the sensor read, the
        controller's step and the stimulator's acknowledgement
    latency_ms : age of the sample when the stimulator acknowledged the command [ms] (NaN: no sample)
    measurement : what the controller saw (after injected sensor faults)
    sample_value, sample_sensor_time : the sensor's raw value of the period's sample (NaN: no sample or
        a sensor that keeps none) and the sensor's own time stamp of its newest sample [s]
    theta_accepted : the supervisor's last accepted angle [rad] (NaN without a supervisor)
    sample_age_ms : age at the read of the sample that drove the period -- the supervisor's newest
        accepted one, new or held [ms] (NaN without a supervisor or before a sample)
    reference, reference_rate : [rad], [rad/s]
    requested : the controller's command before the envelope (``None``: not a supervisor's run)
    command : the command sent
    info : the controller chain's ``info``
    events : the period's events (the chain's, then the sensor's)
    faults : the injected faults acting at ``t`` (their kinds)
    """

    k: int
    t: float
    jitter_ms: float
    start: float
    t_read: float
    t_step: float
    t_sent: float
    latency_ms: float
    measurement: Measurement
    sample_value: float
    sample_sensor_time: float
    theta_accepted: float
    sample_age_ms: float
    reference: float
    reference_rate: float
    requested: Any
    command: Any
    info: Mapping[str, Any]
    events: tuple[str, ...]
    faults: tuple[str, ...]

    @cached_property
    def columns(self) -> dict[str, Any]:
        """The period as named numbers (units in the names), ``events`` and ``faults`` as ``;``-text."""
        m = self.measurement
        return {
            "k": self.k,
            "t_s": self.t,
            "jitter_ms": self.jitter_ms,
            "read_ms": (self.t_read - self.start) * 1e3,
            "step_ms": (self.t_step - self.t_read) * 1e3,
            "ack_ms": (self.t_sent - self.t_step) * 1e3,
            "latency_ms": self.latency_ms,
            "sample_time_s": math.nan if m.sample_time is None else m.sample_time,
            "sensor_raw": self.sample_value,
            "sensor_time_native_s": self.sample_sensor_time,
            "theta_deg": math.degrees(m.theta) if isinstance(m.theta, float) else math.nan,
            "theta_accepted_deg": math.degrees(self.theta_accepted)
            if isinstance(self.theta_accepted, float)
            else math.nan,
            "sample_age_ms": self.sample_age_ms,
            "theta_ref_deg": math.degrees(self.reference),
            "theta_ref_rate_deg_s": math.degrees(self.reference_rate),
            **_stim_columns("req_", self.requested),
            **_stim_columns("", self.command),
            **{f"info_{key}": _num(self.info.get(key)) for key in INFO_COLUMNS},
            "events": ";".join(self.events),
            "faults": ";".join(self.faults),
        }


@runtime_checkable
class Observer(Protocol):
    """Takes each period's record, after the command was sent; it must not block.

    It may also provide :class:`Prepares` (told a template record before the clock starts: the
    recording's schema) and :class:`Syncs` (told the clock value of run time 0)."""

    def __call__(self, record: PeriodRecord) -> None: ...


@runtime_checkable
class Prepares(Protocol):
    """An observer told a template record before the clock starts."""

    def prepare(self, record: PeriodRecord) -> None: ...


@runtime_checkable
class Syncs(Protocol):
    """A sensor or an observer told the monotonic clock value [s] of run time 0."""

    def sync(self, epoch: float) -> None: ...


def columns_of(period: PeriodRecord | Mapping[str, Any]) -> Mapping[str, Any]:
    """A period's named numbers: a record's :attr:`~PeriodRecord.columns`, or such a mapping itself (a
    recorded row played back to an observer)."""
    return period.columns if isinstance(period, PeriodRecord) else period


def _num(v: Any) -> float:
    try:
        return float(v)
    except (TypeError, ValueError):
        return math.nan


def _pair(cmd: Any) -> tuple[Any, Any]:
    """``cmd`` as two channel objects (``None`` for what is missing or malformed)."""
    try:
        q, h = cmd
        return q, h
    except (TypeError, ValueError):
        return None, None


_STIM_FIELDS = (("current", "mA"), ("pulse_width", "us"), ("frequency", "Hz"))
_MISSING = object()


def _stim_columns(prefix: str, cmd: Any) -> dict[str, float]:
    """A command's six numbers (NaN for what is missing or malformed: a controller may return anything)."""
    out = {}
    for name, s in zip(("q", "h"), _pair(cmd), strict=True):
        values = [getattr(s, a, _MISSING) for a, _ in _STIM_FIELDS] if s is not None else [_MISSING] * 3
        ok = all(v is not _MISSING for v in values)
        for (a, unit), v in zip(_STIM_FIELDS, values, strict=True):
            out[f"{prefix}{name}_{a}_{unit}"] = _num(v) if ok else math.nan
    return out
