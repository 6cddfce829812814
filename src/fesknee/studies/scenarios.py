"""Scenarios: what to simulate, as validated TOML files.

A scenario gives the initial angle, the duration, an open-loop stimulation or a
reference to track, external torque pulses and, for robustness studies, how the
plant departs from the controller's model. The shipped scenarios live in
``fesknee/data/scenarios``; any file with the same schema can be given instead.

Examples
--------
>>> sc = load_scenario("pendulum")
>>> sc.theta0_deg, sc.duration, sc.kind
(45.0, 10.0, 'open-loop')
>>> sc = load_scenario("hosm-steps")
>>> float(sc.reference_deg(2.0)), float(sc.reference_deg(7.0)), float(sc.reference_deg(5.0))
(130.0, 50.0, 90.0)
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Annotated, ClassVar, Literal

import numpy as np
from pydantic import BeforeValidator, Field, PrivateAttr, model_validator

from ..control.base import DEFAULT_PERIOD_S
from ..model.params import ParameterError, _f, _Frozen, load_toml_model, resolve_data_file
from ..model.passive import REST, angle_or_rest_deg, rest_angle_deg
from ..model.stimulation import OFF, Stim
from ..simulation.run import MAX_PERIOD_S, MIN_PERIOD_S

__all__ = [
    "Scenario",
    "RunOptions",
    "load_scenario",
    "list_scenarios",
    "scenario_path",
    "rest_angle_deg",
    "SCENARIO_MAX_DURATION_S",
]

SCENARIO_MAX_DURATION_S = 3600.0
"""Longest simulated time, in a scenario file or on the command line [s] (an hour: the 30-minute
``session`` and its like)."""


class StimSpec(_Frozen):
    """Constant stimulation of one muscle between ``start`` and ``stop``."""

    current: float = _f("current", "mA", ge=0, le=200)
    pulse_width: float = _f("pulse width", "us", ge=0, le=1000)
    frequency: float = _f("pulse frequency", "Hz", ge=0, le=200)
    start: float = _f("switched on at", "s", ge=0, default=0.0)
    stop: float = _f("switched off at", "s", gt=0, default=math.inf)


ANGLE_RANGE_DEG = (-10.0, 160.0)
"""Allowed knee angles of a scenario [deg] (initial angle and reference)."""


def _angle_or_rest(value):
    """A knee angle [deg] within :data:`ANGLE_RANGE_DEG`, or ``"rest"``."""
    lo, hi = ANGLE_RANGE_DEG
    if isinstance(value, str):
        if value.strip().lower() == REST:
            return REST
        raise ValueError(f"must be a knee angle in degrees ({lo:g} to {hi:g}) or \"rest\", got '{value}'")
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f'must be a knee angle in degrees ({lo:g} to {hi:g}) or "rest", got {value!r}')
    v = float(value)
    if not (math.isfinite(v) and lo <= v <= hi):
        raise ValueError(f'must be within {lo:g} <= value <= {hi:g} deg (or "rest"), got {v:g}')
    return v


AngleOrRest = Annotated[float | Literal["rest"], BeforeValidator(_angle_or_rest)]
"""A knee angle [deg], or ``"rest"``: the subject's passive rest angle."""


def _angle(description: str, **extra):
    lo, hi = ANGLE_RANGE_DEG
    return _f(description, "deg", ge=lo, le=hi, **extra)


_UNTIL = _f(
    "until, then reference_default_deg (default: until the next window starts, or to the end)",
    "s",
    gt=0,
    default=math.inf,
)


class Step(_Frozen):
    """The reference is ``value_deg`` from ``start`` until ``stop``."""

    start: float = _f("from", "s", ge=0)
    stop: float = _UNTIL
    value_deg: float = _angle("reference knee angle")

    def value(self, t, before: float):
        """The reference at times ``t`` inside the window [deg]."""
        return np.full(np.shape(t), self.value_deg)

    def rate(self, t, before: float):
        """Its rate at times ``t`` inside the window [deg/s]."""
        return np.zeros(np.shape(t))

    def end_value(self, before: float, at: float) -> float:
        """The reference's value as the window closes at ``at`` [deg]."""
        return self.value_deg


