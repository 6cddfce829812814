"""The loop's dead-man: a monitor thread that stops stimulation when the loop stops beating.

The real-time loop calls :meth:`DeadMan.beat` when it has its command and after the stimulator
acknowledged it (the wait for the acknowledgement has the driver's own deadline, which the first
beat grants as grace). A thread
of its own (not the loop's; under SCHED_FIFO one priority above the loop when the loop has one)
waits for the next beat; when none came for ``timeout`` seconds it *trips*: it calls the
stimulator's ``emergency_stop`` (stimulation off at once and for good, without waiting for the
loop), notes the time, and calls ``on_trip`` (the loop uses it to end the run: it interrupts the
hung step when the loop runs in the main thread).

The default timeout is two periods: a loop that beats every period and then misses one beat
(a whole period without a command) is stopped within one further period. A step that hangs in
Python code (a blocking call, a busy loop, a deadlock on a lock) cannot keep the monitor from
running; a step that hangs inside C code *holding the GIL* blocks this thread too -- and with it
pysciencemode's keep-alive thread, so that then the RehaStim2's own watchdog stops stimulation.

Examples
--------
>>> import time
>>> class Stim:
...     stopped = None
...     def emergency_stop(self, t=None): self.stopped = t
>>> s = Stim()
>>> dm = DeadMan(s, timeout=0.02, epoch=time.monotonic()).start()
>>> dm.beat(); time.sleep(0.1); dm.close()
>>> dm.tripped, s.stopped is not None
(True, True)
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable

from . import sched
from .stimulators.base import StopsAtOnce

__all__ = ["DeadMan"]


class DeadMan:
    """A heartbeat monitor (see the module docstring).

    Parameters
    ----------
    stimulator : has ``emergency_stop(t)`` (else ``stop()`` is called from the monitor's thread)
    timeout : longest time without a beat [s], > 0
    epoch : the loop's clock value at run time 0 (to give the trip in run time) [s]
    clock : the loop's monotonic clock [s]
    on_trip : called (from the monitor's thread) after the stop
    priority : SCHED_FIFO priority of the monitor thread (``None``: the normal scheduler)

    Attributes
    ----------
    tripped_at : clock time of the trip [s], or ``None``
    deadline : clock time [s] of the deadline the trip enforced (last beat + timeout), or ``None``
    stop_sent_at : clock time when the emergency stop had been sent [s], or ``None``
    last_beat : clock time of the last beat [s]
    """

    def __init__(
        self,
        stimulator,
        timeout: float,
        epoch: float,
        clock: Callable[[], float] = time.monotonic,
        on_trip: Callable[[], None] | None = None,
        priority: int | None = None,
    ):
        if not (isinstance(timeout, (int, float)) and math.isfinite(timeout) and timeout > 0):
            raise ValueError(f"the dead-man timeout must be a finite number > 0 s, got {timeout}")
        self.stimulator, self.timeout, self.epoch, self.clock = stimulator, float(timeout), epoch, clock
        self.on_trip, self.priority = on_trip, priority
        self.last_beat = clock()
        self.tripped_at: float | None = None
        self.deadline: float | None = None
        self.stop_sent_at: float | None = None
        self.error: str | None = None
        self._done = threading.Event()
        self._wake = threading.Event()  # the deadline moved earlier (or close): look again
        self._thread = threading.Thread(target=self._watch, name="fesknee-deadman", daemon=True)

    @property
    def tripped(self) -> bool:
        """True once the monitor stopped stimulation."""
        return self.tripped_at is not None

    def start(self) -> DeadMan:
        """Start watching (the time of the call counts as the first beat)."""
        self.last_beat = self.clock()
        self._thread.start()
        return self

    def beat(self, grace: float = 0.0) -> None:
        """The loop is alive. ``grace`` [s] extends the next deadline: the loop is about to wait for
        the stimulator's acknowledgement, which has its own deadline (the driver's)."""
        new = self.clock() + grace
        earlier = new < self.last_beat  # after a grace: the monitor sleeps towards a later deadline
        self.last_beat = new
        if earlier:
            self._wake.set()

    def close(self) -> None:
        """Stop watching."""
        self._done.set()
        self._wake.set()
        if self._thread.is_alive() and self._thread is not threading.current_thread():
            self._thread.join(timeout=1.0)

    def _watch(self) -> None:
        sched.set_fifo(self.priority)
        while not self._done.is_set():
            self._wake.clear()  # before reading the beat: a beat after the read sets it again
            due = self.last_beat + self.timeout
            left = due - self.clock()
            if left > 0:
                self._wake.wait(left)
                continue
            self._trip(due)
            return

    def _trip(self, due: float) -> None:
        now = self.clock()
        t_run = now - self.epoch
        self.deadline, self.tripped_at = due, now
        try:
            if isinstance(self.stimulator, StopsAtOnce):
                self.stimulator.emergency_stop(t_run)
            else:
                self.stimulator.stop()
        except Exception as exc:  # noqa: BLE001 -- noted; the device's own watchdog is the last line
            self.error = f"{type(exc).__name__}: {exc}"
        self.stop_sent_at = self.clock()
        if self.on_trip is not None:
            self.on_trip()
