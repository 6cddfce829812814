"""A lab session, as ``fesknee run`` runs it: checks, devices, the loop, the recording, the outcome.

:func:`run_session` takes :class:`RunOptions`, checks every input before anything is opened (an
error is a :class:`ValueError` naming the option and the allowed range), opens the sensor (and
waits for its first sample), the stimulator, the recording, the live view and the LSL outlet, runs
:func:`~fesknee.lab.realtime.run_realtime` under the :class:`~fesknee.safety.supervisor.Supervisor`
with the dead-man, closes everything, writes ``run.json`` (and ``--report``) and says how the run
ended: :func:`outcome` maps the report to one of :data:`EXIT_CODES`.

Examples
--------
>>> outcome_of = lambda **kw: outcome(RealtimeReport(periods=100, **kw), 0.1)[0]
>>> outcome_of(stop_reason="completed"), outcome_of(stop_reason="completed", fallback_periods=99)
(0, 5)
>>> outcome_of(stop_reason="deadman"), outcome_of(stop_reason="signal:SIGTERM")
(6, 143)
"""

from __future__ import annotations

import json
import math
import os
import sys
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

from . import sched
from .realtime import RealtimeReport, run_realtime
from .stimulators.base import StimulatorError

__all__ = ["RunOptions", "SessionResult", "EXIT_CODES", "DEVICES", "MAX_DURATION_S", "outcome", "run_session"]

DEVICES = ("virtual", "rehastim2", "p24")
STIMULATORS = ("rehastim2", "p24")
"""The devices on a serial port (``--port``)."""
MAX_DURATION_S = 7200.0
"""Longest run [s] (two hours: a lab session; a simulated scenario's cap is an hour)."""

EXIT_CODES: dict[int, str] = {
    0: "completed: ran for the whole duration under control",
    1: "internal error in the loop (stimulation stopped; the message says what)",
    2: "bad input: nothing was run (the message names the option or file)",
    3: "stimulator error: the link failed or the device did not answer (stimulation stopped)",
    4: "supervisor latched: repeated faults cut stimulation for good",
    5: "could not control: the supervisor's fallback replaced the controller in more than "
    "--max-fallback of the periods (e.g. a sensor that was non-finite most of the run)",
    6: "dead-man: the loop missed its heartbeat (a hung step); the monitor stopped stimulation",
    7: "emergency stop: the stop file appeared",
    8: "sensor failed: frozen, not responding to stimulation, or another source took its stream's place "
    "(the verdict says which); stimulation was ramped to zero and not resumed",
    130: "interrupted by Ctrl-C (SIGINT)",
    143: "terminated (SIGTERM)",
}
"""Exit status of ``fesknee run``: a failure (1, 3-6, 8) outranks how the run was stopped (7, 130, 143)."""

SENSOR_FAILURES = {
    "sensor:frozen": "the sensor froze (bit-identical values with fresh time stamps)",
    "sensor:unresponsive": "the knee angle did not respond to the stimulation",
    "sensor:impostor": "another source took the sensor's stream (refused)",
}
"""Events that make a run's exit status 8, and what each means."""


@dataclass(frozen=True)
class RunOptions:
    """Every option of ``fesknee run`` (units in the names; see ``fesknee run --help``)."""

    controller: str = "pid"
    subject: str = "healthy"
    device: str = "virtual"
    port: str | None = None
    sensor: str = "virtual"
    calibration: str | None = None
    duration_s: float | None = None
    reference: str = "45"
    scenario_loader: object = None
    ramp_rate_deg_s: float = 20.0
    theta0_deg: float = 90.0
    stop_file: str | None = None
    report: str | None = None
    out: str | None = None
    frequency_hz: float = 40.0
    ack_timeout_ms: float = 50.0
    priority: int = 10
    deadman_ms: float = 20.0
    faults: tuple[str, ...] = ()
    live_port: int | None = None
    lsl_outlet: str | None = None
    max_fallback: float = 0.1
    sensor_timeout_s: float = 5.0
    period_s: float = 0.01


@dataclass
class SessionResult:
    """What :func:`run_session` returns: the exit code, a one-line verdict, the summary (``run.json``)."""

    exit_code: int
    verdict: str
    summary: dict = field(default_factory=dict)


AGE_MARGIN = 2.0 / 3.0
"""A stream's nominal sample interval may be at most this fraction of the sample age bound (the rest
is room for jitter and transport)."""


