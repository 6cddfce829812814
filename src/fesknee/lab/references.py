"""References for the real-time loop: a constant, a scenario's reference, or a file of (t, theta_ref).

:func:`parse_reference` reads ``fesknee run --reference``: a number is a constant angle in degrees (a
unit may follow: ``45deg``, or ``0.79rad`` in radians); a path (it contains ``/`` or ends in
``.csv``/``.txt``) is a CSV file with columns ``time`` [s] and ``theta_ref_deg`` [deg], linearly
interpolated and held after its end; any other word is a shipped closed-loop scenario (or
``scenario:FILE.toml``), whose steps are the reference. A reference knows
its value and rate in degrees; :meth:`Reference.start` gives the loop's reference in radians, which
first *ramps* from the measured angle into the reference's first value at ``ramp_rate_deg_s`` and
then plays the reference from its own time 0.

Examples
--------
>>> ref = parse_reference("45").start(math.radians(90.0), ramp_rate_deg_s=30.0)
>>> ref.ramp_s, round(math.degrees(ref(0.75)), 3), round(math.degrees(ref.rate(0.75)), 3)
(1.5, 67.5, -30.0)
>>> round(math.degrees(ref(5.0)), 3), ref.rate(5.0)
(45.0, 0.0)
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

__all__ = [
    "Reference",
    "StartedReference",
    "parse_reference",
    "read_reference_csv",
    "DEFAULT_RAMP_RATE_DEG_S",
    "ANGLE_RANGE_DEG",
]

DEFAULT_RAMP_RATE_DEG_S = 20.0
"""Speed of the ramp from the measured angle into the reference's first value [deg/s]."""

ANGLE_RANGE_DEG = (-10.0, 160.0)
"""Allowed reference angles [deg] (the scenarios' range)."""


@dataclass(frozen=True)
class Reference:
    """A reference in degrees: ``kind`` (``constant``, ``scenario``, ``file``), a description, the
    sample times [s] and values [deg] (one value for a constant), and its duration [s] (``None``
    for a constant); a scenario's also its controller and its loop period [s]."""

    kind: str
    description: str
    times: tuple[float, ...]
    values_deg: tuple[float, ...]
    duration: float | None = None
    steps: bool = False
    controller: str | None = None
    note: str = ""
    period_s: float | None = None
    _t: np.ndarray = field(init=False, repr=False, compare=False)
    _v: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        # the knots as arrays, once: a 30-minute scenario has 180001 of them, and converting the tuples
        # at every period cost 36 ms of a 10 ms period
        object.__setattr__(self, "_t", np.asarray(self.times, dtype=float))
        object.__setattr__(self, "_v", np.asarray(self.values_deg, dtype=float))

    def value_deg(self, t: float) -> float:
        """The reference at its own time ``t`` [deg]."""
        v = self._v
        if len(v) == 1:
            return float(v[0])
        if self.steps:  # piecewise constant: the value of the last knot at or before t
            i = int(np.searchsorted(self._t, t, side="right")) - 1
            return float(v[max(i, 0)])
        return float(np.interp(t, self._t, v))

    def rate_deg_s(self, t: float) -> float:
        """Its rate at ``t`` [deg/s] (0 on a constant or a step)."""
        k, v = self._t, self._v
        if len(v) == 1 or self.steps or t < k[0] or t >= k[-1]:
            return 0.0
        i = int(np.searchsorted(k, t, side="right")) - 1
        return float((v[i + 1] - v[i]) / (k[i + 1] - k[i]))

    def start(self, theta_rad: float, ramp_rate_deg_s: float = DEFAULT_RAMP_RATE_DEG_S) -> StartedReference:
        """The loop's reference, ramping from the measured ``theta_rad`` into the first value."""
        if not (isinstance(theta_rad, (int, float)) and math.isfinite(theta_rad)):
            raise ValueError("the reference cannot start: the measured angle is not a finite number")
        if not (math.isfinite(ramp_rate_deg_s) and ramp_rate_deg_s > 0):
            raise ValueError(f"the ramp rate must be > 0 deg/s, got {ramp_rate_deg_s}")
        theta0 = math.degrees(theta_rad)
        delta = self.value_deg(0.0) - theta0
        return StartedReference(self, theta0, abs(delta) / ramp_rate_deg_s, math.copysign(ramp_rate_deg_s, delta))


@dataclass(frozen=True)
class StartedReference:
    """The reference as the loop reads it: run time [s] -> angle [rad], with :meth:`rate` [rad/s].

    Attributes
    ----------
    reference : the reference played after the ramp
    theta0_deg : the measured angle the ramp starts from [deg]
    ramp_s : length of the ramp [s]
    ramp_rate_deg_s : signed speed of the ramp [deg/s]
    """

    reference: Reference
    theta0_deg: float
    ramp_s: float
    ramp_rate_deg_s: float

    def __call__(self, t: float) -> float:
        if t < self.ramp_s:
            return math.radians(self.theta0_deg + self.ramp_rate_deg_s * t)
        return math.radians(self.reference.value_deg(t - self.ramp_s))

    def rate(self, t: float) -> float:
        """The reference rate at run time ``t`` [rad/s]."""
        if t < self.ramp_s:
            return math.radians(self.ramp_rate_deg_s)
        return math.radians(self.reference.rate_deg_s(t - self.ramp_s))

    @property
    def duration(self) -> float | None:
        """Ramp plus the reference's own duration [s] (``None`` for a constant)."""
        d = self.reference.duration
        return None if d is None else self.ramp_s + d


