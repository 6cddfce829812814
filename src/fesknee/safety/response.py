"""The knee must respond: stimulation that rose with no movement of the angle is a sensor fault.

A frozen sensor with fresh time stamps, a goniometer that slipped off the leg, an IMU lying on the
table: the reading stays put while the controller, seeing an error that never shrinks, raises the
stimulation towards its limit. :func:`observe` watches the delivered command and the accepted angle
and raises ``sensor:unresponsive`` by this rule:

    over the last ``window_s`` (1.5 s), one channel's recruitment -- the subject's recruitment
    curve at the delivered current and pulse width, the fraction of the muscle excited -- has
    stayed for the last ``hold_s`` (0.5 s) at least ``min_rise`` (0.25) above its lowest value in
    the window, the other channel's has not risen by half as much (no co-contraction), and the
    accepted knee angle moved by less than ``min_motion_deg`` (1 deg: its range over the window).

The chapter's model gives the expected response: a quarter of the quadriceps or the hamstrings
recruited for half a second moves the knee by far more than a degree from every angle inside the
envelope, on every shipped subject, also at the fatigue model's lowest fitness
(``tests/test_safety_freshness.py`` measures the smallest movement and its margin). A steady hold --
stimulation high but not rising -- never trips it, and there is no fitness reason for the rise:
fatigue lowers the force over tens of seconds (``docs/fatigue.md``), so compensating it raises the
recruitment by far less than 0.25 within 1.5 s.

Examples
--------
>>> from fesknee.model.params import load_subject
>>> from fesknee.model.stimulation import OFF, Stim
>>> check = ResponseCheck.from_subject(load_subject("healthy"))
>>> state, t = ResponseState(), 0.0
>>> for k in range(120):  # 0 -> 60 mA at 300 us in 0.6 s, then held; the angle stuck at 90 deg
...     i = min(60.0, k * 1.0)
...     state = observe(check, state, k * 0.01, (Stim(i, 300.0, 40.0) if i else OFF, OFF), 1.5708)
>>> state.unresponsive
True
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

from ..model.stimulation import recruitment

__all__ = ["ResponseCheck", "ResponseState", "observe"]


@dataclass(frozen=True)
class ResponseCheck:
    """The response rule's limits and the subject's recruitment curves (see the module docstring).

    Attributes
    ----------
    quadriceps, hamstrings : the subject's muscles (their recruitment curves)
    window_s : the window looked back over [s]
    hold_s : the rise must have lasted this long at the end of the window [s]
    min_rise : the rise of recruitment that must move the knee [1]
    min_motion_deg : less movement than this over the window is none [deg]
    bins : the window is kept in this many bins (minimum and maximum per bin)
    """

    quadriceps: Any
    hamstrings: Any
    window_s: float = 1.5
    hold_s: float = 0.5
    min_rise: float = 0.25
    min_motion_deg: float = 1.0
    bins: int = 30

    def __post_init__(self) -> None:
        if not (0 < self.hold_s < self.window_s and math.isfinite(self.window_s)):
            raise ValueError(f"need 0 < hold_s < window_s, got {self.hold_s}, {self.window_s}")
        if not (0 < self.min_rise <= 1 and self.min_motion_deg > 0 and self.bins >= 3):
            raise ValueError("min_rise must be in (0, 1], min_motion_deg > 0 and bins >= 3")

    @classmethod
    def from_subject(cls, subject: Any, **limits: Any) -> ResponseCheck:
        """The check with ``subject``'s two recruitment curves."""
        return cls(subject.quadriceps, subject.hamstrings, **limits)

    def recruitments(self, command: Any) -> tuple[float, float]:
        """The recruitment of each channel of ``command`` (0 for a channel off or malformed)."""
        out = []
        for s, curve in zip(command, (self.quadriceps, self.hamstrings), strict=True):
            try:
                a = float(recruitment(s.current, s.pulse_width, curve)) if s.on else 0.0
            except (AttributeError, TypeError, ValueError):
                a = 0.0
            out.append(a if math.isfinite(a) else 0.0)
        return out[0], out[1]


@dataclass(frozen=True)
class ResponseState:
    """The window: per bin (index, lowest quadriceps and hamstrings recruitment, lowest and highest
    angle [deg]), oldest first, and whether the rule fired at the last observation."""

    bins: tuple[tuple[int, float, float, float, float], ...] = ()
    unresponsive: bool = False


def observe(check: ResponseCheck, state: ResponseState, t: float, command: Any, theta: float | None) -> ResponseState:
    """The window after the period at ``t`` [s] delivered ``command`` with the accepted angle
    ``theta`` [rad] (``None``: no accepted angle yet)."""
    if theta is None or not math.isfinite(theta):
        return ResponseState()
    width = check.window_s / check.bins
    idx = int(math.floor(t / width))
    aq, ah = check.recruitments(command)
    deg = math.degrees(theta)
    bins = list(state.bins)
    if bins and bins[-1][0] == idx:
        _, q0, h0, lo, hi = bins[-1]
        bins[-1] = (idx, min(q0, aq), min(h0, ah), min(lo, deg), max(hi, deg))
    else:
        bins.append((idx, aq, ah, deg, deg))
    bins = [b for b in bins if b[0] > idx - check.bins]
    new = replace(state, bins=tuple(bins), unresponsive=False)
    recent = [b for b in bins if b[0] > idx - math.ceil(check.hold_s / width)]
    rise_q = min(b[1] for b in recent) - min(b[1] for b in bins)
    rise_h = min(b[2] for b in recent) - min(b[2] for b in bins)
    motion = max(b[4] for b in bins) - min(b[3] for b in bins)
    one_sided = (rise_q >= check.min_rise and rise_h < check.min_rise / 2) or (
        rise_h >= check.min_rise and rise_q < check.min_rise / 2
    )
    return replace(new, unresponsive=one_sided and motion < check.min_motion_deg)
