"""Stimulated-muscle recordings: the CSV a dynamometer or a free-shank trial writes.

One row per sample, evenly spaced in time (the format is in ``docs/identification.md``)::

    time, quadriceps_current_mA, quadriceps_pulse_width_us, quadriceps_frequency_Hz,
          hamstrings_current_mA, hamstrings_pulse_width_us, hamstrings_frequency_Hz,
          theta_deg, torque_Nm

- the stimulation of each channel is the command **held from that row's time to the next row's**
  (a channel is on when its current, pulse width and frequency are all > 0; the first pulse of a
  train comes at once, the next ones every 1/f, as the plant sends them:
  :mod:`fesknee.simulation.plant`); a channel whose three columns are absent is off;
- ``theta_deg``: the knee flexion angle (0 full extension, about 90 hanging); constant for an
  isometric recording (the dynamometer's clamp), the measured angle for a free shank;
- ``torque_Nm``: present for an **isometric** recording -- the knee torque the stimulation produces,
  positive in extension (the quadriceps' direction), the dynamometer's reading at rest taken off
  (a constant offset left in is estimated); absent for a **free-shank** recording.

:func:`read_muscle_recording` checks all of it (:class:`~fesknee.identification.inputs.InputError` naming the file, the
column and the allowed range); :func:`muscle_csv` renders a recording (nothing is written here: the
CLI's all-or-nothing writer does that).

Examples
--------
>>> import numpy as np, tempfile, os
>>> t = np.arange(5) / 100.0
>>> stim = np.zeros((5, 2, 3)); stim[1:3, 0] = (50.0, 300.0, 40.0)
>>> rec = MuscleRecording(t, stim, np.full(5, 60.0), np.array([0.0, 0.0, 1.0, 2.0, 1.5]), "demo.csv")
>>> path = os.path.join(tempfile.mkdtemp(), "r.csv")
>>> with open(path, "w") as fh:
...     _ = fh.write(muscle_csv(rec))
>>> back = read_muscle_recording(path)
>>> back.protocol, back.rate, back.stimulated_channels()
('isometric', 100.0, ('quadriceps',))
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ...files import MAX_CSV_BYTES
from ..inputs import InputError

__all__ = [
    "CHANNELS",
    "STIM_COLUMNS",
    "STIM_RANGES",
    "MuscleRecording",
    "read_muscle_recording",
    "muscle_csv",
    "MAX_MUSCLE_CSV_BYTES",
    "ISOMETRIC_ANGLE_TOLERANCE_DEG",
]

CHANNELS = ("quadriceps", "hamstrings")
"""Stimulation channels, in the model's order."""

STIM_COLUMNS = ("current_mA", "pulse_width_us", "frequency_Hz")
"""Suffixes of each channel's three columns (``quadriceps_current_mA`` ...)."""

STIM_RANGES = {"current_mA": (0.0, 200.0), "pulse_width_us": (0.0, 1000.0), "frequency_Hz": (0.0, 200.0)}
"""Accepted values of the stimulation columns (0 = off; the subject schema's largest current is 200 mA)."""

THETA_RANGE_DEG = (-30.0, 180.0)
"""Accepted knee angles [deg] (the joint stops' schema ranges)."""

MAX_MUSCLE_CSV_BYTES = MAX_CSV_BYTES
"""Largest recording read [bytes]."""

ISOMETRIC_ANGLE_TOLERANCE_DEG = 0.5
"""An isometric recording's angle may vary by at most this much (a dynamometer's clamp) [deg]."""


@dataclass(frozen=True, eq=False)
class MuscleRecording:
    """A stimulated-muscle recording, checked.

    Attributes
    ----------
    time : (n,) evenly spaced [s]
    stim : (n, 2, 3) (quadriceps, hamstrings) x (mA, us, Hz), held from each row to the next
    theta_deg : (n,) knee flexion angle [deg]
    torque_Nm : (n,) knee torque of the stimulation, positive extending (isometric), or None (free shank)
    source : the file it was read from
    truth : for synthetic recordings, what made them (subject values, protocol, noise)
    """

    time: np.ndarray
    stim: np.ndarray
    theta_deg: np.ndarray
    torque_Nm: np.ndarray | None
    source: str = ""
    truth: dict = field(default_factory=dict)

    @property
    def protocol(self) -> str:
        """``"isometric"`` (a torque column) or ``"free-shank"`` (the angle only)."""
        return "isometric" if self.torque_Nm is not None else "free-shank"

    @property
    def rate(self) -> float:
        """Sampling rate [Hz]."""
        return float(round((len(self.time) - 1) / (self.time[-1] - self.time[0]), 6))

    def on(self) -> np.ndarray:
        """(n, 2) True where a channel sends pulses (current, pulse width and frequency > 0)."""
        return np.all(self.stim > 0, axis=2)

    def stimulated_channels(self) -> tuple[str, ...]:
        """The channels that are on in at least one row (the last row's command is never applied)."""
        on = self.on()[:-1]
        return tuple(c for i, c in enumerate(CHANNELS) if on[:, i].any())


