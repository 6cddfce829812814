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

import contextlib
import math
import sys
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any

from ..control.base import DEFAULT_PERIOD_S
from ..files import to_json, write_output_files
from ..model.stimulation import DEFAULT_FREQUENCY_HZ
from ..simulation.run import check_frequency, design_controller
from . import sched
from .realtime import RealtimeReport, run_chain
from .signals import handling, signal_exit_code, signal_name
from .stimulators import STIMULATORS
from .stimulators.base import StimulatorError

__all__ = [
    "RunOptions",
    "SessionResult",
    "EXIT_CODES",
    "device_names",
    "device_limits",
    "SESSION_MAX_DURATION_S",
    "outcome",
    "run_session",
]

VIRTUAL_DEVICE = "virtual"
"""The simulated knee's ``--device`` name; every other is a driver of
:data:`fesknee.lab.stimulators.STIMULATORS` (a stimulator on a serial port, ``--port``)."""


def device_names() -> list[str]:
    """Every ``--device``: the virtual knee, then the stimulators' drivers (users' plugins included)."""
    return [VIRTUAL_DEVICE, *STIMULATORS.names()]


def device_limits(device: str):
    """What ``device`` can deliver: its :class:`~fesknee.safety.envelope.DeviceLimits`."""
    from ..safety.envelope import VIRTUAL

    if device == VIRTUAL_DEVICE:
        return VIRTUAL
    driver: Any = STIMULATORS.load(device)
    return driver.limits


DEADMAN_PERIODS = 2
"""The dead-man's timeout by default, in periods (``--deadman-ms``; :mod:`fesknee.lab.deadman`)."""

SESSION_MAX_DURATION_S = 7200.0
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
    129: "hung up (SIGHUP: the terminal closed, SSH dropped)",
    130: "interrupted by Ctrl-C (SIGINT)",
    131: "quit (SIGQUIT, Ctrl-\\)",
    143: "terminated (SIGTERM); every other terminating signal N ends the run the same way, with 128 + N "
    "(SIGUSR2 140, SIGALRM 142, ...: docs/lab.md)",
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
    """Every option of ``fesknee run`` (units in the names; see ``fesknee run --help``).

    ``theta0_deg`` may be ``"rest"`` (the subject's passive rest angle); ``frequency_hz`` None is
    :data:`~fesknee.model.stimulation.DEFAULT_FREQUENCY_HZ` (or, for a controller that chooses its
    frequency itself, its own choice on a device that takes one per command); ``period_s`` None is the
    ``--reference`` scenario's period, else :data:`~fesknee.control.base.DEFAULT_PERIOD_S`; ``deadman_ms``
    None is :data:`DEADMAN_PERIODS` periods."""

    controller: str = "pid"
    controller_options: tuple[str, ...] = ()
    subject: str = "healthy"
    device: str = "virtual"
    port: str | None = None
    sensor: str = "virtual"
    calibration: str | None = None
    duration_s: float | None = None
    reference: str = "45"
    scenario_loader: object = None
    ramp_rate_deg_s: float = 20.0
    theta0_deg: float | str = 90.0
    stop_file: str | None = None
    report: str | None = None
    out: str | None = None
    frequency_hz: float | None = None
    ack_timeout_ms: float = 50.0
    priority: int = 10
    deadman_ms: float | None = None
    faults: tuple[str, ...] = ()
    live_port: int | None = None
    lsl_outlet: str | None = None
    max_fallback: float = 0.1
    sensor_timeout_s: float = 5.0
    period_s: float | None = None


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
    if r.startswith("exception") or r.startswith("warmup"):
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
        return signal_exit_code(r[len("signal:") :]), r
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


def _check_reference_duration(text: str, duration, how: str) -> None:
    """The run's length when the reference gives it: within (0, :data:`SESSION_MAX_DURATION_S`] like
    ``--duration-s``, whichever way the duration is given."""
    if not (isinstance(duration, (int, float)) and math.isfinite(duration) and 0 < duration <= SESSION_MAX_DURATION_S):
        raise ValueError(
            f"--reference {text} lasts {duration:g} s{how}: a run lasts at most {SESSION_MAX_DURATION_S:g} s "
            "(give --duration-s to play only its beginning)"
        )


