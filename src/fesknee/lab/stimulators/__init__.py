"""Stimulators: what the wall-clock loop sends its commands to.

* :mod:`~fesknee.lab.stimulators.base` -- what every stimulator shares (:class:`StimulatorError`);
* :mod:`~fesknee.lab.stimulators.rehastim2` -- the RehaStim2 through pysciencemode;
* :mod:`~fesknee.lab.stimulators.rehastim2_emulator` -- a RehaStim2 on a pseudo-terminal
  (``fesknee emulate rehastim2``), also in a process of its own (``EmulatorProcess``).

The simulated knee the loop can drive is :class:`fesknee.simulation.virtual.VirtualDevice`.
"""
