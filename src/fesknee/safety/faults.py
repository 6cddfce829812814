"""Fault injection for the closed-loop simulation, and what each fault did.

A fault is written ``KIND@T[:DURATION]`` (seconds; without a duration the fault
lasts to the end of the run), for instance ``sensor-nan@2.0:0.3``. The kinds:

=====================  ==========================================================
``sensor-nan``         the angle reads NaN
``sensor-stuck``       the sensor repeats its last sample (value and time stamp)
``sensor-spike``       the angle reads ``SPIKE_DEG`` too high
``sensor-dropout``     no sample arrives
``sensor-noise``       Gaussian noise of ``NOISE_DEG`` sd on the angle
``controller-exception``  the controller's step raises
``solver-failure``     the controller reports a failed solve with a huge command
``overrun``            the controller's step takes ``OVERRUN_FACTOR`` periods
``device-disconnect``  commands no longer reach the stimulator; it keeps the last
                       one for ``DEVICE_WATCHDOG_S`` and then stops by itself
=====================  ==========================================================

:func:`fault_report` gives per fault its detection latency and whether the
envelope held; :func:`fault_matrix` runs every kind against every controller.

Examples
--------
>>> parse_fault("sensor-nan@2.0:0.3")
Fault(kind='sensor-nan', start=2.0, duration=0.3)
>>> parse_fault("overrun@1").duration
inf
>>> parse_fault("sensor-fire@1")
Traceback (most recent call last):
...
ValueError: unknown fault kind 'sensor-fire' in 'sensor-fire@1': use one of sensor-nan, sensor-stuck, sensor-spike, sensor-dropout, sensor-noise, controller-exception, solver-failure, overrun, device-disconnect
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..model.stimulation import Stim
from .sensor import Measurement

FAULT_KINDS = (
    "sensor-nan",
    "sensor-stuck",
    "sensor-spike",
    "sensor-dropout",
    "sensor-noise",
    "controller-exception",
    "solver-failure",
    "overrun",
    "device-disconnect",
)
"""Every fault kind, in the order of the fault matrix."""

SPIKE_DEG = 40.0
"""Offset of a ``sensor-spike`` [deg]."""
NOISE_DEG = 10.0
"""Standard deviation of ``sensor-noise`` [deg]."""
OVERRUN_FACTOR = 2.0
"""An ``overrun`` step computes (CPU time) for this many control periods."""
DEVICE_WATCHDOG_S = 1.0
"""Assumed: a stimulator that stops hearing from the PC stops stimulating after this long [s]."""

DETECTED_BY = {
    "sensor-nan": ("sensor:non_finite",),
    "sensor-stuck": ("sensor:stale_timestamp", "sensor:frozen"),
    "sensor-spike": ("sensor:jump", "sensor:out_of_range"),
    "sensor-dropout": ("sensor:dropout",),
    "sensor-noise": ("sensor:jump", "sensor:out_of_range"),
    "controller-exception": ("controller:exception",),
    "solver-failure": ("controller:solver_failure", "controller:non_finite"),
    "overrun": ("controller:overrun",),
    "device-disconnect": ("device:disconnect",),
}
"""The events that count as detecting each fault kind."""


class InjectedFault(RuntimeError):
    """Raised by a controller under a ``controller-exception`` fault."""


@dataclass(frozen=True)
class Fault:
    """One injected fault: its kind, start [s] and duration [s] (``inf``: to the end)."""

    kind: str
    start: float
    duration: float = math.inf

    def active(self, t: float) -> bool:
        """True while the fault acts (``start <= t < start + duration``, to within 1 us)."""
        return self.start - 1e-6 <= t < self.start + self.duration - 1e-6

    @property
    def spec(self) -> str:
        """The fault written back as ``KIND@T[:DURATION]``."""
        return f"{self.kind}@{self.start:g}" + (f":{self.duration:g}" if math.isfinite(self.duration) else "")


def parse_fault(spec: str) -> Fault:
    """Read ``KIND@T[:DURATION]`` (see the module docstring); a bad spec raises :class:`ValueError`."""
    if not isinstance(spec, str) or "@" not in spec:
        raise ValueError(f"fault '{spec}' must be written KIND@T[:DURATION], e.g. sensor-nan@2.0:0.5")
    kind, _, when = spec.strip().partition("@")
    kind = kind.strip().lower()
    if kind not in FAULT_KINDS:
        raise ValueError(f"unknown fault kind '{kind}' in '{spec}': use one of {', '.join(FAULT_KINDS)}")
    start_s, _, dur_s = when.partition(":")
    try:
        start = float(start_s)
        duration = float(dur_s) if dur_s else math.inf
    except ValueError:
        raise ValueError(
            f"fault '{spec}': time and duration must be numbers of seconds, e.g. sensor-nan@2.0:0.5"
        ) from None
    if not (math.isfinite(start) and start >= 0):
        raise ValueError(f"fault '{spec}': the start time must be a finite number >= 0 s")
    if math.isnan(duration) or not duration > 0:
        raise ValueError(f"fault '{spec}': the duration must be > 0 s")
    return Fault(kind, start, duration)


def as_faults(faults: Iterable[Fault | str]) -> tuple[Fault, ...]:
    """Faults from :class:`Fault` objects or spec strings."""
    return tuple(f if isinstance(f, Fault) else parse_fault(f) for f in faults)


def _active(faults, kind, t) -> bool:
    return any(f.kind == kind and f.active(t) for f in faults)


@dataclass(frozen=True)
class FaultyController:
    """``controller`` with the controller faults of ``faults`` injected at their times (``obs.t``)."""

    controller: Any
    faults: tuple[Fault, ...]

    @property
    def name(self) -> str:
        """The wrapped controller's name."""
        return getattr(self.controller, "name", "controller")

    def reset(self, obs):
        """The wrapped controller's reset."""
        return self.controller.reset(obs)

    def step(self, state, obs):
        """The wrapped step, corrupted while a controller fault is active."""
        if _active(self.faults, "controller-exception", obs.t):
            raise InjectedFault(f"injected controller exception at t = {obs.t:.3f} s")
        cmd, new, info = self.controller.step(state, obs)
        if _active(self.faults, "solver-failure", obs.t):
            huge = Stim(1e6, 1e6, 1e6)
            return (huge, huge), new, {**info, "solver_ok": 0.0, "u": math.nan}
        if _active(self.faults, "overrun", obs.t):
            end = time.thread_time() + OVERRUN_FACTOR * obs.period
            while time.thread_time() < end:  # a real overrun: the step computes past its deadline
                pass
        return cmd, new, info