def _check_range(values, what: str) -> None:
    lo, hi = ANGLE_RANGE_DEG
    bad = [v for v in values if not (math.isfinite(v) and lo <= v <= hi)]
    if bad:
        raise ValueError(f"{what}: reference angles must be finite and within [{lo:g}, {hi:g}] deg, got {bad[0]:g}")


def read_reference_csv(path: Path, what: str = "--reference") -> tuple[list[float], list[float]]:
    """(times [s], angles [deg]) of a reference file: a CSV with columns ``time`` [s] and ``theta_ref_deg``
    [deg], times finite and strictly increasing, angles within :data:`ANGLE_RANGE_DEG`; errors start with
    ``what`` (the option or the scenario field that named the file)."""
    from ..files import InputFileError, read_csv

    path = Path(path)
    try:
        df = read_csv(path, "reference file")
    except FileNotFoundError:
        raise ValueError(f"{what} {path}: no such file") from None
    except InputFileError as exc:
        raise ValueError(f"{what} {exc}") from None
    cols = {str(c).strip().lower(): c for c in df.columns}
    col = cols.get("theta_ref_deg", cols.get("theta_deg"))
    if "time" not in cols or col is None:
        raise ValueError(f"{what} {path}: needs columns 'time' [s] and 'theta_ref_deg' [deg]")
    try:
        t = df[cols["time"]].to_numpy(float)
        v = df[col].to_numpy(float)
    except ValueError:
        raise ValueError(f"{what} {path}: 'time' and '{col}' must be numbers") from None
    if len(t) < 2:
        raise ValueError(
            f"{what} {path}: {len(t)} row(s); a reference file has at least two (its duration is the time "
            "from the first to the last): for a constant angle give the number, e.g. --reference 60"
        )
    if not np.all(np.isfinite(t)) or not np.all(np.diff(t) > 0):
        raise ValueError(f"{what} {path}: 'time' must be finite and strictly increasing")
    _check_range(v, f"{what} {path}")
    return [float(x) for x in t], [float(x) for x in v]


def _from_file(path: Path) -> Reference:
    t, v = read_reference_csv(path)
    t = [x - t[0] for x in t]
    return Reference("file", str(path), tuple(t), tuple(v), float(t[-1]))


def from_scenario(sc) -> Reference:
    """The reference of a closed-loop :class:`~fesknee.studies.scenarios.Scenario` (its steps, ramps,
    minimum-jerk moves, sinusoids or file; a ``"rest"`` angle resolved first, ``Scenario.resolved``)."""
    if sc.kind != "closed-loop":
        raise ValueError(f"--reference '{sc.name}': scenario '{sc.name}' is {sc.kind}, it has no reference")
    knots, values, steps = sc.reference_table()
    _check_range(values, f"--reference {sc.name}")
    return Reference(
        "scenario",
        sc.name,
        tuple(knots),
        tuple(values),
        float(sc.duration),
        steps=steps,
        controller=sc.controller,
        period_s=float(sc.period_s),
    )


_UNITS = {"deg": 1.0, "°": 1.0, "rad": 180.0 / math.pi}
"""Units a constant ``--reference`` may carry (degrees without one)."""


def _constant(text: str) -> tuple[float, str] | None:
    """(angle [deg], note) of a constant with an optional unit (``45``, ``45deg``, ``0.79rad``), or None."""
    for unit, factor in (*_UNITS.items(), ("", 1.0)):
        if text.lower().endswith(unit):
            try:
                value = float(text[: len(text) - len(unit)] if unit else text)
            except ValueError:
                continue
            if not unit and 0 < abs(value) <= 2 * math.pi:
                return value, (
                    f"--reference {text} is {value:g} deg, near full extension (angles on the command line are "
                    f"degrees; write {text}rad for radians)"
                )
            return value * factor, ""
    return None


def parse_reference(text: str, load_scenario=None) -> Reference:
    """``--reference``: a constant [deg] (``45``, ``45deg``, or ``0.79rad`` in radians), a CSV file of
    (time [s], theta_ref_deg [deg]), or a scenario
    (``load_scenario(name)`` -- the caller's, :func:`fesknee.studies.scenarios.load_scenario`, since
    the lab does not import the studies)."""
    s = str(text).strip()
    constant = _constant(s)
    if constant is not None:
        value, note = constant
        _check_range([value], f"--reference {s}")
        return Reference("constant", f"{value:g} deg", (0.0,), (value,), note=note)
    if not s.startswith("scenario:") and ("/" in s or s.lower().endswith((".csv", ".txt"))):
        return _from_file(Path(s))
    name = s[len("scenario:") :] if s.startswith("scenario:") else s  # scenario:FILE.toml for a scenario file
    if load_scenario is None:
        raise ValueError(f"--reference '{s}': not a number or a CSV file (and no scenario loader given)")
    try:
        sc = load_scenario(name)
    except (ValueError, FileNotFoundError) as exc:
        raise ValueError(f"--reference '{s}': not a number, a CSV file or a scenario ({exc})") from None
    return from_scenario(sc)
