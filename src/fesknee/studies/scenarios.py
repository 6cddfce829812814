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

import math
from importlib import resources
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import Field, model_validator

from ..model.params import ParameterError, _f, _Frozen, load_toml_model, resolve_data_file
from ..model.stimulation import OFF, Stim

__all__ = ["Scenario", "RunOptions", "load_scenario", "list_scenarios", "scenario_path", "MAX_DURATION_S"]

MAX_DURATION_S = 3600.0
"""Longest simulated time, in a scenario file or on the command line [s] (an hour: the 30-minute
``session`` and its like)."""


class StimSpec(_Frozen):
    """Constant stimulation of one muscle between ``start`` and ``stop``."""

    current: float = _f("current", "mA", ge=0, le=200)
    pulse_width: float = _f("pulse width", "us", ge=0, le=1000)
    frequency: float = _f("pulse frequency", "Hz", ge=0, le=200)
    start: float = _f("switched on at", "s", ge=0, default=0.0)
    stop: float = _f("switched off at", "s", gt=0, default=math.inf)


class Step(_Frozen):
    """The reference is ``value_deg`` for start <= t < stop."""

    start: float = _f("from", "s", ge=0)
    stop: float = _f("until", "s", gt=0, default=math.inf)
    value_deg: float = _f("reference knee angle", "deg", ge=-10, le=160)


class MinJerk(_Frozen):
    """A minimum-jerk move (Flash & Hogan 1985), s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5: from ``from_deg`` at
    ``start`` to ``to_deg`` at ``start + duration``, then ``to_deg`` until ``stop``."""

    start: float = _f("the move starts at", "s", ge=0)
    duration: float = _f("time the move takes", "s", gt=0, le=MAX_DURATION_S)
    to_deg: float = _f("reference at the end of the move", "deg", ge=-10, le=160)
    from_deg: float | None = _f(
        "reference at the start of the move; default: reference_default_deg", "deg", ge=-10, le=160, default=None
    )
    stop: float = _f("until, then reference_default_deg", "s", gt=0, default=math.inf)

    @model_validator(mode="after")
    def _fits(self) -> MinJerk:
        if self.start + self.duration > self.stop:
            raise ValueError(f"the move ends at {self.start + self.duration:g} s, after its stop {self.stop:g} s")
        return self

    def value(self, t, default: float):
        """The reference [deg] at times ``t`` inside the window."""
        a = self.from_deg if self.from_deg is not None else default
        x = np.clip((np.asarray(t, dtype=float) - self.start) / self.duration, 0.0, 1.0)
        return a + (self.to_deg - a) * (10 * x**3 - 15 * x**4 + 6 * x**5)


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
    """One study: initial condition, inputs, duration."""

    name: str = Field(description="short name")
    description: str = Field(default="", description="what it reproduces")
    kind: Literal["open-loop", "reduced-vs-full", "closed-loop"] = Field(description="how it is run")
    duration: float = _f("simulated time", "s", gt=0, le=MAX_DURATION_S)
    theta0_deg: float = _f("initial knee flexion angle", "deg", ge=-10, le=160, default=90.0)
    quadriceps: StimSpec | None = Field(default=None, description="open-loop stimulation of the quadriceps")
    hamstrings: StimSpec | None = Field(default=None, description="open-loop stimulation of the hamstrings")
    reference_default_deg: float | None = _f(
        "reference outside the steps (closed loop)", "deg", ge=-10, le=160, default=None
    )
    steps: tuple[Step, ...] = Field(default=(), description="reference steps")
    min_jerk: tuple[MinJerk, ...] = Field(default=(), description="minimum-jerk reference moves")
    perturbations: tuple[TorquePulse, ...] = Field(default=(), description="external torque pulses")
    mismatch: tuple[Mismatch, ...] = Field(default=(), description="plant/model mismatch cases (robustness)")
    controller: str | None = Field(default=None, description="default controller for closed-loop runs")
    fatigue: bool | None = Field(
        default=None,
        strict=True,
        description="simulate the subject's [fatigue] table (true), or not (false); unset: as the subject says. "
        "A scenario that sets it gets the fatigue metrics (time to failure, fitness at the end, error per trial)",
    )

    @model_validator(mode="after")
    def _consistent(self) -> Scenario:
        if self.kind == "closed-loop" and self.reference_default_deg is None:
            raise ValueError("a closed-loop scenario needs reference_default_deg")
        if self.kind == "reduced-vs-full" and self.quadriceps is None:
            raise ValueError("a reduced-vs-full scenario needs [quadriceps] stimulation")
        return self

    def plant(self, subject):
        """``subject`` as this scenario simulates it: fatigue switched on or off by :attr:`fatigue`."""
        return subject.with_fatigue(self.fatigue)

    def reference_deg(self, t):
        """The reference angle [deg] at time(s) ``t``; NaN without a reference."""
        t = np.asarray(t, dtype=float)
        if self.reference_default_deg is None:
            return np.full(t.shape, np.nan)
        ref = np.full(t.shape, self.reference_default_deg)
        for s in self.steps:
            ref = np.where((t >= s.start) & (t < s.stop), s.value_deg, ref)
        for m in self.min_jerk:
            ref = np.where((t >= m.start) & (t < m.stop), m.value(t, self.reference_default_deg), ref)
        return ref

    def step_times(self, theta0_deg: float | None = None, band_deg: float = 2.0) -> list[float]:
        """Times [s] of the reference's steps: its changes, and t = 0 when the run starts more than
        ``band_deg`` away from the reference (a step from theta0; :mod:`fesknee.simulation.metrics`)."""
        if self.reference_default_deg is None:
            return []
        th0 = self.theta0_deg if theta0_deg is None else theta0_deg
        start = [0.0] if abs(th0 - float(self.reference_deg(0.0))) > band_deg else []
        return start + self.reference_changes()

    def reference_changes(self) -> list[float]:
        """Times [s] where the reference changes value, inside the run."""
        grid = np.round(np.arange(0, self.duration + 1e-9, 0.01), 10)
        ref = self.reference_deg(grid)
        return [float(grid[i]) for i in range(1, len(grid)) if ref[i] != ref[i - 1]]

    def torque(self, t: float) -> float:
        """External torque [N m] at time ``t``."""
        return float(sum(p.torque for p in self.perturbations if p.start <= t < p.start + p.duration))

    def schedule(self):
        """The open-loop stimulation as a function of time (see :mod:`fesknee.simulation.open_loop`)."""
        specs = (self.quadriceps, self.hamstrings)

        def sched(t: float) -> tuple[Stim, Stim]:
            return tuple(
                Stim(s.current, s.pulse_width, s.frequency) if s is not None and s.start <= t < s.stop else OFF
                for s in specs
            )

        return sched


