"""The signals that end a process, handled so that a run ends as it does on SIGTERM.

A signal whose default action ends the process (POSIX "Term" or "Core") and that can be caught:
SIGHUP (the terminal closed, SSH dropped), SIGINT, SIGQUIT, SIGUSR1, SIGUSR2, SIGALRM, SIGTERM,
SIGSTKFLT, SIGXCPU, SIGVTALRM, SIGPROF, SIGIO, SIGPWR and the real-time signals. Left out: SIGKILL and
SIGSTOP (they cannot be caught), the hardware faults SIGSEGV, SIGBUS, SIGFPE, SIGILL, SIGTRAP, SIGSYS
and SIGABRT (after a real fault a Python handler cannot run: the process ends and the device's own
watchdog stops it), and a signal the process was started with ignored (``nohup`` ignores SIGHUP; Python
ignores SIGPIPE and SIGXFSZ, whose errors are then exceptions): it stays ignored. SIGTERM and SIGINT are
handled even when inherited ignored (a background job inherits SIGINT ignored).

Examples
--------
>>> import signal
>>> signal.SIGHUP in terminating_signals() and signal.SIGSEGV not in terminating_signals()
True
>>> signal_name(signal.SIGRTMIN + 2)
'SIGRTMIN+2'
"""

from __future__ import annotations

import contextlib
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterator

__all__ = ["terminating_signals", "signal_name", "signal_exit_code", "handling", "Backstop", "BACKSTOP_S"]

BACKSTOP_S = 5.0
"""How long after a stop was asked the loop has to come back before :class:`Backstop` ends the process [s]."""

_NAMED = (
    "SIGHUP",
    "SIGINT",
    "SIGQUIT",
    "SIGUSR1",
    "SIGUSR2",
    "SIGALRM",
    "SIGTERM",
    "SIGSTKFLT",
    "SIGXCPU",
    "SIGVTALRM",
    "SIGPROF",
    "SIGIO",
    "SIGPWR",
)
ALWAYS = ("SIGTERM", "SIGINT")  # handled even when inherited ignored


def terminating_signals() -> list[int]:
    """The catchable signals whose default action ends the process, on this platform (see above)."""
    out = [int(getattr(signal, n)) for n in _NAMED if hasattr(signal, n)]
    if hasattr(signal, "SIGRTMIN"):
        out += list(range(int(signal.SIGRTMIN), int(signal.SIGRTMAX) + 1))
    return sorted(set(out))


def signal_name(signum: int) -> str:
    """``SIGHUP``, ``SIGRTMIN+3``, ... for a signal number."""
    try:
        return signal.Signals(signum).name
    except ValueError:
        if hasattr(signal, "SIGRTMIN") and signal.SIGRTMIN <= signum <= signal.SIGRTMAX:
            return f"SIGRTMIN+{signum - signal.SIGRTMIN}"
        return f"signal {signum}"


def signal_exit_code(name: str) -> int:
    """The shell's exit status of a process ended by the signal ``name``: 128 + its number."""
    if name.startswith("SIGRTMIN+"):
        return 128 + int(signal.SIGRTMIN) + int(name[len("SIGRTMIN+") :])
    num = getattr(signal, name, None)
    return 128 + int(num) if num is not None else 143


@contextlib.contextmanager
def handling(on_signal: Callable[[int, object], None], skip: tuple[int, ...] = ()) -> Iterator[list[int]]:
    """``on_signal`` for every terminating signal (but ``skip``) while inside, in the main thread (else
    nothing); yields the signals handled; the previous handlers come back on the way out."""
    previous: dict[int, object] = {}
    if threading.current_thread() is threading.main_thread():
        always = {int(getattr(signal, n)) for n in ALWAYS}
        for sig in terminating_signals():
            if sig in skip:
                continue
            try:
                if signal.getsignal(sig) == signal.SIG_IGN and sig not in always:
                    continue  # started ignored (nohup): the user's choice
                previous[sig] = signal.signal(sig, on_signal)
            except (OSError, ValueError):  # reserved by the C library on this platform
                continue
    try:
        yield list(previous)
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler if handler is not None else signal.SIG_DFL)  # type: ignore[arg-type]


class Backstop:
    """The last resort when the loop does not come back (a controller plugin whose ``reset`` or ``step``
    blocks, or catches the dead-man's interrupt and carries on): ``grace`` s after a stop was asked (a
    signal, the dead-man, the stop file), or ``warmup`` s into the warm-up before the clock starts, a
    thread of its own stops the device (``emergency_stop``, else ``stop``), says why on stderr and ends
    the process with the stop's exit status (128 + the signal's number, 6 for the dead-man, 1 else).
    The recording is then what a SIGKILL leaves: every period up to the last, readable.

    Parameters
    ----------
    stimulator : the device
    reason : the stop asked so far (``None``: none)
    note : asks a stop (called with the warm-up's reason when the warm-up overruns)
    grace, warmup : [s]
    """

    def __init__(
        self,
        stimulator,
        reason: Callable[[], str | None],
        note: Callable[[str], None],
        grace: float = BACKSTOP_S,
        warmup: float | None = None,
    ):
        self.stimulator, self.reason, self.note, self.grace = stimulator, reason, note, grace
        self.warmup_until = None if warmup is None else time.monotonic() + warmup
        self._done = threading.Event()
        self._thread = threading.Thread(target=self._watch, name="fesknee-backstop", daemon=True)

    def __enter__(self) -> Backstop:
        self._thread.start()
        return self

    def warmed_up(self) -> None:
        """The clock starts: the warm-up's bound no longer applies."""
        self.warmup_until = None

    def __exit__(self, *exc) -> None:
        self._done.set()
        self._thread.join(timeout=1.0)

    def _watch(self) -> None:
        asked_at = None
        while not self._done.wait(0.02):
            now = time.monotonic()
            if self.warmup_until is not None and now > self.warmup_until and self.reason() is None:
                self.note("warmup: the controller's reset or first step did not return in time")
            if self.reason() is None:
                continue
            asked_at = now if asked_at is None else asked_at
            if now - asked_at > self.grace and not self._done.is_set():
                self._end(str(self.reason()))
                return

    def _end(self, reason: str) -> None:
        try:
            stop = getattr(self.stimulator, "emergency_stop", None)
            stop() if stop is not None else self.stimulator.stop()
        except Exception:  # noqa: BLE001, S110 -- the device's own watchdog is the last line
            pass
        if reason.startswith("signal:"):
            code = signal_exit_code(reason[len("signal:") :])
        else:
            code = 6 if reason == "deadman" else 1
        sys.stderr.write(
            f"fesknee: error: the loop did not come back within {self.grace:g} s of the stop ({reason}): "
            f"stimulation stopped from the backstop's thread; ending (exit {code})\n"
        )
        sys.stderr.flush()
        os._exit(code)
