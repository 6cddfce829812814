"""The run's recording: every period written as it happens, readable after a crash.

:class:`Recorder` is an observer of :func:`~fesknee.lab.realtime.run_realtime`: each period's row
(sensor time and value, accepted angle, reference, the controller's ``info``, the command before
and after the envelope, the acknowledgement time, events, active faults, timing) is appended to an
Arrow IPC stream, ``recording.arrows``, as one record batch written straight to the file: a run
killed at any moment (even by SIGKILL) leaves every period up to the last one readable
(:func:`read_recording` stops at a torn last message). The batch is built once over a numpy row
buffer (zero copy), so a period costs a few tens of microseconds. :meth:`Recorder.close` converts
the stream to ``recording.parquet``. Text columns (``events``, ``faults``) are stored in
:data:`TEXT_BYTES` bytes per period.

Beside the per-period table, every sensor sample is kept with its own time stamp in a *samples
table* (:data:`SAMPLES_STREAM`, then :data:`SAMPLES_PARQUET`): per sample the period that read it
(``k``), ``sample_time_s`` (its time stamp on the run's clock), ``sensor_time_native_s`` (the
sensor's own), ``sensor_raw`` and ``theta_deg`` (calibrated) -- the samples a chunk brought, not only
the one the period used, also across a reconnection. It is written the same crash-safe way, one
record batch per period that read samples (:func:`read_samples`).

:func:`export_csv` and :func:`export_c3d` write a recording for other tools (``fesknee export``):
the C3D has the angles as ``POINT`` angles (measured, accepted, reference; flexion in the first
component) and the stimulation as ``ANALOG`` channels, one frame per period (missed periods NaN).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from .period import PeriodRecord, columns_of

__all__ = [
    "Recorder",
    "read_recording",
    "read_samples",
    "export_csv",
    "export_c3d",
    "TEXT_COLUMNS",
    "TEXT_BYTES",
    "STREAM",
    "PARQUET",
    "SAMPLES_STREAM",
    "SAMPLES_PARQUET",
    "SAMPLE_COLUMNS",
]

STREAM = "recording.arrows"
"""File name of the crash-safe stream inside a run folder."""
PARQUET = "recording.parquet"
"""File name of the Parquet copy written at the end of a run."""
TEXT_COLUMNS = ("events", "faults")
"""Columns holding text (``;``-separated names)."""
TEXT_BYTES = 512
"""Bytes stored per period for a text column (longer text is cut, ending in ``...``)."""
SAMPLES_STREAM = "samples.arrows"
"""File name of the crash-safe samples table inside a run folder."""
SAMPLES_PARQUET = "samples.parquet"
"""File name of the samples table's Parquet copy."""
SAMPLE_COLUMNS = ("k", "sample_time_s", "sensor_time_native_s", "sensor_raw", "theta_deg")
"""Columns of the samples table."""