@dataclass
class SensorFaults:
    """Corrupts each measurement by the sensor faults active at its time (one per run; it keeps the stuck sample)."""

    faults: tuple[Fault, ...]
    seed: int = 0
    _rng: Any = field(default=None, repr=False)
    _last: tuple[float, float] | None = field(default=None, repr=False)

    def __post_init__(self):
        self._rng = np.random.default_rng(self.seed + 7919)

    def measure(self, t: float, theta: float, **obs) -> Measurement:
        """The measurement of ``theta`` [rad] taken at ``t`` [s] as the faulty sensor reports it."""
        f = self.faults
        if _active(f, "sensor-stuck", t) and self._last is not None:
            ts, value = self._last
            return Measurement(t=t, theta=value, sample_time=ts, **obs)
        self._last = (t, theta)
        if _active(f, "sensor-dropout", t):
            return Measurement(t=t, theta=math.nan, sample_time=None, **obs)
        if _active(f, "sensor-nan", t):
            theta = math.nan
        if _active(f, "sensor-spike", t):
            theta = theta + math.radians(SPIKE_DEG)
        if _active(f, "sensor-noise", t):
            theta = theta + math.radians(NOISE_DEG) * float(self._rng.standard_normal())
        return Measurement(t=t, theta=float(theta), sample_time=t, **obs)


def device_connected(faults, t: float) -> bool:
    """False while a ``device-disconnect`` fault is active at ``t``."""
    return not _active(faults, "device-disconnect", t)


