"""The RehaStim2 through pysciencemode, with a bounded wait for every acknowledgement.

:class:`RehaStim2Device` is a stimulator for :func:`~fesknee.lab.realtime.run_realtime`:
``open()`` connects (``pysciencemode.Rehastim2``), initialises the channels
(``init_channel``: quadriceps on channel 1, hamstrings on channel 2, the main
stimulation interval 1/``frequency``), ``send(command)`` updates them
(``start_stimulation``), ``stop()`` ends stimulation (``end_stimulation``) and
``close()`` stops pysciencemode's watchdog thread and closes the port.

pysciencemode waits for each acknowledgement without a time limit (it reads the
port in a loop). Here each call has a deadline (``ack_timeout``): past it the
port is closed under the waiting call, which then fails, and the device raises
:class:`~fesknee.lab.stimulators.base.StimulatorError` -- a disconnect, detected
within ``ack_timeout`` of the command. The stimulator's own watchdog stops
stimulation when the PC stops talking to it.

What is sent is the envelope's command with current and pulse width rounded
*down* to whole mA and us (the protocol's units); every channel uses the one
frequency set at ``open()`` (the RehaStim2 has no per-channel frequency), and a
command is refused (``ValueError``) unless the ``envelope`` contains it.

:meth:`RehaStim2Device.emergency_stop` (the loop's dead-man, from its own thread) writes a
``StopChannelListMode`` frame under pysciencemode's port lock without waiting for the
acknowledgement, and refuses every later command: the device leaves stimulation mode, and a
channel update would need a new ``InitChannelListMode`` that this driver never sends again.
"""

from __future__ import annotations

import collections
import contextlib
import io
import math
import select
import threading
import time
from typing import Any

from ...model.stimulation import DEFAULT_FREQUENCY_HZ, Stim
from ...safety.envelope import REHASTIM2, Command, Envelope
from .base import StimulatorError

WRITES_KEPT = 1000
"""Frames whose write time is kept (:attr:`RehaStim2Device.written`)."""
WAIT_SLICE = 0.002
"""Longest block of one wait for the port [s] (then the port is checked again: it may have been
closed under the wait by the acknowledgement deadline)."""


def _rehastim2_class():
    from pysciencemode import Rehastim2

    class _Rehastim2(Rehastim2):
        """pysciencemode's Rehastim2, telling ``holder`` about itself before it waits for the device,
        and *blocking* until the device's bytes arrive instead of spinning.

        pysciencemode reads a packet by polling ``port.inWaiting()`` in a loop that never sleeps. In a
        real-time loop (SCHED_FIFO) that busy wait keeps a core from every normal process and shares
        the GIL with the loop's other threads for as long as the device takes to answer. Here each
        read first waits in ``select`` for the first byte (the kernel wakes the thread when it
        arrives), then lets pysciencemode's own reader take the packet.
        """

        def __init__(self, port, holder):
            self.writes: collections.deque[tuple[Any, float]] = collections.deque(maxlen=WRITES_KEPT)
            holder.append(self)
            super().__init__(port, show_log=False)

        def send_generic_packet(self, cmd, packet):
            began = time.monotonic()  # the device may read the frame before the write returns: keep its start
            out = super().send_generic_packet(cmd, packet)
            self.writes.append((cmd, began))
            return out

        def _read_packet(self):
            port = self.port
            while not port.in_waiting:
                if not port.is_open:  # closed by the deadline: the waiting call fails
                    raise OSError("the port was closed")
                select.select([port.fileno()], [], [], WAIT_SLICE)
            return super()._read_packet()

    return _Rehastim2


