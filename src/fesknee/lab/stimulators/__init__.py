"""Stimulators: what the wall-clock loop sends its commands to.

* :mod:`~fesknee.lab.stimulators.base` -- what every stimulator shares (:class:`StimulatorError`);
* :mod:`~fesknee.lab.stimulators.rehastim2` -- the RehaStim2 through pysciencemode;
* :mod:`~fesknee.lab.stimulators.rehastim2_emulator` -- a RehaStim2 on a pseudo-terminal
  (``fesknee emulate rehastim2``), also in a process of its own (``EmulatorProcess``);
* :mod:`~fesknee.lab.stimulators.p24` -- the RehaStim P24 (ScienceMode4) through science_mode_4;
* :mod:`~fesknee.lab.stimulators.p24_emulator` -- a RehaStim P24 on a pseudo-terminal
  (``fesknee emulate p24``), also in a process of its own (``P24EmulatorProcess``);
* :mod:`~fesknee.lab.stimulators.device_process` -- an emulated device in a process of its own.

The simulated knee the loop can drive is :class:`fesknee.simulation.virtual.VirtualDevice`.
"""

from ..._plugins import Registry

__all__ = ["STIMULATORS", "ENTRY_POINT_GROUP"]

ENTRY_POINT_GROUP = "fesknee.stimulators"
"""Entry-point group of users' stimulator drivers: ``name = "module:Driver"``."""

STIMULATORS = Registry(
    "stimulator",
    ENTRY_POINT_GROUP,
    {
        "rehastim2": "fesknee.lab.stimulators.rehastim2:RehaStim2Device",
        "p24": "fesknee.lab.stimulators.p24:P24Device",
    },
)
"""The drivers of the stimulators on a serial port (:class:`fesknee._plugins.Registry`): ``--device``
name -> ``Driver(port, frequency=, envelope=, ack_timeout=)`` with a class attribute ``limits`` (its
:class:`~fesknee.safety.envelope.DeviceLimits`); ``virtual`` (the simulated knee) is not a driver."""
