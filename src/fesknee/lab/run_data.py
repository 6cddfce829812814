"""A run folder read back and re-validated: what ``fesknee export`` (and any reader) may trust.

A run folder is input like any other: it may be a killed run's, copied, edited or damaged.
:func:`read_run` reads the recording, the samples table and ``run.json`` and checks them against
each other before anything is derived from them -- ``run.json`` a JSON object of bounded size and
nesting, its ``period_s`` a loop period fesknee runs (:data:`PERIOD_RANGE_S`) that the recording's
own time column confirms (``t_s = k * period_s``); the recording's columns present and numeric; the
period numbers ``k`` whole, non-negative and increasing, spanning at most a session's length;
the samples table readable when there is one. Anything else is a :class:`ValueError` naming the
file and the field (``fesknee export``: exit 2, nothing written).

Examples
--------
>>> import pandas as pd
>>> cols = {"theta_deg": 0.0, "q_current_mA": 0.0, "h_current_mA": 0.0}
>>> check_recording(pd.DataFrame({"k": [0, 1, 3], "t_s": [0.0, 0.01, 0.03], **cols}), "r", period_s=0.01)
0.01
>>> check_recording(pd.DataFrame({"k": [0, 1], "t_s": [0.0, 0.01], **cols}), "r", period_s=-0.01)
Traceback (most recent call last):
...
ValueError: r: run.json's period_s is -0.01 s, not a loop period (allowed 0.0001 to 1 s)
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NoReturn

import numpy as np

from ..files import InputFileError, read_json_file
from .recording import (
    PARQUET,
    SAMPLE_COLUMNS,
    SAMPLES_PARQUET,
    SAMPLES_STREAM,
    STREAM,
    TEXT_COLUMNS,
    read_recording,
    read_samples,
)

__all__ = ["RunData", "read_run", "check_recording", "PERIOD_RANGE_S", "REQUIRED_COLUMNS", "MAX_SESSION_S"]

PERIOD_RANGE_S = (1e-4, 1.0)
"""Loop periods a recording may have [s] (fesknee runs 1-100 ms; a margin each side)."""

MAX_SESSION_S = 7200.0
"""Longest span of a recording [s] (``fesknee run``'s cap on a session, two hours)."""

REQUIRED_COLUMNS = ("k", "t_s", "theta_deg", "q_current_mA", "h_current_mA")
"""Columns every fesknee recording has."""

MAX_RUN_JSON_BYTES = 64 << 20
"""Largest ``run.json`` read [bytes]."""


@dataclass(frozen=True)
class RunData:
    """A validated run: the recording (one row per period), the samples table (``None`` for a recording
    from before it existed), the loop period [s] and ``run.json`` (``{}`` without one)."""

    recording: Any
    samples: Any
    period_s: float
    meta: dict


def _meta(folder: Path) -> dict:
    path = folder / "run.json"
    if not path.exists():
        return {}
    try:
        meta = read_json_file(path, what="run.json", max_bytes=MAX_RUN_JSON_BYTES)
    except InputFileError as exc:
        raise ValueError(str(exc)) from None
    if not isinstance(meta, dict):
        raise ValueError(f"{path}: not a fesknee run.json (a JSON object is expected, got a {type(meta).__name__})")
    return meta


def _numeric(column) -> bool:
    import pandas as pd

    return bool(pd.api.types.is_numeric_dtype(column) or pd.api.types.is_bool_dtype(column))


def check_recording(df, where: str, period_s: float | None = None) -> float:
    """Check a recording's columns and period numbers; return its loop period [s].

    ``period_s`` is the one ``run.json`` gives (``None``: derived from the recording's ``t_s``); it
    must be a loop period and agree with the recording. :class:`ValueError` naming ``where`` otherwise.
    """
    missing = [c for c in REQUIRED_COLUMNS if c not in df.columns]
    if missing:
        raise ValueError(f"{where}: not a fesknee recording: no column(s) {', '.join(missing)}")
    for c in df.columns:
        if c not in TEXT_COLUMNS and not _numeric(df[c]):
            raise ValueError(f"{where}: column '{c}' holds {df[c].dtype} values, not numbers")
    if not len(df):
        raise ValueError(f"{where}: the recording has no period")
    k = df["k"].to_numpy(dtype=float)
    if not (np.all(np.isfinite(k)) and np.all(k == np.round(k)) and k.min() >= 0):
        raise ValueError(f"{where}: column 'k' (the period numbers) must be whole numbers >= 0")
    if len(k) > 1 and not np.all(np.diff(k) > 0):
        raise ValueError(f"{where}: column 'k' (the period numbers) must increase from row to row")
    t = df["t_s"].to_numpy(dtype=float)
    if not np.all(np.isfinite(t)):
        raise ValueError(f"{where}: column 't_s' must be finite")
    lo, hi = PERIOD_RANGE_S
    if period_s is None:
        moved = k > 0
        if not moved.any():
            raise ValueError(f"{where}: one period and no run.json: the loop period cannot be told")
        period_s = float(np.median(t[moved] / k[moved]))
        source = "the recording's"
    else:
        source = "run.json's period_s is"
        if isinstance(period_s, bool) or not isinstance(period_s, (int, float)):
            raise ValueError(f"{where}: run.json's period_s is {period_s!r}, not a number of seconds")
    if not (math.isfinite(period_s) and lo <= period_s <= hi):
        _bad_period(where, period_s, source)
    if not np.allclose(t, k * period_s, rtol=0, atol=1e-6):
        i = int(np.argmax(np.abs(t - k * period_s)))
        raise ValueError(
            f"{where}: period {k[i]:.0f} is at t_s = {t[i]:.6g} s, not k * period_s = {k[i] * period_s:.6g} s: "
            "the recording and its period disagree"
        )
    span = (k.max() - k.min()) * period_s
    if span > MAX_SESSION_S + period_s:
        raise ValueError(f"{where}: the periods span {span:.6g} s, longer than a session ({MAX_SESSION_S:g} s)")
    return float(period_s)


def _bad_period(where: str, value: float, source: str) -> NoReturn:
    lo, hi = PERIOD_RANGE_S
    unit = "" if source.endswith("is") else " period is"
    raise ValueError(f"{where}: {source}{unit} {value:g} s, not a loop period (allowed {lo:g} to {hi:g} s)")


def read_run(run: str | Path) -> RunData:
    """A run folder (or its recording file) read and checked (see the module docstring)."""
    path = Path(run)
    folder = path if path.is_dir() else path.parent
    meta = _meta(folder)
    df = read_recording(path)
    where = str(path / PARQUET if (path / PARQUET).exists() else path / STREAM) if path.is_dir() else str(path)
    period = meta.get("period_s") if meta else None
    if meta and "period_s" not in meta:
        raise ValueError(f"{folder / 'run.json'}: no period_s: not a fesknee run.json")
    period_s = check_recording(df, where, period)
    samples = None
    if (folder / SAMPLES_PARQUET).exists() or (folder / SAMPLES_STREAM).exists():
        samples = read_samples(folder)
        missing = [c for c in SAMPLE_COLUMNS if c not in samples.columns]
        if missing:
            raise ValueError(f"{folder}: the samples table has no column(s) {', '.join(missing)}")
        for c in SAMPLE_COLUMNS:
            if not _numeric(samples[c]):
                raise ValueError(f"{folder}: the samples table's column '{c}' holds {samples[c].dtype}, not numbers")
    return RunData(df, samples, period_s, meta)
