"""Reading and writing pendulum-test recordings: C3D (ezc3d) and CSV.

Accepted inputs:

- a C3D file (Vicon-style: ``POINT:LABELS``, ``POINT:RATE``, ``POINT:UNITS``,
  usually millimetres; a marker lost in a frame is NaN, or zeros with a negative
  residual as Vicon writes it);
- a CSV file with a ``time`` column [s] and ``<LABEL>_x, <LABEL>_y, <LABEL>_z``
  columns for each marker;
- a CSV file with ``time`` [s] and ``theta_deg`` (the knee angle already computed).

:func:`read_recording` turns any of them into a :class:`Recording`: evenly
sampled knee angle (and thigh inclination when the hip marker gives it), with
gaps of a few frames interpolated (and a warning), or an :class:`InputError`
that says what is wrong and how to fix it.

Examples
--------
>>> import tempfile, os
>>> from fesknee.model.params import load_subject
>>> from fesknee.identification.pendulum.synth import synth_pendulum
>>> trial = synth_pendulum(load_subject("healthy"), duration=3.0, seed=2)
>>> d = tempfile.mkdtemp()
>>> _ = write_c3d(trial, os.path.join(d, "t.c3d"))
>>> rec = read_recording(os.path.join(d, "t.c3d"))
>>> rec.rate, len(rec.time) == len(trial.time), round(float(rec.theta_deg[0]))
(50.0, True, 88)
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ...files import read_csv
from ..inputs import InputError
from ..io import MAX_CSV_BYTES, atomic_write, check_time
from ..kinematics import knee_angle, thigh_inclination

__all__ = [
    "GapWarning",
    "MarkerTrial",
    "Recording",
    "read_recording",
    "read_markers",
    "write_csv",
    "write_c3d",
    "write_angle_csv",
    "DEFAULT_MARKERS",
    "MAX_GAP_FRAMES",
]

DEFAULT_MARKERS = ("HIP", "KNEE", "ANKLE")
"""Default marker labels for hip, knee and ankle."""

MAX_GAP_FRAMES = 10
"""Longest gap [frames] that is interpolated (0.2 s at 50 Hz); longer gaps are an error."""

_SEGMENT_RANGE_M = (0.1, 1.0)
_UNIT_SCALE = {"mm": 1e-3, "cm": 1e-2, "m": 1.0}


class GapWarning(UserWarning):
    """Missing frames were interpolated."""


@dataclass
class MarkerTrial:
    """Marker trajectories of one trial.

    Attributes
    ----------
    time : (n,) [s]
    points : label -> (n, 3) positions in ``units`` (NaN where the marker is lost)
    units : ``"mm"`` or ``"m"``
    rate : sampling rate [Hz]
    truth : for synthetic trials, the ground truth (angle, structure, parameters)
    """

    time: np.ndarray
    points: dict[str, np.ndarray]
    units: str
    rate: float
    truth: dict = field(default_factory=dict)

    @property
    def labels(self) -> tuple[str, ...]:
        """Marker labels, in order."""
        return tuple(self.points)


@dataclass
class Recording:
    """A pendulum-test recording ready for fitting.

    Attributes
    ----------
    time : (n,) evenly spaced [s]
    theta_deg : (n,) knee flexion angle [deg]
    rate : [Hz]
    inclination_deg : (n,) thigh inclination below horizontal [deg], or None (angle-only file)
    source : file it was read from
    kind : ``"c3d"``, ``"csv-markers"`` or ``"csv-angle"``
    notes : warnings raised while reading (gaps interpolated, ...)
    """

    time: np.ndarray
    theta_deg: np.ndarray
    rate: float
    inclination_deg: np.ndarray | None
    source: str
    kind: str
    notes: list[str] = field(default_factory=list)


# --------------------------------------------------------------------------- readers


def _read_c3d(path: Path) -> MarkerTrial:
    from ..c3d import read_c3d

    c = read_c3d(path)  # header checked, ezc3d run in a child process with limits
    points = {}
    for j, lab in enumerate(c.labels):
        p = c.points[:3, j, :].T.copy()
        lost = np.all(p == 0.0, axis=1)
        if c.residuals is not None:
            lost |= c.residuals[0, j, :] < 0
        p[lost] = np.nan
        points[lab] = p
    return MarkerTrial(time=np.arange(c.points.shape[2]) / c.rate, points=points, units=c.units, rate=c.rate)


def _read_csv(path: Path):
    df = read_csv(path, "recording", MAX_CSV_BYTES, InputError)
    cols = {c.strip().lower(): c for c in df.columns}
    if "time" not in cols:
        raise InputError(f"{path}: no 'time' column (columns: {', '.join(map(str, df.columns))})")
    try:
        time = df[cols["time"]].to_numpy(dtype=float)
    except ValueError:
        raise InputError(f"{path}: column 'time' is not numeric") from None
    if "theta_deg" in cols:
        return time, df[cols["theta_deg"]].to_numpy(dtype=float)
    points = {}
    for c in df.columns:
        name = str(c).strip()
        if name[-2:].lower() == "_x":
            lab = name[:-2]
            trip = [cols.get(f"{lab}_{a}".lower()) for a in "xyz"]
            if None in trip:
                raise InputError(f"{path}: marker '{lab}' has no _y or _z column")
            try:
                points[lab] = df[trip].to_numpy(dtype=float)
            except ValueError:
                raise InputError(f"{path}: marker '{lab}' has non-numeric values") from None
    if not points:
        raise InputError(f"{path}: neither a 'theta_deg' column nor marker columns '<LABEL>_x,<LABEL>_y,<LABEL>_z'")
    return MarkerTrial(time=time, points=points, units="", rate=float("nan"))


def read_markers(path: str | Path) -> MarkerTrial | tuple[np.ndarray, np.ndarray]:
    """Read a C3D or CSV file: a :class:`MarkerTrial`, or ``(time, theta_deg)`` for an angle CSV."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such file")
    suffix = path.suffix.lower()
    if suffix == ".c3d":
        return _read_c3d(path)
    if suffix in (".csv", ".txt"):
        return _read_csv(path)
    raise InputError(f"{path}: unknown file type '{suffix}' (give a .c3d or .csv file)")


