"""The pendulum test: recordings, the fit of the passive knee, synthetic trials and their recovery table.

* :mod:`~fesknee.identification.pendulum.io` -- C3D and CSV recordings: read, check, fill short gaps, write;
* :mod:`~fesknee.identification.pendulum.fit` -- least squares on Eq. 11 and the other passive structures,
  trajectory refinement, clinical metrics;
* :mod:`~fesknee.identification.pendulum.synth` -- synthetic trials: the full model swings, Vicon-style markers;
* :mod:`~fesknee.identification.pendulum.recovery` -- the recovery table of ``docs/identification.md``;
* :mod:`~fesknee.identification.pendulum.plots` -- measured against re-simulated angle (Fig. 4).
"""
