"""A RehaStim P24 on a pseudo-terminal: ScienceMode4 as the device speaks it.

:class:`P24Emulator` opens a pseudo-terminal (``os.openpty``); its slave path (``emulator.port``)
is what ``science_mode_4.SerialPortConnection(port)`` opens. A thread plays the stimulator. It is
written from Hasomed's protocol definitions (the C library ``ScienceMode4_c_library``:
``smpt_packet_internal.c`` for the framing, ``smpt_*_packet_server.c`` for the answers,
``smpt_*_packet_validity.c`` for the limits), not from science_mode_4, so that the library is
the client under test:

* frames ``0xF0 | 0x81 L1 0x81 L0 0x81 C1 0x81 C0 | payload | 0x0F``: the length L (of the whole
  frame) and the CRC-16/CCITT (XModem, ``binascii.crc_hqx``) C of the *stuffed* payload, each
  byte XOR 0x55 behind a 0x81; payload bytes 0xF0, 0x0F and 0x81 sent as 0x81, byte XOR 0x55; the
  payload starts with ``number << 2 | command >> 8`` and ``command & 0xFF`` (6-bit packet number,
  10-bit command), and every answer echoes the request's packet number;
* the state machine of the stimulation levels (uninitialised, low level, mid level initialised,
  mid level running): GetStimStatus, GetDeviceId, GetExtendedVersion, Reset, the low-level Init,
  ChannelConfig (one pulse) and Stop, the mid-level Init, Update, GetCurrentData and Stop, each
  answered with its ``*_Ack`` -- result 0, 2 (parameter error: a current beyond +-130 mA, a phase
  beyond 4095 us, a period outside (0, 16383] ms, more than 16 points, a ramp beyond 15, the
  channels' pulses filling a second) or 7 (not initialised: the command's level is not active);
* a corrupt frame (checksum or length) gets ``GeneralError`` with result 1 (transfer error), an
  unknown command ``UnknownCommand`` with result 11 (invalid command): the device's error answers;
* the mid level's keep-alive: while stimulating, ``MidLevelGetCurrentData`` is due at least every
  ``watchdog_timeout`` (2 s, ``smpt_ml_client.h``), counted from the start of stimulation;
  without it the device stops stimulating and leaves the mid level (an ``Update`` does not count:
  the strict reading of the documentation);
* misbehaviour on request: :meth:`P24Emulator.delay_acks` (late acknowledgements),
  :meth:`P24Emulator.lose_acks` (commands executed, acknowledgements lost),
  :meth:`P24Emulator.fail_updates` (updates answered with an error code and not executed),
  :meth:`P24Emulator.electrode_error` (the device stops and reports a channel),
  :meth:`P24Emulator.disconnect` (a pulled cable: nothing read or answered; the watchdog runs on).

Every packet received is kept in :attr:`P24Emulator.packets`, everything the device would deliver
in :attr:`P24Emulator.deliveries`. :class:`P24EmulatorProcess` runs it in a process of its own, as
the tests and ``fesknee emulate p24`` do (see ``docs/lab.md``).
"""

from __future__ import annotations

import binascii
import json
import os
import select
import threading
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from enum import IntEnum

from .device_process import DeviceProcess, wait_for
from .pty_device import PtyDevice

START, STOP, STUFF, KEY = 0xF0, 0x0F, 0x81, 0x55
SPECIAL = (START, STOP, STUFF)
HEADER = 9
"""Start byte and the four stuffed header bytes (length, checksum)."""
MIN_FRAME, MAX_FRAME = 12, 1200
"""Shortest and longest frame [bytes] (``Smpt_Length_Min_Packet_Size``, ``Smpt_Length_Max_Packet_Size``)."""
CHANNELS = 8
MAX_CURRENT_MA = 130.0
MAX_POINT_US = 4095
MAX_PERIOD_MS = 16383.0
WATCHDOG_S = 2.0