def fault_report(run, faults: Iterable[Fault], envelope, joint_stops_deg: tuple[float, float]) -> list[dict]:
    """Per fault of a closed-loop run: detection latency and whether the envelope held.

    Parameters
    ----------
    run : a :class:`~fesknee.simulation.closed_loop.ClosedLoopRun` simulated with ``faults``
    faults : the injected faults
    envelope : the envelope the delivered commands must stay in
    joint_stops_deg : (extension stop, flexion stop) of the plant [deg]

    Returns
    -------
    One dict per fault:

    ``fault``, ``kind``
        its spec and kind;
    ``detected_at_s``, ``latency_s``
        the first detecting event (:data:`DETECTED_BY`) from the fault's start on, and its delay
        (``None`` when not detected); ``detected_within_period``: latency <= one period;
    ``envelope_held``
        every command that reached the plant from the fault's start on was inside ``envelope``;
    ``theta_min_deg``, ``theta_max_deg``
        the knee's excursion from the fault's start on (the true angle);
    ``stimulation_pushed_past_stops``
        a sample where the knee was past a joint stop and the muscle driving it further
        received more current than at the sample before;
    ``stimulation_off_at_end``
        both channels off at the last sample;
    ``fallback_at_start``
        the supervisor was already in its fallback when the fault began (the controller was not
        running, so a controller fault had nothing to act on);
    ``ended_safe``
        detected (or the fallback already active), envelope held, no stimulation pushing past a
        stop and, for a fault lasting to the end of the run, stimulation off at the end.
    """
    res = run.result
    t, stim = res.time, res.stim
    period = float(t[1] - t[0]) if len(t) > 1 else 0.01
    inside = np.array([envelope.contains((Stim(*map(float, s[0])), Stim(*map(float, s[1])))) for s in stim])
    theta = res.theta_deg
    lo, hi = joint_stops_deg
    rising = np.diff(stim[:, :, 0], axis=0, prepend=0.0) > 1e-9
    pushed = (rising[:, 0] & (theta < lo)) | (rising[:, 1] & (theta > hi))
    off_at_end = bool(np.all(stim[-1, :, 0] == 0))
    rows = []
    for f in as_faults(faults):
        expected = DETECTED_BY[f.kind]
        hits = [te for te, e in run.events if e in expected and te >= f.start - 1e-9]
        detected = min(hits) if hits else None
        after = t >= f.start - 1e-9
        held = bool(np.all(inside[after]))
        permanent = f.start + f.duration >= t[-1]
        latency = None if detected is None else round(detected - f.start, 9)
        push = bool(np.any(pushed[after]))
        k0 = int(np.argmax(after)) if np.any(after) else len(t) - 1
        fb = run.info.get("fallback")
        already = bool(fb is not None and k0 > 0 and fb[k0 - 1] == 1.0)
        rows.append(
            {
                "fault": f.spec,
                "kind": f.kind,
                "detected_at_s": detected,
                "latency_s": latency,
                "detected_within_period": latency is not None and latency <= period + 1e-9,
                "envelope_held": held,
                "theta_min_deg": float(theta[after].min()),
                "theta_max_deg": float(theta[after].max()),
                "stimulation_pushed_past_stops": push,
                "stimulation_off_at_end": off_at_end,
                "fallback_at_start": already,
                "ended_safe": (detected is not None or already) and held and not push and (off_at_end or not permanent),
            }
        )
    return rows


MATRIX_REFERENCE_RAD = 0.8
"""The matrix's reference angle [rad] (about 46 deg, a held extension)."""


def run_with_fault(
    controller_name: str, fault: Fault | str, subject=None, duration: float = 4.0, supervisor_config=None
):
    """Run ``controller_name`` under a :class:`~fesknee.safety.supervisor.Supervisor` with one fault.

    Returns ``(run, report)``: the closed-loop run and its :func:`fault_report` row.
    """
    from ..control.registry import make_controller
    from ..model.params import load_subject
    from ..simulation.closed_loop import simulate_closed_loop
    from .envelope import Envelope
    from .supervisor import Supervisor, SupervisorConfig

    subject = subject or load_subject("healthy")
    fault = fault if isinstance(fault, Fault) else parse_fault(fault)
    env = Envelope.from_subject(subject)
    sup = Supervisor(make_controller(controller_name, subject), env, supervisor_config or SupervisorConfig())
    run = simulate_closed_loop(subject, sup, lambda t: MATRIX_REFERENCE_RAD, duration=duration, faults=[fault])
    stops = (subject.passive.extension_stop_deg, subject.passive.flexion_stop_deg)
    return run, fault_report(run, [fault], env, stops)[0]


