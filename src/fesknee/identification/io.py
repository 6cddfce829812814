"""What every identification reads and writes beside its own recordings: numeric CSV tables, the
evenly-spaced time column, the all-or-nothing output writer and TOML comments.

The pendulum test's recordings are :mod:`fesknee.identification.pendulum.io`, the stimulated
muscle's :mod:`fesknee.identification.muscle.io`.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from .. import files as _files
from ..files import write_output_files
from .inputs import InputError, printable

__all__ = [
    "InputError",
    "read_table",
    "check_time",
    "atomic_write",
    "OutputError",
    "check_outputs",
    "write_outputs",
    "printable",
    "comment",
    "MAX_CSV_BYTES",
]

MAX_CSV_BYTES = _files.MAX_CSV_BYTES
"""Largest CSV file read [bytes] (:data:`fesknee.files.MAX_CSV_BYTES`)."""


def check_time(path, time) -> float:
    """The sampling rate [Hz] of an evenly spaced, strictly increasing ``time`` column [s] of ``path``."""
    if len(time) < 2:
        raise InputError(f"{path}: recording too short ({len(time)} frame(s))")
    if not np.all(np.isfinite(time)):
        raise InputError(f"{path}: column 'time' has missing values")
    dt = np.diff(time)
    if not np.all(dt > 0):
        raise InputError(f"{path}: 'time' is not strictly increasing")
    if np.ptp(dt) > 0.02 * np.mean(dt):
        raise InputError(f"{path}: samples are not evenly spaced in time (resample to a constant rate)")
    return 1.0 / float(np.mean(dt))


def read_table(
    path: str | Path, columns: tuple[str, ...], choose: tuple[str, ...] = (), gaps: tuple[str, ...] = ()
) -> dict[str, np.ndarray]:
    """Numeric columns of a CSV table: every one of ``columns`` and the first of ``choose`` present.

    Empty cells (NaN) are allowed only in the columns named in ``gaps``.

    Raises
    ------
    InputError
        not a regular file or too large, not CSV, a column missing, non-numeric or non-finite values.
    """
    path = Path(path)
    df = _files.read_csv(path, "table", MAX_CSV_BYTES, InputError)
    have = [str(c) for c in df.columns]
    missing = [c for c in columns if c not in have]
    picked = next((c for c in choose if c in have), None)
    if missing or (choose and picked is None):
        need = ", ".join(missing + ([" or ".join(choose)] if choose and picked is None else []))
        raise InputError(f"{path}: missing column(s) {need} (columns: {', '.join(have) or 'none'})")
    out = {}
    for c in [*columns, *([picked] if picked else [])]:
        try:
            out[c] = df[c].to_numpy(dtype=float)
        except ValueError:
            raise InputError(f"{path}: column '{c}' has non-numeric values") from None
        bad = np.isinf(out[c]) | (np.isnan(out[c]) if c not in gaps else False)
        if bad.any():
            raise InputError(f"{path}: column '{c}' has missing or infinite values (row {int(np.argmax(bad)) + 2})")
    return out


# --------------------------------------------------------------------------- writers


def atomic_write(path: str | Path, write) -> Path:
    """Call ``write(tmp_path)`` then rename the temporary file to ``path`` (no partial files);
    :func:`fesknee.files.write_output_files` for one file. The result has the user's usual mode."""
    return write_output_files({Path(path): lambda tmp: write(str(tmp))})[0]  # the writers take a str (ezc3d)


OutputError = _files.OutputError
"""An output cannot be written; the message names the file (nothing was written)."""


def check_outputs(paths: dict[str, Path | None]) -> None:
    """Check, before any long work, that each output (by option name) can be written.

    Refuses a path that is a folder, one whose folder is a file, or one in a folder that cannot be
    written (the nearest existing folder, since missing ones are created when writing).
    """
    for option, p in paths.items():
        if p is None:
            continue
        p = Path(p)
        if p.is_dir():
            raise OutputError(f"{option} {p}: is a folder; give a file name")
        parent = p.parent if str(p.parent) else Path(".")
        while not parent.exists() and parent != parent.parent:
            parent = parent.parent
        if not parent.is_dir():
            raise OutputError(f"{option} {p}: {parent} is not a folder")
        if not os.access(parent, os.W_OK | os.X_OK):
            raise OutputError(f"{option} {p}: the folder {parent} cannot be written")


def write_outputs(files: dict[Path, bytes]) -> list[Path]:
    """Write several outputs all or nothing (:func:`fesknee.files.write_output_files`): every file
    staged beside its target, then all renamed; on a failure the renamed ones are rolled back and an
    :class:`OutputError` names the file. Files get mode 0666 less the user's umask."""
    return write_output_files(files)


def comment(text) -> str:
    """``text`` as one line of a TOML comment: :func:`printable`, control characters escaped (``\\n``)."""
    out = []
    for ch in printable(text):
        if ch == "\t" or (ord(ch) >= 0x20 and ord(ch) != 0x7F):
            out.append(ch)
        else:
            out.append({"\n": "\\n", "\r": "\\r"}.get(ch, f"\\x{ord(ch):02x}"))
    return "# " + "".join(out)
