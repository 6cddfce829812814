"""What the emulated stimulators share: a device on a pseudo-terminal, served by a thread of its own.

:class:`PtyDevice` opens the pseudo-terminal (``os.openpty``, raw mode; ``port`` is the slave's path,
what a driver opens), and gives the thread's life cycle -- :meth:`~PtyDevice.start`,
:meth:`~PtyDevice.close`, a context manager -- and :meth:`~PtyDevice.disconnect` (a pulled cable).
A subclass's ``_serve`` is the device: it reads ``master`` until ``_closed`` is set, and neither reads
nor answers while ``_disconnected`` is.
"""

from __future__ import annotations

import contextlib
import os
import threading
import tty
from typing import Any

__all__ = ["PtyDevice"]


class PtyDevice:
    """A device on a pseudo-terminal (see the module docstring); ``name`` names its thread."""

    def __init__(self, name: str):
        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)
        self.port = os.ttyname(self.slave)
        self._closed = threading.Event()
        self._disconnected = threading.Event()
        self._thread = threading.Thread(target=self._serve, name=name, daemon=True)

    def _serve(self) -> None:  # pragma: no cover - every device overrides it
        raise NotImplementedError

    def start(self) -> Any:
        """Start the device thread; returns the device."""
        self._thread.start()
        return self

    def disconnect(self) -> None:
        """Pull the cable: from now on nothing is read or answered."""
        self._disconnected.set()

    def close(self) -> None:
        """Stop the device and close the pseudo-terminal."""
        self._closed.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)
        for fd in (self.master, self.slave):
            with contextlib.suppress(OSError):
                os.close(fd)

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.close()