def outcome(report: RealtimeReport, max_fallback: float) -> tuple[int, str]:
    """(exit code, verdict) of a run (see :data:`EXIT_CODES`)."""
    r = report.stop_reason
    if r.startswith("exception"):
        return 1, r
    if r.startswith("device_error"):
        return 3, r
    if r == "deadman":
        return 6, "the loop missed its heartbeat: the dead-man stopped stimulation"
    failed = next(((t, e) for t, e in report.events if e in SENSOR_FAILURES), None)
    if failed is not None:
        return 8, f"sensor failed at {failed[0]:.2f} s: {SENSOR_FAILURES[failed[1]]} ({failed[1]})"
    if report.latched:
        return 4, "the supervisor latched its fallback: stimulation was cut for good"
    if report.fallback_fraction > max_fallback:
        return 5, (
            f"could not control: the fallback replaced the controller in {report.fallback_periods} of "
            f"{report.periods} periods (more than {100 * max_fallback:g} %)"
        )
    if r.startswith("signal:"):
        return (143 if r.endswith("SIGTERM") else 130), r
    if r == "stop_file":
        return 7, "emergency stop: the stop file appeared"
    return 0, "completed"


def events_summary(events: list[tuple[float, str]]) -> dict[str, dict]:
    """Per event name: how many periods it occurred in and when it first did [s]."""
    out: dict[str, dict] = {}
    for t, e in events:
        d = out.setdefault(e, {"count": 0, "first_s": round(float(t), 6)})
        d["count"] += 1
    return out


def _finite(name: str, v, lo: float, hi: float, unit: str) -> float:
    if not (isinstance(v, (int, float)) and math.isfinite(v) and lo <= v <= hi):
        raise ValueError(f"{name} must be within [{lo:g}, {hi:g}] {unit}, got {v}")
    return float(v)


def _check_writable_file(opt: str, path: str) -> Path:
    p = Path(path)
    if p.is_dir():
        raise ValueError(f"{opt} {p} is a folder: give a file name (e.g. {p}/run.json)")
    parent = p.parent if str(p.parent) else Path(".")
    if not parent.is_dir():
        raise ValueError(f"{opt} {p}: the folder {parent} does not exist")
    if not os.access(parent, os.W_OK):
        raise ValueError(f"{opt} {p}: the folder {parent} is not writable")
    return p


def _check_out(path: str) -> Path:
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise ValueError(f"--out {p} is a file: give a new (or empty) folder for the run")
    if p.is_dir() and any(p.iterdir()):
        raise ValueError(f"--out {p} is not empty: a run is never written over another; give a new folder")
    parent = p.parent if str(p.parent) else Path(".")
    probe = p if p.is_dir() else parent
    if not probe.is_dir() or not os.access(probe, os.W_OK):
        raise ValueError(f"--out {p}: {probe} is not a writable folder")
    return p


