"""Serial sensor: an electrogoniometer or IMU board sending lines of numbers (``serial:PORT?...``).

:class:`SerialSensor` opens the port with pyserial (``serial_for_url``: a device path, a
pseudo-terminal, or a pyserial URL), reads lines in a background thread and keeps each parsed
sample with its time: the arrival time, or -- with a time column -- the board's own time stamp
mapped to the loop's clock by the least-delayed sample (:class:`~fesknee.lab.sensors.base.ClockMap`).
The line format is a :class:`~fesknee.lab.sensors.base.LineFormat` (``column``, ``sep``,
``time_column``, ``time_scale``, ``id_column``). A line that does not parse is skipped and noted
(``sensor:bad_line``), and so is a line longer than :data:`MAX_LINE_BYTES` (the buffer of what
arrived stays bounded whatever the board sends). With ``id_column`` the board names itself in every line: the first name
heard is the sensor's, lines with another are refused (``sensor:impostor``,
:class:`~fesknee.lab.sensors.base.SourceGuard`).
"""

from __future__ import annotations

import time

from .base import LineFormat, SensorError, ThreadedSensor, check_format_options

__all__ = ["SerialSensor", "from_spec", "MAX_LINE_BYTES"]

MAX_LINE_BYTES = 4096
"""Longest line kept [bytes]; a longer one (a board sending without end of line) is dropped as a bad line."""


class SerialSensor(ThreadedSensor):
    """Lines of numbers on a serial port (see the module docstring).

    Parameters
    ----------
    port : device path or pyserial URL
    baud : baud rate [bit/s]
    fmt : the line format
    calibration, spec : see :class:`~fesknee.lab.sensors.base.StreamSensor`

    Attributes
    ----------
    received, bad_lines : samples parsed, and lines refused, since :meth:`open`
    """

    name = "serial"

    def __init__(self, port: str, baud: int = 115200, fmt: LineFormat | None = None, calibration=None, spec=""):
        if not port:
            raise ValueError("serial sensor: give the port (serial:/dev/ttyUSB0)")
        if not (isinstance(baud, int) and baud > 0):
            raise ValueError(f"serial sensor: baud must be an integer > 0, got {baud}")
        super().__init__(calibration, spec or f"serial:{port}")
        self.port, self.baud, self.fmt = port, baud, fmt or LineFormat()
        self.bad_lines = 0
        self._serial = None

    def open(self) -> None:
        """Open the port and start reading."""
        import serial

        try:
            self._serial = serial.serial_for_url(self.port, baudrate=self.baud, timeout=0.05)
        except (serial.SerialException, ValueError, OSError) as exc:
            raise SensorError(f"serial sensor: cannot open {self.port} ({exc})") from None
        self.start(self._reader, "fesknee-serial-sensor")

    def _reader(self) -> None:
        buf = b""
        while not self.done.is_set():
            try:
                port = self._serial
                assert port is not None  # opened before the thread starts
                chunk = port.read(port.in_waiting or 1)
            except Exception:  # noqa: BLE001 -- the port went away: the loop sees dropouts
                self.event("sensor:serial_error")
                return
            if not chunk:
                continue
            arrival = time.monotonic()
            buf += chunk
            *lines, buf = buf.split(b"\n")
            if len(buf) > MAX_LINE_BYTES:  # no end of line in sight: garbage, not a sample
                buf = b""
                self.bad_lines += 1
                self.event("sensor:bad_line")
            for line in lines:
                if not line.strip():
                    continue
                try:
                    stamp, value, ident = self.fmt.parse_full(line)
                except ValueError:
                    self.bad_lines += 1
                    self.event("sensor:bad_line")
                    continue
                if self.guard.admit(ident):
                    self.push(stamp, arrival, value)

    def release(self) -> None:
        """Close the port."""
        if self._serial is not None:
            self._serial.close()


def from_spec(target: str, baud: str = "115200", **fmt):
    """``serial:PORT?baud=115200&column=0&sep=,&time_column=..&time_scale=..``."""
    line_format = check_format_options("serial", fmt, ("baud",))
    try:
        b = int(baud)
    except ValueError:
        raise ValueError(f"serial sensor: baud must be an integer, got '{baud}'") from None
    return SerialSensor(target, b, line_format, spec=f"serial:{target}")