class Cmd(IntEnum):
    """Command numbers (``Smpt_Cmd``)."""

    LL_INIT = 0
    LL_INIT_ACK = 1
    LL_CHANNEL_CONFIG = 2
    LL_CHANNEL_CONFIG_ACK = 3
    LL_STOP = 4
    LL_STOP_ACK = 5
    ML_INIT = 30
    ML_INIT_ACK = 31
    ML_UPDATE = 32
    ML_UPDATE_ACK = 33
    ML_STOP = 34
    ML_STOP_ACK = 35
    ML_GET_CURRENT_DATA = 36
    ML_GET_CURRENT_DATA_ACK = 37
    GET_DEVICE_ID = 52
    GET_DEVICE_ID_ACK = 53
    RESET = 58
    RESET_ACK = 59
    GET_STIM_STATUS = 62
    GET_STIM_STATUS_ACK = 63
    GENERAL_ERROR = 66
    UNKNOWN_COMMAND = 67
    GET_EXTENDED_VERSION = 68
    GET_EXTENDED_VERSION_ACK = 69


class Result(IntEnum):
    """Result codes (``Smpt_Result``) the emulator answers with."""

    OK = 0
    TRANSFER_ERROR = 1
    PARAMETER_ERROR = 2
    NOT_INITIALIZED = 7
    ELECTRODE_ERROR = 10
    INVALID_CMD_ERROR = 11


class Level(IntEnum):
    """``Smpt_Stim_Status``."""

    UNINITIALIZED = 0
    LL_INITIALIZED = 1
    ML_INITIALIZED = 2
    ML_RUNNING = 3


def crc16(data: bytes) -> int:
    """CRC-16/CCITT, XModem variant (polynomial 0x1021, seed 0): ``smpt_compute_checksum``."""
    return binascii.crc_hqx(data, 0)


def stuff(data: bytes) -> bytes:
    """Payload bytes 0xF0, 0x0F, 0x81 as 0x81, byte XOR 0x55."""
    out = bytearray()
    for b in data:
        out += bytes((STUFF, b ^ KEY)) if b in SPECIAL else bytes((b,))
    return bytes(out)


def unstuff(data: bytes) -> bytes:
    """The inverse of :func:`stuff` (a trailing lone 0x81 is dropped)."""
    out, it = bytearray(), iter(data)
    for b in it:
        if b == STUFF:
            nxt = next(it, None)
            if nxt is not None:
                out.append(nxt ^ KEY)
        else:
            out.append(b)
    return bytes(out)


def frame(command: int, number: int, data: bytes = b"") -> bytes:
    """One frame as the device sends it (``smpt_build_packet``)."""
    body = stuff(bytes(((number & 0x3F) << 2 | (command >> 8) & 0x03, command & 0xFF)) + bytes(data))
    length, crc = len(body) + HEADER + 1, crc16(body)
    head = bytes((START, STUFF, (length >> 8) ^ KEY, STUFF, (length & 0xFF) ^ KEY))
    return head + bytes((STUFF, (crc >> 8) ^ KEY, STUFF, (crc & 0xFF) ^ KEY)) + body + bytes((STOP,))


@dataclass
class Packet:
    """One packet received: monotonic time [s], command number and name, packet number, the
    unstuffed data after the command, ``error`` (``checksum``, ``length``, ``truncated``; ``""``:
    a sound frame) and the answer sent (command name and result; ``lost`` when it was not sent)."""

    t: float
    command: int
    name: str
    number: int
    data: list[int] = field(default_factory=list)
    error: str = ""
    answer: str = ""
    result: int | None = None