class RunOptions(_Frozen):
    """Options of one run given outside the scenario file (the command line's ``--theta0`` ...), with
    the same ranges as the file's fields; ``None`` keeps the scenario's value."""

    theta0_deg: float | None = _f("initial knee flexion angle", "deg", ge=-10, le=160, default=None)
    duration: float | None = _f("simulated time", "s", gt=0, le=MAX_DURATION_S, default=None)
    noise_deg: float = _f("measurement noise standard deviation", "deg", ge=0, le=10, default=0.0)
    seed: int = Field(default=0, ge=0, strict=True, description="seed of the measurement noise")

    @classmethod
    def checked(cls, **values) -> RunOptions:
        """Validated options; a value out of range raises :class:`ParameterError` naming the option
        (``--duration``), the value and the allowed range.

        >>> RunOptions.checked(duration=1e9)
        Traceback (most recent call last):
        ...
        fesknee.model.params.ParameterError: --duration 1e+09: outside the allowed range 0 < value <= 3600.0 s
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
                option = "--" + {"theta0_deg": "theta0", "noise_deg": "noise-deg"}.get(name, name)
                allowed = _allowed(cls, tuple(e["loc"])).replace("allowed: ", "")
                v = values.get(name)
                shown = f"{v:g}" if isinstance(v, float) else str(v)
                lines.append(
                    f"{option} {shown}: outside the allowed range {allowed}"
                    if allowed
                    else f"{option} {shown}: {e['msg']}"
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
    """Load a shipped scenario or a TOML file (errors name file, field and allowed range)."""
    return load_toml_model(scenario_path(name_or_file), Scenario)