def _nan_runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """(start, stop) of each run of True in ``mask``."""
    d = np.diff(np.concatenate([[0], mask.astype(int), [0]]))
    return list(zip(np.nonzero(d == 1)[0], np.nonzero(d == -1)[0], strict=True))


def _fill(x: np.ndarray, name: str, path, max_gap: int, notes: list[str]) -> np.ndarray:
    """Interpolate NaN gaps of ``x`` ((n,) or (n, k)) along axis 0 with a cubic spline."""
    from scipy.interpolate import CubicSpline

    x = np.array(x, dtype=float)
    x2 = x.reshape(len(x), -1)
    bad = ~np.all(np.isfinite(x2), axis=1)
    if not bad.any():
        return x
    runs = _nan_runs(bad)
    longest = max(b - a for a, b in runs)
    if longest > max_gap:
        a, b = max(runs, key=lambda r: r[1] - r[0])
        raise InputError(
            f"{path}: '{name}' is missing for {longest} consecutive frames (frames {a}-{b - 1}); "
            f"at most {max_gap} can be interpolated: fill the gap in the capture software"
        )
    good = ~bad
    idx = np.arange(len(x))
    if good.sum() < 4:
        raise InputError(f"{path}: '{name}' has fewer than 4 valid frames")
    inner = (idx > idx[good][0]) & (idx < idx[good][-1])
    spline = CubicSpline(idx[good], x2[good], axis=0)
    x2[bad & inner] = spline(idx[bad & inner])
    edge = bad & ~inner
    if edge.any():  # at the ends: hold the nearest valid value
        x2[idx < idx[good][0]] = x2[good][0]
        x2[idx > idx[good][-1]] = x2[good][-1]
    msg = f"{name}: {int(bad.sum())} missing frame(s) in {len(runs)} gap(s) (longest {longest}) interpolated"
    notes.append(msg)
    warnings.warn(msg, GapWarning, stacklevel=3)
    return x2.reshape(x.shape)


def _check_all_nan(path, name, x):
    x2 = np.asarray(x, float).reshape(len(x), -1)
    for j in range(x2.shape[1]):
        if not np.any(np.isfinite(x2[:, j])):
            axis = "xyz"[j] if x2.shape[1] == 3 else ""
            col = f"{name}_{axis}" if axis else name
            raise InputError(f"{path}: column '{col}' has no values (all NaN or empty)")