class Recorder:
    """Writes rows to ``folder/recording.arrows`` (see the module docstring).

    Parameters
    ----------
    folder : the run folder (must exist)
    sensor : the run's sensor: its ``last_samples`` (the raw samples of the period's read) and
        ``epoch`` go to the samples table; ``None`` (a sensor without them, the virtual knee):
        the period's own sample

    Attributes
    ----------
    rows, samples : periods and sensor samples written
    """

    def __init__(self, folder: str | Path, sensor=None):
        self.folder = Path(folder)
        self.path = self.folder / STREAM
        self.samples_path = self.folder / SAMPLES_STREAM
        self.sensor = sensor if hasattr(sensor, "last_samples") else None
        self.rows = 0
        self.samples = 0
        self._writer = None
        self._sink = None
        self._swriter = None
        self._ssink = None

    def prepare(self, record: PeriodRecord) -> None:
        """Create the file and its schema from a template record (before the clock starts)."""
        if self._writer is None:
            self._open(record.columns)

    def _open(self, row: Mapping[str, Any]) -> None:
        import pyarrow as pa

        self._keys = list(row)
        self._num = [k for k in self._keys if k not in TEXT_COLUMNS and k != "k"]
        self._fbuf = np.zeros(len(self._num))
        self._kbuf = np.zeros(1, dtype=np.int64)
        self._tbuf = {k: np.zeros(1, dtype=f"S{TEXT_BYTES}") for k in self._keys if k in TEXT_COLUMNS}
        arrays, names = [], []
        for k in self._keys:
            if k == "k":
                arrays.append(pa.Array.from_buffers(pa.int64(), 1, [None, pa.py_buffer(self._kbuf)]))
            elif k in TEXT_COLUMNS:
                arrays.append(pa.Array.from_buffers(pa.binary(TEXT_BYTES), 1, [None, pa.py_buffer(self._tbuf[k])]))
            else:
                i = self._num.index(k)
                arrays.append(pa.Array.from_buffers(pa.float64(), 1, [None, pa.py_buffer(self._fbuf[i : i + 1])]))
            names.append(k)
        self._batch = pa.RecordBatch.from_arrays(arrays, names=names)
        self._sink = pa.OSFile(str(self.path), "wb")  # unbuffered: each batch reaches the file at once
        self._writer = pa.ipc.new_stream(self._sink, self._batch.schema)
        self._index = [(k, self._num.index(k)) for k in self._num]
        self._sschema = pa.schema([(c, pa.int64() if c == "k" else pa.float64()) for c in SAMPLE_COLUMNS])
        self._ssink = pa.OSFile(str(self.samples_path), "wb")
        self._swriter = pa.ipc.new_stream(self._ssink, self._sschema)

    def _write_samples(self, row: dict) -> None:
        import pyarrow as pa

        k = int(row.get("k", self.rows))
        s = self.sensor
        if s is None:
            ts = row.get("sample_time_s", math.nan)
            if not (isinstance(ts, float) and math.isfinite(ts)):
                return
            cols = [[k], [ts], [row.get("sensor_time_native_s", math.nan)], [row.get("sensor_raw", math.nan)]]
            cols.append([row.get("theta_deg", math.nan)])
        else:
            got = s.last_samples
            if not got:
                return
            epoch = s.epoch
            cols = [[k] * len(got), [x.time - epoch for x in got], [x.sensor_time for x in got]]
            cols += [[float(x.value) for x in got], [_deg(s, x.value) for x in got]]
        arrays = []  # from numpy buffers: pa.array() on Python lists would import pandas inside the loop
        for c, f in zip(cols, self._sschema, strict=True):
            buf = np.asarray(c, dtype=np.int64 if f.name == "k" else np.float64)
            arrays.append(pa.Array.from_buffers(f.type, len(buf), [None, pa.py_buffer(buf)]))
        batch = pa.RecordBatch.from_arrays(arrays, schema=self._sschema)
        assert self._swriter is not None  # opened with the period stream
        self._swriter.write_batch(batch)
        self.samples += batch.num_rows

    def __call__(self, record: PeriodRecord | Mapping[str, Any]) -> None:
        """Append one period (a :class:`~fesknee.lab.period.PeriodRecord`, or its columns)."""
        row = columns_of(record)
        if self._writer is None:
            self._open(row)
        f = self._fbuf
        for k, i in self._index:
            v = row.get(k, math.nan)
            f[i] = v if isinstance(v, (int, float)) else math.nan
        self._kbuf[0] = row.get("k", self.rows)
        for k, b in self._tbuf.items():
            text = str(row.get(k, "")).encode()
            b[0] = text if len(text) <= TEXT_BYTES else text[: TEXT_BYTES - 3] + b"..."
        assert self._writer is not None  # opened above
        self._writer.write_batch(self._batch)
        self.rows += 1
        self._write_samples(row)

    def close(self, parquet: bool = True) -> Path | None:
        """End the stream; with ``parquet``, convert it to ``recording.parquet`` (returned)."""
        if self._writer is not None:
            self._writer.close()
            self._sink.close()
            self._writer = None
        if self._swriter is not None:
            self._swriter.close()
            self._ssink.close()
            self._swriter = None
        if parquet and self.samples_path.exists():
            sdf = read_samples(self.samples_path)
            sout = self.folder / SAMPLES_PARQUET
            stmp = sout.with_name(f".{sout.name}.tmp")
            sdf.to_parquet(stmp, index=False)
            stmp.replace(sout)
            if len(read_samples(sout)) == len(sdf) == self.samples:
                self.samples_path.unlink()
        if not parquet or not self.path.exists():
            return None
        df = read_recording(self.path)
        out = self.folder / PARQUET
        tmp = out.with_name(f".{out.name}.tmp")
        df.to_parquet(tmp, index=False)
        tmp.replace(out)
        if len(read_recording(out)) == len(df) == self.rows:  # the Parquet copy is whole: the stream can go
            self.path.unlink()
        return out


def _read_stream(path: Path):
    """The rows of an Arrow IPC stream up to its last complete batch (a torn tail is dropped)."""
    import pyarrow as pa

    batches = []
    with pa.OSFile(str(path), "rb") as f:
        try:
            reader = pa.ipc.open_stream(f)
        except (pa.ArrowInvalid, OSError) as exc:
            raise ValueError(f"{path}: not a fesknee recording ({exc})") from None
        while True:
            try:
                batches.append(reader.read_next_batch())
            except StopIteration:
                break
            except (pa.ArrowInvalid, OSError):  # the run was killed while writing this batch
                break
        schema = reader.schema
    return pa.Table.from_batches(batches, schema=schema)


def _read_parquet(path: Path):
    """A Parquet file as a DataFrame; :class:`ValueError` naming it when it is not one."""
    import pandas as pd

    try:
        return pd.read_parquet(path)
    except Exception as exc:  # noqa: BLE001 -- pyarrow's many errors for a file that is not Parquet
        raise ValueError(f"{path}: not a readable Parquet file ({type(exc).__name__}: {exc})") from None


