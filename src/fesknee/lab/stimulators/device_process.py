"""An emulated device in a process of its own, as hardware: it never waits for the PC's process.

:class:`DeviceProcess` starts ``python -c`` with :func:`_device_main`, which builds the emulator
(``"module:Class"`` with keyword arguments; it must have ``port``, ``start()``, ``close()`` and a
``_lock``), under ``SCHED_FIFO`` when allowed, prints its port, and then answers one JSON line per
request line: the new entries of a list attribute since the last request (:meth:`DeviceProcess.log`),
an attribute's value (:meth:`DeviceProcess.attribute`), or a method call (:meth:`DeviceProcess.call`).
Linux's monotonic clock is the machine's, so the device's time stamps compare with the PC's.
"""

from __future__ import annotations

import contextlib
import dataclasses
import importlib
import json
import subprocess
import sys
import threading
import time
from enum import Enum
from typing import Any

__all__ = ["DeviceProcess", "wait_for"]


def wait_for(obj, predicate, timeout: float = 2.0) -> bool:
    """Wait until ``predicate(obj)`` holds (polling every ms); True if it did."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate(obj):
            return True
        time.sleep(0.001)
    return bool(predicate(obj))


class DeviceProcess:
    """An emulator ``factory`` (``"module:Class"``) built with ``kwargs`` in a child process.

    Parameters
    ----------
    factory : ``"package.module:Class"``
    kwargs : JSON-ready keyword arguments of the class
    priority : ``SCHED_FIFO`` priority of the child (``None``: the normal scheduler)

    Attributes
    ----------
    port : the device's port (after :meth:`start`)
    realtime : the child runs under ``SCHED_FIFO``
    """

    def __init__(self, factory: str, kwargs: dict, priority: int | None = 20):
        self._args = (factory, kwargs, priority)
        self._proc: subprocess.Popen | None = None
        self._logs: dict[str, list] = {}
        self._lock = threading.Lock()
        self.port: str | None = None
        self.realtime = False

    def start(self) -> DeviceProcess:
        """Start the child; returns when its port is open."""
        code = f"from {__name__} import _device_main; _device_main()"
        self._proc = subprocess.Popen(
            [sys.executable, "-c", code, json.dumps(self._args)],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
            bufsize=1,
        )
        assert self._proc.stdout is not None  # stdout=PIPE
        line = self._proc.stdout.readline()
        if not line:
            self.close()
            raise RuntimeError(f"the emulator process ({self._args[0]}) did not start")
        msg = json.loads(line)
        self.port, self.realtime = msg["port"], msg["realtime"]
        return self

    def _ask(self, *request):
        with self._lock:
            proc = self._proc
            if proc is None or proc.stdin is None or proc.stdout is None:
                raise EOFError("the emulator process is not running (closed, or never started)")
            proc.stdin.write(json.dumps(request) + "\n")
            proc.stdin.flush()
            line = proc.stdout.readline()
        if not line:
            raise EOFError("the emulator process has ended")
        out = json.loads(line)
        if isinstance(out, dict) and "error" in out:
            raise RuntimeError(f"the emulator process: {out['error']}")
        return out

    def log(self, name: str) -> list[dict]:
        """Every entry of the child's list attribute ``name`` so far (as dicts; kept after close)."""
        seen = self._logs.setdefault(name, [])
        if self._proc is not None:
            seen += self._ask("since", name, len(seen))
        return list(seen)

    def attribute(self, name: str):
        """The child's attribute ``name`` now (JSON-ready)."""
        return self._ask("get", name)

    def call(self, method: str, *args):
        """Call ``method(*args)`` in the child; its result (JSON-ready)."""
        return self._ask("call", method, *args)

    def wait_for(self, predicate, timeout: float = 2.0) -> bool:
        """Wait until ``predicate(self)`` holds (polling every ms); True if it did."""
        return wait_for(self, predicate, timeout)

    def close(self) -> None:
        """Stop the child (the logs fetched before stay readable)."""
        if self._proc is None:
            return
        with contextlib.suppress(OSError, EOFError, ValueError, RuntimeError):
            for name in list(self._logs):
                self.log(name)
            self._ask("close")
        proc, self._proc = self._proc, None
        try:
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=5)
        for f in (proc.stdin, proc.stdout):
            with contextlib.suppress(OSError):
                if f is not None:
                    f.close()

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.close()


def _ready(v: Any) -> Any:
    """``v`` as JSON-ready data (dataclasses as dicts, enums as values)."""
    if dataclasses.is_dataclass(v) and not isinstance(v, type):
        return {k: _ready(x) for k, x in dataclasses.asdict(v).items()}
    if isinstance(v, Enum):
        return v.value
    if isinstance(v, dict):
        return {str(k): _ready(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_ready(x) for x in v]
    return v


def _device_main() -> None:  # pragma: no cover - the child of DeviceProcess
    """The child: the emulator, and one JSON line of answer per request line on stdin."""
    from ..sched import set_fifo

    factory, kwargs, priority = json.loads(sys.argv[1])
    realtime = set_fifo(priority) is not None  # before the device thread starts: it inherits the policy
    module, _, cls = factory.partition(":")
    emu = getattr(importlib.import_module(module), cls)(**kwargs).start()

    def answer(obj) -> None:
        sys.stdout.write(json.dumps(obj) + "\n")
        sys.stdout.flush()

    answer({"port": emu.port, "realtime": realtime})
    try:
        for line in sys.stdin:
            op, *args = json.loads(line)
            try:
                if op == "since":
                    with emu._lock:
                        entries = list(getattr(emu, args[0])[args[1] :])
                    answer(_ready(entries))
                elif op == "get":
                    answer(_ready(getattr(emu, args[0])))
                elif op == "call":
                    answer(_ready(getattr(emu, args[0])(*args[1:])))
                elif op == "close":
                    answer(True)
                    break
            except Exception as exc:  # noqa: BLE001 -- told to the parent, the device goes on
                answer({"error": f"{type(exc).__name__}: {exc}"})
    finally:
        emu.close()