class Ramp(_Frozen):
    """A move at constant speed: from ``from_deg`` at ``start`` to ``to_deg`` at ``start + duration``, then
    ``to_deg`` until ``stop`` (the next window, by default)."""

    start: float = _f("the move starts at", "s", ge=0)
    duration: float = _f("time the move takes", "s", gt=0, le=SCENARIO_MAX_DURATION_S)
    to_deg: float = _angle("reference at the end of the move")
    from_deg: float | None = _angle(
        "reference at the start of the move; default: the reference just before", default=None
    )
    stop: float = _UNTIL

    @model_validator(mode="after")
    def _fits(self):
        if self.start + self.duration > self.stop:
            raise ValueError(
                f"the move ends at {self.start + self.duration:g} s, after its window's stop {self.stop:g} s"
            )
        return self

    def _progress(self, t):
        """(fraction of the move done, its time derivative [1/s]) at times ``t``."""
        tau = np.clip((np.asarray(t, dtype=float) - self.start) / self.duration, 0.0, 1.0)
        moving = (np.asarray(t) >= self.start) & (np.asarray(t) < self.start + self.duration)
        return tau, np.where(moving, 1.0 / self.duration, 0.0)

    def _shape(self, tau):
        return tau, np.ones_like(tau)

    def value(self, t, before: float):
        """The reference at times ``t`` inside the window [deg]."""
        a = self.from_deg if self.from_deg is not None else before
        tau, _ = self._progress(t)
        s, _ = self._shape(tau)
        return a + (self.to_deg - a) * s

    def rate(self, t, before: float):
        """Its rate at times ``t`` inside the window [deg/s]."""
        a = self.from_deg if self.from_deg is not None else before
        tau, dtau = self._progress(t)
        _, ds = self._shape(tau)
        return (self.to_deg - a) * ds * dtau

    def end_value(self, before: float, at: float) -> float:
        """The reference's value as the window closes at ``at`` [deg] (the move may be cut short)."""
        return float(self.value(at, before))


class MinJerk(Ramp):
    """A minimum-jerk move (Flash & Hogan 1985): s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5 from ``from_deg`` to
    ``to_deg`` over ``duration``, zero speed and acceleration at both ends; then ``to_deg`` until ``stop``."""

    def _shape(self, tau):
        return 10 * tau**3 - 15 * tau**4 + 6 * tau**5, 30 * tau**2 - 60 * tau**3 + 30 * tau**4


class Sine(_Frozen):
    """A sinusoid ``mean_deg + amplitude_deg sin(2 pi frequency (t - start) + phase_deg)`` for start <= t < stop."""

    start: float = _f("from", "s", ge=0)
    stop: float = _f("until (the reference returns to reference_default_deg)", "s", gt=0)
    mean_deg: float = _angle("centre of the oscillation")
    amplitude_deg: float = _f("amplitude", "deg", ge=0, le=85)
    frequency: float = _f("frequency of the oscillation", "Hz", gt=0, le=10)
    phase_deg: float = _f("phase at start", "deg", ge=-360, le=360, default=0.0)

    @model_validator(mode="after")
    def _inside(self):
        lo, hi = ANGLE_RANGE_DEG
        if self.mean_deg - self.amplitude_deg < lo or self.mean_deg + self.amplitude_deg > hi:
            raise ValueError(
                f"mean_deg +- amplitude_deg = [{self.mean_deg - self.amplitude_deg:g}, "
                f"{self.mean_deg + self.amplitude_deg:g}] deg leaves the allowed {lo:g} to {hi:g} deg"
            )
        return self

    def _arg(self, t):
        return 2 * math.pi * self.frequency * (np.asarray(t, dtype=float) - self.start) + math.radians(self.phase_deg)

    def value(self, t, before: float):
        """The reference at times ``t`` inside the window [deg]."""
        return self.mean_deg + self.amplitude_deg * np.sin(self._arg(t))

    def rate(self, t, before: float):
        """Its rate at times ``t`` inside the window [deg/s]."""
        return self.amplitude_deg * 2 * math.pi * self.frequency * np.cos(self._arg(t))

    def end_value(self, before: float, at: float) -> float:
        """The reference's value as the window closes at ``at`` [deg]."""
        return float(self.value(at, before))


