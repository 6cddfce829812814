"""``fesknee calibrate``: map a sensor's zero, sign and scale to fesknee's flexion angle."""

from __future__ import annotations

import sys
from pathlib import Path

import typer

from .app import app, guarded


@app.command("calibrate")
@guarded
def calibrate(
    sensor: str = typer.Option(..., "--sensor", help="the sensor: lsl:NAME, serial:PORT, udp:PORT (see docs/lab.md)"),
    out: Path = typer.Option(..., "--out", help="calibration file to write (JSON), for fesknee run --calibration"),
    seconds: float = typer.Option(2.0, "--average-s", help="averaging time per posture [s]"),
    rest: float = typer.Option(90.0, "--rest-deg", help="knee angle at rest, shank hanging [deg]"),
    extension: float = typer.Option(0.0, "--extension-deg", help="knee angle at full extension [deg]"),
    timeout: float = typer.Option(5.0, "--sensor-timeout-s", help="longest wait for the sensor's first sample [s]"),
) -> None:
    """Two still postures: rest, then full extension; press Enter when each is held."""
    from ..files import OutputError, check_output_file
    from ..lab.calibration import calibrate as run_calibration
    from ..lab.sensors import make_sensor

    if out.is_dir() or not (out.parent if str(out.parent) else Path(".")).is_dir():
        raise ValueError(f"--out {out}: give a file in an existing folder")
    try:
        check_output_file(out, (".json",))
    except OutputError as exc:
        raise ValueError(str(exc)) from None
    s = make_sensor(sensor)
    if not hasattr(s, "poll"):
        raise ValueError(f"--sensor {sensor}: only a stream sensor (lsl, serial, udp) can be calibrated")
    s.open()
    try:
        if not s.wait_for_sample(timeout):
            raise ValueError(f"--sensor {sensor}: no sample within {timeout:g} s")

        def confirm(text: str) -> None:
            typer.echo(f"{text}; press Enter when ready", err=True)
            if not sys.stdin.readline(1024):  # bounded: only the Enter matters
                raise ValueError("calibration cancelled: no confirmation on standard input")

        cal = run_calibration(s, sensor, confirm, seconds, rest, extension)
    finally:
        s.close()
    cal.write(out)
    typer.echo(
        f"wrote {out}: rest {cal.raw_rest:.5g} (sd {cal.rest_sd:.2g}), extension {cal.raw_extension:.5g} "
        f"(sd {cal.extension_sd:.2g}); {cal.scale_deg_per_unit:.5g} deg per sensor unit"
    )
