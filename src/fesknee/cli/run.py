"""``fesknee run``: a lab session on the virtual knee or a RehaStim2 (parses, calls, prints)."""

from __future__ import annotations

from pathlib import Path

import typer

from .app import SET_HELP, UserError, angle_or_rest, app, controllers_help, echo, guarded, shown_later


def _exit_table() -> str:
    from ..lab.session import EXIT_CODES

    return "\n\n".join(f"{code}: {text}" for code, text in EXIT_CODES.items())


def _doc() -> str:
    return (
        "Run a controller on the wall clock (every 10 ms, or --period-ms) on a real or virtual leg, recording "
        "every period.\n\n"
        "The knee angle comes from --sensor (virtual: the simulated knee; lsl:NAME, serial:PORT, "
        "udp:PORT, replay:FILE, see docs/lab.md), calibrated by --calibration (from fesknee calibrate). "
        "The supervisor, the envelope and a dead-man stand between the controller and the stimulator. "
        "Ctrl-C, SIGTERM or the stop file end stimulation within one period; every exit leaves "
        "stimulation stopped.\n\nExit status:\n\n" + shown_later("exit_codes", _exit_table)
    )


@app.command("run", help=_doc())
@guarded
def run(
    controller: str | None = typer.Option(
        None, "--controller", help=controllers_help("default: the --reference scenario's; one of")
    ),
    settings: list[str] = typer.Option([], "--set", help=SET_HELP),
    subject: str = typer.Option("healthy", "--subject", help="subject: name or TOML file (limits, model)"),
    device: str = typer.Option(
        "virtual", "--device", help="stimulator: virtual (simulated), rehastim2 or p24 (RehaStim P24, ScienceMode4)"
    ),
    port: str | None = typer.Option(
        None, "--port", help="serial port of the stimulator (RehaStim2: /dev/ttyUSB0; P24: /dev/ttyACM0)"
    ),
    sensor: str = typer.Option(
        "virtual",
        "--sensor",
        help="knee-angle sensor: virtual, lsl:NAME[?channel=N], serial:PORT, udp:PORT, replay:FILE",
    ),
    calibration: Path | None = typer.Option(None, "--calibration", help="calibration file from fesknee calibrate"),
    duration: float | None = typer.Option(
        None, "--duration-s", help="run time [s] (max 7200); default: the reference's own duration"
    ),
    reference: str = typer.Option(
        "45",
        "--reference",
        help="the reference: a constant knee flexion angle in degrees [deg] (45, or 45deg; 0.79rad for radians), "
        "a closed-loop scenario, or a CSV of time [s], theta_ref_deg [deg]",
    ),
    ramp_rate: float = typer.Option(
        20.0, "--ramp-rate-deg-s", help="speed of the ramp from the measured angle into the reference [deg/s]"
    ),
    theta0: str = typer.Option(
        "rest",
        "--theta0-deg",
        help="initial angle of the virtual knee [deg], or rest (the subject's passive rest angle)",
    ),
    stop_file: Path | None = typer.Option(
        None, "--stop-file", help="emergency stop: the run ends when this file appears"
    ),
    out: Path | None = typer.Option(None, "--out", help="run folder (new or empty): recording, run.json"),
    report: Path | None = typer.Option(None, "--report", help="also write the run's summary (JSON) to this file"),
    frequency: float | None = typer.Option(
        None,
        "--frequency",
        help="stimulation frequency [Hz] the controller is designed for, the envelope holds and the device delivers "
        "(default: --set actuation.frequency, else 40; a device refuses one it cannot deliver within 2 %: the "
        "RehaStim2 and the P24 pulse every "
        "whole ms)",
    ),
    period_ms: float | None = typer.Option(
        None,
        "--period-ms",
        help="the loop's period [ms] (1 to 100; default: the --reference scenario's, else 10 ms)",
    ),
    ack_timeout: float = typer.Option(
        50.0, "--ack-timeout-ms", help="stimulator: longest wait for a command's acknowledgement [ms]"
    ),
    priority: int = typer.Option(10, "--priority", help="SCHED_FIFO priority of the loop (1-98; 0: normal scheduling)"),
    deadman: float | None = typer.Option(
        None,
        "--deadman-ms",
        help="dead-man timeout: stimulation stops when the loop is silent this long [ms] (default: two periods)",
    ),
    fault: list[str] = typer.Option(
        [], "--fault", help="inject KIND@T[:DURATION], times [s] (repeatable), e.g. controller-hang@2"
    ),
    live: bool = typer.Option(False, "--live", help="serve a live view on http://127.0.0.1:PORT (see --live-port)"),
    live_port: int = typer.Option(8765, "--live-port", help="TCP port of the live view on 127.0.0.1 (0: any free one)"),
    lsl_outlet: str | None = typer.Option(
        None, "--lsl-outlet", help="publish each period as an LSL stream of this name"
    ),
    max_fallback: float = typer.Option(
        0.1, "--max-fallback", help="fraction of periods under the fallback beyond which the run could not control [1]"
    ),
    sensor_timeout: float = typer.Option(
        5.0, "--sensor-timeout-s", help="longest wait for the sensor's first sample [s]"
    ),
) -> None:
    """A lab session (the full help, with the exit codes, is built by ``_doc``)."""
    from ..lab.references import parse_reference
    from ..lab.session import RunOptions, run_session
    from ..model.params import load_subject
    from ..studies.scenarios import load_scenario

    model = load_subject(subject)

    def scenario(name):  # a "rest" angle in a scenario is the subject's passive rest angle
        return load_scenario(name).resolved(model)

    ref = parse_reference(reference, scenario)
    if controller is None:
        controller = ref.controller
        if controller is None:
            raise UserError(controllers_help("give --controller (the reference names no controller); one of"))
    if ref.kind == "constant" and ref.note:
        echo(f"fesknee: note: {ref.note}", err=True)

    opts = RunOptions(
        controller=controller,
        controller_options=tuple(settings),
        subject=subject,
        device=device,
        port=port,
        sensor=sensor,
        calibration=str(calibration) if calibration else None,
        duration_s=duration,
        reference=reference,
        scenario_loader=scenario,
        ramp_rate_deg_s=ramp_rate,
        theta0_deg=angle_or_rest(theta0, "--theta0-deg"),
        stop_file=str(stop_file) if stop_file else None,
        report=str(report) if report else None,
        out=str(out) if out else None,
        frequency_hz=frequency,
        period_s=period_ms / 1e3 if period_ms is not None else None,
        ack_timeout_ms=ack_timeout,
        priority=priority,
        deadman_ms=deadman,
        faults=tuple(fault),
        live_port=live_port if live else None,
        lsl_outlet=lsl_outlet,
        max_fallback=max_fallback,
        sensor_timeout_s=sensor_timeout,
    )
    res = run_session(opts, echo=lambda m: echo(m, err=True))
    s = res.summary
    j = s.get("jitter_ms", {})
    lat = s.get("latency_ms", {})

    def ms(v):
        return "n/a" if v is None else f"{v:.3f} ms"

    echo(
        f"{s.get('periods', 0)} periods, {s.get('deadline_misses', 0)} deadline misses, jitter p99 {ms(j.get('p99'))}, "
        f"sensor-to-command latency p50 {ms(lat.get('p50'))} p99 {ms(lat.get('p99'))}; "
        f"stopped: {s.get('stop_reason', '?')}"
    )
    events = s.get("events_summary", {})
    if events:
        echo(
            "events: "
            + ", ".join(f"{e} x{d['count']} (first at {d['first_s']:g} s)" for e, d in sorted(events.items()))
        )
    if res.exit_code != 0:
        echo(f"fesknee: run ended with exit status {res.exit_code}: {res.verdict}", err=True)
        raise typer.Exit(code=res.exit_code)