@dataclass(frozen=True)
class _Table:
    """A reference read from a file: times [s] and angles [deg], linearly interpolated on [t0, t_end)."""

    times: tuple[float, ...]
    values_deg: tuple[float, ...]

    @property
    def start(self) -> float:
        return self.times[0]

    @property
    def stop(self) -> float:
        return self.times[-1]

    def value(self, t, before: float):
        return np.interp(np.asarray(t, dtype=float), self.times, self.values_deg)

    def rate(self, t, before: float):
        tt = np.asarray(self.times)
        slopes = np.diff(self.values_deg) / np.diff(tt) if len(tt) > 1 else np.zeros(0)
        i = np.clip(np.searchsorted(tt, np.asarray(t, dtype=float), side="right") - 1, 0, max(len(slopes) - 1, 0))
        return slopes[i] if len(slopes) else np.zeros(np.shape(t))

    def end_value(self, before: float, at: float) -> float:
        return float(self.value(at, before))


@dataclass(frozen=True)
class _Reference:
    """A scenario's reference with its windows sorted, each window's end (an open-ended window lasts until
    the next one starts) and the value just before it: fast to evaluate at one time (the loop's
    per-sample call) and at many."""

    starts: tuple[float, ...]
    stops: tuple[float, ...]
    windows: tuple
    befores: tuple[float, ...]
    default: float

    @classmethod
    def of(cls, windows, default: float) -> _Reference:
        stops = [min(w.stop, nxt.start) for w, nxt in zip(windows[:-1], windows[1:], strict=True)]
        stops += [w.stop for w in windows[-1:]]
        befores: list[float] = []
        for i, w in enumerate(windows):  # the value just before a window: the previous one's end when they touch
            touching = i > 0 and stops[i - 1] == w.start
            befores.append(windows[i - 1].end_value(befores[i - 1], w.start) if touching else default)
        return cls(tuple(w.start for w in windows), tuple(stops), tuple(windows), tuple(befores), float(default))

    def _eval(self, t, which: str):
        if np.ndim(t) == 0:
            i = bisect.bisect_right(self.starts, float(t)) - 1
            if i >= 0 and float(t) < self.stops[i]:
                return float(getattr(self.windows[i], which)(float(t), self.befores[i]))
            return self.default if which == "value" else 0.0
        t = np.asarray(t, dtype=float)
        out = np.full(t.shape, self.default if which == "value" else 0.0)
        for w, stop, before in zip(self.windows, self.stops, self.befores, strict=True):
            inside = (t >= w.start) & (t < stop)
            if inside.any():
                out[inside] = np.asarray(getattr(w, which)(t[inside], before), dtype=float)
        return out

    def value(self, t):
        """The reference [deg] at ``t`` (a number or an array)."""
        return self._eval(t, "value")

    def rate(self, t):
        """Its rate [deg/s] at ``t``."""
        return self._eval(t, "rate")


class TorquePulse(_Frozen):
    """An external torque on the shank, positive flexes."""

    start: float = _f("from", "s", ge=0)
    duration: float = _f("for", "s", gt=0, le=10)
    torque: float = _f("torque (positive flexes)", "N m", ge=-100, le=100)


class Mismatch(_Frozen):
    """Plant parameters as factors of the controller's model (robustness studies)."""

    factors: dict[str, float] = Field(
        default_factory=dict, description="parameter alias or 'table.field' -> factor (1.2 = +20 %)"
    )