def check(o: RunOptions) -> dict:
    """Every check that needs no device: the prepared inputs, or :class:`ValueError`."""
    from ..control.registry import controller_names
    from ..model.params import load_subject
    from ..safety.faults import as_faults
    from ..safety.response import ResponseCheck
    from ..safety.sensor import FROZEN_S, FROZEN_S_DEFAULT, SensorConfig
    from ..safety.supervisor import SupervisorConfig
    from .calibration import load_calibration
    from .references import parse_reference
    from .sensors import make_sensor, parse_spec, sensor_schemes

    if o.device not in DEVICES:
        raise ValueError(f"--device must be one of {', '.join(DEVICES)}, got '{o.device}'")
    if o.device in STIMULATORS and not o.port:
        raise ValueError(f"--device {o.device} needs --port (the stimulator's serial port)")
    if o.device == "virtual" and o.port:
        raise ValueError(f"--port is only for --device {' or '.join(STIMULATORS)}")
    if o.controller not in controller_names():
        raise ValueError(f"unknown controller '{o.controller}': use one of {', '.join(controller_names())}")
    if not (isinstance(o.priority, int) and 0 <= o.priority <= 98):
        raise ValueError(f"--priority must be within [0, 98], got {o.priority}")
    _finite("--ack-timeout-ms", o.ack_timeout_ms, 1.0, 10_000.0, "ms")
    _finite("--frequency", o.frequency_hz, 1.0, 100.0, "Hz")
    if o.device == "p24":
        from ..safety.envelope import P24

        try:
            P24.period_ms(o.frequency_hz)
        except ValueError as exc:
            raise ValueError(f"--frequency: {exc}") from None
    _finite("--theta0-deg", o.theta0_deg, -10.0, 160.0, "deg")
    _finite("--ramp-rate-deg-s", o.ramp_rate_deg_s, 1.0, 200.0, "deg/s")
    _finite("--deadman-ms", o.deadman_ms, 1.5 * 1e3 * o.period_s, 1000.0, "ms")
    _finite("--max-fallback", o.max_fallback, 0.0, 1.0, "(a fraction of the periods)")
    _finite("--sensor-timeout-s", o.sensor_timeout_s, 0.1, 60.0, "s")
    if o.duration_s is not None:
        _finite("--duration-s", o.duration_s, o.period_s, MAX_DURATION_S, "s")
    if o.live_port is not None and not (
        isinstance(o.live_port, int) and (o.live_port == 0 or 1024 <= o.live_port <= 65535)
    ):
        raise ValueError(f"--live port must be 0 (any free port) or within [1024, 65535], got {o.live_port}")
    if o.stop_file is not None and Path(o.stop_file).exists():
        raise ValueError(f"the stop file {o.stop_file} exists already: remove it to start")
    reference = parse_reference(o.reference, o.scenario_loader)
    if o.duration_s is None and reference.duration is None:
        raise ValueError("--duration-s is needed with a constant --reference (a scenario or a file gives its own)")
    faults = as_faults(o.faults, realtime=True)
    for f in faults:
        if f.kind == "device-disconnect":
            raise ValueError(f"--fault {f.spec}: a disconnect is not injected in a real-time run: pull the link")
    scheme, _, _ = parse_spec(o.sensor)
    if scheme not in sensor_schemes():
        raise ValueError(f"--sensor: unknown sensor '{scheme}': use one of {', '.join(sensor_schemes())}")
    subject = load_subject(o.subject)
    calibration = load_calibration(o.calibration) if o.calibration else None
    if calibration is not None and scheme == "virtual":
        raise ValueError("--calibration does not apply to the virtual knee (it measures in fesknee degrees)")
    sensor = make_sensor(o.sensor, plant=subject, theta0_deg=o.theta0_deg)
    if calibration is not None:
        sensor.calibration = calibration
    report = _check_writable_file("--report", o.report) if o.report else None
    out = _check_out(o.out) if o.out else None
    frozen = getattr(sensor, "frozen_s", None)
    frozen_s = None if frozen == "off" else frozen if frozen is not None else FROZEN_S.get(scheme, FROZEN_S_DEFAULT)
    age = getattr(sensor, "max_sample_age_ms", None)
    supervisor = SupervisorConfig(
        sensor=SensorConfig(max_frozen_s=frozen_s, max_sample_age_ms=age), response=ResponseCheck.from_subject(subject)
    )
    return dict(
        supervisor=supervisor,
        subject=subject,
        reference=reference,
        faults=faults,
        sensor=sensor,
        report=report,
        out=out,
        scheme=scheme,
        calibration=calibration,
    )


