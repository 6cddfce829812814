"""Sensor calibration: the sensor's zero, sign and scale mapped to fesknee's flexion angle.

Two still postures give two (raw value, angle) points: the knee at rest (shank hanging, 90 deg by
default) and at full extension (0 deg). The map is linear, ``theta_deg = rest_deg + (raw -
raw_rest) * (extension_deg - rest_deg) / (raw_extension - raw_rest)``: a sensor counting the
other way round gets a negative scale, one in radians or counts a scale other than 1.
:func:`calibrate` runs the procedure on an open sensor (``fesknee calibrate --sensor ...``), and
:class:`Calibration` is the JSON file that ``fesknee run --calibration FILE`` applies.

A file cannot lie: every check of the procedure is made again whenever a calibration is built or
loaded -- the two postures separated by :data:`MIN_SEPARATION_SD` noise standard deviations, from at
least :data:`MIN_SAMPLES` samples each, the scale within :data:`SCALE_RANGE_DEG_PER_UNIT` -- and
:meth:`Calibration.check_sensor` refuses a calibration made on another sensor than the run's.

Examples
--------
>>> c = Calibration(sensor="serial:/dev/ttyUSB0", raw_rest=0.1, raw_extension=1.6, rest_sd=0.01,
...                 extension_sd=0.01, samples=200)
>>> round(c.to_deg(0.1), 6), round(c.to_deg(1.6), 6), round(c.scale_deg_per_unit, 3)
(90.0, 0.0, -60.0)
>>> Calibration(sensor="udp:9000", raw_rest=0.0, raw_extension=1e300, rest_sd=0.0, extension_sd=0.0, samples=200)
Traceback (most recent call last):
...
pydantic_core._pydantic_core.ValidationError: 1 validation error for Calibration
  Value error, the scale is 9e-299 deg per sensor unit, outside the physical range [1e-06, 1000] ...
"""

from __future__ import annotations

import json
import math
import statistics
import time
from collections.abc import Callable
from datetime import UTC, datetime
from pathlib import Path

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

__all__ = [
    "Calibration",
    "load_calibration",
    "calibrate",
    "MIN_SEPARATION_SD",
    "MIN_SAMPLES",
    "SCALE_RANGE_DEG_PER_UNIT",
    "same_sensor",
]

MIN_SEPARATION_SD = 10.0
"""The two postures' mean raw values must differ by this many standard deviations of the noise."""

MIN_SAMPLES = 5
"""Samples averaged per posture, at least (the noise figures are estimated from them)."""

SCALE_RANGE_DEG_PER_UNIT = (1e-6, 1e3)
"""Allowed magnitude of the scale [deg per sensor unit]: from a count of a 28-bit encoder (1.3e-6 deg)
to a sensor counting in revolutions (360 deg); radians are 57.3, a potentiometer about 60 deg/V.
Outside it the map is not a sensor's: ``raw_extension = 1e300`` would map every reading to the rest
angle."""

MAX_CALIBRATION_BYTES = 1 << 16
"""Largest calibration file read [bytes] (one is about 400 bytes)."""