class Scenario(_Frozen):
    """One study: initial condition, inputs, duration.

    The reference of a closed-loop scenario is ``reference_default_deg``, except inside the windows
    of its moves -- ``steps``, ``ramps``, ``min_jerk``, ``sines`` and the span of ``reference_file`` --
    which may not overlap. Angles are degrees (flexion, 0 = full extension); ``"rest"`` is the passive
    rest angle of a subject (:func:`fesknee.model.passive.passive_equilibrium`): the plant's for
    ``theta0_deg`` (each plant of a batch its own), the controller's model's for the reference.
    """

    name: str = Field(description="short name")
    description: str = Field(default="", description="what it reproduces")
    kind: Literal["open-loop", "reduced-vs-full", "closed-loop"] = Field(description="how it is run")
    duration: float = _f("simulated time", "s", gt=0, le=SCENARIO_MAX_DURATION_S)
    period_s: float = _f(
        "the loop's sample period (closed loop; fesknee run takes it too, unless --period-ms says otherwise)",
        "s",
        ge=MIN_PERIOD_S,
        le=MAX_PERIOD_S,
        default=DEFAULT_PERIOD_S,
    )
    theta0_deg: AngleOrRest = Field(
        default=REST,
        description='initial knee flexion angle [deg], or "rest": the plant\'s passive rest angle',
        json_schema_extra={"unit": "deg"},
    )
    quadriceps: StimSpec | None = Field(default=None, description="open-loop stimulation of the quadriceps")
    hamstrings: StimSpec | None = Field(default=None, description="open-loop stimulation of the hamstrings")
    reference_default_deg: AngleOrRest | None = Field(
        default=None,
        description='closed loop (required there): the reference outside the moves [deg], or "rest": the '
        "passive rest angle of the controller's model subject",
        json_schema_extra={"unit": "deg"},
    )
    steps: tuple[Step, ...] = Field(default=(), description="reference steps")
    ramps: tuple[Ramp, ...] = Field(default=(), description="reference moves at constant speed")
    min_jerk: tuple[MinJerk, ...] = Field(default=(), description="minimum-jerk reference moves")
    sines: tuple[Sine, ...] = Field(default=(), description="sinusoidal reference windows")
    reference_file: str | None = Field(
        default=None,
        description="CSV of the reference, columns time [s] and theta_ref_deg [deg] (a path relative to the "
        "scenario file); linearly interpolated from its first to its last time",
    )
    perturbations: tuple[TorquePulse, ...] = Field(default=(), description="external torque pulses")
    mismatch: tuple[Mismatch, ...] = Field(default=(), description="plant/model mismatch cases (robustness)")
    controller: str | None = Field(
        default=None,
        description="closed loop: the controller run when the command names none (a registered name); without it "
        "the command needs --controller",
    )
    fatigue: bool | None = Field(
        default=None,
        strict=True,
        description="simulate the subject's [fatigue] table (true), or not (false); unset: as the subject says. "
        "A scenario that sets it gets the fatigue metrics (time to failure, fitness at the end, error per trial)",
    )
    _table: _Table | None = PrivateAttr(default=None)
    _cache: dict = PrivateAttr(default_factory=dict)

    @model_validator(mode="after")
    def _consistent(self) -> Scenario:
        moves = self.steps or self.ramps or self.min_jerk or self.sines or self.reference_file
        if self.kind == "closed-loop" and self.reference_default_deg is None:
            raise ValueError('a closed-loop scenario needs reference_default_deg (a number [deg] or "rest")')
        if self.kind != "closed-loop" and (moves or self.reference_default_deg is not None):
            raise ValueError(f"a {self.kind} scenario has no reference: remove reference_default_deg and the moves")
        if self.kind == "reduced-vs-full" and self.quadriceps is None:
            raise ValueError("a reduced-vs-full scenario needs [quadriceps] stimulation")
        for s in self.steps:
            if s.stop <= s.start:
                raise ValueError(f"a step's stop ({s.stop:g} s) must come after its start ({s.start:g} s)")
        windows = sorted(self._windows(with_file=False), key=lambda w: w.start)
        for a, b in zip(windows[:-1], windows[1:], strict=True):
            if b.start == a.start or (math.isfinite(a.stop) and b.start < a.stop):
                raise ValueError(
                    f"reference windows overlap: one from {a.start:g} s to {a.stop:g} s, the next from {b.start:g} s "
                    "(an open-ended window lasts until the next one starts)"
                )
            if isinstance(a, Ramp) and b.start < a.start + a.duration:
                raise ValueError(
                    f"a move from {a.start:g} s is still moving when the next window starts ({b.start:g} s)"
                )
        return self

    def plant(self, subject):
        """``subject`` as this scenario simulates it: fatigue switched on or off by :attr:`fatigue`."""
        return subject.with_fatigue(self.fatigue)

    # ----------------------------------------------------------------------------------- the reference

    def _windows(self, with_file: bool = True) -> list[Step | Ramp | MinJerk | Sine | _Table]:
        out: list[Step | Ramp | MinJerk | Sine | _Table] = [*self.steps, *self.ramps, *self.min_jerk, *self.sines]
        if with_file and self._table is not None:
            out.append(self._table)
        return sorted(out, key=lambda w: w.start)

    def _default(self, rest_deg: float | None) -> float:
        d = self.reference_default_deg
        if d is None:
            raise ValueError(f"scenario '{self.name}' is {self.kind}: it has no reference")
        if d == REST:
            if rest_deg is None:
                raise ValueError(
                    f"scenario '{self.name}': its reference is the subject's rest angle; resolve it first "
                    "(scenario.resolved(subject)) or give rest_deg"
                )
            return float(rest_deg)
        return float(d)

    def _compiled(self, rest_deg: float | None) -> _Reference:
        key = None if self.reference_default_deg != REST else rest_deg
        ref = self._cache.get(key)
        if ref is None:
            ref = self._cache[key] = _Reference.of(self._windows(), self._default(rest_deg))
        return ref

    def reference_deg(self, t, rest_deg: float | None = None):
        """The reference angle [deg] at time(s) ``t``; NaN without a reference. ``rest_deg`` is the angle
        ``"rest"`` stands for (not needed after :meth:`resolved`)."""
        if self.reference_default_deg is None:
            return float("nan") if np.ndim(t) == 0 else np.full(np.shape(t), np.nan)
        return self._compiled(rest_deg).value(t)

    def reference_rate_deg_s(self, t, rest_deg: float | None = None):
        """The reference's rate [deg/s] at time(s) ``t``: 0 on steps and holds (a step's jump is not a rate),
        the analytic derivative on ramps, minimum-jerk moves and sinusoids, the interpolant's slope on a file."""
        if self.reference_default_deg is None:
            return 0.0 if np.ndim(t) == 0 else np.zeros(np.shape(t))
        return self._compiled(rest_deg).rate(t)

    def reference_table(self, rest_deg: float | None = None, period: float | None = None):
        """(times [s], values [deg], piecewise_constant) describing the reference over the run: the knots of
        a reference made of steps only (``piecewise_constant`` True), otherwise samples every ``period``
        (default: the scenario's)."""
        period = self.period_s if period is None else period
        if self.reference_default_deg is None:
            raise ValueError(f"scenario '{self.name}' is {self.kind}: it has no reference")
        if not (self.ramps or self.min_jerk or self.sines or self._table is not None):
            knots = sorted({0.0, *(s.start for s in self.steps), *(s.stop for s in self.steps)})
            knots = [k for k in knots if 0.0 <= k <= self.duration]
            return knots, [float(self.reference_deg(k, rest_deg)) for k in knots], True
        grid = np.round(np.arange(0.0, self.duration + period / 2, period), 10)
        return [float(x) for x in grid], [float(v) for v in self.reference_deg(grid, rest_deg)], False

    def step_times(self, theta0_deg: float | None = None, band_deg: float = 2.0, rest_deg: float | None = None):
        """Times [s] of the reference's steps: its jumps, and t = 0 when the run starts more than
        ``band_deg`` away from the reference (a step from theta0; :mod:`fesknee.simulation.metrics`).
        ``rest_deg`` stands for ``"rest"`` in the initial angle and the reference."""
        if self.reference_default_deg is None:
            return []
        th0 = self.theta0_deg if theta0_deg is None else theta0_deg
        if th0 == REST:
            if rest_deg is None:
                raise ValueError(f"scenario '{self.name}' starts at \"rest\": give rest_deg")
            th0 = rest_deg
        start = [0.0] if abs(th0 - float(self.reference_deg(0.0, rest_deg))) > band_deg else []
        return start + self.reference_changes(rest_deg)

    def reference_changes(self, rest_deg: float | None = None, period: float | None = None) -> list[float]:
        """Times [s] where the reference jumps (its steps) inside the run, sampled every ``period`` (default:
        the scenario's) as the loop samples it (:func:`fesknee.simulation.metrics.reference_jumps`: a ramp or
        a sinusoid is not a step)."""
        period = self.period_s if period is None else period
        from ..simulation.metrics import reference_jumps

        grid = np.round(np.arange(0, self.duration + period / 2, period), 10)
        rest = rest_deg if rest_deg is not None else 90.0  # the jumps' times do not depend on the rest angle
        return [float(grid[i]) for i in reference_jumps(self.reference_deg(grid, rest))]

    # ----------------------------------------------------------------------------------- rest angles

    def initial_angle_deg(self, plant, override: float | str | None = None) -> float:
        """The initial angle [deg] on ``plant`` (a :class:`~fesknee.model.params.Subject`): ``override`` if
        given, else ``theta0_deg``; ``"rest"`` is the plant's passive rest angle."""
        th0 = self.theta0_deg if override is None else override
        return angle_or_rest_deg(th0, plant)

    def reference_rest_deg(self, model) -> float | None:
        """The angle [deg] ``"rest"`` stands for in the reference: ``model``'s passive rest angle (the
        controller's model; None when the reference is not ``"rest"``)."""
        d = self.reference_default_deg
        return angle_or_rest_deg(d, model) if d == REST else None

    def resolved(self, subject, plant=None) -> Scenario:
        """A copy with every ``"rest"`` replaced by a number [deg]: the initial angle by ``plant``'s rest angle
        (default: ``subject``'s), the reference by ``subject``'s (the controller's model)."""
        changes: dict[str, float] = {}
        if self.theta0_deg == REST:
            changes["theta0_deg"] = self.initial_angle_deg(plant if plant is not None else subject)
        rest = self.reference_rest_deg(subject)
        if rest is not None:
            changes["reference_default_deg"] = rest
        return self.model_copy(update=changes) if changes else self

    def torque(self, t: float) -> float:
        """External torque [N m] at time ``t``."""
        return float(sum(p.torque for p in self.perturbations if p.start <= t < p.start + p.duration))

    def schedule(self):
        """The open-loop stimulation as a function of time (see :mod:`fesknee.simulation.open_loop`)."""
        specs = (self.quadriceps, self.hamstrings)

        def stim(s: StimSpec | None, t: float) -> Stim:
            return Stim(s.current, s.pulse_width, s.frequency) if s is not None and s.start <= t < s.stop else OFF

        def sched(t: float) -> tuple[Stim, Stim]:
            return stim(specs[0], t), stim(specs[1], t)

        return sched