@dataclass
class Delivery:
    """What the device would deliver from ``t`` on.

    Attributes
    ----------
    t : monotonic time [s] of the packet (or of the watchdog's decision)
    kind : ``update`` (mid level), ``pulse`` (one low-level pulse), ``stop``, ``watchdog_stop``,
        ``electrode_error`` (the device stopped ``channels``' keys), ``refused`` (an update answered
        with an error: nothing changed)
    channels : channel number (1-8) -> (current [mA], phase width [us], frequency [Hz]) of each
        active channel (the first point of its pulse; frequency 0 for a single pulse)
    points : channel number -> every point of its pulse as (time [us], current [mA])
    result : the result answered
    """

    t: float
    kind: str
    channels: dict[int, tuple[float, float, float]] = field(default_factory=dict)
    points: dict[int, list[tuple[int, float]]] = field(default_factory=dict)
    result: int = 0

    @property
    def stimulating(self) -> bool:
        """True when some channel delivers current from here on."""
        return self.kind == "update" and any(c[0] != 0 for c in self.channels.values())


def decode_point(b: bytes) -> tuple[int, float]:
    """(time [us], current [mA]) of a 4-byte point (``smpt_extract_ll_point``)."""
    time_us = b[0] << 4 | (b[1] & 0xF0) >> 4
    raw = (b[1] & 0x0F) << 6 | b[2] >> 2
    return time_us, (raw - 300) / 2.0


def decode_ml_update(data: bytes) -> dict[int, tuple[int, float, list[tuple[int, float]]]]:
    """Enabled channel (1-8) -> (ramp, period [ms], points) of ``Ml_update`` data
    (``smpt_utils_extract_ml_update``); :class:`ValueError` when it is too short."""
    if not data:
        raise ValueError("no channel mask")
    out, i = {}, 1
    for ch in range(CHANNELS):
        if not data[0] >> ch & 1:
            continue
        if len(data) < i + 3:
            raise ValueError(f"channel {ch + 1}: truncated")
        n, ramp = (data[i] >> 4) + 1, data[i] & 0x0F
        word = (data[i + 1] << 8 | data[i + 2]) >> 1
        period = word / (4.0 if data[i + 2] & 1 else 2.0)
        i += 3
        if len(data) < i + 4 * n:
            raise ValueError(f"channel {ch + 1}: truncated points")
        out[ch + 1] = (ramp, period, [decode_point(data[i + 4 * k : i + 4 * k + 4]) for k in range(n)])
        i += 4 * n
    return out


def _valid_points(points: list[tuple[int, float]]) -> bool:
    return 1 <= len(points) <= 16 and all(t <= MAX_POINT_US and abs(c) <= MAX_CURRENT_MA for t, c in points)


class FrameReader:
    """Splits the byte stream into packets (by the header's length; resynchronised at the next start
    byte after a bad frame -- a start byte never occurs inside a stuffed payload, only in the
    header's stuffed bytes)."""

    def __init__(self):
        self.buf = b""
        self.noise = 0
        """bytes dropped outside any frame"""

    def feed(self, chunk: bytes, t: float) -> list[Packet]:
        """The packets completed by ``chunk``."""
        self.buf += chunk
        out: list[Packet] = []
        while True:
            i = self.buf.find(bytes((START,)))
            if i < 0:
                self.noise += len(self.buf)
                self.buf = b""
                return out
            self.noise += i
            buf = self.buf = self.buf[i:]
            if len(buf) < HEADER:
                return out
            if any(buf[k] != STUFF for k in (1, 3, 5, 7)):  # a stray start byte, not a header
                self.noise += 1
                self.buf = buf[1:]
                continue
            length = (buf[2] ^ KEY) << 8 | (buf[4] ^ KEY)
            crc = (buf[6] ^ KEY) << 8 | (buf[8] ^ KEY)
            nxt = buf.find(bytes((START,)), HEADER)  # (a stuffed header byte may be 0xF0; a payload byte never)
            if not MIN_FRAME <= length <= MAX_FRAME:
                out.append(self._packet(t, buf[HEADER : nxt if nxt > 0 else len(buf)], "length"))
                self.buf = buf[nxt:] if nxt > 0 else b""
                continue
            if 0 < nxt < length:  # another frame began inside this one: it was cut short
                out.append(self._packet(t, buf[HEADER:nxt], "truncated"))
                self.buf = buf[nxt:]
                continue
            if len(buf) < length:
                return out
            raw, self.buf = buf[:length], buf[length:]
            body = raw[HEADER:-1]
            error = "length" if raw[-1] != STOP else ("checksum" if crc16(body) != crc else "")
            out.append(self._packet(t, body, error))

    @staticmethod
    def _packet(t: float, body: bytes, error: str) -> Packet:
        payload = unstuff(body)
        if len(payload) < 2:
            return Packet(t, -1, "?", 0, list(payload), error or "length")
        cmd, number = (payload[0] & 0x03) << 8 | payload[1], payload[0] >> 2
        name = Cmd(cmd).name if cmd in Cmd._value2member_map_ else f"unknown_{cmd}"
        return Packet(t, cmd, name, number, list(payload[2:]), error)


