"""The RehaStim P24 through science_mode_4: the mid level, one acknowledged update per period.

:class:`P24Device` is a stimulator for :func:`~fesknee.lab.realtime.run_realtime`. ``open()``
connects (``science_mode_4.SerialPortConnection``, ``DeviceP24``) and runs the library's asyncio
start-up under one deadline (``connect_timeout``): ``initialize()`` (stimulation status -- a
stimulation left running is stopped --, device id, versions) and the mid level's ``init`` (stop
every channel on an error). ``send(command)`` is one ``MidLevelUpdate`` (quadriceps and hamstrings
on their channels: a symmetric biphasic pulse of the command's current and phase width, at the
pulse period of ``frequency``; an off channel is disabled) and, every ``keepalive`` seconds, one
``MidLevelGetCurrentData`` -- the device's keep-alive, sent from the loop's own call so that the
device's watchdog (2 s) watches the loop, and whose answer reports electrode errors. ``stop()``
sends ``MidLevelStop``; ``close()`` closes the port.

The per-period path uses the library's synchronous building blocks -- its packet classes, its
packet numbers and encoder (``Protocol.packet_to_bytes``), its connection's write, its frame finder
and packet factory -- with a bounded wait of this module's: the library's ``send_packet_and_wait``
polls the port every 10 ms (a 10 ms period would be spent waiting) with a 5 s limit, and its serial
reader, on an error, sleeps and writes the last frame again. Here the wait blocks in ``select``
until the device's bytes arrive or the send's deadline (``ack_timeout``) passes: a late or missing
acknowledgement, an error answer, a write that fails are a
:class:`~fesknee.lab.stimulators.base.StimulatorError` (``fesknee run`` exits 3). After a missing
acknowledgement ``stop()`` still writes the stop (commands may arrive where answers do not).

Commands reach the port only inside the ``envelope`` (``ValueError``); current and phase width are
rounded down to the device's steps (:data:`fesknee.safety.envelope.P24`: 0.5 mA, 1 us), which the
P24's envelope already did. :meth:`P24Device.emergency_stop` (the dead-man, from its thread) writes
``MidLevelStop`` at once under the port's write lock, without waiting, and refuses every later
command.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import logging
import math
import os
import select
import threading
import time
from typing import Any

from ...model.stimulation import DEFAULT_FREQUENCY_HZ, OFF, Stim
from ...safety.envelope import P24, Command, Envelope
from .base import StimulatorError

WRITES_KEPT = 1000
"""Frames whose write time is kept (:attr:`P24Device.written`)."""
WATCHDOG_S = 2.0
"""The device stops stimulating without a keep-alive for this long [s] (``smpt_ml_client.h``)."""
_MAX_BUFFER = 1 << 16
"""Bytes of the port kept while looking for an answer (a frame is at most a few hundred bytes)."""

_quiet = False


def _library() -> Any:
    """science_mode_4, its console log kept to warnings (it logs every command at INFO, and its
    version as it is imported)."""
    global _quiet
    if not _quiet:
        logging.getLogger("science_mode_4").addFilter(lambda r: r.levelno >= logging.WARNING)
        _quiet = True
    import science_mode_4

    return science_mode_4


class P24Device:
    """A RehaStim P24 on ``port`` (see the module docstring).

    Parameters
    ----------
    port : serial port (``/dev/ttyACM0``, or an emulator's pseudo-terminal)
    frequency : stimulation frequency of every channel [Hz]: its pulse period must be whole ms
        (:meth:`fesknee.safety.envelope.DeviceLimits.period_ms`)
    envelope : commands outside it are refused before they reach the port
    channels : device channel numbers (1-8) of (quadriceps, hamstrings)
    ack_timeout : longest time of one :meth:`send` -- the update's acknowledgement and, when due,
        the keep-alive's [s] (of a stop: 0.5 s at least)
    connect_timeout : longest time of :meth:`open` [s]
    keepalive : interval of the keep-alive [s], below the device's 2 s watchdog

    Attributes
    ----------
    delivered : every command acknowledged by the device as delivered, as (t, command), stops included
    written : the last frames written, as (command name, monotonic clock time [s] when the write
        began, after the encoding)
    encode_ms, wait_ms : per update, the library's encoding and the wait from the write to the
        acknowledgement [ms] (the last ``WRITES_KEPT``)
    encoded_ms : the encoding of the last frame written [ms]
    tripped_at : run time [s] of the emergency stop, or ``None``
    device_id, firmware : what the device said at ``open()``
    """

    name = "p24"
    limits = P24
    """What it can deliver (:data:`fesknee.safety.envelope.DEVICE_LIMITS`)."""

    def __init__(
        self,
        port: str,
        frequency: float = DEFAULT_FREQUENCY_HZ,
        envelope: Envelope | None = None,
        channels: tuple[int, int] = (1, 2),
        ack_timeout: float = 0.05,
        connect_timeout: float = 3.0,
        keepalive: float = 0.5,
    ):
        if len(channels) != 2 or len(set(channels)) != 2 or not all(1 <= c <= P24.channels for c in channels):
            raise ValueError(f"channels must be two different channels within [1, {P24.channels}], got {channels}")
        if not 0 < keepalive < WATCHDOG_S:
            raise ValueError(f"keepalive must be within (0, {WATCHDOG_S:g}) s, got {keepalive}")
        for name, v in (("ack_timeout", ack_timeout), ("connect_timeout", connect_timeout)):
            if not (isinstance(v, (int, float)) and 0 < v < math.inf):
                raise ValueError(f"{name} must be a finite number > 0 s, got {v}")
        self.period_ms = P24.period_ms(frequency)
        self.port, self.frequency, self.envelope, self.channels = port, float(frequency), envelope, tuple(channels)
        self.ack_timeout, self.connect_timeout, self.keepalive = float(ack_timeout), float(connect_timeout), keepalive
        self.delivered: list[tuple[float | None, Command]] = []
        self.written: collections.deque[tuple[str, float]] = collections.deque(maxlen=WRITES_KEPT)
        self.encode_ms: collections.deque[float] = collections.deque(maxlen=WRITES_KEPT)
        self.wait_ms: collections.deque[float] = collections.deque(maxlen=WRITES_KEPT)
        self.tripped_at: float | None = None
        self.device_id: str | None = None
        self.firmware: str | None = None
        self._sm: Any = None
        self._conn: Any = None
        self._dev: Any = None
        self._buf = b""
        self._lost = False  # an acknowledgement went missing: no further update
        self._dead = False  # the port failed: nothing more can be written
        self._lock = threading.Lock()  # one writer at a time (the loop, the dead-man)
        self._last_keepalive = -math.inf
        self.encoded_ms = math.nan

    # -- the port --------------------------------------------------------------------------------

    def open(self) -> None:
        """Connect, initialise the device and its mid level (:class:`StimulatorError` when it fails)."""
        sm = self._sm = _library()
        import serial

        self._conn = sm.SerialPortConnection(
            self.port, read_timeout_ins_s=0, write_timeout_ins_s=self.ack_timeout, error_timeout_in_s=0
        )
        try:
            self._conn.open()
        except (serial.SerialException, OSError) as exc:
            self._dead = True
            raise StimulatorError(f"P24 on {self.port}: cannot open the port ({exc})") from None
        self._dev = sm.DeviceP24(self._conn)

        async def start() -> None:
            await self._dev.initialize()
            await self._dev.get_layer_mid_level().init(do_stop_on_all_errors=True)

        try:
            asyncio.run(asyncio.wait_for(start(), self.connect_timeout))
        except TimeoutError:
            self._dead = True
            raise StimulatorError(
                f"P24 on {self.port}: no answer to the start-up (initialize, MidLevelInit) within "
                f"{self.connect_timeout:g} s"
            ) from None
        except (sm.ScienceMode4Error, serial.SerialException, OSError) as exc:
            self._dead = True
            raise StimulatorError(f"P24 on {self.port}: start-up failed ({type(exc).__name__}: {exc})") from None
        general = self._dev.get_layer_general()
        self.device_id, self.firmware = general.device_id, general.firmware_version
        self._last_keepalive = time.monotonic()  # MidLevelInit: nothing stimulates before the first update

    def _write(self, packet: Any, what: str, stop: bool = False) -> None:
        """Number, encode (the library's ``Protocol.packet_to_bytes``) and write ``packet`` under the
        lock: the numbers follow the order of the writes, and no frame interleaves with another."""
        with self._lock:
            if self.tripped_at is not None and not stop:
                raise StimulatorError(f"P24 on {self.port}: stopped by the dead-man; no command is sent any more")
            began = time.monotonic()
            # the layer's generator, which the library's own calls at open() used (DeviceP24's
            # packet_number_generator property returns its capabilities instead)
            packet.number = self._dev.get_layer_mid_level()._packet_number_generator.get_next_number()
            raw = self._sm.Protocol.packet_to_bytes(packet)
            encoded = time.monotonic()
            try:
                self._conn.write(raw)
            except Exception as exc:  # noqa: BLE001 -- a serial error, a closed port, a write timeout
                self._dead = True
                raise StimulatorError(
                    f"P24 on {self.port}: writing {what} failed ({type(exc).__name__}: {exc})"
                ) from None
            self.written.append((what, encoded))
            self.encoded_ms = 1e3 * (encoded - began)

    def _ack(self, packet: Any, what: str, deadline: float) -> Any:
        """The device's answer to ``packet`` by ``deadline`` (monotonic [s]), or :class:`StimulatorError`."""
        sm = self._sm
        commands = sm.Commands
        ser = self._conn.ser
        while True:
            found = sm.Protocol.find_packet_in_buffer(self._buf)
            if found is not None:
                start, end = found
                command, number, data = sm.Protocol.extract_packet_data(self._buf[start : end + 1])
                self._buf = self._buf[end + 1 :]
                if command in (commands.GENERAL_ERROR, commands.UNKNOWN_COMMAND):
                    name = "GeneralError" if command == commands.GENERAL_ERROR else "UnknownCommand"
                    result = sm.ResultAndError(data[0]).name if data and data[0] < 29 else "?"
                    raise StimulatorError(f"P24 on {self.port}: the device answered {what} with {name} ({result})")
                if command == packet.command + 1 and number == packet.number:
                    return self._dev.packet_factory.create_packet_with_data(command, number, data)
                continue  # a late answer to an earlier packet
            left = deadline - time.monotonic()
            if left <= 0:
                self._lost = True
                raise StimulatorError(
                    f"P24 on {self.port}: no acknowledgement of {what} within {1e3 * self.ack_timeout:.0f} ms"
                )
            try:
                ready, _, _ = select.select([ser.fileno()], [], [], left)
                if ready:
                    chunk = os.read(ser.fileno(), 4096)
                    if not chunk:
                        raise OSError("the port was closed (end of file)")
                    self._buf = (self._buf + chunk)[-_MAX_BUFFER:]  # bounded whatever the port sends
            except (OSError, ValueError, TypeError) as exc:  # a closed port, a vanished device
                self._dead = True
                raise StimulatorError(f"P24 on {self.port}: reading the port failed ({exc})") from None

    def _request(self, packet: Any, what: str, deadline: float, stop: bool = False) -> Any:
        self._write(packet, what, stop)
        ack = self._ack(packet, what, deadline)
        result = getattr(ack, "result_error", None)
        if result is not None and result != self._sm.ResultAndError.NO_ERROR:
            raise StimulatorError(f"P24 on {self.port}: the device refused {what}: {result.name}")
        return ack

    # -- the stimulator interface -------------------------------------------------------------------

    def as_delivered(self, command: Command) -> Command:
        """``command`` as the device delivers it: current and phase width rounded down to its steps,
        frequency that of the device (0 for an off channel)."""
        out = []
        for s in command:
            current, pw = P24.on_grid(float(s.current), float(s.pulse_width)) if s.on else (0.0, 0.0)
            out.append(Stim(current, pw, self.frequency) if current > 0 and pw > 0 else OFF)
        return out[0], out[1]

    def _update(self, command: Command) -> Any:
        sm = self._sm
        config: list[Any] = [None] * P24.channels
        busy = 0.0
        for ch, s in zip(self.channels, command, strict=True):
            if s.on:
                pw = int(s.pulse_width)
                points = [sm.ChannelPoint(pw, s.current), sm.ChannelPoint(pw, -s.current)]  # biphasic, symmetric
                config[ch - 1] = sm.MidLevelChannelConfiguration(True, 0, int(self.period_ms), points)
                busy += (2 * s.pulse_width + 60.0) / (1e3 * self.period_ms)
        if busy >= 1.0:
            raise ValueError(f"refused: the pulses of {command} fill the {self.period_ms:g} ms period")
        packet = sm.PacketMidLevelUpdate()
        packet.channel_configuration = config
        return packet

    def send(self, command: Command, t: float | None = None) -> None:
        """Update both channels to ``command`` (and send the keep-alive when due)."""
        if self._dev is None:
            raise StimulatorError("P24Device.send before open()")
        if self._lost or self._dead:
            raise StimulatorError(f"P24 on {self.port}: the link is down")
        if self.envelope is not None and not self.envelope.contains(command):
            raise ValueError(f"refused: {command} is outside the envelope")
        out = self.as_delivered(command)
        deadline = time.monotonic() + self.ack_timeout
        self._request(self._update(out), "MidLevelUpdate", deadline)
        self.encode_ms.append(self.encoded_ms)
        self.wait_ms.append(1e3 * (time.monotonic() - self.written[-1][1]))
        self.delivered.append((t, out))
        if time.monotonic() - self._last_keepalive >= self.keepalive:
            self._keepalive(deadline)

    def _keepalive(self, deadline: float) -> None:
        ack = self._request(self._sm.PacketMidLevelGetCurrentData(), "MidLevelGetCurrentData", deadline)
        self._last_keepalive = time.monotonic()
        bad = [(ch, ack.channel_error[ch - 1].name) for ch in self.channels if ack.channel_error[ch - 1] != 0]
        if bad:
            raise StimulatorError(f"P24 on {self.port}: the device stopped channels {bad}")

    def describe(self) -> dict:
        """The device and its link, JSON-ready (``run.json``'s ``stimulator``)."""

        def stats(v) -> dict:
            a = sorted(v)
            pick = (lambda q: a[min(len(a) - 1, int(q * len(a)))]) if a else (lambda q: None)
            return {"p50": pick(0.5), "p99": pick(0.99), "max": a[-1] if a else None}

        return {
            "name": self.name,
            "port": self.port,
            "device_id": self.device_id,
            "firmware": self.firmware,
            "channels": {"quadriceps": self.channels[0], "hamstrings": self.channels[1]},
            "frequency_hz": self.frequency,
            "period_ms": self.period_ms,
            "encode_ms": stats(self.encode_ms),
            "write_to_ack_ms": stats(self.wait_ms),
        }

    def emergency_stop(self, t: float | None = None) -> None:
        """Write MidLevelStop now, without waiting for its acknowledgement, and refuse every later
        command (safe to call from another thread)."""
        if self.tripped_at is not None:
            return
        self.tripped_at = t if t is not None else math.nan
        if self._dev is None or self._dead:
            return
        self._write(self._sm.PacketMidLevelStop(), "MidLevelStop", stop=True)
        self.delivered.append((t, (OFF, OFF)))

    def stop(self) -> None:
        """End stimulation (MidLevelStop, acknowledged); nothing more after an :meth:`emergency_stop`
        (the stop was written) or when the port failed; written, and its answer awaited, after a
        missing acknowledgement (the device may still hear)."""
        if self._dev is None or self._dead or self.tripped_at is not None:
            return
        deadline = time.monotonic() + max(self.ack_timeout, 0.5)
        self._request(self._sm.PacketMidLevelStop(), "MidLevelStop", deadline, stop=True)
        self.delivered.append((None, (OFF, OFF)))

    def close(self) -> None:
        """Close the port (after :meth:`stop`)."""
        if self._conn is not None:
            with contextlib.suppress(Exception):  # closing a vanished device
                self._conn.close()
