"""``fesknee emulate``: stand-ins for the lab's hardware, to rehearse without it."""

from __future__ import annotations

import signal
import threading
from pathlib import Path

import typer

from .app import Typer, app, guarded

emulate_app = Typer(
    help="Emulated hardware: a RehaStim2 or a RehaStim P24 on a pseudo-terminal, a knee on LSL.", no_args_is_help=True
)
app.add_typer(emulate_app, name="emulate")


def _serve(emu, name: str, detail: str, device: str, record: Path | None, recorded: str, summary) -> None:
    """Print what to do next, serve until Ctrl-C or SIGTERM, print ``summary(emu)``."""
    with emu:
        typer.echo(f"{name} on {emu.port} ({detail}); Ctrl-C (or SIGTERM) to stop.")
        typer.echo("In another terminal:")
        typer.echo(
            f"  fesknee run --device {device} --port {emu.port} --controller pid --duration-s 30 --reference 45 "
            "--out run1"
        )
        if record:
            typer.echo(f"{recorded} {record}")
        stop = threading.Event()
        signal.signal(signal.SIGTERM, lambda *_: stop.set())
        try:
            while not stop.wait(0.5):
                pass
        except KeyboardInterrupt:
            pass
        typer.echo(summary(emu))


def _watchdog(watchdog: float) -> None:
    from ..lab.sched import set_fifo

    if not 0.05 <= watchdog <= 60:
        raise ValueError(f"--watchdog-s must be within [0.05, 60] s, got {watchdog}")
    set_fifo(20)  # where allowed: hardware does not wait for the PC (the device thread inherits it)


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
    from ..lab.stimulators.rehastim2_emulator import RehaStim2Emulator

    _watchdog(watchdog)
    emu = RehaStim2Emulator(watchdog_timeout=watchdog, record=str(record) if record else None)

    def summary(e) -> str:
        starts = sum(1 for c in e.commands if c.kind == "start")
        return f"stopped: {starts} channel updates received, {len(e.frames)} frames"

    recorded = "every stimulation command is appended to"
    _serve(emu, "RehaStim2 emulator", f"watchdog {watchdog:g} s", "rehastim2", record, recorded, summary)


@emulate_app.command("p24")
@guarded
def p24(
    record: Path | None = typer.Option(None, "--record", help="append everything it would deliver here (JSON lines)"),
    watchdog: float = typer.Option(
        2.0, "--watchdog-s", help="the device stops stimulating after this long without a keep-alive [s]"
    ),
) -> None:
    """A RehaStim P24 on a pseudo-terminal (ScienceMode4, mid and low level) until Ctrl-C or SIGTERM.

    It prints the port and the fesknee run line that drives it. See docs/lab.md.
    """
    from ..lab.stimulators.p24_emulator import P24Emulator

    _watchdog(watchdog)
    emu = P24Emulator(watchdog_timeout=watchdog, record=str(record) if record else None)

    def summary(e) -> str:
        updates = sum(1 for d in e.deliveries if d.kind == "update")
        errors = sum(1 for p in e.packets if p.error or p.name.startswith("unknown"))
        return f"stopped: {updates} updates received, {len(e.packets)} packets ({errors} corrupt or unknown)"

    recorded = "everything it would deliver is appended to"
    _serve(emu, "RehaStim P24 emulator", f"keep-alive watchdog {watchdog:g} s", "p24", record, recorded, summary)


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
    chunk: int = typer.Option(1, "--chunk", help="samples pushed at once (as LSL apps and USB bridges do)"),
    jitter: float = typer.Option(0.0, "--jitter-ms", help="each chunk delivered late by up to this much [ms]"),
    drop: float = typer.Option(0.0, "--drop", help="fraction of the samples lost, within [0, 1) [1]"),
    drift: float = typer.Option(0.0, "--clock-drift-ppm", help="the sensor's clock runs this much fast [ppm]"),
    imu: bool = typer.Option(False, "--imu", help="stream two IMUs (NAME-thigh, NAME-shank) instead of an angle"),
    seed: int = typer.Option(0, "--seed", help="seed of the jitter, the losses and the IMU noise"),
) -> None:
    """A knee on LSL: the simulated knee driven by the run's commands, or a sine; as a goniometer or two IMUs.

    See docs/lab.md.
    """
    from ..lab.knee_stream import check_stream_options, stream_knee

    if not (0 < duration <= 7200):
        raise ValueError(f"--duration-s must be within (0, 7200] s, got {duration}")
    check_stream_options(mode, rate, chunk, jitter, drop, drift)

    def ready():
        what = f"IMUs '{name}-thigh', '{name}-shank' (type IMU" if imu else f"'{name}' (type Angle"
        typer.echo(
            f"streaming {what}, {rate:g} Hz in chunks of {chunk}, jitter {jitter:g} ms, drop {drop:g}, "
            f"drift {drift:g} ppm, mode {mode}); Ctrl-C to stop. In another terminal:"
        )
        extra = f" --lsl-outlet {commands}" if mode == "simulate" else ""
        spec = f"imu:lsl:{name}-thigh,{name}-shank" if imu else f"lsl:{name}"
        typer.echo(
            f"  fesknee run --sensor {spec} --device virtual --controller pid --duration-s 30 "
            f"--reference 45{extra} --out run1"
        )

    try:
        n = stream_knee(
            name,
            rate,
            duration,
            mode,
            commands,
            subject,
            theta0,
            ready=ready,
            chunk=chunk,
            jitter_ms=jitter,
            drop=drop,
            clock_drift_ppm=drift,
            imu=imu,
            seed=seed,
        )
    except KeyboardInterrupt:
        return
    typer.echo(f"sent {n} samples")
