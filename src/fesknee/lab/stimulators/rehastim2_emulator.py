"""A RehaStim2 on a pseudo-terminal: the ScienceMode2 framing as pysciencemode speaks it.

:class:`RehaStim2Emulator` opens a pseudo-terminal (:class:`~fesknee.lab.stimulators.pty_device.PtyDevice`);
its ``port`` is what ``pysciencemode.Rehastim2(port)`` opens. A thread plays the stimulator: ``Init``
until the PC answers, ``InitChannelListMode`` / ``StartChannelListMode`` / ``StopChannelListMode`` /
``GetStimulationMode`` acknowledged as the device does (result 0, -2 for a parameter error, -3 for a
wrong mode), the device's watchdog (no packet for ``watchdog_timeout`` while stimulating: it stops),
:meth:`~fesknee.lab.stimulators.pty_device.PtyDevice.disconnect` for a pulled cable. Every frame
received is kept in :attr:`RehaStim2Emulator.frames`, every stimulation command in
:attr:`RehaStim2Emulator.commands`. :class:`EmulatorProcess` runs it in a process of its own (a device
never waits for the PC's process). The frame format and its use: ``docs/lab.md`` (Emulators);
``fesknee emulate rehastim2`` runs it alone.
"""

from __future__ import annotations

import json
import os
import select
import threading
import time
from dataclasses import asdict, dataclass, field

import crccheck
from pysciencemode.enums import Rehastim2Commands as C
from pysciencemode.utils import packet_construction

from .device_process import DeviceProcess, wait_for
from .pty_device import PtyDevice

START, STOP, STUFF, KEY = 0xF0, 0x0F, 0x81, 0x55
STUFFED = {0xF0, 0x0F, 0x81, 0x55, 0x0A}
KNOWN = {c.value for c in C}
MAX_CURRENT_MA = 130
MAX_PULSE_WIDTH_US = 500


@dataclass
class Frame:
    """One frame received: monotonic time [s], command name, unstuffed data bytes, checksum ok."""

    t: float
    command: str
    data: list[int]
    checksum_ok: bool = True


@dataclass
class StimCommand:
    """A stimulation command as the device understood it.

    Attributes
    ----------
    t : monotonic time [s] of its arrival
    kind : ``start`` (StartChannelListMode), ``stop`` (StopChannelListMode) or ``watchdog_stop``
    channels : channel number -> (current [mA], pulse width [us], mode); empty for a stop
    frequency : the main stimulation frequency set by the last InitChannelListMode [Hz]
    accepted : acknowledged with result 0
    """

    t: float
    kind: str
    channels: dict[int, tuple[int, int, int]] = field(default_factory=dict)
    frequency: float | None = None
    accepted: bool = True

    @property
    def stimulating(self) -> bool:
        """True when some channel delivers current."""
        return self.kind == "start" and self.accepted and any(c[0] > 0 for c in self.channels.values())


def unstuff(data: bytes) -> list[int]:
    """Data bytes without the stuffing (0x81 x -> x ^ 0x55)."""
    out, it = [], iter(data)
    for b in it:
        out.append((next(it, KEY) ^ KEY) if b == STUFF else b)
    return out