class RunOptions(_Frozen):
    """Options of one run given outside the scenario file (the command line's ``--theta0-deg`` ...), with
    the same ranges as the file's fields; ``None`` keeps the scenario's value."""

    theta0_deg: AngleOrRest | None = Field(
        default=None,
        description='initial knee flexion angle [deg], or "rest"',
        json_schema_extra={"unit": "deg"},
    )
    duration: float | None = _f("simulated time", "s", gt=0, le=SCENARIO_MAX_DURATION_S, default=None)
    noise_deg: float = _f("measurement noise standard deviation", "deg", ge=0, le=10, default=0.0)
    seed: int = Field(default=0, ge=0, strict=True, description="seed of the measurement noise")

    OPTION_NAMES: ClassVar[dict[str, str]] = {
        "theta0_deg": "--theta0-deg",
        "duration": "--duration-s",
        "noise_deg": "--noise-deg",
        "seed": "--seed",
    }

    @classmethod
    def checked(cls, **values) -> RunOptions:
        """Validated options; a value out of range raises :class:`ParameterError` naming the option
        (``--duration-s``), the value and the allowed range.

        >>> RunOptions.checked(duration=1e9)
        Traceback (most recent call last):
        ...
        fesknee.model.params.ParameterError: --duration-s 1e+09: outside the allowed range 0 < value <= 3600.0 s
        """
        from pydantic import ValidationError

        from ..model.params import _allowed

        clean = {
            k: (float(v) if isinstance(v, int) and not isinstance(v, bool) and k != "seed" else v)
            for k, v in values.items()
        }
        try:
            return cls.model_validate(clean)
        except ValidationError as exc:
            lines = []
            for e in exc.errors():
                name = str(e["loc"][0]) if e["loc"] else "?"
                option = cls.OPTION_NAMES.get(name, "--" + name)
                allowed = _allowed(cls, tuple(e["loc"])).replace("allowed: ", "")
                v = values.get(name)
                shown = f"{v:g}" if isinstance(v, float) else str(v)
                msg = str(e["msg"]).removeprefix("Value error, ")
                lines.append(
                    f"{option} {shown}: outside the allowed range {allowed}" if allowed else f"{option} {shown}: {msg}"
                )
            raise ParameterError("; ".join(lines)) from None