def _design(o: RunOptions, subject, spec) -> tuple[object, float | None, str]:
    """(the controller designed on ``subject`` with its ``--set`` options ``spec``, the run's one stimulation
    frequency [Hz], a note), by the device's declared limits (:func:`device_limits`): the requested frequency
    (``--frequency``, else ``--set actuation.frequency``, else
    :data:`~fesknee.model.stimulation.DEFAULT_FREQUENCY_HZ`; the two given and different: refused) as the
    device delivers it (refused when it cannot), the controller designed for it; or None for a controller
    that chooses its frequency per command, on a device that takes one per command."""
    from ..control.options import design_options

    limits = device_limits(o.device)
    controller = spec.build(subject)
    chooses = getattr(getattr(controller, "config", None), "actuation", None) is None
    if o.frequency_hz is None and chooses:
        if not limits.per_command_frequency:
            raise ValueError(
                f"controller '{o.controller}' chooses the stimulation frequency per command; the {limits.name} "
                "holds one frequency for the session: use --device virtual, or another controller"
            )
        return controller, None, ""
    set_hz = spec.options.get("actuation", {}).get("frequency")
    if o.frequency_hz is not None and set_hz is not None and float(set_hz) != float(o.frequency_hz):
        raise ValueError(
            f"--set actuation.frequency={set_hz:g} and --frequency {o.frequency_hz:g} disagree: give one of them"
        )
    wanted = o.frequency_hz if o.frequency_hz is not None else set_hz
    requested = check_frequency(DEFAULT_FREQUENCY_HZ if wanted is None else float(wanted))
    assert requested is not None  # a number was given
    try:
        delivered = limits.deliverable_frequency(requested)
    except ValueError as exc:
        raise ValueError(f"--frequency {requested:g} Hz: {exc}") from None
    note = ""
    if delivered != requested:
        note = (
            f"--frequency {requested:g} Hz: the {limits.name} delivers {delivered:.4g} Hz "
            f"({1e3 / delivered:.4g} ms between pulses); the controller, the envelope and the recording use it"
        )
    options = design_options(o.controller, spec.options)
    return design_controller(o.controller, subject, options, frequency=delivered), delivered, note


