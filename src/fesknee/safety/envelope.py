"""The stimulation envelope: the one layer between any controller and the stimulator.

Whatever a controller computes -- NaN, infinity, a negative or a huge current, a
wrong type -- what leaves the envelope is inside the configured limits:

* per channel, current <= min(subject's clinical limit, device limit);
* pulse width and frequency inside the device's ranges (0 means off);
* charge per phase I * PW <= ``max_charge`` (uC), by lowering the current;
* never agonist and antagonist at once unless co-contraction is enabled.

:meth:`Envelope.apply` is the stateless check. :meth:`Envelope.step` is the
stateful one, still pure (its :class:`EnvelopeState` is passed in and
returned): on top of :meth:`apply` it limits the rise of current and pulse width
per control period (slew rate; decreases are never limited) and guards the knee
angle: the muscle that drives the knee past ``angle_range_deg`` -- the
quadriceps below the extension limit (hyperextension), the hamstrings above the
flexion limit, or heading there within ``guard_lookahead`` periods at the
angle's last rate of change -- is ramped off by ``guard_ramp`` mA per period and
kept off while the knee is (or is heading) out of range. Each intervention is returned as a named event
``"channel:reason"`` and counted in the state.

Examples
--------
>>> from fesknee.model.params import load_subject
>>> from fesknee.model.stimulation import Stim, OFF
>>> env = Envelope.from_subject(load_subject("healthy"))
>>> cmd, events = env.apply((Stim(250.0, 300.0, 40.0), OFF))
>>> cmd[0].current, events
(100.0, ('quadriceps:current_limit',))
>>> env.apply((Stim(float("nan"), 300.0, 40.0), Stim(30.0, 300.0, 40.0)))[1]
('quadriceps:non_finite',)

The stateful envelope ramps a step up (here 20 mA per period):

>>> st = env.reset()
>>> cmd, st, ev = env.step(st, (Stim(60.0, 300.0, 40.0), OFF), theta=1.0)
>>> cmd[0].current, ev
(20.0, ('quadriceps:slew_limit',))
>>> cmd, st, ev = env.step(st, (Stim(60.0, 300.0, 40.0), OFF), theta=1.0)
>>> cmd[0].current, dict(st.counts)
(40.0, {'quadriceps:slew_limit': 2})
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any, TypeGuard

import numpy as np
import numpy.typing as npt

from ..model.params import Subject
from ..model.stimulation import OFF, Stim

CHANNELS = ("quadriceps", "hamstrings")

Command = tuple[Stim, Stim]


def _is_number(v: object) -> TypeGuard[float]:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


@dataclass(frozen=True)
class DeviceLimits:
    """What one stimulator can deliver: a row of :data:`DEVICE_LIMITS` (defaults: the RehaStim2).

    A ``*_step`` > 0 is the device's resolution: the envelope rounds current and pulse width *down*
    to it, so that what leaves the envelope is exactly what the device delivers (0: not rounded by
    the envelope). Steps are binary fractions (1, 0.5, 0.25 ...): the grid is exact in floating
    point. ``period_step_ms`` is the resolution of the pulse period the driver sends: the device
    stimulates at f = 1000 / (n * period_step_ms) Hz, n whole (0: any frequency in range).
    """

    max_current: float = 126.0
    """[mA]"""
    min_pulse_width: float = 20.0
    """[us]"""
    max_pulse_width: float = 500.0
    """[us]"""
    min_frequency: float = 1.0
    """[Hz]"""
    max_frequency: float = 100.0
    """[Hz]"""
    name: str = "rehastim2"
    """the ``--device`` name"""
    channels: int = 8
    """stimulation channels of the device"""
    current_step: float = 0.0
    """[mA]"""
    pulse_width_step: float = 0.0
    """[us]"""
    period_step_ms: float = 0.0
    """[ms]"""
    per_command_frequency: bool = True
    """each command may carry its own frequency (False: one frequency for the session, set at open)"""

    def __post_init__(self) -> None:
        for name in ("current_step", "pulse_width_step", "period_step_ms"):
            v = getattr(self, name)
            if not (_is_number(v) and 0 <= v <= 1024 and float(v * 1024).is_integer()):
                raise ValueError(f"DeviceLimits.{name} must be 0 or a binary fraction (1, 0.5, ...), got {v}")

    def on_grid(self, current: float, pulse_width: float) -> tuple[float, float]:
        """(current, pulse width) rounded down to the device's steps (unchanged where a step is 0)."""
        c, w = self.current_step, self.pulse_width_step
        return (
            math.floor(current / c) * c if c > 0 else current,
            math.floor(pulse_width / w) * w if w > 0 else pulse_width,
        )

    def period_ms(self, frequency: float) -> float:
        """The pulse period [ms] of ``frequency`` [Hz], or :class:`ValueError` when the device cannot
        stimulate at exactly that frequency (out of range, or between two period steps)."""
        if not (_is_number(frequency) and self.min_frequency <= frequency <= self.max_frequency):
            raise ValueError(
                f"{self.name}: the frequency must be within [{self.min_frequency:g}, {self.max_frequency:g}] Hz, "
                f"got {frequency}"
            )
        period = 1000.0 / frequency
        step = self.period_step_ms
        if step > 0:
            n = round(period / step)
            if abs(n * step - period) > 1e-9 * period:
                lo, hi = math.floor(period / step) * step, math.ceil(period / step) * step
                raise ValueError(
                    f"{self.name}: stimulates at pulse periods of whole {step:g} ms; {frequency:g} Hz is "
                    f"{period:.4g} ms: use {1000.0 / hi:.6g} Hz ({hi:g} ms) or {1000.0 / lo:.6g} Hz ({lo:g} ms)"
                )
            period = n * step
        return period

    def deliverable_frequency(self, requested: float, tolerance: float | None = None) -> float:
        """The frequency [Hz] the device delivers when a run asks for ``requested``: itself when the device
        can stimulate at exactly that frequency (:meth:`period_ms`), else its nearest pulse period's when
        within ``tolerance`` (relative; default :data:`FREQUENCY_TOLERANCE`) -- the run then holds that
        one, and says so; :class:`ValueError` otherwise."""
        tolerance = FREQUENCY_TOLERANCE if tolerance is None else tolerance
        try:
            self.period_ms(requested)
            return float(requested)
        except ValueError:
            step = self.period_step_ms
            if not (_is_number(requested) and self.min_frequency <= requested <= self.max_frequency) or step <= 0:
                raise
            nearest = 1000.0 / (max(1, round(1000.0 / requested / step)) * step)
            if (
                abs(nearest - requested) > tolerance * requested
                or not self.min_frequency <= nearest <= self.max_frequency
            ):
                raise
            return nearest