class Calibration(BaseModel):
    """A two-point calibration (see the module docstring); frozen and validated."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    sensor: str = Field(max_length=1000, description="the sensor spec it was measured on")
    raw_rest: float = Field(description="mean raw value with the knee at rest [sensor unit]")
    raw_extension: float = Field(description="mean raw value at full extension [sensor unit]")
    rest_deg: float = Field(90.0, ge=30.0, le=150.0, description="knee angle at rest [deg]")
    extension_deg: float = Field(0.0, ge=-20.0, le=30.0, description="knee angle at full extension [deg]")
    rest_sd: float = Field(ge=0.0, description="sd of the raw value at rest [sensor unit]")
    extension_sd: float = Field(ge=0.0, description="sd of the raw value at full extension [sensor unit]")
    samples: int = Field(ge=MIN_SAMPLES, description="samples averaged per posture")
    created: str = Field("", max_length=100, description="UTC time of the calibration (ISO 8601)")

    @model_validator(mode="after")
    def _usable(self) -> Calibration:
        for name in ("raw_rest", "raw_extension", "rest_sd", "extension_sd"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"{name} must be a finite number")
        if self.raw_rest == self.raw_extension:
            raise ValueError("raw_rest and raw_extension are equal: the sensor did not move between the postures")
        if abs(self.rest_deg - self.extension_deg) < 30.0:
            raise ValueError("rest_deg and extension_deg must be at least 30 deg apart")
        lo, hi = SCALE_RANGE_DEG_PER_UNIT
        scale = abs(self.scale_deg_per_unit)
        if not (lo <= scale <= hi):
            raise ValueError(
                f"the scale is {scale:.3g} deg per sensor unit, outside the physical range [{lo:g}, {hi:g}] "
                "(raw_rest and raw_extension are not two readings of one sensor)"
            )
        noise = max(self.rest_sd, self.extension_sd)
        if abs(self.raw_extension - self.raw_rest) < MIN_SEPARATION_SD * noise:
            raise ValueError(
                f"rest ({self.raw_rest:.4g}) and extension ({self.raw_extension:.4g}) differ by less than "
                f"{MIN_SEPARATION_SD:g} noise sd ({noise:.3g}): the postures are not told apart by this sensor"
            )
        return self

    def check_sensor(self, spec: str) -> None:
        """:class:`ValueError` unless ``spec`` is the sensor this calibration was measured on (the same
        scheme, target and options; the supervisor's options do not count, :func:`same_sensor`)."""
        if not same_sensor(self.sensor, spec):
            raise ValueError(
                f"the calibration was measured on the sensor '{self.sensor}', not on '{spec}': a calibration "
                f"holds only for its sensor; calibrate this one (fesknee calibrate --sensor '{spec}')"
            )

    @property
    def scale_deg_per_unit(self) -> float:
        """Degrees per raw unit (negative: the sensor counts against flexion)."""
        return (self.extension_deg - self.rest_deg) / (self.raw_extension - self.raw_rest)

    def to_deg(self, raw: float) -> float:
        """The raw value as a fesknee flexion angle [deg]."""
        return self.rest_deg + (float(raw) - self.raw_rest) * self.scale_deg_per_unit

    def write(self, path: str | Path) -> Path:
        """Write the calibration as JSON (a temporary file, then renamed)."""
        path = Path(path)
        tmp = path.with_name(f".{path.name}.tmp")
        tmp.write_text(json.dumps(self.model_dump(), indent=2) + "\n")
        tmp.replace(path)
        return path


def same_sensor(a: str, b: str) -> bool:
    """True when the specs ``a`` and ``b`` name the same sensor: scheme, target and options equal, in any
    order of the options, without the supervisor's (``max_sample_age_ms``, ``frozen_s``).

    Examples
    --------
    >>> same_sensor("serial:/dev/ttyUSB0?baud=9600&column=1", "serial:/dev/ttyUSB0?column=1&baud=9600&frozen_s=2")
    True
    >>> same_sensor("lsl:knee-A", "lsl:knee-B"), same_sensor("udp:9000?column=0", "udp:9000?column=1")
    (False, False)
    """
    from .sensors import COMMON_OPTIONS, parse_spec

    def key(spec: str) -> tuple:
        scheme, target, options = parse_spec(spec)
        return scheme, target.strip(), sorted((k, v) for k, v in options.items() if k not in COMMON_OPTIONS)

    try:
        return key(a) == key(b)
    except ValueError:
        return False


def load_calibration(path: str | Path) -> Calibration:
    """Read a calibration file; :class:`ValueError` naming the file and the field when it is wrong (every
    check of :class:`Calibration` is made again: a file is not trusted for having been written)."""
    from ..files import InputFileError, read_json_file

    path = Path(path)
    try:
        data = read_json_file(path, what="calibration", max_bytes=MAX_CALIBRATION_BYTES, max_depth=4)
    except InputFileError as exc:
        raise ValueError(f"calibration file {exc}") from None
    if not isinstance(data, dict):
        raise ValueError(f"calibration file {path}: not a calibration (a JSON object of fields is expected)")
    try:
        return Calibration.model_validate(data)
    except ValidationError as exc:
        errs = "; ".join(f"{'.'.join(map(str, e['loc'])) or 'file'}: {e['msg']}" for e in exc.errors())
        raise ValueError(f"calibration file {path}: {errs}") from None


def _hold(sensor, seconds: float, what: str) -> tuple[float, float, int]:
    """Mean, sd and count of the raw values over ``seconds`` (after the first tenth, settling)."""
    values: list[float] = []
    start = time.monotonic()
    settle = start + 0.1 * seconds
    while time.monotonic() - start < seconds:
        for s in sensor.poll():
            if s.time >= settle and math.isfinite(s.value):
                values.append(float(s.value))
        time.sleep(0.005)
    if len(values) < MIN_SAMPLES:
        raise ValueError(f"calibration: only {len(values)} sample(s) from the sensor during the {what} posture")
    return statistics.fmean(values), statistics.pstdev(values), len(values)


def calibrate(
    sensor,
    spec: str,
    confirm: Callable[[str], None],
    seconds: float = 2.0,
    rest_deg: float = 90.0,
    extension_deg: float = 0.0,
) -> Calibration:
    """Run the two-posture procedure on an open stream sensor.

    Parameters
    ----------
    sensor : an open :class:`~fesknee.lab.sensors.base.StreamSensor` (its raw samples are used)
    spec : its spec (kept in the file)
    confirm : called with the instruction for each posture; returns when the operator is ready
    seconds : averaging time per posture [s]
    rest_deg, extension_deg : the postures' knee angles [deg]

    Raises
    ------
    ValueError
        too few samples, a leg that moved (the postures not separated by
        :data:`MIN_SEPARATION_SD` noise sd), or a degenerate map.
    """
    if not (math.isfinite(seconds) and 0.2 <= seconds <= 60):
        raise ValueError(f"calibration: the averaging time must be within [0.2, 60] s, got {seconds}")
    confirm(f"rest: let the shank hang still at rest ({rest_deg:g} deg)")
    sensor.poll()
    r_mean, r_sd, n1 = _hold(sensor, seconds, "rest")
    confirm(f"extension: hold the knee fully extended ({extension_deg:g} deg)")
    sensor.poll()
    e_mean, e_sd, n2 = _hold(sensor, seconds, "extension")
    noise = max(r_sd, e_sd, 1e-12)
    if abs(e_mean - r_mean) < MIN_SEPARATION_SD * noise:
        raise ValueError(
            f"calibration: rest ({r_mean:.4g}) and extension ({e_mean:.4g}) differ by less than "
            f"{MIN_SEPARATION_SD:g} noise sd ({noise:.3g}): "
            "did the knee move between the postures, and stay still in each?"
        )
    try:
        return Calibration(
            sensor=spec,
            raw_rest=r_mean,
            raw_extension=e_mean,
            rest_deg=rest_deg,
            extension_deg=extension_deg,
            rest_sd=r_sd,
            extension_sd=e_sd,
            samples=min(n1, n2),
            created=datetime.now(UTC).isoformat(timespec="seconds"),
        )
    except ValidationError as exc:
        raise ValueError(f"calibration: {exc.errors()[0]['msg']}") from None
