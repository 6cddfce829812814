"""Files: safe reading of inputs and all-or-nothing writing of outputs, for every command.

Inputs are read only from regular files, with a size cap (:func:`read_input_file`,
:func:`check_input_file`; every CSV through :func:`read_csv`): a device (``/dev/zero``), a FIFO or a
folder is refused with the file named. Outputs are checked before any long work
(:func:`check_output_dir`, :func:`check_output_file`) and written all or nothing: a folder is filled
beside it and renamed into place (:func:`write_output_dir`), single files are written to temporaries
and renamed (:func:`write_output_files`). A folder fesknee wrote holds a marker (:data:`MARKER`); a
later run may replace it, never mix its files with the new ones, never touch a non-empty folder
without it. Files keep the user's umask. JSON has one policy (:func:`to_json`, :data:`NONFINITE`):
a result refuses a non-finite number, a record writes ``null``. JSON and TOML are parsed with a size
and a nesting limit (:func:`loads_json`, :func:`loads_toml`, :func:`read_json_file`:
:data:`MAX_NESTING` levels), so a hostile file is an error, not a ``RecursionError``. This module
imports nothing else from fesknee, so every layer may use it.

Examples
--------
>>> import tempfile, pathlib
>>> root = pathlib.Path(tempfile.mkdtemp())
>>> files = write_output_dir(root / "run", lambda d: (d / "a.txt").write_text("1"), command="doc")
>>> sorted(p.name for p in (root / "run").iterdir())
['.fesknee-output.json', 'a.txt']
>>> _ = write_output_dir(root / "run", lambda d: (d / "b.txt").write_text("2"), command="doc")
>>> sorted(p.name for p in (root / "run").iterdir())     # replaced, not mixed
['.fesknee-output.json', 'b.txt']
>>> strict_json({"x": float("nan")})
Traceback (most recent call last):
...
fesknee.files.OutputError: non-finite number at 'x' (NaN): refused rather than written
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import re
import shutil
import stat
import tempfile
import time
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path
from typing import Any

__all__ = [
    "InputFileError",
    "OutputError",
    "MARKER",
    "MAX_TOML_BYTES",
    "MAX_CSV_BYTES",
    "NONFINITE",
    "to_json",
    "check_input_file",
    "read_csv",
    "read_input_file",
    "check_output_dir",
    "check_output_file",
    "is_fesknee_output",
    "open_output_dir",
    "write_output_dir",
    "write_output_files",
    "strict_json",
    "umask",
    "MAX_NESTING",
    "MAX_JSON_BYTES",
    "loads_json",
    "loads_toml",
    "read_json_file",
]

MARKER = ".fesknee-output.json"
"""File that marks a folder as written by fesknee (which command, when, which files)."""

_LEGACY_MARKERS = (".fesknee-report",)
"""Markers of earlier versions (the report's), also recognised as fesknee outputs."""

MAX_TOML_BYTES = 1 << 20
"""Largest subject or scenario file read [bytes] (1 MiB; the shipped ones are under 10 kB)."""

MAX_JSON_BYTES = 16 << 20
"""Largest JSON file read [bytes] (16 MiB: a run's ``run.json`` with its events is under 1 MiB)."""

MAX_NESTING = 32
"""Deepest nesting of arrays and tables/objects accepted in a JSON or TOML file (fesknee's own
files nest at most 5 levels)."""

_PSEUDO_FILESYSTEMS = ("/proc", "/sys")


class InputFileError(ValueError):
    """An input file cannot be read as asked; the message names the file and why."""


class OutputError(ValueError):
    """An output cannot be written where asked, or would hold a meaningless value; the message says why."""


# --------------------------------------------------------------------------- inputs


def read_input_file(path: str | Path, *, what: str = "input", max_bytes: int = MAX_TOML_BYTES) -> bytes:
    """The bytes of a regular file of at most ``max_bytes``; :class:`InputFileError` otherwise.

    The file is opened without blocking (a FIFO cannot hang the call) and checked on the open
    descriptor (no race between the check and the read).

    Examples
    --------
    >>> read_input_file("/dev/zero", what="subject")
    Traceback (most recent call last):
    ...
    fesknee.files.InputFileError: /dev/zero: not a regular file (a device, FIFO or socket): give a subject file
    """
    p = Path(path)
    try:
        fd = os.open(p, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_NOCTTY", 0))
    except FileNotFoundError:
        raise InputFileError(f"{p}: no such file") from None
    except IsADirectoryError:
        raise InputFileError(f"{p}: is a folder, not a {what} file") from None
    except OSError as exc:
        raise InputFileError(f"{p}: cannot be read ({exc.strerror or exc})") from None
    try:
        st = os.fstat(fd)
        if stat.S_ISDIR(st.st_mode):
            raise InputFileError(f"{p}: is a folder, not a {what} file")
        if not stat.S_ISREG(st.st_mode):
            raise InputFileError(f"{p}: not a regular file (a device, FIFO or socket): give a {what} file")
        if st.st_size > max_bytes:
            raise InputFileError(f"{p}: {st.st_size} bytes; a {what} file is at most {max_bytes} bytes")
        chunks, size = [], 0
        while True:
            try:
                chunk = os.read(fd, min(1 << 20, max_bytes + 1 - size))
            except OSError as exc:
                raise InputFileError(f"{p}: cannot be read ({exc.strerror or exc})") from None
            if not chunk:
                break
            chunks.append(chunk)
            size += len(chunk)
            if size > max_bytes:  # grew while being read
                raise InputFileError(f"{p}: more than {max_bytes} bytes; a {what} file is at most that")
        return b"".join(chunks)
    finally:
        os.close(fd)


# --------------------------------------------------------------------------- output checks


def umask() -> int:
    """The process's umask (read without changing it where the system allows)."""
    with contextlib.suppress(OSError, ValueError, IndexError):
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("Umask:"):
                return int(line.split()[1], 8)
    old = os.umask(0o022)  # elsewhere: set and restore (not thread-safe, but brief)
    os.umask(old)
    return old


def _pseudo_fs(path: Path) -> str | None:
    real = os.path.realpath(path)
    for root in _PSEUDO_FILESYSTEMS:
        if real == root or real.startswith(root + os.sep):
            return root
    return None


def is_fesknee_output(folder: str | Path) -> bool:
    """True when ``folder`` holds fesknee's marker (so a later run may replace it)."""
    folder = Path(folder)
    return any((folder / m).is_file() for m in (MARKER, *_LEGACY_MARKERS))


def _nearest_existing(path: Path) -> Path:
    p = Path(os.path.abspath(path))
    while not os.path.lexists(p):
        p = p.parent
    return p


def _probe_writable(folder: Path, label: str) -> None:
    """Create and remove a folder in ``folder`` (a real test: permissions, read-only mounts, quotas)."""
    try:
        d = tempfile.mkdtemp(prefix=".fesknee-probe-", dir=folder)
        os.rmdir(d)
    except OSError as exc:
        raise OutputError(f"{label}: cannot write in {folder} ({exc.strerror or exc})") from None


def _staging_parent(out: Path) -> tuple[Path, bool]:
    """Where to stage ``out``: (folder, beside) -- beside OUT when its parent is writable, else inside OUT."""
    anchor = _nearest_existing(Path(os.path.abspath(out)).parent)
    if not anchor.is_dir():
        raise OutputError(f"--out {out}: {anchor} is a file, not a folder")
    try:
        _probe_writable(anchor, f"--out {out}")
        return anchor, True
    except OutputError:
        if out.is_dir():  # e.g. a mounted, writable folder in a read-only parent: stage inside it
            _probe_writable(out, f"--out {out}")
            return out, False
        raise


def check_output_dir(out: str | Path) -> Path:
    """Check, before any long work, that ``out`` can receive a fesknee output folder.

    Refused, with :class:`OutputError`: an existing file; a folder under ``/proc`` or ``/sys``; a
    non-empty folder that is not a fesknee output; a place that cannot be written (tested by
    creating a folder there).

    Examples
    --------
    >>> check_output_dir("/proc/results")
    Traceback (most recent call last):
    ...
    fesknee.files.OutputError: --out /proc/results: /proc is a kernel pseudo-filesystem, not a place for files
    """
    out = Path(out)
    root = _pseudo_fs(out)
    if root is not None:
        raise OutputError(f"--out {out}: {root} is a kernel pseudo-filesystem, not a place for files")
    if os.path.lexists(out):
        if not out.is_dir():
            raise OutputError(f"--out {out} exists and is not a folder: give a folder name")
        try:
            entries = list(os.scandir(out))
        except OSError as exc:
            raise OutputError(f"--out {out}: cannot list the folder ({exc.strerror or exc})") from None
        if entries and not is_fesknee_output(out):
            raise OutputError(
                f"--out {out} is a non-empty folder that fesknee did not write: choose another --out "
                "(fesknee replaces only its own output folders)"
            )
    _staging_parent(out)
    return out


def check_output_file(path: str | Path, suffixes: Iterable[str] | None = None, option: str = "--out") -> Path:
    """Check, before any long work, that the single file ``path`` can be written.

    ``suffixes`` (e.g. ``(".json",)``) are the accepted endings, case-insensitive.
    """
    path = Path(path)
    if suffixes is not None:
        allowed = tuple(s.lower() for s in suffixes)
        if path.suffix.lower() not in allowed:
            raise OutputError(f"{option} {path}: must end in {' or '.join(allowed)}")
    root = _pseudo_fs(path)
    if root is not None:
        raise OutputError(f"{option} {path}: {root} is a kernel pseudo-filesystem, not a place for files")
    if path.is_dir():
        raise OutputError(f"{option} {path} is a folder: give a file name")
    if os.path.lexists(path) and not path.is_file():
        raise OutputError(f"{option} {path} exists and is not a regular file")
    anchor = _nearest_existing(Path(os.path.abspath(path)).parent)
    if not anchor.is_dir():
        raise OutputError(f"{option} {path}: {anchor} is a file, not a folder")
    _probe_writable(anchor, f"{option} {path}")
    return path


# --------------------------------------------------------------------------- writing


def _marker_text(command: str, files: list[str]) -> str:
    return json.dumps(
        {"written_by": "fesknee", "command": command, "time": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "files": files},
        indent=2,
    )


def _apply_umask(root: Path) -> None:
    """Modes as a plain ``open``/``mkdir`` would give them (temporary files and folders are private)."""
    mask = umask()
    for dirpath, _dirnames, filenames in os.walk(root):
        os.chmod(dirpath, 0o777 & ~mask)
        for f in filenames:
            p = os.path.join(dirpath, f)
            if not os.path.islink(p):
                os.chmod(p, 0o666 & ~mask)


def open_output_dir(out: str | Path, command: str) -> Path:
    """Create ``out`` (checked with :func:`check_output_dir`) with fesknee's marker, for outputs written
    as they are computed (a sweep's journal, a real-time recording). Returns ``out``."""
    out = check_output_dir(out)
    out.mkdir(parents=True, exist_ok=True)
    if not is_fesknee_output(out):
        (out / MARKER).write_text(_marker_text(command, []))
    return out


def write_output_dir(out: str | Path, write: Callable[[Path], Any], *, command: str) -> list[Path]:
    """Write a whole output folder, all or nothing; return the files written (the marker excluded).

    ``write(staging)`` fills a staging folder; when it returns, ``out`` is replaced by it: a previous
    fesknee output there is removed, never mixed with the new files. When ``write`` raises, nothing
    is left behind and ``out`` is untouched. If ``out``'s parent cannot be written but ``out`` is an
    existing writable folder, the staging folder is made inside it and each file is renamed into
    place (atomic per file).
    """
    out = check_output_dir(out)
    if out.is_symlink() and out.is_dir():  # write where the link points, keep the link
        out = Path(os.path.realpath(out))
    staging_parent, beside = _staging_parent(out)
    if beside:
        Path(os.path.abspath(out)).parent.mkdir(parents=True, exist_ok=True)
        staging_parent = Path(os.path.abspath(out)).parent
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.fesknee-", dir=staging_parent))
    try:
        write(tmp)
        names = sorted(p.name for p in tmp.iterdir() if p.name != MARKER)
        (tmp / MARKER).write_text(_marker_text(command, names))
        _apply_umask(tmp)
        if beside:
            _swap_into_place(tmp, out)
        else:
            _move_inside(tmp, out, names)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return [out / n for n in names]


def _swap_into_place(tmp: Path, out: Path) -> None:
    if not os.path.lexists(out):
        os.rename(tmp, out)
        return
    old = Path(tempfile.mkdtemp(prefix=f".{out.name}.fesknee-old-", dir=tmp.parent))
    os.rmdir(old)
    os.rename(out, old)
    try:
        os.rename(tmp, out)
    except OSError:
        os.rename(old, out)  # put the previous output back
        raise
    shutil.rmtree(old, ignore_errors=True)


def _move_inside(tmp: Path, out: Path, names: list[str]) -> None:
    previous = [p for p in out.iterdir() if p != tmp and p.name not in names and p.name != MARKER]
    for p in previous:  # the previous fesknee output (check_output_dir allowed only that)
        if p.is_dir() and not p.is_symlink():
            shutil.rmtree(p)
        else:
            p.unlink()
    for n in names:
        os.replace(tmp / n, out / n)
    os.replace(tmp / MARKER, out / MARKER)


def _temp_file(path: Path) -> Path:
    """A new empty file beside ``path`` (same folder: the rename is atomic), mode 0666 less the umask."""
    for _ in range(100):
        tmp = path.with_name(f".{path.name}.{os.urandom(4).hex()}{path.suffix}")  # writers go by the suffix
        try:
            os.close(os.open(tmp, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o666))
            return tmp
        except FileExistsError:
            continue
    raise OutputError(f"{path}: cannot create a temporary file beside it")


_Content = bytes | str | Callable[[Path], Any]


def write_output_files(targets: Mapping[Path, _Content] | Mapping[str, _Content]) -> list[Path]:
    """Write several single files all or nothing.

    Each target's content (bytes, text, or ``write(tmp_path)`` that fills the temporary) is staged
    beside it; only when every one is staged are they renamed into place. If a file cannot be staged or
    renamed, the ones already renamed are rolled back (a previous file restored), the temporaries and
    any folder created are removed, and an :class:`OutputError` names the file. Files get mode 0666
    less the user's umask. Check the paths before the long work with :func:`check_output_file`.

    Parameters
    ----------
    targets : mapping of path to bytes, str or callable
        Each output file and its content.

    Returns
    -------
    list of Path
        The files written, in the order given.
    """
    created: list[Path] = []
    staged: list[tuple[Path, Path]] = []
    done: list[tuple[Path, Path | None]] = []
    current: Path | None = None
    try:
        for target, content in targets.items():
            current = path = Path(target)
            missing = [d for d in [path.parent, *path.parent.parents] if not d.exists()]
            for d in reversed(missing):
                d.mkdir()
                created.append(d)
            tmp = _temp_file(path)
            staged.append((tmp, path))
            if callable(content):
                content(tmp)
            else:
                tmp.write_bytes(content.encode() if isinstance(content, str) else content)
        for tmp, path in staged:
            current = path
            backup = None
            if path.exists():
                backup = _temp_file(path)
                os.replace(path, backup)
            done.append((path, backup))
            os.replace(tmp, path)
    except OSError as exc:
        for path, backup in reversed(done):
            if backup is not None:
                os.replace(backup, path)
            elif path.exists():
                path.unlink()
        for tmp, _ in staged:
            if tmp.exists():
                tmp.unlink()
        for d in reversed(created):
            with contextlib.suppress(OSError):
                d.rmdir()
        raise OutputError(f"{current}: cannot be written ({exc.strerror or exc}); nothing was written") from None
    except BaseException:
        for tmp, _ in staged:
            with contextlib.suppress(OSError):
                tmp.unlink()
        raise
    for _, backup in done:
        if backup is not None and backup.exists():
            backup.unlink()
    return [p for _, p in staged]


# --------------------------------------------------------------------------- JSON


NONFINITE = ("refuse", "null")
"""The one JSON policy, by kind of file: a *result* (a study's metrics, a sweep's summary, the physiology
card) refuses a non-finite number -- it would be a wrong result written as if right; a *record* (a lab
session's ``run.json``, an identification's report) is written whatever happened, ``null`` where a number
could not be measured. ``None`` is ``null`` in both: "not applicable"."""


def _plain(value: Any, where: str, nonfinite: str) -> Any:
    if isinstance(value, Mapping):
        return {str(k): _plain(v, f"{where}.{k}" if where else str(k), nonfinite) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v, f"{where}[{i}]", nonfinite) for i, v in enumerate(value)]
    if isinstance(value, bool) or value is None or isinstance(value, str):
        return value
    if hasattr(value, "item") and callable(value.item) and getattr(value, "shape", None) == ():
        value = value.item()  # numpy scalars
    if isinstance(value, bool):
        return value
    if isinstance(value, int):
        return int(value)
    if isinstance(value, float):
        if math.isfinite(value):
            return float(value)
        if nonfinite == "null":
            return None
        raise OutputError(
            f"non-finite number at '{where or '(top level)'}' ({'NaN' if math.isnan(value) else value}): "
            "refused rather than written"
        )
    if nonfinite == "null":
        return str(value)  # a record keeps what it was given (a path, an enum) as text
    raise OutputError(f"'{where}': a {type(value).__name__} is not a JSON value")


def to_json(value: Any, indent: int | None = 2, nonfinite: str = "refuse") -> str:
    """``value`` as strict JSON text by the one policy (:data:`NONFINITE`): numpy scalars become numbers;
    a non-finite number raises :class:`OutputError` naming where (``nonfinite="refuse"``, results) or is
    ``null`` (``nonfinite="null"``, records, where other objects are written as text).

    Examples
    --------
    >>> import numpy as np
    >>> to_json({"a": np.float64(1.5), "b": [1, None]}, indent=None)
    '{"a": 1.5, "b": [1, null]}'
    >>> to_json({"latency_ms": float("nan")}, indent=None, nonfinite="null")
    '{"latency_ms": null}'
    """
    if nonfinite not in NONFINITE:
        raise ValueError(f"nonfinite must be one of {NONFINITE}, got {nonfinite!r}")
    return json.dumps(_plain(value, "", nonfinite), indent=indent, allow_nan=False)


def strict_json(value: Any, indent: int | None = 2) -> str:
    """A result as JSON: :func:`to_json` refusing a non-finite number (:class:`OutputError` naming where).

    Examples
    --------
    >>> import numpy as np
    >>> strict_json({"a": np.float64(1.5), "b": [1, None]}, indent=None)
    '{"a": 1.5, "b": [1, null]}'
    """
    return to_json(value, indent, "refuse")


# --------------------------------------------------------------------------- bounded parsing


def _depth(value: Any) -> int:
    """How deeply lists and mappings nest in ``value`` (0 for a scalar), without recursion."""
    deepest, todo = 0, [(value, 1)]
    while todo:
        v, d = todo.pop()
        if isinstance(v, Mapping):
            children = list(v.values())
        elif isinstance(v, (list, tuple)):
            children = list(v)
        else:
            continue
        deepest = max(deepest, d)
        if d <= MAX_NESTING * 4:  # deep enough to refuse: stop looking
            todo.extend((c, d + 1) for c in children)
    return deepest


def _too_deep(source: str, what: str, max_depth: int) -> InputFileError:
    return InputFileError(f"{source}: arrays or tables nested deeper than {max_depth} levels: not a {what} file")


def loads_json(text: str | bytes, *, source: str = "input", what: str = "JSON", max_depth: int = MAX_NESTING) -> Any:
    """Parse JSON text nesting at most ``max_depth`` levels; :class:`InputFileError` naming ``source``
    otherwise (not JSON, too deep). NaN and infinity, which JSON does not have, are refused too.

    Examples
    --------
    >>> loads_json('{"a": [1, 2]}')
    {'a': [1, 2]}
    >>> loads_json("[" * 100 + "]" * 100, source="x.json")
    Traceback (most recent call last):
    ...
    fesknee.files.InputFileError: x.json: arrays or tables nested deeper than 32 levels: not a JSON file
    """

    def constant(name: str) -> Any:
        raise ValueError(f"{name} is not a JSON number")

    try:
        value = json.loads(text, parse_constant=constant)
    except RecursionError:
        raise _too_deep(source, what, max_depth) from None
    except UnicodeDecodeError as exc:
        raise InputFileError(f"{source}: not UTF-8 text ({exc.reason})") from None
    except ValueError as exc:  # json.JSONDecodeError and the constants
        raise InputFileError(f"{source}: not a {what} file ({exc})") from None
    if _depth(value) > max_depth:
        raise _too_deep(source, what, max_depth)
    return value


_TOML_TOKEN = re.compile(r"""#|\"\"\"|'''|"|'|[\[\]{}=,.\n]""")


def _closing(text: str, pos: int, quote: str) -> int:
    """The index after the string that ``quote`` opened before ``pos`` (escapes in basic strings)."""
    while True:
        j = text.find(quote, pos)
        if j < 0:
            return len(text)
        if quote[0] == "'":
            return j + len(quote)
        k = j
        while k > pos and text[k - 1] == "\\":
            k -= 1
        if (j - k) % 2 == 0:  # not escaped
            return j + len(quote)
        pos = j + 1


def _toml_nesting(text: str, limit: int = 1 << 30) -> int:
    """How deeply a TOML text nests, read before parsing it (linear: ``tomllib`` takes seconds for a
    key of 100000 dotted parts): brackets and braces, plus the dotted parts of a key, outside strings
    and comments; the scan stops once it is deeper than ``limit``."""
    depth = deepest = dots = pos = 0
    while (m := _TOML_TOKEN.search(text, pos)) is not None:
        tok, pos = m.group(), m.end()
        if tok == "#":
            nl = text.find("\n", pos)
            pos = len(text) if nl < 0 else nl
        elif tok[0] in "\"'":
            pos = _closing(text, pos, tok)
        elif tok in "[{":
            depth, dots = depth + 1, 0
        elif tok in "]}":
            depth, dots = max(depth - 1, 0), 0
        elif tok == ".":
            dots += 1
        else:
            dots = 0
        deepest = max(deepest, depth + dots)
        if deepest > limit:
            break
    return deepest


def loads_toml(text: str, *, source: str = "input", what: str = "TOML", max_depth: int = MAX_NESTING) -> dict:
    """Parse TOML text nesting at most ``max_depth`` levels (dotted keys count); :class:`InputFileError`
    naming ``source`` otherwise.

    Examples
    --------
    >>> loads_toml("a = " + "[" * 40 + "]" * 40, source="x.toml", what="subject")
    Traceback (most recent call last):
    ...
    fesknee.files.InputFileError: x.toml: arrays or tables nested deeper than 32 levels: not a subject file
    """
    import tomllib

    if _toml_nesting(text, max_depth) > max_depth:
        raise _too_deep(source, what, max_depth)
    try:
        value = tomllib.loads(text)
    except RecursionError:
        raise _too_deep(source, what, max_depth) from None
    except tomllib.TOMLDecodeError as exc:
        raise InputFileError(f"{source}: not valid TOML: {exc}") from None
    if _depth(value) > max_depth:
        raise _too_deep(source, what, max_depth)
    return value


def read_json_file(
    path: str | Path, *, what: str = "JSON", max_bytes: int = MAX_JSON_BYTES, max_depth: int = MAX_NESTING
) -> Any:
    """A JSON file read with :func:`read_input_file` (a regular file of at most ``max_bytes``) and
    parsed with :func:`loads_json`; :class:`InputFileError` naming the file otherwise."""
    return loads_json(
        read_input_file(path, what=what, max_bytes=max_bytes), source=str(path), what=what, max_depth=max_depth
    )


# --------------------------------------------------------------------------- CSV

MAX_CSV_BYTES = 256 * 2**20
"""Largest CSV file read [bytes] (recordings, tables, references: every CSV fesknee reads)."""


def check_input_file(
    path: str | Path, max_bytes: int, what: str = "input", error: type[Exception] = InputFileError
) -> int:
    """Size [bytes] of ``path`` if it is a regular file of at most ``max_bytes``; else ``error`` (a folder, a
    device such as ``/dev/zero``, a pipe are refused before anything opens them; ``FileNotFoundError``
    when there is nothing)."""
    path = Path(path)
    try:
        st = os.stat(path)
    except FileNotFoundError:
        raise FileNotFoundError(f"{path}: no such file") from None
    except OSError as exc:
        raise error(f"{path}: cannot read the {what} ({exc.strerror})") from None
    if not stat.S_ISREG(st.st_mode):
        raise error(f"{path}: not a regular file (the {what} must be a file, not a device, pipe or folder)")
    if st.st_size > max_bytes:
        raise error(
            f"{path}: {st.st_size / 2**20:.1f} MiB is larger than the {max_bytes / 2**20:g} MiB an {what} may be"
        )
    return int(st.st_size)


def read_csv(
    path: str | Path, what: str = "table", max_bytes: int = MAX_CSV_BYTES, error: type[Exception] = InputFileError
):
    """The one CSV reader: ``path`` checked (:func:`check_input_file`), then parsed by pandas into a
    DataFrame; a file pandas cannot parse is ``error`` ("not a readable CSV file") naming the file."""
    import pandas as pd

    check_input_file(path, max_bytes, what, error)
    try:
        return pd.read_csv(path)
    except Exception as exc:  # pandas raises many types for a bad file; all mean "not a CSV table"
        raise error(f"{path}: not a readable CSV file ({exc})") from None
