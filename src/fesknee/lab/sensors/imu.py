"""The knee angle from two IMUs, thigh and shank (``imu:lsl:THIGH,SHANK``, ``imu:udp:PORT``, ``imu:serial:PORT``).

Each IMU's orientation comes from the x-io Fusion AHRS (``imufusion``: gyroscope [deg/s] and
accelerometer [g], magnetometer [uT] when the stream has one), updated at the IMU's own time stamps.
The knee angle is the relative rotation ``q_thigh^-1 q_shank`` about the knee axis -- its *twist*
about the IMUs' ``axis`` (``y`` by default: straps with y along the mediolateral axis), positive in
flexion -- in degrees: the sensor's raw value, produced at every shank sample whose thigh sample is
at most ``pair_ms`` older or newer. Without a calibration the raw value is the flexion for two IMUs
mounted alike (0 deg when their frames are parallel); ``fesknee calibrate --sensor imu:...`` maps it
through the two still postures (rest at 90 deg, full extension at 0 deg), which also absorbs a
sensor's misalignment on its segment and the AHRS' steady tilt error from a gyroscope bias
(``docs/lab.md``; tested on :mod:`fesknee.lab.imu_synth`'s synthetic IMUs).

Transports:

* ``imu:lsl:THIGH,SHANK`` -- two LSL streams, 6 channels ``gx gy gz ax ay az`` (9 with ``mx my mz``);
  the streams' identities are kept as :class:`~fesknee.lab.sensors.lsl.LSLSensor` keeps one;
* ``imu:udp:[HOST:]PORT`` and ``imu:serial:PORT`` -- one datagram or line per IMU sample,
  ``SEGMENT,TIME,gx,gy,gz,ax,ay,az[,mx,my,mz]`` (``SEGMENT`` is ``thigh`` or ``shank``, ``TIME``
  the board's clock [s], mapped to the loop's by :class:`~fesknee.lab.sensors.base.ClockMap`).

Examples
--------
>>> import numpy as np
>>> twist_deg(np.array([np.cos(0.5), 0.0, np.sin(0.5), 0.0]), 1)  # 1 rad about y
57.29577951308232
"""

from __future__ import annotations

import contextlib
import math
import threading
import time
from collections.abc import Iterable
from typing import Any

import numpy as np

from .base import ClockMap, Sample, SensorError, SourceGuard, StreamSensor

__all__ = ["KneeFusion", "IMUSensor", "twist_deg", "from_spec", "SEGMENTS"]

SEGMENTS = ("thigh", "shank")
"""The two IMUs, in the order of a spec's targets."""


def twist_deg(q: np.ndarray, axis: int) -> float:
    """The rotation of the unit quaternion ``q`` (w, x, y, z) about coordinate ``axis`` (0, 1, 2) --
    the twist of its swing-twist decomposition [deg], in (-180, 180]."""
    return math.degrees(2.0 * math.atan2(float(q[1 + axis]), float(q[0])))


def _quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return np.array(
        [
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
        ]
    )


def _tilt_quaternion(acc: np.ndarray) -> np.ndarray:
    """The orientation whose z axis is the measured up direction (no heading): the AHRS' start."""
    a = np.asarray(acc, dtype=float)
    a = a / (np.linalg.norm(a) or 1.0)
    up = np.array([0.0, 0.0, 1.0])  # sensor -> world: rotate the measured up onto the world's up
    c = float(np.dot(a, up))
    v = np.cross(a, up)
    if c < -0.999999:
        return np.array([0.0, 1.0, 0.0, 0.0])
    q = np.array([1.0 + c, *v])
    return q / np.linalg.norm(q)


