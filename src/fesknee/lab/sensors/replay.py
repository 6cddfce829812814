"""Replay sensor: a recorded knee angle played back at its own rate (``replay:FILE?...``).

:class:`ReplaySensor` releases sample i of the recording when ``time[i] - time[0]`` seconds of the
run have passed, so a session can be rehearsed on recorded data. Files:

* ``.c3d`` -- markers, the knee angle by :func:`fesknee.identification.pendulum.io.read_recording`
  (hip, knee and ankle labels with ``markers=HIP,KNEE,ANKLE``), in fesknee degrees;
* ``.csv`` -- a ``time`` column [s] and ``theta_deg`` (or the column named by ``column=``);
* ``.xdf`` -- the stream named ``stream=`` (or of type ``type=``), channel ``channel=``, read with
  pyxdf (clocks synchronised, time stamps dejittered: its defaults); its values are the sensor's
  raw values (give a calibration unless they are degrees). A file damaged inside a chunk, or whose
  stream footer counts other samples than it holds, is refused; one cut between chunks (a recorder
  that crashed) reads as the shorter recording it is.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path

import numpy as np

from .base import Sample, SensorError, StreamSensor

__all__ = ["ReplaySensor", "load_angle", "from_spec"]


def load_angle(path: str | Path, **options) -> tuple[np.ndarray, np.ndarray]:
    """(time [s], value) of the file (see the module docstring); :class:`SensorError` when unusable."""
    path = Path(path)
    if not path.is_file():
        raise SensorError(f"replay: {path}: no such file")
    suffix = path.suffix.lower()
    if suffix == ".c3d":
        from ...identification.io import InputError
        from ...identification.pendulum.io import DEFAULT_MARKERS, read_recording

        markers = options.get("markers")
        try:
            rec = read_recording(path, markers.split(",") if markers else DEFAULT_MARKERS)
        except InputError as exc:
            raise SensorError(f"replay: {exc}") from None
        t, v = np.asarray(rec.time, float), np.asarray(rec.theta_deg, float)
    elif suffix in (".csv", ".txt"):
        from ...files import read_csv

        try:
            df = read_csv(path, "replay file", error=SensorError)
        except SensorError as exc:
            raise SensorError(f"replay: {exc}") from None
        col = options.get("column", "theta_deg")
        for need in ("time", col):
            if need not in df.columns:
                raise SensorError(f"replay: {path}: no '{need}' column (columns: {', '.join(map(str, df.columns))})")
        try:
            t, v = df["time"].to_numpy(float), df[col].to_numpy(float)
        except ValueError:
            raise SensorError(f"replay: {path}: columns 'time' and '{col}' must be numbers") from None
    elif suffix == ".xdf":
        import pyxdf

        want_name, want_type = options.get("stream"), options.get("type")
        errors = _Errors()
        log = logging.getLogger("pyxdf")
        log.addHandler(errors)
        try:
            streams, _ = pyxdf.load_xdf(str(path))
        except Exception as exc:  # noqa: BLE001 -- pyxdf raises plain exceptions on bad files
            raise SensorError(f"replay: {path}: not a readable XDF file ({exc})") from None
        finally:
            log.removeHandler(errors)
        if errors.messages:  # pyxdf skips a corrupt chunk (a file cut inside one) with an error
            raise SensorError(f"replay: {path}: the XDF file is damaged ({errors.messages[0]})")

        def field(s, k):
            return (s["info"].get(k) or [""])[0]

        match = [
            s
            for s in streams
            if (not want_name or field(s, "name") == want_name) and (not want_type or field(s, "type") == want_type)
        ]
        names = ", ".join(f"{field(s, 'name')} ({field(s, 'type')})" for s in streams) or "none"
        if len(match) != 1:
            how = "no" if not match else "more than one"
            raise SensorError(
                f"replay: {path}: {how} stream matches stream={want_name} type={want_type} (streams: {names})"
            )
        s = match[0]
        data = np.asarray(s["time_series"], dtype=float)
        ch = int(options.get("channel", 0))
        if data.ndim != 2 or not 0 <= ch < data.shape[1]:
            raise SensorError(f"replay: {path}: stream '{field(s, 'name')}' has no channel {ch}")
        t, v = np.asarray(s["time_stamps"], float), data[:, ch]
        footer = s.get("footer") or {}
        count = ((footer.get("info") or {}).get("sample_count") or [None])[0]
        if count is not None and int(count) != len(t):
            raise SensorError(
                f"replay: {path}: stream '{field(s, 'name')}' has {len(t)} samples, its footer says {count}"
            )
    else:
        raise SensorError(f"replay: {path}: unknown file type '{suffix}' (give a .c3d, .csv or .xdf file)")
    if len(t) < 2 or not np.all(np.isfinite(t)) or not np.all(np.diff(t) > 0):
        raise SensorError(
            f"replay: {path}: the time column must be finite and strictly increasing (2 samples at least)"
        )
    return t, v


class _Errors(logging.Handler):
    """Collects the errors pyxdf logs while it reads a file."""

    def __init__(self):
        super().__init__(logging.ERROR)
        self.messages: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.messages.append(record.getMessage())


class ReplaySensor(StreamSensor):
    """A recording played back on the run's clock (see the module docstring).

    Parameters
    ----------
    time, value : the recording (time [s] strictly increasing, values)
    calibration, spec : see :class:`~fesknee.lab.sensors.base.StreamSensor`
    """

    name = "replay"

    def __init__(self, time_s, value, calibration=None, spec: str = "replay"):
        super().__init__(calibration, spec)
        self.time = np.asarray(time_s, dtype=float) - float(time_s[0])
        self.value = np.asarray(value, dtype=float)
        self._next = 0

    @property
    def duration(self) -> float:
        """Length of the recording [s]."""
        return float(self.time[-1])

    def sync(self, epoch: float) -> None:
        """Playback starts at ``epoch`` (run time 0)."""
        super().sync(epoch)
        self._next = 0

    def poll(self) -> list[Sample]:
        """The samples whose time has come since the last call."""
        now = time.monotonic() - self.epoch
        end = int(np.searchsorted(self.time, now, side="right"))
        if end <= self._next:
            return []
        out = [
            Sample(self.epoch + self.time[i], float(self.value[i]), float(self.time[i])) for i in range(self._next, end)
        ]
        self._next = end
        return out

    def peek(self):
        """The recording's first sample (before the run)."""
        return self._measure(0.0, Sample(self.epoch, float(self.value[0]), 0.0))

    def wait_for_sample(self, timeout: float) -> bool:
        """A recording always has its first sample."""
        return True


def from_spec(target: str, **options):
    """``replay:FILE?markers=HIP,KNEE,ANKLE`` (C3D), ``?column=NAME`` (CSV),
    ``?stream=NAME&type=TYPE&channel=0`` (XDF)."""
    allowed = {"markers", "column", "stream", "type", "channel"}
    unknown = sorted(set(options) - allowed)
    if unknown:
        raise ValueError(f"replay sensor: unknown option(s) {unknown}; options: {', '.join(sorted(allowed))}")
    t, v = load_angle(target, **options)
    if not np.any(np.isfinite(v)):
        raise SensorError(f"replay: {target}: the angle has no finite value")
    return ReplaySensor(t, v, spec=f"replay:{target}")
