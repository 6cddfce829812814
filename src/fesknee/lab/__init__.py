"""The lab: the real world around the loop -- devices, sensors, the recording and the live view.

* :mod:`~fesknee.lab.realtime` -- the wall-clock loop (sensor -> supervisor -> stimulator);
* :mod:`~fesknee.lab.deadman` -- the loop's dead-man (a monitor thread fed a heartbeat);
* :mod:`~fesknee.lab.rehastim` -- the RehaStim2 through pysciencemode;
* :mod:`~fesknee.lab.emulator` -- a RehaStim2 on a pseudo-terminal (``fesknee emulate rehastim2``).

The simulated knee the loop can drive is :class:`fesknee.simulation.virtual.VirtualDevice`.
See ``docs/lab.md``.
"""