def check(o: RunOptions) -> dict:
    """Every check that needs no device: the prepared inputs, or :class:`ValueError`."""
    from ..control.options import ControllerSpec
    from ..control.registry import controller_names
    from ..model.params import load_subject
    from ..model.passive import REST, angle_or_rest_deg
    from ..safety.response import ResponseCheck
    from ..safety.sensor import FROZEN_S, FROZEN_S_DEFAULT, SensorConfig
    from ..safety.supervisor import SupervisorConfig
    from ..simulation.run import MAX_PERIOD_S, MIN_PERIOD_S, RunDescription, check_faults
    from .calibration import load_calibration
    from .references import parse_reference
    from .run_folder import check_report_file, check_run_folder, check_stop_file
    from .sensors import make_sensor, parse_spec, sensor_schemes

    if o.device not in device_names():
        raise ValueError(f"--device must be one of {', '.join(device_names())}, got '{o.device}'")
    if o.device != VIRTUAL_DEVICE and not o.port:
        raise ValueError(f"--device {o.device} needs --port (the stimulator's serial port)")
    if o.device == "virtual" and o.port:
        raise ValueError(f"--port is only for --device {' or '.join(STIMULATORS.names())}")
    if o.controller not in controller_names():
        raise ValueError(f"unknown controller '{o.controller}': use one of {', '.join(controller_names())}")
    spec = ControllerSpec.parse(o.controller, o.controller_options)  # --set, each checked
    if not (isinstance(o.priority, int) and 0 <= o.priority <= 98):
        raise ValueError(f"--priority must be within [0, 98], got {o.priority}")
    _finite("--ack-timeout-ms", o.ack_timeout_ms, 1.0, 10_000.0, "ms")
    if o.theta0_deg != REST:
        _finite("--theta0-deg", o.theta0_deg, -10.0, 160.0, "deg")
    _finite("--ramp-rate-deg-s", o.ramp_rate_deg_s, 1.0, 200.0, "deg/s")
    _finite("--max-fallback", o.max_fallback, 0.0, 1.0, "(a fraction of the periods)")
    _finite("--sensor-timeout-s", o.sensor_timeout_s, 0.1, 60.0, "s")
    if o.live_port is not None and not (
        isinstance(o.live_port, int) and (o.live_port == 0 or 1024 <= o.live_port <= 65535)
    ):
        raise ValueError(f"--live port must be 0 (any free port) or within [1024, 65535], got {o.live_port}")
    if o.stop_file is not None:
        check_stop_file(o.stop_file)
    reference = parse_reference(o.reference, o.scenario_loader)
    period = o.period_s if o.period_s is not None else (reference.period_s or DEFAULT_PERIOD_S)
    _finite("--period-ms", 1e3 * period, 1e3 * MIN_PERIOD_S, 1e3 * MAX_PERIOD_S, "ms")
    deadman = DEADMAN_PERIODS * period if o.deadman_ms is None else o.deadman_ms / 1e3
    _finite("--deadman-ms", 1e3 * deadman, 1.5 * 1e3 * period, 1000.0, "ms")
    if o.duration_s is not None:
        _finite("--duration-s", o.duration_s, period, SESSION_MAX_DURATION_S, "s")
    if o.duration_s is None and reference.duration is None:
        raise ValueError("--duration-s is needed with a constant --reference (a scenario or a file gives its own)")
    if o.duration_s is None:
        _check_reference_duration(o.reference, reference.duration, "")
    duration = float(o.duration_s) if o.duration_s is not None else float(reference.duration or 0.0)
    scheme, _, _ = parse_spec(o.sensor)
    if scheme not in sensor_schemes():
        raise ValueError(f"--sensor: unknown sensor '{scheme}': use one of {', '.join(sensor_schemes())}")
    subject = load_subject(o.subject)
    theta0_deg = angle_or_rest_deg(o.theta0_deg, subject)
    faults = check_faults(o.faults, duration, "supervised", realtime=True)
    for f in faults:
        if f.kind == "device-disconnect":
            raise ValueError(f"--fault {f.spec}: a disconnect is not injected in a real-time run: pull the link")
    controller, frequency, frequency_note = _design(o, subject, spec)
    calibration = load_calibration(o.calibration) if o.calibration else None
    if calibration is not None and scheme == "virtual":
        raise ValueError("--calibration does not apply to the virtual knee (it measures in fesknee degrees)")
    if calibration is not None:
        calibration.check_sensor(o.sensor)
    sensor = make_sensor(o.sensor, plant=subject, theta0_deg=theta0_deg)
    if calibration is not None:
        sensor.calibration = calibration
    unit_problem = getattr(sensor, "unit_problem", None)  # a replayed file that does not say what it holds
    if callable(unit_problem) and (why := unit_problem()):
        raise ValueError(f"--sensor {why}")
    report = check_report_file(o.report) if o.report else None
    out = check_run_folder(o.out) if o.out else None
    frozen = getattr(sensor, "frozen_s", None)
    frozen_s = None if frozen == "off" else frozen if frozen is not None else FROZEN_S.get(scheme, FROZEN_S_DEFAULT)
    age = getattr(sensor, "max_sample_age_ms", None)
    supervisor = SupervisorConfig(
        sensor=SensorConfig(max_frozen_s=frozen_s, max_sample_age_ms=age), response=ResponseCheck.from_subject(subject)
    )
    description = RunDescription(
        plants=(subject,),
        controller=controller,
        reference=reference,
        duration=duration,
        theta0=(math.radians(theta0_deg),),
        period=period,
        frequency=frequency,
        faults=faults,
        supervisor=supervisor,
        notes=(frequency_note,) if frequency_note else (),
    )
    return dict(
        spec=spec,
        description=description,
        deadman=deadman,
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
    """Run one session (see the module docstring); :class:`ValueError` for bad input (nothing run).

    ``--out`` is claimed for this process (:class:`~fesknee.lab.run_folder.RunFolderLock`) from before
    the devices are opened until ``run.json`` is written: a second run given it is refused."""
    from .run_folder import RunFolderLock

    p = check(o)
    guard = _EarlySignals()
    try:
        with handling(guard), RunFolderLock(p["out"]) if p["out"] is not None else contextlib.nullcontext():
            return _session(o, echo, p, guard)
    except _EarlySignal as sig:
        why = f"terminated by {sig.name} before the run started: nothing was stimulated"
        return SessionResult(signal_exit_code(sig.name), why, {"stop_reason": f"signal:{sig.name}"})


class _EarlySignal(BaseException):
    """A terminating signal before the loop started (the sensor's wait, the device's start-up)."""

    def __init__(self, name: str):
        super().__init__(name)
        self.name = name


class _EarlySignals:
    """The session's handler of every terminating signal outside the loop (the loop has its own): before
    it, the session ends at once (:class:`_EarlySignal`); after it (``deferred``), the recording is
    converted and ``run.json`` written whatever comes."""

    def __init__(self) -> None:
        self.deferred = False
        self.got: str | None = None

    def __call__(self, signum, frame) -> None:
        self.got = self.got or signal_name(signum)
        if not self.deferred:
            self.deferred = True
            raise _EarlySignal(signal_name(signum))


def _session(o: RunOptions, echo: Callable[[str], None], p: dict, guard: _EarlySignals) -> SessionResult:
    """The session after :func:`check` (``p``: its prepared inputs)."""
    from ..safety.envelope import Envelope
    from ..safety.sensor import max_age_s
    from ..simulation.chain import build_chain
    from ..simulation.virtual import VirtualDevice
    from .recording import Recorder

    desc, s, sensor, scheme = p["description"], p["subject"], p["sensor"], p["scheme"]
    device_env = Envelope.from_subject(s, device=device_limits(o.device))
    chain = build_chain(
        desc.controller,
        s,
        faults=desc.faults,
        envelope=device_env,
        supervisor=desc.supervisor,
        frequency=desc.frequency,
        wall_clock=True,
    )
    env = chain.controller.envelope  # the device's, held to the run's one frequency
    age_s = max_age_s(p["supervisor"].sensor, desc.period)
    for note in desc.notes:
        echo(f"note: {note}")
    opened: list = []
    observers: list = []
    recorder = None
    stim = None
    rep = None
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
        reference = desc.reference.start(first.theta, o.ramp_rate_deg_s)
        duration = desc.duration
        if o.duration_s is None:  # the ramp into it counts too
            _check_reference_duration(o.reference, reference.duration, f" with its {reference.ramp_s:.3g} s ramp")
        if o.device == "virtual":
            stim = sensor if scheme == "virtual" else VirtualDevice(s, theta0_deg=math.degrees(desc.theta0[0]))
        else:
            assert o.port is not None and desc.frequency is not None  # check refuses a stimulator without them
            driver = STIMULATORS.load(o.device)
            stim = driver(o.port, frequency=desc.frequency, envelope=env, ack_timeout=o.ack_timeout_ms / 1e3)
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

            outlet = LSLOutlet(o.lsl_outlet, desc.period)
            opened.append(outlet)
            observers.append(outlet)
        echo(
            f"running {o.controller} on {o.device} with sensor {o.sensor} for {duration:g} s, reference "
            f"{p['reference'].description} (ramp {reference.ramp_s:.2f} s from {reference.theta0_deg:.1f} deg); "
            f"{'recording into ' + str(p['out']) if p['out'] else 'not recording (give --out DIR)'}; "
            f"Ctrl-C or SIGTERM{' or ' + str(o.stop_file) if o.stop_file else ''} to stop"
        )
        guard.deferred = True  # the loop handles the signals; after it, nothing interrupts the clean-up
        try:
            rep = run_chain(
                chain,
                stim,
                reference,
                duration,
                desc.period,
                sensor=None if stim is sensor else sensor,
                stop_file=o.stop_file,
                priority=o.priority or None,
                deadman=p["deadman"],
                observers=observers,
            )
        except Exception as exc:  # noqa: BLE001 -- stimulation is stopped (run_chain's ExitStack); report it
            rep = RealtimeReport(period=desc.period, stop_reason=f"exception: {type(exc).__name__}: {exc}")
    finally:
        guard.deferred = True
        if rep is None and stim is not None and stim is not sensor:  # ended before the loop took the device
            with contextlib.suppress(Exception):
                stim.stop()
            stim.close()
        parquet = None
        if recorder is not None:
            parquet = recorder.close()
        for x in reversed(opened):
            x.close()
        sched.restore(old_policy)
    code, verdict = outcome(rep, o.max_fallback)
    delivered = stim.delivered
    summary = {
        "controller": o.controller,
        "controller_options": p["spec"].to_json()["options"],
        "subject": s.name,
        "device": o.device,
        "sensor": o.sensor,
        "calibration": p["calibration"].model_dump() if p["calibration"] is not None else None,
        "reference": p["reference"].description,
        "ramp_s": reference.ramp_s,
        "duration_s": duration,
        "frequency": _frequency_summary(o, desc, env),
        "notes": list(desc.notes),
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
    text = to_json(summary, nonfinite="null")  # a record: written whatever happened
    if p["out"] is not None:
        write_output_files({p["out"] / "run.json": text})
    if p["report"] is not None:
        write_output_files({p["report"]: text})
    return SessionResult(code, verdict, summary)


def _frequency_summary(o: RunOptions, desc, env) -> dict:
    """The run's stimulation frequency as each part holds it: asked for, the device's (delivered), the
    controller's design, the envelope's range (one number each when they agree)."""
    actuation = getattr(getattr(desc.controller, "config", None), "actuation", None)
    return {
        "requested_hz": o.frequency_hz,
        "device": o.device,
        "delivered_hz": desc.frequency,
        "controller_hz": actuation.frequency if actuation is not None else None,
        "envelope_hz": [env.device.min_frequency, env.device.max_frequency],
    }