def read_recording(run: str | Path):
    """A run's recording as a pandas DataFrame: ``run`` is a run folder, a ``.parquet`` or a
    ``.arrows`` file; a folder without Parquet (a killed run) is read from its stream."""
    path = Path(run)
    if path.is_dir():
        path = path / PARQUET if (path / PARQUET).exists() else path / STREAM
    if not path.is_file():
        raise ValueError(f"{run}: no recording ({PARQUET} or {STREAM}) there")
    if path.suffix == ".parquet":
        return _read_parquet(path)
    df = _read_stream(path).to_pandas()
    for k in TEXT_COLUMNS:
        if k in df:
            df[k] = [b.rstrip(b"\0").decode(errors="replace") if isinstance(b, bytes) else "" for b in df[k]]
    return df


def read_samples(run: str | Path):
    """A run's samples table as a pandas DataFrame (:data:`SAMPLE_COLUMNS`): ``run`` is a run folder,
    a ``.parquet`` or an ``.arrows`` file; a killed run's is read from its stream."""
    path = Path(run)
    if path.is_dir():
        path = path / SAMPLES_PARQUET if (path / SAMPLES_PARQUET).exists() else path / SAMPLES_STREAM
    if not path.is_file():
        raise ValueError(f"{run}: no samples table ({SAMPLES_PARQUET} or {SAMPLES_STREAM}) there")
    if path.suffix == ".parquet":
        return _read_parquet(path)
    return _read_stream(path).to_pandas()


def _deg(sensor, value: float) -> float:
    try:
        return float(sensor.degrees(value))
    except (TypeError, ValueError, OverflowError, AttributeError):
        return math.nan


def export_csv(df, path: str | Path) -> Path:
    """The recording as CSV (one row per period, 6 significant digits)."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp")
    df.to_csv(tmp, index=False, float_format="%.6g")
    tmp.replace(path)
    return path


ANGLES = {"KneeFlexion": "theta_deg", "KneeFlexionAccepted": "theta_accepted_deg", "KneeFlexionRef": "theta_ref_deg"}
"""C3D angle labels -> recording columns [deg]."""
ANALOGS = {
    "QuadCurrent": ("q_current_mA", "mA"),
    "QuadPulseWidth": ("q_pulse_width_us", "us"),
    "HamCurrent": ("h_current_mA", "mA"),
    "HamPulseWidth": ("h_pulse_width_us", "us"),
    "QuadCurrentRequested": ("req_q_current_mA", "mA"),
    "HamCurrentRequested": ("req_h_current_mA", "mA"),
    "Fallback": ("info_fallback", ""),
}
"""C3D analog labels -> (recording column, unit)."""


def export_c3d(df, path: str | Path, period: float) -> Path:
    """The recording as C3D at 1/``period`` Hz (see the module docstring)."""
    import ezc3d

    if not len(df):
        raise ValueError("the recording has no period to export")
    if not (isinstance(period, (int, float)) and math.isfinite(period) and 1e-4 <= period <= 1.0):
        raise ValueError(f"C3D export: the period must be within [0.0001, 1] s, got {period}")
    if "k" not in df or not np.all(np.isfinite(df["k"].to_numpy(float))):
        raise ValueError("C3D export: the recording needs finite period numbers (column 'k')")
    k = df["k"].to_numpy(int)
    if k.max() - k.min() > 7200.0 / period:
        raise ValueError("C3D export: the periods span more than a session (7200 s)")
    frames = int(k.max() - k.min() + 1)
    idx = k - k.min()
    c = ezc3d.c3d()
    rate = 1.0 / period
    c["parameters"]["POINT"]["RATE"]["value"] = [rate]
    c["parameters"]["POINT"]["LABELS"]["value"] = tuple(ANGLES)
    c.add_parameter("POINT", "UNITS", "deg")
    c.add_parameter("POINT", "ANGLES", list(ANGLES))
    c.add_parameter("POINT", "ANGLE_UNITS", "deg")
    pts = np.full((4, len(ANGLES), frames), np.nan)
    for j, col in enumerate(ANGLES.values()):
        v = np.full(frames, np.nan)
        v[idx] = df[col].to_numpy(float) if col in df else np.nan
        pts[0, j] = v
        pts[1:3, j] = np.where(np.isfinite(v), 0.0, np.nan)
        pts[3, j] = 1.0
    c["data"]["points"] = pts
    labels = [lab for lab, (col, _) in ANALOGS.items() if col in df]
    c["parameters"]["ANALOG"]["RATE"]["value"] = [rate]
    c["parameters"]["ANALOG"]["LABELS"]["value"] = tuple(labels)
    c["parameters"]["ANALOG"]["UNITS"]["value"] = tuple(ANALOGS[lab][1] for lab in labels)
    an = np.full((1, len(labels), frames), np.nan)
    for j, lab in enumerate(labels):
        an[0, j, idx] = df[ANALOGS[lab][0]].to_numpy(float)
    c["data"]["analogs"] = an
    path = Path(path)
    tmp = path.with_name(f".{path.stem}.tmp.c3d")
    c.write(str(tmp))
    tmp.replace(path)
    return path
