"""``fesknee run``: the real-time loop on the virtual knee or a RehaStim2."""

from __future__ import annotations

import json
import math
from pathlib import Path

import typer

from . import UserError, app, guarded

DEVICES = ("virtual", "rehastim2")


@app.command("run")
@guarded
def run(
    controller: str = typer.Option("pid", "--controller", help="controller name (see fesknee.control.registry)"),
    subject: str = typer.Option("healthy", "--subject", help="subject: name or TOML file (limits, model)"),
    device: str = typer.Option("virtual", "--device", help="virtual (simulated knee in real time) or rehastim2"),
    port: str | None = typer.Option(None, "--port", help="serial port of the RehaStim2 (e.g. /dev/ttyUSB0)"),
    duration: float = typer.Option(..., "--duration", help="run time [s]"),
    reference: float = typer.Option(45.0, "--reference", help="reference knee angle [deg]"),
    theta0: float = typer.Option(90.0, "--theta0", help="initial angle of the virtual knee [deg]"),
    stop_file: Path | None = typer.Option(
        None, "--stop-file", help="emergency stop: the run ends when this file appears"
    ),
    report: Path | None = typer.Option(None, "--report", help="write the run's summary (JSON) here"),
    frequency: float = typer.Option(40.0, "--frequency", help="RehaStim2 stimulation frequency [Hz]"),
    ack_timeout: float = typer.Option(
        50.0, "--ack-timeout", help="RehaStim2: longest wait for an acknowledgement [ms]"
    ),
    priority: int = typer.Option(10, "--priority", help="SCHED_FIFO priority of the loop (1-99; 0: normal scheduling)"),
) -> None:
    """Run a controller at 100 Hz on the wall clock; report jitter and deadline misses.

    Ctrl-C, SIGTERM or the stop file end stimulation within one period; every exit
    leaves stimulation stopped. With ``--device rehastim2`` the knee angle comes from
    the simulated knee (no goniometer driver yet): a rehearsal with the stimulator attached.
    """
    from ..control.registry import make_controller
    from ..lab.realtime import run_realtime
    from ..model.params import load_subject
    from ..safety.envelope import Envelope
    from ..safety.supervisor import Supervisor
    from ..simulation.virtual import VirtualDevice

    if device not in DEVICES:
        raise UserError(f"--device must be one of {', '.join(DEVICES)}, got '{device}'")
    if not (math.isfinite(duration) and duration > 0):
        raise UserError(f"--duration must be > 0 s, got {duration}")
    if not -10 <= reference <= 160 or not -10 <= theta0 <= 160:
        raise UserError("--reference and --theta0 must be within [-10, 160] deg")
    if device == "rehastim2" and not port:
        raise UserError("--device rehastim2 needs --port (the stimulator's serial port)")
    if device == "virtual" and port:
        raise UserError("--port is only for --device rehastim2")
    if not 0 <= priority <= 99:
        raise UserError(f"--priority must be within [0, 99], got {priority}")
    if not (math.isfinite(ack_timeout) and ack_timeout > 0):
        raise UserError(f"--ack-timeout must be > 0 ms, got {ack_timeout}")
    if stop_file is not None and stop_file.exists():
        raise UserError(f"the stop file {stop_file} exists already: remove it to start")
    s = load_subject(subject)
    env = Envelope.from_subject(s)
    sup = Supervisor(make_controller(controller, s), env)
    knee = VirtualDevice(s, theta0_deg=theta0)
    if device == "virtual":
        stim, sensor = knee, None
    else:
        from ..lab.rehastim import RehaStim2Device

        stim, sensor = RehaStim2Device(port, frequency=frequency, envelope=env, ack_timeout=ack_timeout / 1e3), knee
        stim.open()
    ref = math.radians(reference)
    typer.echo(
        f"running {controller} on {device} for {duration:g} s (Ctrl-C or SIGTERM"
        f"{' or ' + str(stop_file) if stop_file else ''} to stop)",
        err=True,
    )
    rep = run_realtime(
        sup, stim, lambda t: ref, duration, sensor=sensor, stop_file=stop_file, priority=priority or None
    )
    summary = {"controller": controller, "subject": s.name, "device": device, **rep.summary()}
    delivered = stim.commands if device == "virtual" else getattr(stim, "sent", [])
    summary["commands_sent"] = len(delivered)
    summary["commands_inside_envelope"] = all(env.contains(c) for _, c in delivered)
    summary["last_command_off"] = bool(delivered) and not any(x.on for x in delivered[-1][1])
    if report is not None:
        report.parent.mkdir(parents=True, exist_ok=True)
        report.write_text(json.dumps(summary, indent=2, default=float))
    j = summary["jitter_ms"]
    typer.echo(
        f"{rep.periods} periods, {rep.deadline_misses} deadline misses ({100 * rep.miss_rate:.3f} %), "
        f"jitter p99 {j['p99'] if j['p99'] is not None else float('nan'):.3f} ms; "
        f"stopped: {rep.stop_reason}"
    )
    if rep.stop_reason.startswith("device_error"):
        typer.echo(f"fesknee: error: {rep.stop_reason}", err=True)
        raise typer.Exit(code=1)
    if rep.stop_reason.startswith("signal:"):
        raise typer.Exit(code=143 if rep.stop_reason.endswith("SIGTERM") else 130)
