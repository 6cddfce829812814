"""Real-time scheduling for the lab's threads and processes (Linux ``SCHED_FIFO``), in one place.

A thread under ``SCHED_FIFO`` runs as soon as it is ready, ahead of every normal (``SCHED_OTHER``)
thread of the machine: a loaded machine cannot make the loop, the dead-man or an emulated device
wait for a core. It needs the privilege (root or ``CAP_SYS_NICE``); without it every function here
leaves the scheduling as it is and says so (``None`` / ``False``).

The Python threads of one process also share the GIL: a normal thread that holds the GIL while the
kernel runs another process keeps every real-time thread of its process waiting (a priority
inversion through the GIL).
:func:`raise_threads` therefore puts every Python thread of the process under ``SCHED_FIFO`` for a
run (pysciencemode's acknowledgement and watchdog threads, the sensors' readers) and
:func:`restore` puts them back.

Examples
--------
>>> old = set_fifo(None)
>>> old is None
True
"""

from __future__ import annotations

import contextlib
import os
import threading
from typing import TypeAlias

__all__ = ["fifo_available", "set_fifo", "restore", "raise_threads", "FIFO_MAX"]

FIFO_MAX = 98
"""Highest priority used (99 is left to the kernel's own threads)."""

Saved: TypeAlias = "tuple[int, int, os.sched_param]"  # a string: autosummary cannot document a runtime generic alias
"""(thread id, policy, parameters) as they were before."""


def set_fifo(priority: int | None, tid: int = 0) -> Saved | None:
    """Put thread ``tid`` (0: the calling thread) under ``SCHED_FIFO`` at ``priority``.

    Returns what to give :func:`restore`, or ``None`` when ``priority`` is ``None`` or the process
    may not (no privilege, not Linux). Threads that the thread starts afterwards inherit the policy.
    """
    if priority is None:
        return None
    prio = max(1, min(int(priority), FIFO_MAX))
    try:
        old = (tid, os.sched_getscheduler(tid), os.sched_getparam(tid))
        os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(prio))
    except (AttributeError, OSError, ValueError):
        return None
    return old


def set_normal(tid: int = 0) -> None:
    """Put thread ``tid`` (0: the calling thread) under the normal scheduler (best effort)."""
    with contextlib.suppress(AttributeError, OSError, ValueError):
        os.sched_setscheduler(tid, os.SCHED_OTHER, os.sched_param(0))


def restore(saved) -> None:
    """Undo :func:`set_fifo` (one saved value) or :func:`raise_threads` (a list of them)."""
    if saved is None:
        return
    for tid, policy, param in [saved] if isinstance(saved, tuple) else saved:
        with contextlib.suppress(AttributeError, OSError, ValueError):  # the thread may have ended
            os.sched_setscheduler(tid, policy, param)


def raise_threads(priority: int | None) -> list[Saved]:
    """Every other live Python thread of the process under ``SCHED_FIFO`` at ``priority``, unless
    it already runs under a real-time policy; the saved policies (for :func:`restore`)."""
    if priority is None:
        return []
    saved = []
    me = threading.get_ident()
    for th in threading.enumerate():
        tid = getattr(th, "native_id", None)
        if th.ident == me or tid is None or not th.is_alive():
            continue
        try:
            if os.sched_getscheduler(tid) in (os.SCHED_FIFO, os.SCHED_RR):
                continue
        except (AttributeError, OSError):
            continue
        s = set_fifo(priority, tid)
        if s is not None:
            saved.append(s)
    return saved


def fifo_available() -> bool:
    """True when this process may use ``SCHED_FIFO`` (tried on the calling thread, then undone)."""
    saved = set_fifo(1)
    restore(saved)
    return saved is not None
