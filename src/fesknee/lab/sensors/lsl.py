"""Lab Streaming Layer sensor: the knee angle from an LSL stream (``lsl:NAME?type=..&channel=..``).

:class:`LSLSensor` resolves the stream by name (and/or type), opens an inlet on it, takes channel
``channel`` of each sample, and maps the outlet's time stamps to the loop's clock with the inlet's
``time_correction`` (measured before the run, refreshed every ``correction_interval`` s by a
background thread; LSL's ``local_clock`` is the monotonic clock the loop runs on). A stream that
sends nothing for ``lost_after`` s (none pulled, none waiting in the inlet) is *lost* (event
``sensor:lsl_lost``; the supervisor already sees stale samples and falls back); the background thread
resolves it again and opens a new inlet (``sensor:lsl_reconnected``).

A stream is who it was: the sensor remembers the source id of the stream it first opened (its uid
when the outlet gives no source id) and reconnects only to a stream with the same one -- liblsl's own
recovery (``recover=True``) is used only when there is a source id, since without one it would take
any stream of the same name and type on the same host; any other stream of that name is refused
(``sensor:impostor``, once per stream; :class:`~fesknee.lab.sensors.base.SourceGuard`). Each pull takes
every sample waiting (a chunk read whole); time stamps are mapped by ``time_correction`` (LSL's
synchronisation of the outlet host's clock with this one's) and never later than their arrival (a
stamp from the future is not fresher than the pull that got it). A stream slower than the loop is fine
while it keeps the supervisor's sample age bound.

Examples
--------
>>> LSLSensor(name=None, type=None)
Traceback (most recent call last):
...
ValueError: lsl sensor: give the stream's name (lsl:NAME) or its type (lsl:?type=TYPE)
"""

from __future__ import annotations

import contextlib
import math
import threading
import time

from .base import Sample, SensorError, SourceGuard, StreamSensor

__all__ = ["LSLSensor", "from_spec"]