class P24Emulator(PtyDevice):
    """See the module docstring. Use as a context manager, or :meth:`start` / :meth:`close`.

    Parameters
    ----------
    watchdog_timeout : the mid level's keep-alive interval [s]
    record : a path; every :class:`Delivery` is appended to it as a JSON line
    device_id : the ten characters of GetDeviceId
    """

    def __init__(self, watchdog_timeout: float = WATCHDOG_S, record=None, device_id: str = "P24EMULATE"):
        super().__init__("p24-emulator")
        self.watchdog_timeout, self.record = float(watchdog_timeout), record
        self.device_id = device_id.encode()[:10].ljust(10, b" ")
        self.packets: list[Packet] = []
        self.deliveries: list[Delivery] = []
        self.level = Level.UNINITIALIZED
        self.stop_all_on_error = False
        self.active: dict[int, tuple[int, float, list[tuple[int, float]]]] = {}
        self.channel_state = [0] * CHANNELS
        self.last_keepalive = time.monotonic()
        self._reader = FrameReader()
        self._pending: list[tuple[float, bytes]] = []
        self._delay, self._delay_count = 0.0, 0
        self._lose = 0
        self._fail: tuple[int, int] = (0, 0)
        self._lock = threading.Lock()

    # -- control ------------------------------------------------------------------------------

    def disconnect(self) -> None:
        """Pull the cable: from now on nothing is read or answered (the watchdog runs on)."""
        super().disconnect()

    def delay_acks(self, seconds: float, count: int = -1) -> None:
        """Answer the next ``count`` packets (-1: all) ``seconds`` late."""
        with self._lock:
            self._delay, self._delay_count = float(seconds), int(count)

    def lose_acks(self, count: int = -1) -> None:
        """Execute the next ``count`` packets (-1: all) but send no answer."""
        with self._lock:
            self._lose = int(count)

    def fail_updates(self, result: int = Result.PARAMETER_ERROR, count: int = 1) -> None:
        """Answer the next ``count`` mid-level updates with ``result`` and do not execute them."""
        with self._lock:
            self._fail = (int(result), int(count))

    def electrode_error(self, channel: int) -> None:
        """An electrode comes off ``channel`` (1-8): the device stops it (every channel when the
        mid level was initialised to stop all on an error) and reports it in GetCurrentData."""
        with self._lock:
            self.channel_state[channel - 1] = 1
            if self.level == Level.ML_RUNNING:
                gone = list(self.active) if self.stop_all_on_error else [channel]
                for ch in gone:
                    self.active.pop(ch, None)
                self._deliver(Delivery(time.monotonic(), "electrode_error", {ch: (0.0, 0.0, 0.0) for ch in gone}))
                if not self.active:
                    self.level = Level.ML_INITIALIZED

    @property
    def stimulating(self) -> bool:
        """True when the last delivery delivers current and was not stopped since."""
        with self._lock:
            return bool(self.deliveries) and self._current_delivery().stimulating

    def _current_delivery(self) -> Delivery:
        last = [d for d in self.deliveries if d.kind != "refused"]
        return last[-1] if last else Delivery(0.0, "none")

    def wait_for(self, predicate, timeout: float = 2.0) -> bool:
        """Wait until ``predicate(self)`` holds (polling every ms); True if it did."""
        return wait_for(self, predicate, timeout)

    # -- the device ----------------------------------------------------------------------------

    def _deliver(self, d: Delivery) -> None:
        self.deliveries.append(d)
        if self.record is not None:
            with open(self.record, "a") as f:
                f.write(json.dumps(asdict(d)) + "\n")

    def _serve(self) -> None:
        while not self._closed.is_set():
            now = time.monotonic()
            with self._lock:
                self._watchdog(now)
                due = [p for p in self._pending if p[0] <= now]
                self._pending = [p for p in self._pending if p[0] > now]
            for _, data in due:
                if not self._disconnected.is_set():
                    os.write(self.master, data)
            wait = min([0.002] + [p[0] - now for p in self._pending])
            r, _, _ = select.select([self.master], [], [], max(wait, 0.0))
            if not r:
                continue
            try:
                chunk = os.read(self.master, 4096)
            except OSError:
                continue
            if self._disconnected.is_set():  # the cable went while we waited: the bytes are lost
                continue
            t = time.monotonic()
            for pkt in self._reader.feed(chunk, t):
                with self._lock:
                    self._handle(pkt)

    def _watchdog(self, now: float) -> None:
        if self.level == Level.ML_RUNNING and now - self.last_keepalive > self.watchdog_timeout:
            self.level, self.active = Level.UNINITIALIZED, {}
            self._deliver(Delivery(now, "watchdog_stop"))

    def _answer(self, pkt: Packet, command: int, data: list[int]) -> None:
        pkt.answer, pkt.result = Cmd(command).name if command in Cmd._value2member_map_ else str(command), data[0]
        if self._lose != 0:
            self._lose -= 1 if self._lose > 0 else 0
            pkt.answer = "lost"
            return
        out = frame(command, pkt.number, bytes(data))
        if self._delay_count != 0:
            self._delay_count -= 1 if self._delay_count > 0 else 0
            self._pending.append((time.monotonic() + self._delay, out))
        elif not self._disconnected.is_set():
            os.write(self.master, out)

    def _handle(self, pkt: Packet) -> None:
        self.packets.append(pkt)
        if pkt.error:
            self._answer(pkt, Cmd.GENERAL_ERROR, [Result.TRANSFER_ERROR])
            return
        handler = _HANDLERS.get(pkt.command)
        if handler is None:
            self._answer(pkt, Cmd.UNKNOWN_COMMAND, [Result.INVALID_CMD_ERROR])
            return
        self._answer(pkt, pkt.command + 1, handler(self, pkt))

    # -- the commands (each returns the answer's data: the result first) ---------------------------

    def _stim_status(self, pkt: Packet) -> list[int]:
        high_voltage = 6 if self.level in (Level.ML_INITIALIZED, Level.ML_RUNNING) else 1  # 150 V or off
        return [Result.OK, int(self.level), high_voltage]

    def _device_id(self, pkt: Packet) -> list[int]:
        return [Result.OK, *self.device_id]

    def _version(self, pkt: Packet) -> list[int]:
        return [Result.OK, 1, 0, 0, 4, 0, 0, 0, 0, 0, 0, 0, 0]  # firmware 1.0.0, ScienceMode 4.0.0, no hash

    def _reset(self, pkt: Packet) -> list[int]:
        self._leave(pkt.t, "stop")
        return [Result.OK]

    def _leave(self, t: float, kind: str) -> None:
        was = self.level
        self.level, self.active = Level.UNINITIALIZED, {}
        if was != Level.UNINITIALIZED:
            self._deliver(Delivery(t, kind))

    def _ll_init(self, pkt: Packet) -> list[int]:
        if self.level != Level.UNINITIALIZED:
            return [Result.NOT_INITIALIZED]
        if not pkt.data:
            return [Result.PARAMETER_ERROR]
        self.level = Level.LL_INITIALIZED
        return [Result.OK]

    def _ll_channel_config(self, pkt: Packet) -> list[int]:
        d = bytes(pkt.data)
        where = (d[0] >> 5 & 0x03) | (d[0] >> 4 & 1) << 4 if d else 0  # channel | connector << 4
        if self.level != Level.LL_INITIALIZED:
            return [Result.NOT_INITIALIZED, where, 0]
        n = (d[0] & 0x0F) + 1 if d else 0
        if len(d) < 1 + 4 * n:
            return [Result.PARAMETER_ERROR, where, 0]
        points = [decode_point(d[1 + 4 * k : 5 + 4 * k]) for k in range(n)]
        if not _valid_points(points):
            return [Result.PARAMETER_ERROR, where, 0]
        if d[0] >> 7:  # execute the stimulation: one pulse
            ch = (d[0] >> 4 & 1) * 4 + (d[0] >> 5 & 0x03) + 1
            self._deliver(Delivery(pkt.t, "pulse", {ch: (points[0][1], float(points[0][0]), 0.0)}, {ch: points}))
        return [Result.OK, where, 0]

    def _ll_stop(self, pkt: Packet) -> list[int]:
        if self.level != Level.LL_INITIALIZED:
            return [Result.NOT_INITIALIZED]
        self.level = Level.UNINITIALIZED
        return [Result.OK]

    def _ml_init(self, pkt: Packet) -> list[int]:
        if self.level not in (Level.UNINITIALIZED, Level.ML_INITIALIZED):
            return [Result.NOT_INITIALIZED]
        if not pkt.data:
            return [Result.PARAMETER_ERROR]
        self.level, self.stop_all_on_error = Level.ML_INITIALIZED, bool(pkt.data[0] & 1)
        self.channel_state = [0] * CHANNELS
        return [Result.OK]

    def _ml_update(self, pkt: Packet) -> list[int]:
        if self.level not in (Level.ML_INITIALIZED, Level.ML_RUNNING):
            return [Result.NOT_INITIALIZED]
        try:
            config = decode_ml_update(bytes(pkt.data))
        except ValueError:
            return [Result.PARAMETER_ERROR]
        busy = 0.0  # of every second, the pulses' share (smpt_ml_packet_validity.c: check_parameters)
        for ramp, period, points in config.values():
            if ramp > 15 or not 0 < period <= MAX_PERIOD_MS or not _valid_points(points):
                return [Result.PARAMETER_ERROR]
            busy += (sum(t for t, _ in points) + 60) / period / 1000.0
        if busy >= 1.0:
            return [Result.PARAMETER_ERROR]
        result, count = self._fail
        if count:
            self._fail = (result, count - 1)
            self._deliver(Delivery(pkt.t, "refused", result=result))
            return [result]
        was_running = self.level == Level.ML_RUNNING
        self.active = config
        self.level = Level.ML_RUNNING if config else Level.ML_INITIALIZED
        if self.level == Level.ML_RUNNING and not was_running:
            self.last_keepalive = pkt.t  # the keep-alive is due from the start of stimulation on
        chans = {ch: (pts[0][1], float(pts[0][0]), 1000.0 / period) for ch, (_, period, pts) in config.items()}
        self._deliver(Delivery(pkt.t, "update", chans, {ch: pts for ch, (_, _, pts) in config.items()}))
        return [Result.OK]

    def _ml_get_current_data(self, pkt: Packet) -> list[int]:
        selection = pkt.data[0] if pkt.data else 0
        if self.level not in (Level.ML_INITIALIZED, Level.ML_RUNNING):
            return [Result.NOT_INITIALIZED, selection]
        self.last_keepalive = pkt.t
        running = [int(ch + 1 in self.active) for ch in range(CHANNELS)]
        errors = [int(s == 1) for s in self.channel_state]
        if selection == 4:  # every channel's state (insert_channels_data)
            states = self.channel_state
            packed = [states[k] & 0x0F | (states[k + 1] & 0x0F) << 4 for k in range(0, CHANNELS, 2)]
            return [Result.OK, 4, sum(r << ch for ch, r in enumerate(running)), *packed]
        if selection in (2, 3):  # electrode errors of 4 (8) channels, one stimulation state
            state = int(any(running)) << 4
            low = state | sum(e << ch for ch, e in enumerate(errors[:4]))
            high = state | sum(e << ch for ch, e in enumerate(errors[4:]))
            return [Result.OK, selection, low] + ([high] if selection == 3 else [])
        return [Result.PARAMETER_ERROR, selection]

    def _ml_stop(self, pkt: Packet) -> list[int]:
        if self.level not in (Level.ML_INITIALIZED, Level.ML_RUNNING):
            return [Result.NOT_INITIALIZED]
        self._leave(pkt.t, "stop")
        return [Result.OK]


