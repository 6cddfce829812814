"""Sensor plausibility: each check decides within the control period it sees the sample.

A measurement is an :class:`~fesknee.control.base.Observation` -- or a
:class:`~fesknee.control.base.Measurement`, which adds the sensor's own time stamp -- checked by
:func:`check_sample` against the previous accepted sample:

``sensor:non_finite``
    the angle is NaN or infinite (or not a number at all);
``sensor:dropout``
    no sample arrived this period (``Measurement.sample_time is None``);
``sensor:stale_timestamp``
    the sample's time stamp did not advance past the last sample received (a repeated
    or stuck sample) or is not a finite number;
``sensor:out_of_range``
    the angle is outside ``angle_range_deg``;
``sensor:jump``
    the angle moved more than ``max_rate_deg_s`` times the time since the last
    accepted sample (plus ``jump_margin_deg`` for noise) -- and, once a jump was
    seen, every sample that continues the jumped signal (within the same rate
    bound of the last rejected sample): a jump ends only when the signal comes
    back, so a lasting offset is never re-accepted, whatever time has passed;
``sensor:frozen``
    (off by default) the value stayed bit-identical for ``max_frozen_periods``.

Examples
--------
>>> cfg = SensorConfig()
>>> prev = SensorState()
>>> ok, prev, reason = check_sample(cfg, prev, Measurement(0.0, 1.0, 1.0, sample_time=0.0))
>>> ok, reason
(True, '')
>>> check_sample(cfg, prev, Measurement(0.01, 1.5, 1.0, sample_time=0.01))[2]
'sensor:jump'
>>> check_sample(cfg, prev, Measurement(0.01, 1.0, 1.0, sample_time=0.0))[2]
'sensor:stale_timestamp'
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from ..control.base import Measurement, Observation

__all__ = ["Measurement", "SensorConfig", "SensorState", "check_sample", "sample_time"]


@dataclass(frozen=True)
class SensorConfig:
    """Plausibility limits of the knee-angle sensor.

    Attributes
    ----------
    angle_range_deg : plausible angles [deg] (a goniometer reading outside is a fault)
    max_rate_deg_s : largest plausible angular speed [deg/s]
    jump_margin_deg : allowance for noise added to the jump threshold [deg]
    max_frozen_periods : bit-identical values for this many periods is a fault (``None``: off)
    """

    angle_range_deg: tuple[float, float] = (-20.0, 170.0)
    max_rate_deg_s: float = 600.0
    jump_margin_deg: float = 2.0
    max_frozen_periods: int | None = None


@dataclass(frozen=True)
class SensorState:
    """The last accepted sample (angle [rad], its time stamp [s]), how long its value has stood,
    the time stamp of the last sample received, accepted or not [s], and the last sample rejected
    as a jump, (angle, time stamp), while the jump lasts."""

    theta: float | None = None
    sample_time: float | None = None
    frozen: int = 0
    received: float | None = None
    jumped: tuple[float, float] | None = None


def sample_time(obs: Observation) -> float | None:
    """The sensor time stamp of ``obs`` (its ``t`` for a plain observation)."""
    return obs.sample_time if isinstance(obs, Measurement) else obs.t


def check_sample(cfg: SensorConfig, prev: SensorState, obs: Observation) -> tuple[bool, SensorState, str]:
    """Check one sample: (plausible, new state, reason or ``""``).

    The accepted sample only advances on a plausible sample; the last received time stamp on
    any sample with a valid, new time stamp.
    """
    theta, ts = obs.theta, sample_time(obs)
    if ts is None:
        return False, prev, "sensor:dropout"
    if not isinstance(ts, (int, float)) or isinstance(ts, bool) or not math.isfinite(ts):
        return False, prev, "sensor:stale_timestamp"
    last = max((x for x in (prev.received, prev.sample_time) if x is not None), default=None)
    if last is not None and ts <= last:
        return False, prev, "sensor:stale_timestamp"
    prev = replace(prev, received=float(ts))
    if not isinstance(theta, (int, float)) or isinstance(theta, bool) or not math.isfinite(theta):
        return False, prev, "sensor:non_finite"
    lo, hi = cfg.angle_range_deg
    if not lo <= math.degrees(theta) <= hi:
        return False, prev, "sensor:out_of_range"
    if prev.jumped is not None:
        j_theta, j_ts = prev.jumped
        if abs(math.degrees(theta - j_theta)) <= cfg.max_rate_deg_s * (ts - j_ts) + cfg.jump_margin_deg:
            return False, replace(prev, jumped=(float(theta), float(ts))), "sensor:jump"
    if prev.theta is not None and prev.sample_time is not None:  # set together (accepted sample)
        allowed = cfg.max_rate_deg_s * (ts - prev.sample_time) + cfg.jump_margin_deg
        if abs(math.degrees(theta - prev.theta)) > allowed:
            return False, replace(prev, jumped=(float(theta), float(ts))), "sensor:jump"
    frozen = prev.frozen + 1 if prev.theta is not None and theta == prev.theta else 0
    if cfg.max_frozen_periods is not None and frozen >= cfg.max_frozen_periods:
        return False, SensorState(float(theta), float(ts), frozen, float(ts)), "sensor:frozen"
    return True, SensorState(float(theta), float(ts), frozen, float(ts)), ""