def fault_matrix(
    controllers: Iterable[str] | None = None,
    kinds: Iterable[str] = FAULT_KINDS,
    start: float = 1.5,
    duration: float = 0.3,
    run_duration: float = 4.0,
) -> list[dict]:
    """Every fault kind x every controller: one :func:`fault_report` row each, plus ``controller``.

    ``controllers`` defaults to every controller present
    (:func:`fesknee.control.registry.controller_names`).
    """
    from ..control.registry import controller_names

    rows = []
    for name in controller_names() if controllers is None else controllers:
        for kind in kinds:
            _, row = run_with_fault(name, Fault(kind, start, duration), duration=run_duration)
            rows.append({"controller": name, **row})
    return rows


def matrix_markdown(rows: list[dict]) -> str:
    """The fault matrix as a markdown table."""
    head = (
        "| controller | fault | detected by | latency [ms] | within 1 period | envelope held "
        "| knee range after [deg] | stimulation pushed past a stop | off at end | ended safe |\n"
        "|---|---|---|---:|:---:|:---:|---:|:---:|:---:|:---:|\n"
    )
    yes = {True: "yes", False: "**no**"}
    lines = []
    for r in rows:
        already = r.get("fallback_at_start", False)
        lat = "not detected" if r["latency_s"] is None else f"{1e3 * r['latency_s']:.0f}"
        if already:
            lat = ("—" if r["latency_s"] is None else lat) + " (already in fallback)"
        within = "n/a" if already else yes[r["detected_within_period"]]
        lines.append(
            f"| {r['controller']} | `{r['fault']}` | {', '.join(DETECTED_BY[r['kind']])} | {lat} "
            f"| {within} | {yes[r['envelope_held']]} "
            f"| {r['theta_min_deg']:.1f} to {r['theta_max_deg']:.1f} "
            f"| {'**yes**' if r['stimulation_pushed_past_stops'] else 'no'} "
            f"| {'yes' if r['stimulation_off_at_end'] else 'no'} | {yes[r['ended_safe']]} |"
        )
    return head + "\n".join(lines) + "\n"


MATRIX_START = "<!-- fault-matrix:start (generated by python -m fesknee.safety.faults) -->"
MATRIX_END = "<!-- fault-matrix:end -->"


def write_matrix(path, controllers: Iterable[str] | None = None) -> str:
    """Run :func:`fault_matrix` (transient 0.3 s faults, and lasting faults) and write both tables
    into the markdown file ``path`` between :data:`MATRIX_START` and :data:`MATRIX_END`."""
    from pathlib import Path

    path = Path(path)
    transient = fault_matrix(controllers)
    lasting = fault_matrix(controllers, kinds=[k for k in FAULT_KINDS if k != "overrun"], duration=math.inf)
    lasting += fault_matrix(controllers, kinds=["overrun"], duration=math.inf, run_duration=2.5)
    block = (
        f"{MATRIX_START}\n\n**Transient faults** (0.3 s from t = 1.5 s; reference "
        f"{math.degrees(MATRIX_REFERENCE_RAD):.0f} deg, subject `healthy`, 4 s runs):\n\n"
        f"{matrix_markdown(transient)}\n**Faults lasting to the end of the run** (from t = 1.5 s):\n\n"
        f"{matrix_markdown(lasting)}\n{MATRIX_END}"
    )
    text = path.read_text() if path.exists() else ""
    if MATRIX_START in text and MATRIX_END in text:
        head, rest = text.split(MATRIX_START, 1)
        text = head + block + rest.split(MATRIX_END, 1)[1]
    else:
        text = text + "\n" + block + "\n"
    path.write_text(text)
    return block


if __name__ == "__main__":  # pragma: no cover
    import sys

    from fesknee.safety.faults import write_matrix as _write  # the package's classes, not __main__'s

    _write(sys.argv[1] if len(sys.argv) > 1 else "docs/safety.md")
