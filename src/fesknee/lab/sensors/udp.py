"""UDP sensor: one datagram of numbers per sample, from a bridge (``udp:[HOST:]PORT?...``).

:class:`UDPSensor` binds ``HOST:PORT`` (127.0.0.1 unless told otherwise), receives datagrams in a
background thread and reads each with a :class:`~fesknee.lab.sensors.base.LineFormat` (the same
options as the serial sensor), time-stamped at arrival or by the sender's time column.
"""

from __future__ import annotations

import socket
import threading
import time
from collections import deque

from .base import ClockMap, LineFormat, Sample, SensorError, StreamSensor

__all__ = ["UDPSensor", "from_spec"]


class UDPSensor(StreamSensor):
    """Datagrams of numbers on a UDP port (see the module docstring).

    Parameters
    ----------
    port : UDP port (0: any free port, see :attr:`address` after :meth:`open`)
    host : address to bind
    fmt : the datagram format
    calibration, spec : see :class:`~fesknee.lab.sensors.base.StreamSensor`

    Attributes
    ----------
    received, bad_datagrams : samples parsed, and datagrams refused, since :meth:`open`
    """

    name = "udp"

    def __init__(self, port: int, host: str = "127.0.0.1", fmt: LineFormat | None = None, calibration=None, spec=""):
        if not (isinstance(port, int) and 0 <= port <= 65535):
            raise ValueError(f"udp sensor: port must be within [0, 65535], got {port}")
        super().__init__(calibration, spec or f"udp:{host}:{port}")
        self.host, self.port, self.fmt = host, port, fmt or LineFormat()
        self.address: tuple[str, int] | None = None
        self.bad_datagrams = 0
        self.received = 0
        self._queue: deque[tuple[float | None, float, float]] = deque(maxlen=10000)  # (stamp, arrival, value)
        self._sock: socket.socket | None = None
        self._done = threading.Event()
        self._thread: threading.Thread | None = None
        self._clock = ClockMap()

    def open(self) -> None:
        """Bind and start receiving."""
        try:
            self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self._sock.bind((self.host, self.port))
        except OSError as exc:
            raise SensorError(f"udp sensor: cannot bind {self.host}:{self.port} ({exc})") from None
        self._sock.settimeout(0.05)
        self.address = self._sock.getsockname()
        self._thread = threading.Thread(target=self._reader, name="fesknee-udp-sensor", daemon=True)
        self._thread.start()

    def _reader(self) -> None:
        while not self._done.is_set():
            try:
                sock = self._sock
                assert sock is not None  # bound before the thread starts
                data = sock.recv(65536)
            except TimeoutError:
                continue
            except OSError:
                return
            arrival = time.monotonic()
            try:
                stamp, value = self.fmt.parse(data)
            except ValueError:
                self.bad_datagrams += 1
                self.event("sensor:bad_datagram")
                continue
            self._queue.append((stamp, arrival, value))
            self.received += 1

    def poll(self) -> list[Sample]:
        """The datagrams received since the last call."""
        out = []
        while self._queue:
            out.append(self._queue.popleft())
        return self._clock.samples(out)

    def close(self) -> None:
        """Stop receiving and close the socket."""
        self._done.set()
        if self._thread is not None:
            self._thread.join(timeout=1.0)
        if self._sock is not None:
            self._sock.close()


def from_spec(target: str, **fmt):
    """``udp:[HOST:]PORT?column=0&sep=,&time_column=..&time_scale=..``."""
    unknown = sorted(set(fmt) - set(LineFormat.OPTIONS))
    if unknown:
        raise ValueError(f"udp sensor: unknown option(s) {unknown}; options: {', '.join(LineFormat.OPTIONS)}")
    host, _, port = target.rpartition(":")
    try:
        p = int(port)
    except ValueError:
        raise ValueError(f"udp sensor: give the port as udp:PORT or udp:HOST:PORT, got 'udp:{target}'") from None
    return UDPSensor(p, host or "127.0.0.1", LineFormat.from_options(fmt), spec=f"udp:{target}")
