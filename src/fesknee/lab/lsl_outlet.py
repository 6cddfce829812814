"""The run as an LSL stream: each period's angle, reference and stimulation (``run --lsl-outlet NAME``).

:class:`LSLOutlet` is an observer of :func:`~fesknee.lab.realtime.run_realtime` publishing
:data:`CHANNELS` once per period (type ``FES``, nominal rate 1/period, channel labels and units in
the stream's description), time-stamped on the loop's clock (LSL's ``local_clock`` is the same
monotonic clock), so that the lab's recorder (LabRecorder) stores the run beside EMG and motion
capture -- and so that a simulated knee in another process can follow the commands
(:mod:`fesknee.lab.knee_stream`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from .period import PeriodRecord, columns_of

__all__ = ["LSLOutlet", "CHANNELS"]

CHANNELS = (
    ("theta_deg", "deg"),
    ("theta_ref_deg", "deg"),
    ("q_current_mA", "mA"),
    ("q_pulse_width_us", "us"),
    ("q_frequency_Hz", "Hz"),
    ("h_current_mA", "mA"),
    ("h_pulse_width_us", "us"),
    ("h_frequency_Hz", "Hz"),
    ("info_fallback", ""),
)
"""The published channels: (recording column, unit)."""


class LSLOutlet:
    """Publishes each period (see the module docstring).

    Parameters
    ----------
    name : the stream's name
    period : the loop's period [s]
    epoch : set by :meth:`sync` (the loop's clock value of run time 0)
    """

    def __init__(self, name: str, period: float, source_id: str | None = None):
        import pylsl

        if not name or not isinstance(name, str):
            raise ValueError("--lsl-outlet needs a stream name")
        info = pylsl.StreamInfo(name, "FES", len(CHANNELS), 1.0 / period, "double64", source_id or f"fesknee-{name}")
        chans = info.desc().append_child("channels")
        for label, unit in CHANNELS:
            ch = chans.append_child("channel")
            ch.append_child_value("label", label)
            ch.append_child_value("unit", unit)
        info.desc().append_child_value("manufacturer", "fesknee")
        self._outlet = pylsl.StreamOutlet(info)
        self.epoch = 0.0
        self.name = name

    def sync(self, epoch: float) -> None:
        """Run time 0 is ``epoch`` on the monotonic clock [s]."""
        self.epoch = epoch

    def __call__(self, record: PeriodRecord | Mapping[str, Any]) -> None:
        """Publish one period (a :class:`~fesknee.lab.period.PeriodRecord`, or its columns)."""
        row = columns_of(record)
        values = []
        for k, _ in CHANNELS:
            v = row.get(k, math.nan)
            values.append(float(v) if isinstance(v, (int, float)) else math.nan)
        self._outlet.push_sample(values, self.epoch + row.get("t_s", 0.0))

    def close(self) -> None:
        """Withdraw the stream."""
        del self._outlet