class RehaStim2Device:
    """A RehaStim2 on ``port`` (see the module docstring).

    Parameters
    ----------
    port : serial port (``/dev/ttyUSB0``, or an emulator's pseudo-terminal)
    frequency : stimulation frequency of every channel [Hz]; the interval 1000/f ms must be in [8, 1025]
    envelope : commands outside it are refused before they reach the port
    channels : device channel numbers of (quadriceps, hamstrings)
    ack_timeout : longest wait for the acknowledgement of a channel update [s] (of a stop: 0.5 s at
        least -- the stop is written at once; only its acknowledgement may take longer)
    connect_timeout : longest wait for the device's Init at ``open()`` [s]

    Attributes
    ----------
    delivered : every command acknowledged by the device, as (t, command), stops included (``t`` None
        for the final stop)
    written : the last frames written to the port, as (command name, monotonic clock time [s] when
        the write began; the device can receive a frame before its write returns): what the PC did, to
        tell it from the port's delivery
    tripped_at : run time [s] of the emergency stop, or ``None``
    """

    name = "rehastim2"
    limits = REHASTIM2
    """What it can deliver (:data:`fesknee.safety.envelope.DEVICE_LIMITS`)."""

    def __init__(
        self,
        port: str,
        frequency: float = DEFAULT_FREQUENCY_HZ,
        envelope: Envelope | None = None,
        channels: tuple[int, int] = (1, 2),
        ack_timeout: float = 0.05,
        connect_timeout: float = 3.0,
    ):
        interval = 1000.0 / frequency if frequency > 0 else math.inf
        if not 8 <= interval <= 1025:
            raise ValueError(f"frequency must give an interval within [8, 1025] ms, got {frequency} Hz")
        self.port, self.frequency, self.envelope = port, float(frequency), envelope
        self.interval_ms = int(round(interval))
        self.channels, self.ack_timeout, self.connect_timeout = channels, ack_timeout, connect_timeout
        self.delivered: list[tuple[float | None, Command]] = []
        self._dev: Any = None  # a pysciencemode device (untyped)
        self._holder: list = []
        self._broken = False
        self.tripped_at: float | None = None
        self._deadline: float | None = None
        self._done = threading.Event()
        self._cv = threading.Condition()
        self._monitor = threading.Thread(target=self._watch, name="rehastim2-ack-deadline", daemon=True)

    # -- the deadline on every call -------------------------------------------------------------

    def _watch(self) -> None:
        """Sleeps until a call's deadline (woken when a call starts or ends); aborts a late call."""
        with self._cv:
            while not self._done.is_set():
                d = self._deadline
                if d is None:
                    self._cv.wait()
                    continue
                left = d - time.monotonic()
                if left > 0:
                    self._cv.wait(left)
                    continue
                self._abort()

    def _abort(self) -> None:
        """Make the waiting pysciencemode call fail: mark the link down, close the port under it."""
        self._broken = True
        self._deadline = None
        dev = self._dev or (self._holder[0] if self._holder else None)
        if dev is None:
            return
        dev.reha_connected = False  # ends pysciencemode's watchdog thread
        dev.stimulation_active = False  # ends its acknowledgement thread
        port = getattr(dev, "port", None)
        if port is not None:
            with contextlib.suppress(Exception):
                port.close()

    def _call(self, what: str, fn, timeout: float) -> None:
        if self.tripped_at is not None:
            raise StimulatorError(f"RehaStim2 on {self.port}: stopped by the dead-man; no command is sent any more")
        if self._broken:
            raise StimulatorError(f"RehaStim2 on {self.port}: the link is down")
        with self._cv:
            self._deadline = time.monotonic() + timeout
            self._cv.notify()
        try:
            fn()
        except Exception as exc:  # noqa: BLE001 -- a closed port, a serial error, pysciencemode's RuntimeError
            self._broken = True
            raise StimulatorError(
                f"RehaStim2 on {self.port}: no acknowledgement of {what} within "
                f"{1e3 * timeout:.0f} ms ({type(exc).__name__}: {exc})"
            ) from None
        finally:
            with self._cv:
                self._deadline = None
                self._cv.notify()
        if self._broken:
            raise StimulatorError(
                f"RehaStim2 on {self.port}: no acknowledgement of {what} within {1e3 * timeout:.0f} ms"
            )

    # -- the stimulator interface -------------------------------------------------------------------

    def _channels(self, command: Command):
        from pysciencemode import Channel

        out = []
        for ch, s in zip(self.channels, command, strict=True):
            amp = int(math.floor(s.current)) if s.on else 0
            pw = int(math.floor(s.pulse_width)) if s.on else 0
            out.append(Channel(mode="Single", no_channel=ch, amplitude=amp, pulse_width=pw, device_type="Rehastim2"))
        return sorted(out, key=lambda c: c.get_no_channel())

    @property
    def written(self) -> list[tuple[str, float]]:
        """See the class docstring."""
        dev = self._dev or (self._holder[0] if self._holder else None)
        return list(getattr(dev, "writes", ()))

    def open(self) -> None:
        """Connect and initialise the channels (raises :class:`StimulatorError` when the device is silent)."""
        if not self._monitor.is_alive():
            self._monitor.start()
        cls = _rehastim2_class()

        def connect():
            with contextlib.redirect_stdout(io.StringIO()):
                self._dev = cls(self.port, self._holder)

        self._call("Init (connection)", connect, self.connect_timeout)
        off = (Stim(), Stim())
        self._call(
            "InitChannelListMode",
            lambda: self._dev.init_channel(stimulation_interval=self.interval_ms, list_channels=self._channels(off)),
            self.connect_timeout,
        )

    def send(self, command: Command, t: float | None = None) -> None:
        """Update both channels to ``command``."""
        if self._dev is None:
            raise StimulatorError("RehaStim2Device.send before open()")
        if self.envelope is not None and not self.envelope.contains(command):
            raise ValueError(f"refused: {command} is outside the envelope")
        chans = self._channels(command)
        self._call(
            "StartChannelListMode", lambda: self._dev.start_stimulation(upd_list_channels=chans), self.ack_timeout
        )
        self.delivered.append((t, command))

    def emergency_stop(self, t: float | None = None) -> None:
        """Write StopChannelListMode now, without waiting for its acknowledgement, and refuse every
        later command (safe to call from another thread, see the module docstring)."""
        from pysciencemode.utils import packet_construction

        if self.tripped_at is not None:
            return
        self.tripped_at = t if t is not None else math.nan
        dev = self._dev
        if dev is None or self._broken:
            return
        dev.send_generic_packet("StopChannelListMode", packet_construction(dev.packet_count, "StopChannelListMode"))
        self.delivered.append((t, (Stim(), Stim())))

    def stop(self) -> None:
        """End stimulation (StopChannelListMode); best effort when the link is down; nothing more
        after an :meth:`emergency_stop` (the stop was sent)."""
        if self._dev is None or self._broken or self.tripped_at is not None:
            return
        self._call("StopChannelListMode", self._dev.end_stimulation, max(self.ack_timeout, 0.5))
        self.delivered.append((None, (Stim(), Stim())))

    def close(self) -> None:
        """Stop pysciencemode's threads and close the port (after :meth:`stop`)."""
        with self._cv:
            self._done.set()
            self._cv.notify()
        dev = self._dev or (self._holder[0] if self._holder else None)
        if dev is None:
            return
        dev.reha_connected = False
        dev.stimulation_active = False
        with contextlib.suppress(Exception):
            dev.disconnect()
        with contextlib.suppress(Exception):
            dev.close_port()