class RehaStim2Emulator(PtyDevice):
    """See the module docstring. Use as a context manager, or :meth:`start` / :meth:`close`.

    Parameters
    ----------
    init_interval : period of the ``Init`` packets until the PC answers [s]
    watchdog_timeout : the device stops stimulating after this long without a packet [s]
    record : a path; every :class:`StimCommand` is appended to it as a JSON line
    """

    def __init__(self, init_interval: float = 0.05, watchdog_timeout: float = 1.5, record=None):
        super().__init__("rehastim2-emulator")
        self.init_interval, self.watchdog_timeout = init_interval, watchdog_timeout
        self.record = record
        self.frames: list[Frame] = []
        self.commands: list[StimCommand] = []
        self.connected = False
        self.mode = "start"  # start | initialized | stimulating
        self.channels: list[int] = []
        self.frequency: float | None = None
        self.last_packet = time.monotonic()
        self._count = 0
        self._buf = b""
        self._lock = threading.Lock()

    @property
    def stimulating(self) -> bool:
        """True when the last stimulation command delivers current and was not stopped since."""
        with self._lock:
            return bool(self.commands) and self.commands[-1].stimulating

    def wait_for(self, predicate, timeout: float = 2.0) -> bool:
        """Wait until ``predicate(self)`` holds (polling every ms); True if it did."""
        return wait_for(self, predicate, timeout)

    # -- the device ---------------------------------------------------------------------------

    def _send(self, command: str, data: list[int] | None = None) -> None:
        os.write(self.master, packet_construction(self._count, command, data))
        self._count = (self._count + 1) % 256
        if self._count in STUFFED:
            self._count += 1

    def _log(self, cmd: StimCommand) -> None:
        with self._lock:
            self.commands.append(cmd)
        if self.record is not None:
            with open(self.record, "a") as f:
                f.write(json.dumps(asdict(cmd)) + "\n")

    def _serve(self) -> None:
        next_init = 0.0
        while not self._closed.is_set():
            now = time.monotonic()
            if self._disconnected.is_set():
                time.sleep(0.005)
                continue
            if not self.connected and now >= next_init:
                self._send("Init", [1])
                next_init = now + self.init_interval
            if self.mode == "stimulating" and now - self.last_packet > self.watchdog_timeout:
                self.mode = "initialized"
                self._log(StimCommand(now, "watchdog_stop", {}, self.frequency))
            r, _, _ = select.select([self.master], [], [], 0.002)
            if not r:
                continue
            try:
                chunk = os.read(self.master, 4096)
            except OSError:
                continue
            if self._disconnected.is_set():  # the cable went while we waited: the bytes are lost
                continue
            self._buf += chunk
            for frame in self._frames():
                self._handle(frame)

    def _frames(self):
        """Complete frames in the buffer (by their length byte, not by searching the stop byte)."""
        while True:
            i = self._buf.find(bytes([START]))
            if i < 0:
                self._buf = b""
                return
            self._buf = self._buf[i:]
            if len(self._buf) < 5:
                return
            length = self._buf[4] ^ KEY
            end = 5 + length
            if len(self._buf) < end + 1:
                return
            raw, self._buf = self._buf[: end + 1], self._buf[end + 1 :]
            if raw[1] != STUFF or raw[3] != STUFF or raw[end] != STOP:
                self._buf = raw[1:] + self._buf
                continue
            payload = raw[5:end]
            ok = crccheck.crc.Crc8.calc(payload) == raw[2] ^ KEY
            cmd = payload[1] if len(payload) > 1 else 0
            if cmd not in KNOWN and cmd ^ KEY in KNOWN:  # header bytes are stuffed without a marker
                cmd ^= KEY
            name = C(cmd).name if cmd in KNOWN else f"unknown_{cmd}"
            yield Frame(time.monotonic(), name, unstuff(payload[2:]), ok)

    def _handle(self, frame: Frame) -> None:
        self.frames.append(frame)
        self.last_packet = frame.t
        if not frame.checksum_ok:
            return
        d, name = frame.data, frame.command
        if name == "InitAck":
            self.connected = True
        elif name == "Watchdog":
            pass
        elif name == "GetStimulationMode":
            self._send("GetStimulationModeAck", [0, {"start": 0, "initialized": 1, "stimulating": 2}[self.mode]])
        elif name == "InitChannelListMode":
            if len(d) < 6:
                self._send("InitChannelListModeAck", [0xFE])
                return
            interval = (d[4] * 256 + d[5]) * 0.5 + 1.0
            channels = [c + 1 for c in range(8) if d[1] >> c & 1]
            if not 8 <= interval <= 1025 or not channels:
                self._send("InitChannelListModeAck", [0xFE])
                return
            self.channels, self.frequency, self.mode = channels, 1000.0 / interval, "initialized"
            self._send("InitChannelListModeAck", [0])
        elif name == "StartChannelListMode":
            if self.mode == "start":
                self._log(StimCommand(frame.t, "start", {}, self.frequency, accepted=False))
                self._send("StartChannelListModeAck", [0xFD])
                return
            chans = {}
            for j, ch in enumerate(self.channels):
                mode, msb, lsb, amp = (d[4 * j : 4 * j + 4] + [0, 0, 0, 0])[:4]
                chans[ch] = (amp, msb * 256 + lsb, mode)
            ok = len(d) == 4 * len(self.channels) and all(
                a <= MAX_CURRENT_MA and pw <= MAX_PULSE_WIDTH_US for a, pw, _ in chans.values()
            )
            self._log(StimCommand(frame.t, "start", chans, self.frequency, accepted=ok))
            if ok:
                self.mode = "stimulating"
            self._send("StartChannelListModeAck", [0 if ok else 0xFE])
        elif name == "StopChannelListMode":
            self.mode = "start"
            self._log(StimCommand(frame.t, "stop", {}, self.frequency))
            self._send("StopChannelListModeAck", [0])
        else:
            self._send("UnknownCommand", [0])