def _dir():
    return resources.files("fesknee") / "data" / "scenarios"


def list_scenarios() -> list[str]:
    """Names of the shipped scenarios."""
    return sorted(p.name[:-5] for p in _dir().iterdir() if p.name.endswith(".toml"))


def scenario_path(name_or_file: str | Path) -> Path:
    """Path of a shipped scenario by name, or of a user's file given as a path (contains ``/`` or ends in
    ``.toml``; see :func:`fesknee.model.params.resolve_data_file`)."""
    return resolve_data_file(name_or_file, list_scenarios(), _dir(), "scenario")


def load_scenario(name_or_file: str | Path) -> Scenario:
    """Load a shipped scenario or a TOML file (errors name file, field and allowed range); a
    ``reference_file`` is read now, relative to the scenario file's folder."""
    path = scenario_path(name_or_file)
    sc = load_toml_model(path, Scenario)
    if sc.reference_file is not None:
        ref = Path(sc.reference_file)
        ref = ref if ref.is_absolute() else Path(path).parent / ref
        table = read_reference_table(ref, f"{path}: field 'reference_file'")
        for w in sc._windows(with_file=False):
            if w.start < table.stop and table.start < w.stop:
                raise ParameterError(
                    f"{path}: field 'reference_file': the file's span {table.start:g} to {table.stop:g} s overlaps "
                    f"a reference window from {w.start:g} to {w.stop:g} s"
                )
        sc = sc.model_copy(update={"reference_file": str(ref)})
        sc._table = table
        sc._cache = {}
    return sc


def read_reference_table(path: Path, what: str) -> _Table:
    """A reference file (CSV: ``time`` [s], ``theta_ref_deg`` [deg]) as a table; errors name ``what``."""
    from ..lab.references import read_reference_csv

    try:
        times, values = read_reference_csv(path, what)
    except ValueError as exc:
        raise ParameterError(str(exc)) from None
    if len(times) < 2:
        raise ParameterError(f"{what}: {path} needs at least two samples")
    if times[0] < 0:
        raise ParameterError(f"{what}: {path}: times must be >= 0 s (the scenario's own time), got {times[0]:g}")
    return _Table(tuple(times), tuple(values))
