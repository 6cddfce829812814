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

A file states its unit, or it is not read as an angle: a CSV column's name ends in ``_deg`` or
``_rad`` (``theta_deg``, ``knee_rad``, or ``[deg]``/``[rad]``), an XDF channel carries its ``unit``
(``degrees``, ``radians``; any other unit -- counts, volts -- is a raw value that needs a
calibration), a C3D's angle is computed in degrees; ``?unit=deg|rad|raw`` states it for a file
that does not (a stated unit it contradicts is refused). Radians are converted to degrees; a raw or
unstated unit is refused by ``fesknee run`` unless a calibration maps it (:attr:`ReplaySensor.unit`).
"""

from __future__ import annotations

import logging
import math
import time
from pathlib import Path

import numpy as np

from .base import Sample, SensorError, StreamSensor

__all__ = ["ReplaySensor", "load_angle", "load_replay", "unit_of_name", "from_spec", "UNITS", "MAX_REPLAY_BYTES"]

UNITS = ("deg", "rad", "raw")
"""Units a replayed value may have: degrees, radians, or the sensor's raw unit (calibrated)."""

MAX_REPLAY_BYTES = 1 << 30
"""Largest replay file read [bytes] (1 GiB: an hour of a 1 kHz goniometer in CSV is about 60 MB)."""

_UNIT_WORDS = {
    "deg": "deg",
    "degree": "deg",
    "degrees": "deg",
    "°": "deg",
    "rad": "rad",
    "radian": "rad",
    "radians": "rad",
}


def unit_of_name(name: str) -> str | None:
    """The unit a column's name states (``deg`` or ``rad``), or ``None``.

    Examples
    --------
    >>> unit_of_name("theta_deg"), unit_of_name("Knee [rad]"), unit_of_name("theta")
    ('deg', 'rad', None)
    """
    n = str(name).strip().lower()
    for word, unit in _UNIT_WORDS.items():
        if n.endswith((f"_{word}", f"[{word}]", f"({word})", f" {word}")):
            return unit
    return None


def _xdf_unit(stream: dict, channel: int) -> str | None:
    """The unit the XDF stream's header gives its channel (``deg``, ``rad``, ``raw`` for any other), or None."""
    try:
        ch = stream["info"]["desc"][0]["channels"][0]["channel"][channel]
        text = str((ch.get("unit") or [""])[0]).strip().lower()
    except (KeyError, IndexError, TypeError, AttributeError):
        return None
    if not text:
        return None
    return _UNIT_WORDS.get(text, "raw")


def load_angle(path: str | Path, **options) -> tuple[np.ndarray, np.ndarray]:
    """(time [s], value) of the file (see the module docstring); :class:`SensorError` when unusable."""
    t, v, _ = load_replay(path, **options)
    return t, v


def load_replay(path: str | Path, **options) -> tuple[np.ndarray, np.ndarray, str | None]:
    """(time [s], value, unit) of the file: the unit the file states (:data:`UNITS`; ``?unit=`` for one
    that states none), ``None`` when neither says; :class:`SensorError` when unusable or contradictory."""
    path = Path(path)
    if not path.is_file():
        raise SensorError(f"replay: {path}: no such file")
    if path.stat().st_size > MAX_REPLAY_BYTES:
        raise SensorError(f"replay: {path}: larger than {MAX_REPLAY_BYTES >> 20} MiB")
    asked = options.get("unit")
    if asked is not None and asked not in UNITS:
        raise SensorError(f"replay: ?unit= must be one of {', '.join(UNITS)}, got '{asked}'")
    stated: str | None = None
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
        stated = "deg"  # the knee angle computed from the markers
    elif suffix in (".csv", ".txt"):
        from ...files import read_csv

        try:
            df = read_csv(path, "replay file", max_bytes=MAX_REPLAY_BYTES, error=SensorError)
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
        stated = unit_of_name(col)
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
        stated = _xdf_unit(s, ch)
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
    if asked is not None and stated is not None and asked != stated:
        raise SensorError(f"replay: {path}: the file states its unit as {stated}, not ?unit={asked}")
    return t, v, stated or asked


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

    def __init__(self, time_s, value, calibration=None, spec: str = "replay", unit: str | None = "deg"):
        super().__init__(calibration, spec)
        if unit not in (*UNITS, None):
            raise ValueError(f"replay: unit must be one of {', '.join(UNITS)} or None, got {unit!r}")
        self.time = np.asarray(time_s, dtype=float) - float(time_s[0])
        self.value = np.asarray(value, dtype=float)
        self.unit = unit
        self._next = 0

    def degrees(self, value: float) -> float:
        """A replayed value in fesknee flexion degrees: through the calibration when there is one
        (it was measured on these values), else from the file's unit (radians converted)."""
        if self.calibration is not None:
            return self.calibration.to_deg(value)
        if self.unit == "rad":
            return math.degrees(float(value))
        if self.unit == "deg":
            return float(value)
        raise ValueError(f"{self.spec}: values in an unstated or raw unit need a calibration")

    def unit_problem(self) -> str | None:
        """Why these values cannot be read as an angle without a calibration (``None``: they can)."""
        if self.calibration is not None or self.unit in ("deg", "rad"):
            return None
        if self.unit == "raw":
            return (
                f"{self.spec}: the file's values are in the sensor's own unit, not an angle: give --calibration "
                "(fesknee calibrate) or ?unit=deg|rad if they are degrees or radians"
            )
        return (
            f"{self.spec}: the file does not state the unit of its values: name the column *_deg or *_rad, "
            "or give ?unit=deg|rad (or ?unit=raw with --calibration)"
        )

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
    ``?stream=NAME&type=TYPE&channel=0`` (XDF); ``&unit=deg|rad|raw`` for a file that states none."""
    allowed = {"markers", "column", "stream", "type", "channel", "unit"}
    unknown = sorted(set(options) - allowed)
    if unknown:
        raise ValueError(f"replay sensor: unknown option(s) {unknown}; options: {', '.join(sorted(allowed))}")
    t, v, unit = load_replay(target, **options)
    if not np.any(np.isfinite(v)):
        raise SensorError(f"replay: {target}: the angle has no finite value")
    return ReplaySensor(t, v, spec=f"replay:{target}", unit=unit)