class EmulatorProcess(DeviceProcess):
    """A :class:`RehaStim2Emulator` in a process of its own (see the module docstring).

    Parameters
    ----------
    init_interval, watchdog_timeout, record : as :class:`RehaStim2Emulator`
    priority : ``SCHED_FIFO`` priority of the device process (``None``: the normal scheduler);
        above the loop's by default: hardware does not wait for the PC

    Attributes
    ----------
    port : the pseudo-terminal to open (after :meth:`start`)
    realtime : the device process runs under ``SCHED_FIFO``

    ``commands``, ``frames``, ``connected``, ``mode``, ``channels``, ``frequency`` and
    ``stimulating`` are the child's, fetched on each access.
    """

    def __init__(self, init_interval: float = 0.05, watchdog_timeout: float = 1.5, record=None, priority=20):
        kwargs = {
            "init_interval": init_interval,
            "watchdog_timeout": watchdog_timeout,
            "record": None if record is None else str(record),
        }
        super().__init__(f"{__name__}:RehaStim2Emulator", kwargs, priority)

    @property
    def connected(self) -> bool:
        """The PC answered the device's Init."""
        return bool(self.attribute("connected"))

    @property
    def mode(self) -> str:
        """``start``, ``initialized`` or ``stimulating``."""
        return self.attribute("mode")

    @property
    def channels(self) -> list[int]:
        """The channels of the last InitChannelListMode."""
        return self.attribute("channels")

    @property
    def frequency(self) -> float | None:
        """The main stimulation frequency of the last InitChannelListMode [Hz]."""
        return self.attribute("frequency")

    @property
    def commands(self) -> list[StimCommand]:
        """Every stimulation command the device understood."""
        return [_command(c) for c in self.log("commands")]

    @property
    def frames(self) -> list[Frame]:
        """Every frame the device received."""
        return [Frame(**f) for f in self.log("frames")]

    @property
    def stimulating(self) -> bool:
        """True when the last stimulation command delivers current and was not stopped since."""
        cmds = self.commands
        return bool(cmds) and cmds[-1].stimulating

    def disconnect(self) -> None:
        """Pull the cable (see :meth:`RehaStim2Emulator.disconnect`)."""
        self.call("disconnect")


def _command(d: dict) -> StimCommand:
    """A :class:`StimCommand` from its JSON form (channel numbers were keys: strings)."""
    chans = {int(k): tuple(v) for k, v in d["channels"].items()}
    return StimCommand(d["t"], d["kind"], chans, d["frequency"], d["accepted"])
