"""The lab: the real world around the loop -- devices, sensors, the recording and the live view.

* :mod:`~fesknee.lab.realtime` -- the wall-clock loop (sensor -> supervisor -> stimulator);
* :mod:`~fesknee.lab.deadman` -- the loop's dead-man (a monitor thread fed a heartbeat);
* :mod:`~fesknee.lab.stimulators` -- the stimulators: what they share, the RehaStim2 through pysciencemode
  and its emulator on a pseudo-terminal (``fesknee emulate rehastim2``);
* :mod:`~fesknee.lab.sched` -- SCHED_FIFO for the loop, its threads and the emulated hardware;
* :mod:`~fesknee.lab.sensors`, :mod:`~fesknee.lab.recording`, :mod:`~fesknee.lab.live`,
  :mod:`~fesknee.lab.session` -- sensors, the recording, the live view, ``fesknee run``.

The simulated knee the loop can drive is :class:`fesknee.simulation.virtual.VirtualDevice`.
See ``docs/lab.md``.
"""

from .._lazy import lazy_exports

_EXPORTS = {
    "run_realtime": "realtime",
    "run_session": "session",
    "RunOptions": "session",
}
__all__ = sorted(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