FREQUENCY_TOLERANCE = 0.02
"""Largest relative difference between the stimulation frequency a run asks for and the one a device
delivers at its nearest pulse period that a run accepts (30 Hz on whole-ms periods: 30.30 Hz, 1 %)."""

VIRTUAL = DeviceLimits(name="virtual")
"""The simulated knee (:class:`~fesknee.simulation.virtual.VirtualDevice`): the RehaStim2's ranges, and
any frequency in range on every command (the plant takes each command's)."""

REHASTIM2 = DeviceLimits(period_step_ms=1.0, per_command_frequency=False)
"""The RehaStim2 (ScienceMode2 through pysciencemode): 0-126 mA, 20-500 us; fesknee's range 1-100 Hz, one
main stimulation interval of whole ms for the session (channel list mode, pysciencemode's ``init_channel``).
Its driver rounds current and pulse width down to whole mA and us after the envelope."""

P24 = DeviceLimits(
    max_current=130.0,
    min_pulse_width=10.0,
    max_pulse_width=4095.0,
    min_frequency=1.0,
    max_frequency=100.0,
    name="p24",
    channels=8,
    current_step=0.5,
    pulse_width_step=1.0,
    period_step_ms=1.0,
    per_command_frequency=False,
)
"""The RehaStim P24 (ScienceMode4 mid level through science_mode_4): current +-130 mA in 0.5 mA
steps and 10-4095 us per phase (Hasomed's ``smpt_is_valid_point``); pulse periods of whole ms (the
library's ``period_in_ms`` is an integer; the device itself takes 0.5 ms steps up to 16383 ms);
fesknee's range 1-100 Hz, as for the RehaStim2. See ``docs/lab.md``."""

