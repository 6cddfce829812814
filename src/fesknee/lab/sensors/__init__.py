"""Sensors by spec: ``make_sensor("lsl:knee?channel=0")``, and the ``fesknee.sensors`` entry points.

A spec is ``SCHEME[:TARGET][?KEY=VALUE&...]``; the scheme names a factory
``factory(target, **options) -> sensor`` (options are strings; unknown ones raise). Shipped:

=============  =================================================================================
``virtual``    the simulated knee (:class:`~fesknee.simulation.virtual.VirtualDevice`)
``lsl``        ``lsl:NAME?type=..&channel=0`` -- :mod:`~fesknee.lab.sensors.lsl`
``serial``     ``serial:PORT?baud=..&column=..&sep=..`` -- :mod:`~fesknee.lab.sensors.serial_line`
``udp``        ``udp:[HOST:]PORT?column=..`` -- :mod:`~fesknee.lab.sensors.udp`
``replay``     ``replay:FILE`` (.c3d, .csv, .xdf) -- :mod:`~fesknee.lab.sensors.replay`
``imu``        ``imu:lsl:THIGH,SHANK`` (or serial/udp) -- two IMUs, :mod:`~fesknee.lab.sensors.imu`
=============  =================================================================================

Every scheme also takes the supervisor's options :data:`COMMON_OPTIONS`: ``max_sample_age_ms``
(how old the newest sample may be, :mod:`fesknee.safety.sensor`; default 3 periods) and
``frozen_s`` (seconds of bit-identical values that are a frozen sensor, or ``off`` for a noise-free
one; default per scheme, :data:`~fesknee.safety.sensor.FROZEN_S`); :func:`make_sensor` sets them on
the sensor as ``max_sample_age_ms`` and ``frozen_s`` (``None``: the default).

A user's package adds a scheme with :func:`register_sensor` or the entry-point group
``fesknee.sensors`` (``scheme = "package.module:factory"``), like controllers
(:mod:`fesknee.control.registry`). The sensor interface is in :mod:`fesknee.lab.sensors.base`.

Examples
--------
>>> parse_spec("serial:/dev/ttyUSB0?baud=9600&column=2")
('serial', '/dev/ttyUSB0', {'baud': '9600', 'column': '2'})
>>> make_sensor("lsl:knee?chanel=1")
Traceback (most recent call last):
...
ValueError: sensor 'lsl' has no option(s) ['chanel']; options: ['channel', 'type', 'timeout', 'lost_after']
"""

from __future__ import annotations

import inspect
from collections.abc import Callable
from typing import Any
from urllib.parse import parse_qsl

from ..._plugins import Registry
from .base import LineFormat, Sample, SensorError, StreamSensor

__all__ = [
    "ENTRY_POINT_GROUP",
    "SENSORS",
    "register_sensor",
    "sensor_schemes",
    "parse_spec",
    "make_sensor",
    "Sample",
    "SensorError",
    "StreamSensor",
    "LineFormat",
    "COMMON_OPTIONS",
    "common_options",
]

COMMON_OPTIONS = ("max_sample_age_ms", "frozen_s")
"""Options every sensor spec takes (the supervisor's, not the factory's)."""

ENTRY_POINT_GROUP = "fesknee.sensors"
"""Entry-point group of users' sensors: ``scheme = "module:factory"``."""

_SHIPPED: dict[str, str] = {
    "virtual": "fesknee.lab.sensors:_virtual",
    "lsl": "fesknee.lab.sensors.lsl:from_spec",
    "serial": "fesknee.lab.sensors.serial_line:from_spec",
    "udp": "fesknee.lab.sensors.udp:from_spec",
    "replay": "fesknee.lab.sensors.replay:from_spec",
    "imu": "fesknee.lab.sensors.imu:from_spec",
}
SENSORS = Registry("sensor", ENTRY_POINT_GROUP, _SHIPPED)
"""The sensors' registry (:class:`fesknee._plugins.Registry`): scheme -> ``factory(target, **options)``."""