_HANDLERS: dict[int, Callable[[P24Emulator, Packet], list[int]]] = {
    Cmd.GET_STIM_STATUS: P24Emulator._stim_status,
    Cmd.GET_DEVICE_ID: P24Emulator._device_id,
    Cmd.GET_EXTENDED_VERSION: P24Emulator._version,
    Cmd.RESET: P24Emulator._reset,
    Cmd.LL_INIT: P24Emulator._ll_init,
    Cmd.LL_CHANNEL_CONFIG: P24Emulator._ll_channel_config,
    Cmd.LL_STOP: P24Emulator._ll_stop,
    Cmd.ML_INIT: P24Emulator._ml_init,
    Cmd.ML_UPDATE: P24Emulator._ml_update,
    Cmd.ML_GET_CURRENT_DATA: P24Emulator._ml_get_current_data,
    Cmd.ML_STOP: P24Emulator._ml_stop,
}


class P24EmulatorProcess(DeviceProcess):
    """A :class:`P24Emulator` in a process of its own (under ``SCHED_FIFO`` when allowed); what it
    received is read from the child (``packets``, ``deliveries``, ``level``, ``stimulating``), and
    the misbehaviours are asked of it (:meth:`call`: ``disconnect``, ``delay_acks``, ...).

    Parameters
    ----------
    watchdog_timeout, record : as :class:`P24Emulator`
    priority : ``SCHED_FIFO`` priority of the device process (``None``: the normal scheduler)
    """

    def __init__(self, watchdog_timeout: float = WATCHDOG_S, record=None, priority: int | None = 20):
        kwargs = {"watchdog_timeout": watchdog_timeout, "record": None if record is None else str(record)}
        super().__init__(f"{__name__}:P24Emulator", kwargs, priority)

    @property
    def packets(self) -> list[Packet]:
        """Every packet the device received."""
        return [Packet(**p) for p in self.log("packets")]

    @property
    def deliveries(self) -> list[Delivery]:
        """Everything the device would deliver."""
        return [_delivery(d) for d in self.log("deliveries")]

    @property
    def level(self) -> Level:
        """The stimulation level now."""
        return Level(self.attribute("level"))

    @property
    def stimulating(self) -> bool:
        """True when the device delivers current now."""
        return bool(self.attribute("stimulating"))


def _delivery(d: dict) -> Delivery:
    """A :class:`Delivery` from its JSON form (channel numbers were keys: strings)."""
    chans = {int(k): (float(v[0]), float(v[1]), float(v[2])) for k, v in d["channels"].items()}
    points = {int(k): [(int(a), float(b)) for a, b in v] for k, v in d["points"].items()}
    return Delivery(d["t"], d["kind"], chans, points, d["result"])
