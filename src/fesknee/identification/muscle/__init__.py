"""The active muscle: stimulated recordings, the fit of recruitment, F0 and the chemical input.

* :mod:`~fesknee.identification.muscle.io` -- the CSV a dynamometer or a free-shank trial writes;
* :mod:`~fesknee.identification.muscle.fit` -- the fit from a stimulated recording;
* :mod:`~fesknee.identification.muscle.synth` -- synthetic protocols and the plant that plays them;
* :mod:`~fesknee.identification.muscle.recovery` -- the recovery table of ``docs/identification.md``;
* :mod:`~fesknee.identification.muscle.plots` -- measured against re-simulated torque or angle.
"""
