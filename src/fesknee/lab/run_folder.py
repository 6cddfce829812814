"""The files of ``fesknee run`` checked before the session: the run folder, the report, the stop file.

:func:`check_run_folder`, :func:`check_report_file` and :func:`check_stop_file` refuse, before any
device is opened, what would fail or mislead later: a ``--out`` that is a file, a non-empty folder, a
symbolic link to nowhere, a kernel pseudo-filesystem or a folder that cannot be written (a real
probe); a ``--report`` there; an emergency stop file in a folder that does not exist (it could
never appear: the stop would be a promise nobody can keep).

:class:`RunFolderLock` claims the run folder for one process: an exclusive ``flock`` on
:data:`LOCK_NAME` inside it, taken before the devices are opened and held until ``run.json`` is
written. A second run given the same ``--out`` is refused at once (exit 2) instead of writing
over the first one's recording; the kernel releases the lock when its process dies, even by
SIGKILL, so a crashed run never blocks a folder (its recording keeps the folder non-empty).

Examples
--------
>>> import tempfile, pathlib
>>> out = pathlib.Path(tempfile.mkdtemp()) / "run1"
>>> with RunFolderLock(out):
...     RunFolderLock(out).acquire()
Traceback (most recent call last):
...
ValueError: --out ...run1 is being written by another run (process ...): give each run its own folder
>>> out.exists()  # nothing was written: the folder made for the lock is removed with it
False
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import os
from pathlib import Path
from types import TracebackType

from ..files import OutputError, check_output_file

__all__ = ["LOCK_NAME", "RunFolderLock", "check_run_folder", "check_report_file", "check_stop_file"]

LOCK_NAME = ".fesknee-run.lock"
"""The lock file inside a run folder while a run writes it (removed at the end of the run)."""

_PSEUDO = ("/proc", "/sys")


def _pseudo(path: Path) -> str | None:
    real = os.path.realpath(path)
    return next((r for r in _PSEUDO if real == r or real.startswith(r + os.sep)), None)


def _probe(folder: Path, label: str) -> None:
    """Create and remove a file in ``folder``: a real test (permissions, read-only mounts, quotas)."""
    probe = folder / f".fesknee-probe-{os.getpid()}-{os.urandom(4).hex()}"
    try:
        os.close(os.open(probe, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o600))
        os.unlink(probe)
    except OSError as exc:
        raise ValueError(f"{label}: cannot write in {folder} ({exc.strerror or exc})") from None


def check_run_folder(path: str | os.PathLike) -> Path:
    """``--out``: a new folder in an existing, writable one, or an existing empty writable folder;
    :class:`ValueError` naming why not."""
    p = Path(path)
    root = _pseudo(p)
    if root is not None:
        raise ValueError(f"--out {p}: {root} is a kernel pseudo-filesystem, not a place for a recording")
    if p.is_symlink() and not p.exists():
        raise ValueError(f"--out {p} is a symbolic link to {os.readlink(p)}, which does not exist: give a folder")
    if p.exists() and not p.is_dir():
        raise ValueError(f"--out {p} is a file: give a new (or empty) folder for the run")
    if p.is_dir():
        try:
            entries = os.listdir(p)
        except OSError as exc:
            raise ValueError(f"--out {p}: cannot list the folder ({exc.strerror or exc})") from None
        if entries:
            raise ValueError(f"--out {p} is not empty: a run is never written over another; give a new folder")
        _probe(p, f"--out {p}")
        return p
    parent = p.parent if str(p.parent) else Path(".")
    if not parent.is_dir():
        raise ValueError(f"--out {p}: the folder {parent} does not exist")
    _probe(parent, f"--out {p}")
    return p


def check_report_file(path: str | os.PathLike) -> Path:
    """``--report``: a file that can be written in an existing folder; :class:`ValueError` otherwise."""
    p = Path(path)
    if p.is_dir():
        raise ValueError(f"--report {p} is a folder: give a file name (e.g. {p}/run.json)")
    parent = p.parent if str(p.parent) else Path(".")
    if _pseudo(p) is None and not parent.is_dir():
        raise ValueError(f"--report {p}: the folder {parent} does not exist")
    try:
        check_output_file(p, option="--report")
    except OutputError as exc:
        raise ValueError(str(exc)) from None
    return p


def check_stop_file(path: str | os.PathLike) -> Path:
    """``--stop-file``: a file that does not exist yet, in a folder that does and that this process can
    search (else the file could never be seen to appear); :class:`ValueError` otherwise."""
    p = Path(path)
    if os.path.lexists(p):
        raise ValueError(f"the stop file {p} exists already: remove it to start")
    parent = p.parent if str(p.parent) else Path(".")
    if not parent.is_dir():
        raise ValueError(
            f"--stop-file {p}: the folder {parent} does not exist, so the stop file could never appear: "
            "give a file in an existing folder"
        )
    if not os.access(parent, os.X_OK):
        raise ValueError(f"--stop-file {p}: the folder {parent} cannot be searched, so the stop file could not be seen")
    return p


class RunFolderLock:
    """An exclusive claim on a run folder (see the module docstring); a context manager.

    Parameters
    ----------
    folder : the run folder (created when missing; removed again at release when the lock made it
        and nothing else was written into it)
    """

    def __init__(self, folder: str | os.PathLike):
        self.folder = Path(folder)
        self.path = self.folder / LOCK_NAME
        self._fd: int | None = None
        self._created = False

    def acquire(self) -> RunFolderLock:
        """Take the lock; :class:`ValueError` when another run holds it or the folder is not empty."""
        for _ in range(5):
            if self._try():
                return self
        raise ValueError(f"--out {self.folder}: the lock file kept being replaced; is another program using it?")

    def _try(self) -> bool:
        """One attempt: True when locked; False when the lock file was removed meanwhile (retry)."""
        try:
            os.mkdir(self.folder)
            self._created = True
        except FileExistsError:
            pass
        except OSError as exc:
            raise ValueError(f"--out {self.folder}: cannot create the folder ({exc.strerror or exc})") from None
        try:
            fd = os.open(self.path, os.O_CREAT | os.O_RDWR | os.O_NOFOLLOW | os.O_CLOEXEC, 0o644)
        except FileNotFoundError:  # the folder went away (a previous holder removed its empty folder)
            return False
        except OSError as exc:
            self._undo()
            raise ValueError(f"--out {self.folder}: cannot create {LOCK_NAME} ({exc.strerror or exc})") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            holder = ""
            with contextlib.suppress(OSError, ValueError):
                holder = os.pread(fd, 64, 0).decode().strip()
            os.close(fd)
            if exc.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                raise ValueError(
                    f"--out {self.folder} is being written by another run (process {holder or '?'}): "
                    "give each run its own folder"
                ) from None
            raise ValueError(f"--out {self.folder}: cannot lock it ({exc.strerror or exc})") from None
        try:
            same = os.stat(self.path, follow_symlinks=False).st_ino == os.fstat(fd).st_ino
        except OSError:
            same = False
        if not same:  # the previous holder removed the file (its run ended) between our open and flock
            os.close(fd)
            return False
        self._fd = fd
        others = [n for n in os.listdir(self.folder) if n != LOCK_NAME]
        if others:  # a run that ended just before this one took the lock
            self.release()
            raise ValueError(
                f"--out {self.folder} is not empty: a run is never written over another; give a new folder"
            )
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        return True

    def _undo(self) -> None:
        if self._created:
            with contextlib.suppress(OSError):
                self.folder.rmdir()
            self._created = False

    def release(self) -> None:
        """Remove the lock file and release the lock (and the folder, if the lock made it and it is empty)."""
        if self._fd is None:
            return
        with contextlib.suppress(OSError):
            os.unlink(self.path)  # before the unlock: a run waiting for it then finds the folder as it is
        os.close(self._fd)
        self._fd = None
        self._undo()

    def __enter__(self) -> RunFolderLock:
        return self.acquire()

    def __exit__(self, kind: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None) -> None:
        self.release()