class LSLSensor(StreamSensor):
    """The knee angle from an LSL stream (see the module docstring).

    Parameters
    ----------
    name, type : the stream's name and/or content type
    channel : index of the angle channel (0-based)
    timeout : longest wait to resolve and open the stream [s]
    lost_after : no sample for this long is a lost stream [s]
    correction_interval : period of the time-correction refresh [s]
    calibration, spec : see :class:`~fesknee.lab.sensors.base.StreamSensor`
    """

    name = "lsl"

    def __init__(
        self,
        name: str | None,
        type: str | None = None,  # noqa: A002 -- LSL's own word
        channel: int = 0,
        timeout: float = 5.0,
        lost_after: float = 0.25,
        correction_interval: float = 2.0,
        calibration=None,
        spec: str = "",
    ):
        if not name and not type:
            raise ValueError("lsl sensor: give the stream's name (lsl:NAME) or its type (lsl:?type=TYPE)")
        if not (isinstance(channel, int) and channel >= 0):
            raise ValueError(f"lsl sensor: channel must be an integer >= 0, got {channel}")
        for what, v in (("timeout", timeout), ("lost_after", lost_after), ("correction_interval", correction_interval)):
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"lsl sensor: {what} must be > 0 s, got {v}")
        super().__init__(calibration, spec or f"lsl:{name or ''}")
        self.stream_name, self.stream_type, self.channel = name, type, channel
        self.timeout, self.lost_after, self.correction_interval = timeout, lost_after, correction_interval
        self.correction = 0.0
        self.nominal_rate: float | None = None
        self.lost = False
        self.guard = SourceGuard()
        self.source: dict[str, str] = {}
        self._inlet = None
        self._last_arrival = time.monotonic()
        self._done = threading.Event()
        self._thread: threading.Thread | None = None

    def _resolve(self, timeout: float):
        import pylsl

        if self.stream_name and self.stream_type:
            pred = f"name='{self.stream_name}' and type='{self.stream_type}'"
            found = pylsl.resolve_bypred(pred, 1, timeout)
        elif self.stream_name:
            found = pylsl.resolve_byprop("name", self.stream_name, 1, timeout)
        else:
            found = pylsl.resolve_byprop("type", self.stream_type, 1, timeout)
        return found

    def _open_inlet(self, info, timeout: float):
        import pylsl

        if self.channel >= info.channel_count():
            raise SensorError(
                f"lsl stream '{info.name()}' has {info.channel_count()} channel(s): "
                f"channel {self.channel} does not exist"
            )
        inlet = pylsl.StreamInlet(info, max_buflen=1, recover=bool(info.source_id()))
        inlet.open_stream(timeout)
        correction = inlet.time_correction(timeout)
        return inlet, correction

    @staticmethod
    def identity(info) -> str:
        """A stream's identity: ``source_id:ID``, or ``uid:UID`` for an outlet without a source id."""
        sid = info.source_id()
        return f"source_id:{sid}" if sid else f"uid:{info.uid()}"

    def open(self) -> None:
        """Resolve the stream, open an inlet and measure the time correction."""
        what = " and ".join(f"{k} '{v}'" for k, v in (("name", self.stream_name), ("type", self.stream_type)) if v)
        found = self._resolve(self.timeout)
        if not found:
            raise SensorError(f"no LSL stream with {what} found within {self.timeout:g} s")
        info = found[0]
        self.guard.admit(self.identity(info))
        self.source = {"name": info.name(), "source_id": info.source_id(), "uid": info.uid(), "host": info.hostname()}
        try:
            self._inlet, self.correction = self._open_inlet(info, self.timeout)
        except SensorError:
            raise
        except Exception as exc:  # noqa: BLE001 -- pylsl's TimeoutError, LostError
            raise SensorError(f"LSL stream with {what}: cannot open it ({type(exc).__name__}: {exc})") from None
        rate = info.nominal_srate()
        self.nominal_rate = float(rate) if rate > 0 else None
        self._last_arrival = time.monotonic()
        self._done.clear()
        self._thread = threading.Thread(target=self._background, name="fesknee-lsl-sensor", daemon=True)
        self._thread.start()

    def _background(self) -> None:
        """Refresh the time correction; re-resolve a lost stream."""
        next_correction = time.monotonic() + self.correction_interval
        while not self._done.wait(0.02):
            now = time.monotonic()
            if not self.lost and now - self._last_arrival > self.lost_after and not self._waiting():
                self.lost = True
                self.event("sensor:lsl_lost")
            if self.lost:
                try:
                    found = [i for i in self._resolve(0.2) if self.guard.admit(self.identity(i))]
                    if found:
                        inlet, corr = self._open_inlet(found[0], 1.0)
                        old, self._inlet, self.correction = self._inlet, inlet, corr
                        self._last_arrival = time.monotonic()
                        self.lost = False
                        self.event("sensor:lsl_reconnected")
                        if old is not None:
                            with contextlib.suppress(Exception):  # the old link is gone anyway
                                old.close_stream()
                except Exception:  # noqa: BLE001,S112 -- keep trying while the run lasts
                    continue
            elif now >= next_correction and self._inlet is not None:
                with contextlib.suppress(Exception):  # keep the last correction
                    self.correction = self._inlet.time_correction(0.1)
                next_correction = now + self.correction_interval

    def _waiting(self) -> bool:
        """Samples wait in the inlet: the stream is alive, the loop has not pulled them (a late
        period is not a lost stream)."""
        inlet = self._inlet
        try:
            return inlet is not None and inlet.samples_available() > 0
        except Exception:  # noqa: BLE001 -- a lost inlet
            return False

    def poll(self) -> list[Sample]:
        """The samples pulled since the last call (never blocks)."""
        inlet = self._inlet
        if inlet is None:
            return []
        try:
            chunk, stamps = inlet.pull_chunk(timeout=0.0)
        except Exception:  # noqa: BLE001 -- pylsl's LostError: the background thread reconnects
            self._last_arrival = -math.inf
            return []
        if not stamps:
            return []
        arrival = self._last_arrival = time.monotonic()
        c, ch = self.correction, self.channel
        return [Sample(min(ts + c, arrival), float(row[ch]), ts) for row, ts in zip(chunk, stamps, strict=True)]

    def drain_events(self) -> list[str]:
        """The events noted since the last call (the source guard's too)."""
        return super().drain_events() + self.guard.drain_events()

    def close(self) -> None:
        """Stop the background thread and close the inlet."""
        self._done.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        if self._inlet is not None:
            with contextlib.suppress(Exception):
                self._inlet.close_stream()
            self._inlet = None


def from_spec(target: str, channel: str = "0", type: str | None = None, timeout: str = "5", lost_after: str = "0.25"):  # noqa: A002
    """``lsl:NAME?type=TYPE&channel=0&timeout=5&lost_after=0.25`` (seconds)."""
    try:
        return LSLSensor(
            name=target or None,
            type=type,
            channel=int(channel),
            timeout=float(timeout),
            lost_after=float(lost_after),
            spec=f"lsl:{target}",
        )
    except ValueError as exc:
        raise ValueError(str(exc).replace("invalid literal", "lsl sensor: not a number")) from None