def read_recording(
    path: str | Path, markers=DEFAULT_MARKERS, units: str | None = None, max_gap_frames: int = MAX_GAP_FRAMES
) -> Recording:
    """Read a pendulum-test file and compute the knee angle.

    Parameters
    ----------
    path : .c3d or .csv file (see the module docstring)
    markers : labels of the hip, knee and ankle markers (case-insensitive; a Vicon subject
        prefix such as ``"Subject01:"`` in the file may be left out)
    units : ``"mm"`` or ``"m"`` for the marker coordinates; by default the C3D's
        ``POINT:UNITS``, and millimetres for CSV. The segment lengths are checked
        (hip-knee and knee-ankle must lie between 0.1 and 1 m), so wrong units are
        reported rather than silently used.
    max_gap_frames : longest gap interpolated (:data:`MAX_GAP_FRAMES`)

    Raises
    ------
    InputError
        missing marker label, wrong units, NaN-only column, long gap, bad time column.
    """
    path = Path(path)
    if units is not None and units.lower() not in _UNIT_SCALE:
        raise InputError(f"unknown units '{units}': use mm or m")
    data = read_markers(path)
    notes: list[str] = []
    if isinstance(data, tuple):
        time, theta = data
        rate = check_time(path, time)
        _check_all_nan(path, "theta_deg", theta)
        theta = _fill(theta, "theta_deg", path, max_gap_frames, notes)
        return Recording(time, theta, rate, None, str(path), "csv-angle", notes)
    trial = data
    if len(markers) != 3:
        raise InputError(f"give three marker labels (hip, knee, ankle), got {len(markers)}: {','.join(markers)}")
    by_lower = {lab.lower(): lab for lab in trial.points}
    # Vicon Nexus prefixes labels with the subject's name ("Subject01:RKNE"): match the part after ':'
    by_short: dict[str, list[str]] = {}
    for label in trial.points:
        by_short.setdefault(label.rsplit(":", 1)[-1].strip().lower(), []).append(label)
    chosen = []
    for want in markers:
        key = str(want).strip().lower()
        lab = by_lower.get(key)
        if lab is None and len(by_short.get(key, [])) == 1:
            lab = by_short[key][0]
        if lab is None:
            raise InputError(
                f"{path}: marker '{want}' not found (markers in the file: {', '.join(trial.labels) or 'none'}); "
                f"choose them with --markers HIP,KNEE,ANKLE"
            )
        chosen.append(lab)
    kind = "c3d" if path.suffix.lower() == ".c3d" else "csv-markers"
    if kind == "c3d":
        time = trial.time
        rate = trial.rate
        if len(time) < 2:
            raise InputError(f"{path}: recording too short ({len(time)} frame(s))")
    else:
        time = trial.time
        rate = check_time(path, time)
    file_units = trial.units or None
    use_units = (units or file_units or "mm").lower()
    if use_units not in _UNIT_SCALE:
        raise InputError(f"{path}: unknown POINT:UNITS '{use_units}'; give --units mm or m")
    pts = []
    for lab in chosen:
        _check_all_nan(path, lab, trial.points[lab])
        pts.append(_fill(trial.points[lab], lab, path, max_gap_frames, notes) * _UNIT_SCALE[use_units])
    hip, knee, ankle = pts
    for name, a, b in (("hip-knee", hip, knee), ("knee-ankle", knee, ankle)):
        L = float(np.median(np.linalg.norm(b - a, axis=1)))
        lo, hi = _SEGMENT_RANGE_M
        if not lo <= L <= hi:
            guess = next((u for u, s in _UNIT_SCALE.items() if lo <= L / _UNIT_SCALE[use_units] * s <= hi), None)
            hint = f"; the file looks like {guess} (use --units {guess})" if guess else ""
            raise InputError(
                f"{path}: wrong units? the {name} distance is {L:.4g} m with units '{use_units}' "
                f"(expected {lo}-{hi} m){hint}"
            )
    theta = knee_angle(hip, knee, ankle)
    incl = thigh_inclination(hip, knee)
    return Recording(time, theta, float(rate), incl, str(path), kind, notes)


# --------------------------------------------------------------------------- writers


def write_csv(trial: MarkerTrial, path: str | Path) -> Path:
    """Write a marker trial as CSV: ``time, <LABEL>_x, <LABEL>_y, <LABEL>_z, ...`` (NaN where lost)."""
    import pandas as pd

    cols = {"time": trial.time}
    for lab, p in trial.points.items():
        for j, a in enumerate("xyz"):
            cols[f"{lab}_{a}"] = p[:, j]
    df = pd.DataFrame(cols)
    return atomic_write(path, lambda tmp: df.to_csv(tmp, index=False, float_format="%.4f"))


def write_angle_csv(time, theta_deg, path: str | Path) -> Path:
    """Write ``time, theta_deg`` as CSV."""
    import pandas as pd

    df = pd.DataFrame({"time": np.asarray(time, float), "theta_deg": np.asarray(theta_deg, float)})
    return atomic_write(path, lambda tmp: df.to_csv(tmp, index=False, float_format="%.5f"))


def write_c3d(trial: MarkerTrial, path: str | Path) -> Path:
    """Write a marker trial as C3D with ezc3d (``POINT:UNITS`` set; lost markers written as NaN)."""
    import ezc3d

    c = ezc3d.c3d()
    c["parameters"]["POINT"]["RATE"]["value"] = [float(trial.rate)]
    c["parameters"]["POINT"]["LABELS"]["value"] = tuple(trial.labels)
    c.add_parameter("POINT", "UNITS", trial.units)
    n = len(trial.time)
    pts = np.ones((4, len(trial.labels), n))
    for j, lab in enumerate(trial.labels):
        pts[:3, j, :] = trial.points[lab].T
    c["data"]["points"] = pts
    return atomic_write(path, lambda tmp: c.write(tmp))
