"""``fesknee emulate``: stand-ins for the lab's hardware, to rehearse without it."""

from __future__ import annotations

import signal
import threading
from pathlib import Path

import typer

from .app import app, guarded

emulate_app = typer.Typer(
    help="Emulated hardware: a RehaStim2 on a pseudo-terminal, a knee on LSL.", no_args_is_help=True
)
app.add_typer(emulate_app, name="emulate")


@emulate_app.command("rehastim2")
@guarded
def rehastim2(
    record: Path | None = typer.Option(None, "--record", help="append every stimulation command here (JSON lines)"),
    watchdog: float = typer.Option(
        1.5, "--watchdog-s", help="the device stops stimulating after this long without a packet [s]"
    ),
) -> None:
    """A RehaStim2 on a pseudo-terminal (ScienceMode2 as pysciencemode speaks it) until Ctrl-C or SIGTERM.

    It prints the port and the fesknee run line that drives it. See docs/lab.md.
    """
    from ..lab.sched import set_fifo
    from ..lab.stimulators.rehastim2_emulator import RehaStim2Emulator

    if not 0.05 <= watchdog <= 60:
        raise ValueError(f"--watchdog-s must be within [0.05, 60] s, got {watchdog}")
    set_fifo(20)  # where allowed: hardware does not wait for the PC (the device thread inherits it)
    with RehaStim2Emulator(watchdog_timeout=watchdog, record=str(record) if record else None) as emu:
        typer.echo(f"RehaStim2 emulator on {emu.port} (watchdog {watchdog:g} s); Ctrl-C (or SIGTERM) to stop.")
        typer.echo("In another terminal:")
        typer.echo(
            f"  fesknee run --device rehastim2 --port {emu.port} --controller pid --duration-s 30 --reference 45 "
            "--out run1"
        )
        if record:
            typer.echo(f"every stimulation command is appended to {record}")
        stop = threading.Event()
        signal.signal(signal.SIGTERM, lambda *_: stop.set())
        try:
            while not stop.wait(0.5):
                pass
        except KeyboardInterrupt:
            pass
        starts = sum(1 for c in emu.commands if c.kind == "start")
        typer.echo(f"stopped: {starts} channel updates received, {len(emu.frames)} frames")


@emulate_app.command("knee")
@guarded
def knee(
    name: str = typer.Option("fesknee-knee", "--name", help="LSL stream name of the knee angle"),
    rate: float = typer.Option(500.0, "--rate", help="samples per second [Hz]"),
    duration: float = typer.Option(600.0, "--duration-s", help="how long to stream [s]"),
    mode: str = typer.Option("simulate", "--mode", help="simulate (follows the run's commands) or sine"),
    commands: str = typer.Option(
        "fesknee-run", "--commands", help="LSL stream of the run's commands (run --lsl-outlet)"
    ),
    subject: str = typer.Option("healthy", "--subject", help="subject of the simulated knee"),
    theta0: float = typer.Option(90.0, "--theta0-deg", help="initial knee angle [deg]"),
) -> None:
    """A knee angle on LSL: the simulated knee driven by the run's commands, or a sine. See docs/lab.md."""
    from ..lab.knee_stream import stream_knee

    if not (0 < duration <= 7200):
        raise ValueError(f"--duration-s must be within (0, 7200] s, got {duration}")

    def ready():
        typer.echo(f"streaming '{name}' (type Angle, {rate:g} Hz, mode {mode}); Ctrl-C to stop. In another terminal:")
        extra = f" --lsl-outlet {commands}" if mode == "simulate" else ""
        typer.echo(
            f"  fesknee run --sensor lsl:{name} --device virtual --controller pid --duration-s 30 "
            f"--reference 45{extra} --out run1"
        )

    try:
        n = stream_knee(name, rate, duration, mode, commands, subject, theta0, ready=ready)
    except KeyboardInterrupt:
        return
    typer.echo(f"sent {n} samples")
