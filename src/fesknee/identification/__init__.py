"""Identification of subject parameters from experiments (chapter Section 2.3; docs/identification.md).

Modules:

=================  ============================================================
``inputs``         the input error, the regular-file and size rule, printable text
``io``             C3D and CSV recordings: read (regular files, size cap), check, fill short gaps, write; the
                   all-or-nothing output writer
``c3d``            C3D header checked, then ezc3d in a child process with memory, CPU and time limits
``kinematics``     knee angle from markers, thigh inclination, zero-phase filter, derivatives, release
``pendulum``       least squares on Eq. 11 and other passive structures, trajectory refinement, metrics
``checks``         did a fit identify something: swing, residual, sd, convergence, schema ranges
``workflow``       what ``fesknee identify`` calls: pendulum, geometry, force-length, each checked
``anthropometry``  shank-and-foot I, m, l from body mass, height and sex (de Leva 1996)
``geometry_fit``   Levenberg-Marquardt fit of L_0, r, L_iq, L_ii to muscle lengths (Table 1)
``force_length``   b_l of Eq. 12 from isometric forces
``synth``          synthetic pendulum trials: the full model swings, Vicon-style markers
``recovery``       the recovery table of docs/identification.md (python -m fesknee.identification.pendulum.recovery)
``plots``          measured against re-simulated angle (Fig. 4)
=================  ============================================================

The passive torque and the passive structures are :mod:`fesknee.model.passive`.
"""

from .._lazy import lazy_exports

_EXPORTS = {
    "identify_recording": "workflow",
    "identify_geometry": "workflow",
    "identify_force_length": "workflow",
    "subject_from_fit": "workflow",
}
__all__ = sorted(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