class KneeFusion:
    """Two AHRS (imufusion) and the knee angle between them (see the module docstring).

    Parameters
    ----------
    axis : the knee axis in the IMUs' frames (0, 1, 2 for x, y, z; ``-1``... for the negative one:
        give ``sign=-1``)
    sign : +1, or -1 when the axis points the other way (flexion gives a negative twist)
    gain : the Fusion AHRS gain (0.5: its recommended default)
    pair_s : a shank sample is paired with a thigh sample at most this far apart in time [s]
    """

    def __init__(self, axis: int = 1, sign: int = 1, gain: float = 0.5, pair_s: float = 0.05):
        import imufusion

        if axis not in (0, 1, 2) or sign not in (1, -1):
            raise ValueError(f"imu: axis must be x, y or z and sign +-1, got {axis}, {sign}")
        if not (0 < gain <= 10 and 0 < pair_s <= 1):
            raise ValueError(f"imu: gain must be in (0, 10] and pair_ms in (0, 1000], got {gain}, {pair_s * 1e3}")
        self.axis, self.sign, self.pair_s = axis, sign, pair_s
        settings = imufusion.AhrsSettings()
        settings.convention = imufusion.CONVENTION_NWU
        settings.gain = gain
        settings.gyroscope_range = 2000.0  # deg/s: a fast knee swing is well inside
        settings.acceleration_rejection = 10.0  # deg: a swinging shank's acceleration is not gravity
        settings.magnetic_rejection = 10.0
        self._ahrs = {}
        for seg in SEGMENTS:
            ahrs = imufusion.Ahrs()
            ahrs.set_settings(settings)
            self._ahrs[seg] = ahrs
        self._last: dict[str, float | None] = {seg: None for seg in SEGMENTS}
        self._q: dict[str, np.ndarray | None] = {seg: None for seg in SEGMENTS}

    def update(self, segment: str, t: float, gyro, acc, mag=None) -> float | None:
        """One IMU sample at ``t`` [s]; the knee angle [deg] when it is a shank sample with a thigh
        sample within ``pair_s``, else ``None``."""
        ahrs = self._ahrs[segment]
        g = np.asarray(gyro, dtype=float)
        a = np.asarray(acc, dtype=float)
        if g.shape != (3,) or a.shape != (3,) or not (np.all(np.isfinite(g)) and np.all(np.isfinite(a))):
            return None
        last = self._last[segment]
        if last is None:
            ahrs.set_quaternion(_tilt_quaternion(a))
            ahrs.skip_startup()
        elif t > last:
            ahrs.set_sample_period(min(t - last, 0.1))
        else:
            return None  # a repeated or older stamp: not a new sample
        if mag is not None and np.all(np.isfinite(mag)):
            ahrs.update(g, a, np.asarray(mag, dtype=float))
        else:
            ahrs.update_no_magnetometer(g, a)
        self._last[segment] = t
        self._q[segment] = ahrs.get_quaternion()
        other = self._last["thigh"]
        if segment != "shank" or other is None or abs(t - other) > self.pair_s:
            return None
        qt, qs = self._q["thigh"], self._q["shank"]
        assert qt is not None and qs is not None  # both updated
        rel = _quat_mul(np.array([qt[0], -qt[1], -qt[2], -qt[3]]), qs)
        return self.sign * twist_deg(rel, self.axis)