def _column(df, path, name: str) -> np.ndarray:
    try:
        values = df[name].to_numpy(dtype=float)
    except ValueError:
        raise InputError(f"{path}: column '{name}' has non-numeric values") from None
    bad = ~np.isfinite(values)
    if bad.any():
        raise InputError(f"{path}: column '{name}' has a missing or infinite value (row {int(np.argmax(bad)) + 2})")
    return values


def _in_range(path, name: str, values: np.ndarray, lo: float, hi: float, unit: str) -> None:
    bad = (values < lo) | (values > hi)
    if bad.any():
        row = int(np.argmax(bad))
        raise InputError(
            f"{path}: column '{name}' is {values[row]:g} {unit} in row {row + 2} "
            f"(allowed: {lo:g} <= value <= {hi:g} {unit})"
        )


def read_muscle_recording(path: str | Path) -> MuscleRecording:
    """Read and check a stimulated-muscle recording (the format of the module docstring).

    Raises
    ------
    InputError
        not a regular file or too large, not CSV, a column missing or non-numeric, a value out of
        range, time not evenly spaced, an "isometric" angle that moves.
    FileNotFoundError
        no such file.
    """
    from ...files import read_csv
    from ..io import check_time

    path = Path(path)
    df = read_csv(path, "recording", MAX_MUSCLE_CSV_BYTES, InputError)
    df.columns = [str(c).strip() for c in df.columns]
    have = list(df.columns)
    missing = [c for c in ("time", "theta_deg") if c not in have]
    if missing:
        raise InputError(
            f"{path}: missing column(s) {', '.join(missing)} (a muscle recording has time, theta_deg, the "
            f"stimulation columns <channel>_current_mA, _pulse_width_us, _frequency_Hz and, isometric, torque_Nm; "
            f"columns: {', '.join(have) or 'none'})"
        )
    time = _column(df, path, "time")
    check_time(path, time)
    n = len(time)
    stim = np.zeros((n, 2, 3))
    found = []
    for c, channel in enumerate(CHANNELS):
        names = [f"{channel}_{s}" for s in STIM_COLUMNS]
        present = [nm for nm in names if nm in have]
        if not present:
            continue
        if len(present) != 3:
            absent = [nm for nm in names if nm not in have]
            raise InputError(f"{path}: channel {channel} lacks column(s) {', '.join(absent)} (give all three or none)")
        found.append(channel)
        for j, (nm, suffix) in enumerate(zip(names, STIM_COLUMNS, strict=True)):
            values = _column(df, path, nm)
            _in_range(path, nm, values, *STIM_RANGES[suffix], suffix.split("_")[-1])
            stim[:, c, j] = values
    if not found:
        raise InputError(
            f"{path}: no stimulation columns (expected quadriceps_current_mA, quadriceps_pulse_width_us, "
            f"quadriceps_frequency_Hz and/or the same for hamstrings)"
        )
    theta = _column(df, path, "theta_deg")
    _in_range(path, "theta_deg", theta, *THETA_RANGE_DEG, "deg")
    torque = _column(df, path, "torque_Nm") if "torque_Nm" in have else None
    if torque is not None:
        _in_range(path, "torque_Nm", torque, -1000.0, 1000.0, "N m")
        spread = float(np.ptp(theta))
        if spread > ISOMETRIC_ANGLE_TOLERANCE_DEG:
            raise InputError(
                f"{path}: an isometric recording (it has torque_Nm) holds the knee at one angle, but theta_deg "
                f"changes by {spread:.3g} deg (at most {ISOMETRIC_ANGLE_TOLERANCE_DEG:g}); record one angle per file, "
                "or drop torque_Nm for a free-shank trial"
            )
    return MuscleRecording(time, stim, theta, torque, str(path))


def muscle_csv(rec: MuscleRecording) -> str:
    """The CSV text of ``rec`` (time to 1e-9 s; stimulation, angle and torque with 9 significant digits)."""
    cols = [rec.time]
    names = ["time"]
    for c, channel in enumerate(CHANNELS):
        for j, suffix in enumerate(STIM_COLUMNS):
            names.append(f"{channel}_{suffix}")
            cols.append(rec.stim[:, c, j])
    names.append("theta_deg")
    cols.append(rec.theta_deg)
    if rec.torque_Nm is not None:
        names.append("torque_Nm")
        cols.append(rec.torque_Nm)
    lines = [",".join(names)]
    data = np.column_stack(cols)
    for row in data:
        lines.append(f"{row[0]:.9f}," + ",".join(f"{v:.9g}" for v in row[1:]))
    return "\n".join(lines) + "\n"