def run_session(o: RunOptions, echo: Callable[[str], None] = print) -> SessionResult:
    """Run one session (see the module docstring); :class:`ValueError` for bad input (nothing run)."""
    from ..control.registry import make_controller
    from ..safety.envelope import DEVICE_LIMITS, REHASTIM2, Envelope
    from ..safety.sensor import max_age_s
    from ..safety.supervisor import Supervisor
    from ..simulation.virtual import VirtualDevice
    from .recording import Recorder

    p = check(o)
    s, sensor, scheme = p["subject"], p["sensor"], p["scheme"]
    env = Envelope.from_subject(s, device=DEVICE_LIMITS.get(o.device, REHASTIM2))
    sup = Supervisor(make_controller(o.controller, s), env, p["supervisor"])
    age_s = max_age_s(p["supervisor"].sensor, o.period_s)
    opened: list = []
    observers: list = []
    recorder = None
    old_policy = sched.set_fifo(o.priority or None)  # the sensor's and the stimulator's threads inherit it
    try:
        if scheme != "virtual":
            sensor.open()
            opened.append(sensor)
            if not sensor.wait_for_sample(o.sensor_timeout_s):
                raise ValueError(f"--sensor {o.sensor}: no sample within {o.sensor_timeout_s:g} s (--sensor-timeout-s)")
            rate = getattr(sensor, "nominal_rate", None)
            if rate is not None and 1.0 / rate > AGE_MARGIN * age_s:
                raise ValueError(
                    f"--sensor {o.sensor}: the stream sends {rate:g} Hz, a sample every {1e3 / rate:.1g} ms, too "
                    f"slow for the sample age bound of {1e3 * age_s:g} ms (the interval may be at most "
                    f"{AGE_MARGIN:g} of it); raise it with ?max_sample_age_ms=MS in the sensor spec"
                )
        first = sensor.peek() if hasattr(sensor, "peek") else sensor.read(0.0)
        reference = p["reference"].start(first.theta, o.ramp_rate_deg_s)
        duration = o.duration_s if o.duration_s is not None else reference.duration
        if o.device == "virtual":
            stim = sensor if scheme == "virtual" else VirtualDevice(s, theta0_deg=o.theta0_deg)
        else:
            assert o.port is not None  # check_options refuses a stimulator without a port
            if o.device == "p24":
                from .stimulators.p24 import P24Device

                stim = P24Device(o.port, frequency=o.frequency_hz, envelope=env, ack_timeout=o.ack_timeout_ms / 1e3)
            else:
                from .stimulators.rehastim2 import RehaStim2Device

                stim = RehaStim2Device(
                    o.port, frequency=o.frequency_hz, envelope=env, ack_timeout=o.ack_timeout_ms / 1e3
                )
            try:
                stim.open()
            except StimulatorError as exc:
                stim.close()
                return SessionResult(
                    3, f"stimulator error before the run: {exc}", {"stop_reason": f"device_error: {exc}"}
                )
        if p["out"] is not None:
            p["out"].mkdir(parents=True, exist_ok=True)
            recorder = Recorder(p["out"], sensor=None if sensor is stim else sensor)
            observers.append(recorder)
        if o.live_port is not None:
            from .live import LiveView

            live = LiveView(o.live_port, title=f"fesknee run: {o.controller} on {o.device}, sensor {o.sensor}")
            opened.append(live)
            observers.append(live)
            echo(f"live view: {live.url}")
        if o.lsl_outlet:
            from .lsl_outlet import LSLOutlet

            outlet = LSLOutlet(o.lsl_outlet, o.period_s)
            opened.append(outlet)
            observers.append(outlet)
        echo(
            f"running {o.controller} on {o.device} with sensor {o.sensor} for {duration:g} s, reference "
            f"{p['reference'].description} (ramp {reference.ramp_s:.2f} s from {reference.theta0_deg:.1f} deg); "
            f"{'recording into ' + str(p['out']) if p['out'] else 'not recording (give --out DIR)'}; "
            f"Ctrl-C or SIGTERM{' or ' + str(o.stop_file) if o.stop_file else ''} to stop"
        )
        rep = None
        try:
            rep = run_realtime(
                sup,
                stim,
                reference,
                duration,
                period=o.period_s,
                sensor=None if stim is sensor else sensor,
                stop_file=o.stop_file,
                priority=o.priority or None,
                deadman=o.deadman_ms / 1e3,
                faults=p["faults"],
                observers=observers,
            )
        except Exception as exc:  # noqa: BLE001 -- stimulation is stopped (run_realtime's finally); report it
            rep = RealtimeReport(period=o.period_s, stop_reason=f"exception: {type(exc).__name__}: {exc}")
    finally:
        parquet = None
        if recorder is not None:
            parquet = recorder.close()
        for x in reversed(opened):
            x.close()
        sched.restore(old_policy)
    code, verdict = outcome(rep, o.max_fallback)
    delivered = stim.commands if isinstance(stim, VirtualDevice) else getattr(stim, "sent", [])
    summary = {
        "controller": o.controller,
        "subject": s.name,
        "device": o.device,
        "sensor": o.sensor,
        "calibration": p["calibration"].model_dump() if p["calibration"] is not None else None,
        "reference": p["reference"].description,
        "ramp_s": reference.ramp_s,
        "duration_s": duration,
        "exit_code": code,
        "verdict": verdict,
        **rep.summary(),
        "events_summary": events_summary(rep.events),
        "stimulator": stim.describe() if hasattr(stim, "describe") else {"name": o.device},
        "commands_sent": len(delivered),
        "commands_inside_envelope": all(env.contains(c) for _, c in delivered),
        "last_command_off": bool(delivered) and not any(x.on for x in delivered[-1][1]),
        "recording": str(parquet) if parquet else (str(recorder.path) if recorder else None),
        "recorded_periods": recorder.rows if recorder else 0,
        "recorded_samples": recorder.samples if recorder else 0,
        "sensor_checks": {
            "max_sample_age_ms": 1e3 * age_s,
            "frozen_s": p["supervisor"].sensor.max_frozen_s,
            "response": "sensor:unresponsive rule of fesknee.safety.response (defaults)",
        },
        "sensor_source": getattr(sensor, "source", None) or getattr(getattr(sensor, "guard", None), "identity", None),
        "options": {k: v for k, v in asdict(o).items() if k != "scenario_loader"},
        "command": sys.argv,
    }
    text = json.dumps(_json_ready(summary), indent=2)
    if p["out"] is not None:
        (p["out"] / "run.json").write_text(text + "\n")
    if p["report"] is not None:
        p["report"].write_text(text + "\n")
    return SessionResult(code, verdict, summary)


def _json_ready(v):
    if isinstance(v, dict):
        return {str(k): _json_ready(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_json_ready(x) for x in v]
    if isinstance(v, float):
        return v if math.isfinite(v) else None
    return v
