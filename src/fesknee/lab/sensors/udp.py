"""UDP sensor: one datagram of numbers per sample, from a bridge (``udp:[HOST:]PORT?...``).

:class:`UDPSensor` binds ``HOST:PORT`` (127.0.0.1 unless told otherwise), receives datagrams in a
background thread and reads each with a :class:`~fesknee.lab.sensors.base.LineFormat` (the same
options as the serial sensor), time-stamped at arrival or by the sender's time column.

A stream is who it was (:class:`~fesknee.lab.sensors.base.SourceGuard`): the source is the first
datagram's ``id_column`` field when the format has one, else its sender's address (the host, not
the port: a bridge restarted on the same machine is the same source); datagrams from any other
source are refused (``sensor:impostor``, counted in ``refused``).
"""

from __future__ import annotations

import socket
import time

from .base import LineFormat, SensorError, ThreadedSensor, check_format_options

__all__ = ["UDPSensor", "from_spec"]


class UDPSensor(ThreadedSensor):
    """Datagrams of numbers on a UDP port (see the module docstring).

    Parameters
    ----------
    port : UDP port (0: any free port, see :attr:`address` after :meth:`open`)
    host : address to bind
    fmt : the datagram format
    calibration, spec : see :class:`~fesknee.lab.sensors.base.StreamSensor`

    Attributes
    ----------
    received, bad_datagrams : samples parsed, and malformed datagrams, since :meth:`open`
    refused : datagrams refused as another source's (``guard.refused``)
    """

    name = "udp"

    def __init__(self, port: int, host: str = "127.0.0.1", fmt: LineFormat | None = None, calibration=None, spec=""):
        if not (isinstance(port, int) and 0 <= port <= 65535):
            raise ValueError(f"udp sensor: port must be within [0, 65535], got {port}")
        super().__init__(calibration, spec or f"udp:{host}:{port}")
        self.host, self.port, self.fmt = host, port, fmt or LineFormat()
        self.address: tuple[str, int] | None = None
        self.bad_datagrams = 0
        self._sock: socket.socket | None = None

    @property
    def refused(self) -> int:
        """Datagrams refused as another source's."""
        return self.guard.refused

    def open(self) -> None:
        """Bind and start receiving."""
        try:
            self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self._sock.bind((self.host, self.port))
        except OSError as exc:
            raise SensorError(f"udp sensor: cannot bind {self.host}:{self.port} ({exc})") from None
        self._sock.settimeout(0.05)
        self.address = self._sock.getsockname()
        self.start(self._reader, "fesknee-udp-sensor")

    def _reader(self) -> None:
        while not self.done.is_set():
            try:
                sock = self._sock
                assert sock is not None  # bound before the thread starts
                data, sender = sock.recvfrom(65536)
            except TimeoutError:
                continue
            except OSError:
                return
            arrival = time.monotonic()
            try:
                stamp, value, ident = self.fmt.parse_full(data)
            except ValueError:
                self.bad_datagrams += 1
                self.event("sensor:bad_datagram")
                continue
            if self.guard.admit(ident if self.fmt.id_column is not None else str(sender[0])):
                self.push(stamp, arrival, value)

    def release(self) -> None:
        """Close the socket."""
        if self._sock is not None:
            self._sock.close()


def from_spec(target: str, **fmt):
    """``udp:[HOST:]PORT?column=0&sep=,&time_column=..&time_scale=..``."""
    line_format = check_format_options("udp", fmt)
    host, _, port = target.rpartition(":")
    try:
        p = int(port)
    except ValueError:
        raise ValueError(f"udp sensor: give the port as udp:PORT or udp:HOST:PORT, got 'udp:{target}'") from None
    return UDPSensor(p, host or "127.0.0.1", line_format, spec=f"udp:{target}")