DEVICE_LIMITS: Mapping[str, DeviceLimits] = MappingProxyType({d.name: d for d in (VIRTUAL, REHASTIM2, P24)})
"""The one table of the stimulators' limits, by ``--device`` name: what each can deliver, the frequency
rule included (:meth:`DeviceLimits.deliverable_frequency`)."""

DEFAULT_MAX_CHARGE_UC = 50.0
"""Default charge-per-phase limit [uC] (assumed clinical limit: 100 mA x 500 us; set it per subject)."""


def _freeze(counts: Mapping[str, int]) -> Mapping[str, int]:
    return MappingProxyType(dict(counts))


@dataclass(frozen=True)
class EnvelopeState:
    """State of the stateful envelope.

    Attributes
    ----------
    last : the command delivered at the previous period (the base of the slew limit and of the ramps)
    counts : read-only mapping ``"channel:reason" -> number of interventions`` so far
    theta : the previous finite guard angle [rad] (for the look-ahead), ``None`` before the first
    """

    last: Command = (OFF, OFF)
    counts: Mapping[str, int] = field(default_factory=lambda: _freeze({}))
    theta: float | None = None

    @property
    def interventions(self) -> int:
        """Total number of interventions so far."""
        return int(sum(self.counts.values()))


@dataclass(frozen=True)
class Envelope:
    """Per-channel limits (quadriceps, hamstrings), the co-contraction rule, slew and angle guard.

    Attributes
    ----------
    max_current : per channel current limit [mA]
    device : the stimulator's ranges
    co_contraction : allow quadriceps and hamstrings on together
    max_charge : per channel charge-per-phase limit I * PW [uC]
    max_current_step : largest rise of current per control period [mA] (``step`` only)
    max_pulse_width_step : largest rise of pulse width per control period [us], counted from
        the device's minimum pulse width when the channel was off (``step`` only)
    angle_range_deg : (extension limit, flexion limit) of the knee-angle guard [deg] (``step`` only)
    guard_ramp : current removed per period from a guarded muscle [mA] (``step`` only)
    guard_lookahead : the guard also acts when the angle, extrapolated this many periods at its
        last rate of change, is past the range (``step`` only; 0: the present angle only)
    """

    max_current: tuple[float, float]
    device: DeviceLimits = REHASTIM2
    co_contraction: bool = False
    max_charge: tuple[float, float] = (DEFAULT_MAX_CHARGE_UC, DEFAULT_MAX_CHARGE_UC)
    max_current_step: float = 20.0
    max_pulse_width_step: float = 200.0
    angle_range_deg: tuple[float, float] = (0.0, 140.0)
    guard_ramp: float = 20.0
    guard_lookahead: float = 10.0

    def __post_init__(self) -> None:
        for name in ("max_current", "max_charge"):
            v = getattr(self, name)
            if len(v) != 2 or not all(_is_number(x) and math.isfinite(x) and x > 0 for x in v):
                raise ValueError(f"{name} must be two finite positive numbers, got {v}")
        for name in ("max_current_step", "max_pulse_width_step", "guard_ramp"):
            v = getattr(self, name)
            if not (_is_number(v) and math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a finite positive number, got {v}")
        lo, hi = self.angle_range_deg
        if not (_is_number(self.guard_lookahead) and 0 <= self.guard_lookahead < math.inf):
            raise ValueError(f"guard_lookahead must be a finite number >= 0, got {self.guard_lookahead}")
        if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
            raise ValueError(f"angle_range_deg must be (low, high) with low < high, got {self.angle_range_deg}")

    @classmethod
    def from_subject(
        cls, subject: Subject, device: DeviceLimits = REHASTIM2, co_contraction: bool = False, **options: Any
    ) -> Envelope:
        """Current limit = min(subject's clinical limit, device limit) per muscle.

        ``options`` are the other fields (``max_charge``, ``max_current_step``, ...). The default
        angle guard range is the subject's joint stops moved 5 deg inwards.
        """
        p = subject.passive
        options.setdefault("angle_range_deg", (p.extension_stop_deg + 5.0, p.flexion_stop_deg - 5.0))
        return cls(
            (
                min(subject.quadriceps.max_current, device.max_current),
                min(subject.hamstrings.max_current, device.max_current),
            ),
            device,
            co_contraction,
            **options,
        )

    @classmethod
    def from_plant(cls, plant: Any, device: DeviceLimits = REHASTIM2, **options: Any) -> Envelope:
        """:meth:`from_subject` of a plant: a subject, or an external plant (an OpenSim model), whose
        limits are its ``stimulation`` subject's and whose angle guard is its knee's range moved 5 deg in."""
        if isinstance(plant, Subject):
            return cls.from_subject(plant, device, **options)
        lo, hi = plant.theta_range_deg
        options.setdefault("angle_range_deg", (lo + 5.0, hi - 5.0))
        return cls.from_subject(plant.stimulation, device, **options)

    def holding_frequency(self, frequency: float) -> Envelope:
        """This envelope with the device's frequency range narrowed to ``frequency`` [Hz]: the run's one
        stimulation frequency (a command at another one is clamped to it, ``CHANNEL:frequency_limit``)."""
        device = dataclasses.replace(self.device, min_frequency=float(frequency), max_frequency=float(frequency))
        return dataclasses.replace(self, device=device)

    # -- stateless checks -------------------------------------------------------------------

    def _channel(self, name: str, stim: Stim, i_max: float, q_max: float) -> tuple[Stim, list[str]]:
        values = (stim.current, stim.pulse_width, stim.frequency)
        if not all(_is_number(v) for v in values):
            return OFF, [f"{name}:malformed"]
        if not all(math.isfinite(v) for v in values):
            return OFF, [f"{name}:non_finite"]
        if any(v < 0 for v in values):
            return OFF, [f"{name}:negative"]
        if not stim.on:
            return OFF, []
        d, events = self.device, list[str]()
        current, pw, f = float(stim.current), float(stim.pulse_width), float(stim.frequency)
        if current > i_max:
            current, events = i_max, events + [f"{name}:current_limit"]
        if pw < d.min_pulse_width:
            return OFF, events + [f"{name}:pulse_width_below_min"]
        if pw > d.max_pulse_width:
            pw, events = d.max_pulse_width, events + [f"{name}:pulse_width_limit"]
        if not d.min_frequency <= f <= d.max_frequency:
            f, events = min(max(f, d.min_frequency), d.max_frequency), events + [f"{name}:frequency_limit"]
        if current * pw * 1e-3 > q_max:
            current, events = q_max * 1e3 / pw, events + [f"{name}:charge_limit"]
        current, pw = d.on_grid(current, pw)
        if current <= 0:
            return OFF, events  # below the device's resolution
        return Stim(float(current), float(pw), float(f)), events

    @staticmethod
    def _pair(command: object) -> tuple[Stim, Stim] | None:
        if not isinstance(command, Iterable):
            return None
        try:
            pair = tuple(command)
        except TypeError:
            return None
        if len(pair) != 2:
            return None
        a, b = pair
        return (a, b) if isinstance(a, Stim) and isinstance(b, Stim) else None

    def _exclusive(self, out: list[Stim], events: list[str]) -> None:
        if out[0].on and out[1].on and not self.co_contraction:
            charge = [s.current * s.pulse_width for s in out]
            weaker = 0 if charge[0] < charge[1] else 1
            out[weaker] = OFF
            events.append(f"{CHANNELS[weaker]}:co_contraction")

    def _inside(self, stim: Stim, i_max: float, q_max: float) -> bool:
        """True when ``stim`` is off (all zeros) or a float command strictly inside every limit.

        Comparisons with NaN are false and infinities fail the upper bounds, so a non-finite value
        never passes; anything that does not pass goes through the full checks of :meth:`apply`.
        """
        c, pw, f = stim.current, stim.pulse_width, stim.frequency
        if type(c) is not float or type(pw) is not float or type(f) is not float:
            return False
        if c == 0.0 and pw == 0.0 and f == 0.0:
            return True
        d = self.device
        return (
            0.0 < c <= i_max
            and d.min_pulse_width <= pw <= d.max_pulse_width
            and d.min_frequency <= f <= d.max_frequency
            and c * pw * 1e-3 <= q_max
            and d.on_grid(c, pw) == (c, pw)
        )

    def apply(self, command: object) -> tuple[Command, tuple[str, ...]]:
        """The command made safe, and the names of the interventions (empty when none)."""
        if (
            type(command) is tuple
            and len(command) == 2
            and type(command[0]) is Stim
            and type(command[1]) is Stim
            and self._inside(command[0], self.max_current[0], self.max_charge[0])
            and self._inside(command[1], self.max_current[1], self.max_charge[1])
            and (self.co_contraction or command[0].current == 0.0 or command[1].current == 0.0)
        ):
            return command, ()  # already inside the envelope: nothing to do
        pair = self._pair(command)
        if pair is None:
            return (OFF, OFF), ("command:malformed",)
        out, events = [], []
        for name, stim, i_max, q_max in zip(CHANNELS, pair, self.max_current, self.max_charge, strict=True):
            s, ev = self._channel(name, stim, i_max, q_max)
            out.append(s)
            events += ev
        self._exclusive(out, events)
        return (out[0], out[1]), tuple(events)

    def inside_batch(self, commands: npt.ArrayLike) -> npt.NDArray[np.bool_]:
        """(N,) True where the command (N, 2, 3) is one :meth:`apply` passes unchanged (its fast path)."""
        c = np.asarray(commands, dtype=float)
        d = self.device
        i_max = np.asarray(self.max_current)[None, :]
        q_max = np.asarray(self.max_charge)[None, :]
        cur, pw, f = c[:, :, 0], c[:, :, 1], c[:, :, 2]
        off = (cur == 0.0) & (pw == 0.0) & (f == 0.0)
        with np.errstate(invalid="ignore"):
            ok = (
                (cur > 0.0)
                & (cur <= i_max)
                & (pw >= d.min_pulse_width)
                & (pw <= d.max_pulse_width)
                & (f >= d.min_frequency)
                & (f <= d.max_frequency)
                & (cur * pw * 1e-3 <= q_max)
            )
            if d.current_step > 0:
                ok &= np.floor(cur / d.current_step) * d.current_step == cur
            if d.pulse_width_step > 0:
                ok &= np.floor(pw / d.pulse_width_step) * d.pulse_width_step == pw
        inside = np.all(off | ok, axis=1)
        if not self.co_contraction:
            inside &= (cur[:, 0] == 0.0) | (cur[:, 1] == 0.0)
        return np.asarray(inside, dtype=bool)

    def apply_batch(self, commands: npt.ArrayLike) -> tuple[npt.NDArray[np.float64], list[tuple[str, ...]]]:
        """:meth:`apply` for N commands (N, 2, 3) = (mA, us, Hz): the safe commands and each one's events.

        Row i is exactly ``apply`` of command i (commands already inside pass unchanged, the others
        go through the same checks).
        """
        c = np.array(commands, dtype=float).reshape(-1, 2, 3)
        events: list[tuple[str, ...]] = [()] * len(c)
        rows = range(len(c)) if len(c) <= 2 else np.flatnonzero(~self.inside_batch(c))
        for i in rows:
            row = c[i]
            cmd, ev = self.apply((Stim(*map(float, row[0])), Stim(*map(float, row[1]))))
            if not ev:
                continue
            c[i] = (
                (cmd[0].current, cmd[0].pulse_width, cmd[0].frequency),
                (cmd[1].current, cmd[1].pulse_width, cmd[1].frequency),
            )
            events[i] = ev
        return c, events

    # -- stateful (pure) envelope ------------------------------------------------------------

    def reset(self) -> EnvelopeState:
        """The state before the first period: nothing delivered, nothing counted."""
        return EnvelopeState()

    def _guarded(self, theta: object, previous: float | None) -> tuple[bool, bool, str]:
        """(quadriceps guarded, hamstrings guarded, reason) for the knee angle ``theta`` [rad]."""
        if theta is None:
            return False, False, ""
        if not _is_number(theta) or not math.isfinite(theta):
            return True, True, "angle_unknown"
        deg = math.degrees(theta)
        ahead = deg + (deg - math.degrees(previous)) * self.guard_lookahead if previous is not None else deg
        lo, hi = self.angle_range_deg
        return min(deg, ahead) < lo, max(deg, ahead) > hi, "angle_guard"

    def _limit_rise(self, name: str, s: Stim, last: Stim, events: list[str]) -> Stim:
        if not s.on:
            return s
        current, pw = s.current, s.pulse_width
        base_i = last.current if last.on else 0.0
        base_pw = last.pulse_width if last.on else self.device.min_pulse_width
        if current > base_i + self.max_current_step:
            current = base_i + self.max_current_step
            events.append(f"{name}:slew_limit")
        if pw > max(base_pw, self.device.min_pulse_width) + self.max_pulse_width_step:
            pw = max(base_pw, self.device.min_pulse_width) + self.max_pulse_width_step
            if not events or events[-1] != f"{name}:slew_limit":
                events.append(f"{name}:slew_limit")
        return Stim(float(current), float(pw), s.frequency)

    def _ramp_off(self, name: str, s: Stim, last: Stim, reason: str, events: list[str]) -> Stim:
        if not s.on:
            return s
        ceiling = (last.current - self.guard_ramp) if last.on else 0.0
        events.append(f"{name}:{reason}")
        if ceiling <= 0.0:
            return OFF
        return Stim(float(min(s.current, ceiling)), s.pulse_width, s.frequency)

    def step(
        self, state: EnvelopeState, command: object, theta: float | None = None
    ) -> tuple[Command, EnvelopeState, tuple[str, ...]]:
        """One control period of the stateful envelope.

        Parameters
        ----------
        state : from :meth:`reset` or the previous call
        command : the controller's (quadriceps, hamstrings) request, anything at all
        theta : the knee angle [rad] for the guard (``None``: no guard; non-finite: both ramped off)

        Returns
        -------
        command : the safe command to deliver
        state : the new state (``state`` itself is not changed)
        events : the interventions of this period
        """
        cmd, ev = self.apply(command)
        events = list(ev)
        guard_q, guard_h, reason = self._guarded(theta, state.theta)
        out = []
        for name, s, last, guarded in zip(CHANNELS, cmd, state.last, (guard_q, guard_h), strict=True):
            if guarded:
                s = self._ramp_off(name, s, last, reason, events)
            s = self._limit_rise(name, s, last, events)
            if s.on:
                c, pw = self.device.on_grid(s.current, s.pulse_width)
                s = Stim(float(c), float(pw), s.frequency)
            if s.on and (s.pulse_width < self.device.min_pulse_width or s.current <= 0):
                s = OFF
            out.append(s)
        self._exclusive(out, events)
        counts = dict(state.counts)
        for e in events:
            counts[e] = counts.get(e, 0) + 1
        safe = (out[0], out[1])
        kept = float(theta) if _is_number(theta) and math.isfinite(theta) else state.theta
        new = EnvelopeState(safe, _freeze(counts) if events else state.counts, kept)
        return safe, new, tuple(events)

    # -- verification ------------------------------------------------------------------------

    def contains(self, command: object) -> bool:
        """True when ``command`` is inside the static envelope (what :meth:`apply` leaves unchanged)."""
        pair = self._pair(command)
        if pair is None:
            return False
        d = self.device
        for s, i_max, q_max in zip(pair, self.max_current, self.max_charge, strict=True):
            values = (s.current, s.pulse_width, s.frequency)
            if not all(_is_number(v) and math.isfinite(v) and v >= 0 for v in values):
                return False
            if s == OFF:
                continue
            if not s.on:
                return False
            if not (
                s.current <= i_max
                and d.min_pulse_width <= s.pulse_width <= d.max_pulse_width
                and d.min_frequency <= s.frequency <= d.max_frequency
                and s.current * s.pulse_width * 1e-3 <= q_max * (1 + 1e-12)
                and d.on_grid(s.current, s.pulse_width) == (s.current, s.pulse_width)
            ):
                return False
        return self.co_contraction or not (pair[0].on and pair[1].on)