def _virtual(target: str = "", *, plant=None, theta0_deg: float = 90.0):
    """The simulated knee (``virtual``); ``plant`` is the run's subject."""
    from ...simulation.virtual import VirtualDevice

    if target:
        raise ValueError(f"sensor 'virtual' takes no target, got 'virtual:{target}'")
    if plant is None:
        raise ValueError("sensor 'virtual' needs the plant subject")
    return VirtualDevice(plant, theta0_deg=theta0_deg)


def register_sensor(scheme: str, factory: Callable[..., Any] | str, replace: bool = False) -> None:
    """Make ``factory(target, **options)`` available as sensor scheme ``scheme`` to every command
    (:data:`fesknee._plugins.NAME_RULE`)."""
    SENSORS.register(scheme, factory, replace)


def sensor_schemes() -> list[str]:
    """Every available scheme: the shipped ones, then users' (registered or entry points)."""
    return SENSORS.names()


def parse_spec(spec: str) -> tuple[str, str, dict[str, str]]:
    """``SCHEME[:TARGET][?K=V&...]`` as (scheme, target, options)."""
    if not isinstance(spec, str) or not spec.strip():
        raise ValueError("a sensor spec is SCHEME[:TARGET][?KEY=VALUE&...], e.g. lsl:knee or virtual")
    head, _, query = spec.strip().partition("?")
    scheme, _, target = head.partition(":")
    try:
        options = dict(parse_qsl(query, keep_blank_values=True, strict_parsing=bool(query)))
    except ValueError:
        raise ValueError(f"sensor '{spec}': options must be written ?KEY=VALUE&KEY=VALUE") from None
    return scheme.strip().lower(), target, options


def _factory(scheme: str) -> Callable[..., Any]:
    return SENSORS.load(scheme)


def common_options(options: dict[str, str]) -> dict[str, float | str | None]:
    """``max_sample_age_ms`` [ms] and ``frozen_s`` [s] (or ``"off"``) of a spec's options, checked;
    ``None`` for what is not given."""
    out: dict[str, float | str | None] = {}
    for name, unit, hi in (("max_sample_age_ms", "ms", 10_000.0), ("frozen_s", "s", 3600.0)):
        text = options.get(name)
        if text is None:
            out[name] = None
            continue
        if name == "frozen_s" and text.strip().lower() == "off":
            out[name] = "off"
            continue
        try:
            v = float(text)
        except ValueError:
            v = float("nan")
        if not (0 < v <= hi):
            off = " or off (a noise-free sensor)" if name == "frozen_s" else ""
            raise ValueError(f"sensor option {name} must be a number within (0, {hi:g}] {unit}{off}, got '{text}'")
        out[name] = v
    return out


def make_sensor(spec: str, **context):
    """The sensor of ``spec`` (not opened). ``context`` (e.g. ``plant``, ``theta0_deg``) is passed
    to the factories that take it; the :data:`COMMON_OPTIONS` are set on the sensor."""
    scheme, target, options = parse_spec(spec)
    common = common_options(options)
    options = {k: v for k, v in options.items() if k not in COMMON_OPTIONS}
    factory = _factory(scheme)
    params = inspect.signature(factory).parameters
    takes_any = any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params.values())
    named = [n for n, p in params.items() if p.kind is not inspect.Parameter.KEYWORD_ONLY][1:]
    unknown = [k for k in options if k not in named]
    if unknown and not takes_any:
        raise ValueError(f"sensor '{scheme}' has no option(s) {unknown}; options: {named}")
    extra = {k: v for k, v in context.items() if k in params and params[k].kind is inspect.Parameter.KEYWORD_ONLY}
    sensor = factory(target, **options, **extra)
    for k, v in common.items():
        try:
            setattr(sensor, k, v)
        except AttributeError:  # a user's sensor with __slots__: the defaults apply
            if v is not None:
                raise ValueError(
                    f"sensor '{scheme}' cannot take option {k} (its object has no attribute for it)"
                ) from None
    return sensor