class IMUSensor(StreamSensor):
    """The knee angle from two IMUs (see the module docstring).

    Parameters
    ----------
    transport : ``lsl``, ``udp`` or ``serial``
    targets : ``(THIGH, SHANK)`` stream names (lsl), or ``(PORT,)`` (udp ``[HOST:]PORT``, serial)
    fusion : the :class:`KneeFusion`
    timeout : longest wait to open the streams [s]
    calibration, spec : see :class:`~fesknee.lab.sensors.base.StreamSensor`
    """

    name = "imu"

    def __init__(
        self,
        transport: str,
        targets: tuple[str, ...],
        fusion: KneeFusion,
        timeout: float = 5.0,
        calibration=None,
        spec: str = "",
    ):
        if transport not in ("lsl", "udp", "serial"):
            raise ValueError(f"imu sensor: the transport must be lsl, udp or serial, got '{transport}'")
        need = 2 if transport == "lsl" else 1
        if len(targets) != need or not all(targets):
            what = "imu:lsl:THIGH,SHANK (two stream names)" if need == 2 else f"imu:{transport}:PORT"
            raise ValueError(f"imu sensor: give {what}, got '{','.join(targets)}'")
        super().__init__(calibration, spec or f"imu:{transport}:{','.join(targets)}")
        self.transport, self.targets, self.fusion, self.timeout = transport, targets, fusion, timeout
        self.received = {seg: 0 for seg in SEGMENTS}
        self.bad = 0
        self.nominal_rate: float | None = None
        self.guards = {seg: SourceGuard() for seg in SEGMENTS}  # each IMU is who it was
        self._lock = threading.Lock()
        self._raw: list[tuple[float, str, float, np.ndarray]] = []  # (loop time, segment, sensor time, values)
        self._inlets: list = []
        self._link: Any = None
        self._clock = ClockMap()
        self._done = threading.Event()
        self._thread: threading.Thread | None = None

    # -- transports --------------------------------------------------------------------------------

    def open(self) -> None:
        """Open the streams (LSL: resolve both; UDP: bind; serial: open the port)."""
        if self.transport == "lsl":
            self._open_lsl()
        else:
            self._open_lines()

    def _open_lsl(self) -> None:
        import pylsl

        for seg, name in zip(SEGMENTS, self.targets, strict=True):
            found = pylsl.resolve_byprop("name", name, 1, self.timeout)
            if not found:
                raise SensorError(f"imu: no LSL stream named '{name}' found within {self.timeout:g} s")
            info = found[0]
            if info.channel_count() not in (6, 9):
                raise SensorError(f"imu: LSL stream '{name}' has {info.channel_count()} channels, not 6 or 9")
            self.guards[seg].admit(f"{name}:{info.source_id() or info.uid()}")
            inlet = pylsl.StreamInlet(info, max_buflen=1, recover=bool(info.source_id()))
            inlet.open_stream(self.timeout)
            self._inlets.append((inlet, inlet.time_correction(self.timeout)))
            rate = info.nominal_srate()
            self.nominal_rate = min(rate, self.nominal_rate or rate) if rate > 0 else self.nominal_rate

    def _open_lines(self) -> None:
        if self.transport == "udp":
            import socket

            host, _, port = self.targets[0].rpartition(":")
            try:
                sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                sock.bind((host or "127.0.0.1", int(port)))
            except (OSError, ValueError) as exc:
                raise SensorError(f"imu: cannot bind udp {self.targets[0]} ({exc})") from None
            sock.settimeout(0.05)
            self._link = sock
            self.address = sock.getsockname()
        else:
            import serial

            try:
                self._link = serial.serial_for_url(self.targets[0], baudrate=115200, timeout=0.05)
            except (serial.SerialException, ValueError, OSError) as exc:
                raise SensorError(f"imu: cannot open {self.targets[0]} ({exc})") from None
        self._thread = threading.Thread(target=self._read_lines, name="fesknee-imu", daemon=True)
        self._thread.start()

    def _read_lines(self) -> None:
        buf = b""
        link = self._link
        assert link is not None
        while not self._done.is_set():
            try:
                if self.transport == "udp":
                    data, sender = link.recvfrom(65536)
                    chunks, source = [data], str(sender[0])
                else:
                    data = link.read(link.in_waiting or 1)
                    buf += data
                    *chunks, buf = buf.split(b"\n")
                    buf = buf[-4096:]  # a line longer than this is garbage
                    source = None
            except TimeoutError:
                continue
            except Exception:  # noqa: BLE001 -- the link went away: the loop sees stale samples
                self.event("sensor:imu_link_error")
                return
            arrival = time.monotonic()
            for line in chunks:
                self._take_line(line, arrival, source)

    def _take_line(self, line: bytes, arrival: float, source: str | None) -> None:
        if not line.strip():
            return
        fields = line.decode("ascii", errors="replace").strip().split(",")
        try:
            segment = fields[0].strip().lower()
            stamp = float(fields[1])
            values = np.array([float(v) for v in fields[2:]])
            if segment not in SEGMENTS or len(values) not in (6, 9) or not math.isfinite(stamp):
                raise ValueError(line)
        except (ValueError, IndexError):
            self.bad += 1
            self.event("sensor:bad_line")
            return
        if not self.guards[segment].admit(source):
            return
        with self._lock:
            self._clock.learn(stamp, arrival)
            self._raw.append((self._clock(stamp, arrival), segment, stamp, values))
            if len(self._raw) > 100_000:
                del self._raw[:1000]

    def _pull_lsl(self) -> list[tuple[float, str, float, np.ndarray]]:
        out = []
        for seg, (inlet, corr) in zip(SEGMENTS, self._inlets, strict=True):
            try:
                chunk, stamps = inlet.pull_chunk(timeout=0.0)
            except Exception:  # noqa: BLE001 -- pylsl's LostError: the loop sees stale samples
                continue
            arrival = time.monotonic()
            out += [
                (min(ts + corr, arrival), seg, ts, np.asarray(row, dtype=float))
                for row, ts in zip(chunk, stamps, strict=True)
            ]
        return out

    # -- the sensor interface ------------------------------------------------------------------------

    def poll(self) -> list[Sample]:
        """The knee-angle samples of the IMU samples that arrived since the last call, in time order."""
        if self.transport == "lsl":
            raw = self._pull_lsl()
        else:
            with self._lock:
                raw, self._raw = self._raw, []
        return list(self._fuse(sorted(raw, key=lambda r: r[0])))

    def _fuse(self, raw: Iterable[tuple[float, str, float, np.ndarray]]) -> Iterable[Sample]:
        for t, seg, stamp, v in raw:
            self.received[seg] += 1
            mag = v[6:9] if len(v) == 9 else None
            angle = self.fusion.update(seg, t, v[0:3], v[3:6], mag)
            if angle is not None:
                yield Sample(t, angle, stamp)

    def drain_events(self) -> list[str]:
        """The events noted since the last call (the source guard's too)."""
        return super().drain_events() + [e for g in self.guards.values() for e in g.drain_events()]

    def close(self) -> None:
        """Stop reading and close the streams."""
        self._done.set()
        if self._thread is not None:
            self._thread.join(timeout=1.0)
        if self._link is not None:
            self._link.close()
        for inlet, _ in self._inlets:
            with contextlib.suppress(Exception):  # closing a lost inlet
                inlet.close_stream()
        self._inlets = []


_AXES = {"x": (0, 1), "y": (1, 1), "z": (2, 1), "-x": (0, -1), "-y": (1, -1), "-z": (2, -1)}


def from_spec(target: str, axis: str = "y", gain: str = "0.5", pair_ms: str = "50", timeout: str = "5"):
    """``imu:lsl:THIGH,SHANK`` / ``imu:udp:[HOST:]PORT`` / ``imu:serial:PORT``,
    ``?axis=y&gain=0.5&pair_ms=50&timeout=5``."""
    transport, _, rest = target.partition(":")
    if axis not in _AXES:
        raise ValueError(f"imu sensor: axis must be one of {', '.join(_AXES)}, got '{axis}'")
    try:
        g, pair, tmo = float(gain), float(pair_ms) / 1e3, float(timeout)
    except ValueError:
        raise ValueError("imu sensor: gain, pair_ms and timeout must be numbers") from None
    ax, sign = _AXES[axis]
    targets = tuple(x.strip() for x in rest.split(",")) if transport == "lsl" else (rest,)
    return IMUSensor(transport, targets, KneeFusion(ax, sign, g, pair), tmo, spec=f"imu:{target}")
