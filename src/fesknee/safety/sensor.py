"""Sensor plausibility and freshness: every sample is checked, the newest plausible one drives.

A measurement is an :class:`~fesknee.control.base.Observation` -- or a
:class:`~fesknee.control.base.Measurement`, which adds the sensor's own time stamp and the earlier
samples of the period's chunk. :func:`check_period` checks every sample of the period, oldest first,
with :func:`check_sample` against the previous accepted sample, then the freshness of the newest
accepted one:

``sensor:dropout``
    no usable sample: the newest accepted sample is older than the age bound
    (``t - sample_time > max_sample_age_ms``, default :data:`DEFAULT_AGE_PERIODS` periods), or
    there was never one. Between samples the newest accepted sample is *held* (no extrapolation):
    a period without a new sample is normal while that sample is fresh;
``sensor:non_finite``
    the angle is NaN or infinite (or not a number at all);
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
    the value stayed bit-identical over samples spanning ``max_frozen_s`` seconds of their time
    stamps (off in :class:`SensorConfig` by default; ``fesknee run`` turns it on per sensor kind,
    :data:`FROZEN_S`).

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
>>> check_period(cfg, prev, Measurement(0.02, 1.0, 1.0, sample_time=None))[::2]  # held: 20 ms old
(True, '')
>>> check_period(cfg, prev, Measurement(0.04, 1.0, 1.0, sample_time=None))[::2]  # older than 3 periods
(False, 'sensor:dropout')
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from ..control.base import Measurement, Observation

__all__ = [
    "Measurement",
    "SensorConfig",
    "SensorState",
    "check_sample",
    "check_period",
    "sample_time",
    "max_age_s",
    "DEFAULT_AGE_PERIODS",
    "FROZEN_S",
]

DEFAULT_AGE_PERIODS = 3
"""Default sample age bound, in control periods (30 ms at 100 Hz)."""

FROZEN_S = {"lsl": 1.0, "serial": 1.0, "udp": 1.0, "replay": 1.0, "imu": 0.25, "virtual": None}
"""``fesknee run``'s frozen-value threshold per sensor scheme [s] (``None``: off, a noise-free
sensor); any other scheme gets :data:`FROZEN_S_DEFAULT`. A sensor spec changes it with
``?frozen_s=SECONDS`` or turns it off explicitly with ``?frozen_s=off`` (see ``docs/lab.md``)."""

FROZEN_S_DEFAULT = 1.0
"""Frozen-value threshold of a sensor scheme not in :data:`FROZEN_S` [s]."""


@dataclass(frozen=True)
class SensorConfig:
    """Plausibility limits of the knee-angle sensor.

    Attributes
    ----------
    angle_range_deg : plausible angles [deg] (a goniometer reading outside is a fault)
    max_rate_deg_s : largest plausible angular speed [deg/s]
    jump_margin_deg : allowance for noise added to the jump threshold [deg]
    max_frozen_s : bit-identical values over samples spanning this long is a fault [s] (``None``: off)
    max_sample_age_ms : the newest accepted sample is usable while it is at most this old [ms]
        (``None``: :data:`DEFAULT_AGE_PERIODS` periods of the observation)
    """

    angle_range_deg: tuple[float, float] = (-20.0, 170.0)
    max_rate_deg_s: float = 600.0
    jump_margin_deg: float = 2.0
    max_frozen_s: float | None = None
    max_sample_age_ms: float | None = None

    def __post_init__(self) -> None:
        for name in ("max_frozen_s", "max_sample_age_ms"):
            v = getattr(self, name)
            if v is not None and not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a number > 0 or None, got {v}")


@dataclass(frozen=True)
class SensorState:
    """The last accepted sample (angle [rad], its time stamp [s]), the time stamp of the first
    accepted sample of its bit-identical run [s], the time stamp of the last sample received,
    accepted or not [s], and the last sample rejected as a jump, (angle, time stamp), while the
    jump lasts."""

    theta: float | None = None
    sample_time: float | None = None
    frozen_since: float | None = None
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
    same = prev.theta is not None and theta == prev.theta and prev.frozen_since is not None
    since = prev.frozen_since if same else float(ts)
    new = SensorState(float(theta), float(ts), since, float(ts))
    if cfg.max_frozen_s is not None and since is not None and same and ts - since >= cfg.max_frozen_s:
        return False, new, "sensor:frozen"
    return True, new, ""


def max_age_s(cfg: SensorConfig, period: float) -> float:
    """The sample age bound [s] of ``cfg`` at the control ``period`` [s]."""
    return DEFAULT_AGE_PERIODS * period if cfg.max_sample_age_ms is None else cfg.max_sample_age_ms / 1e3


def check_period(cfg: SensorConfig, prev: SensorState, obs: Observation) -> tuple[bool, SensorState, str, bool]:
    """Check one period's samples: (usable, new state, reason or ``""``, a new sample was accepted).

    Every sample of the period (``obs.earlier``, then ``obs.theta`` at ``obs.sample_time``) goes
    through :func:`check_sample`, oldest first; the period is a fault with the first implausible
    sample's reason. Otherwise the newest accepted sample -- this period's, or the one held from
    before -- is usable while its age ``obs.t - sample_time`` is within :func:`max_age_s`; it is
    ``new.theta`` at ``new.sample_time``.
    """
    ts = sample_time(obs)
    samples = [*getattr(obs, "earlier", ()), (ts, obs.theta)] if ts is not None else []
    reason, state, fresh = "", prev, False
    for stamp, theta in samples:
        ok, state, why = check_sample(cfg, state, Measurement(obs.t, theta, obs.theta_ref, sample_time=stamp))
        fresh = fresh or ok
        reason = reason or why
    if reason:
        return False, state, reason, fresh
    if state.sample_time is None or obs.t - state.sample_time > max_age_s(cfg, obs.period) + 1e-9:
        return False, state, "sensor:dropout", False
    return True, state, "", fresh
