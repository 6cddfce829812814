"""Stimulation safety: what stands between any controller and the muscle.

* :mod:`~fesknee.safety.envelope` -- the limits no command passes (stateless and stateful, pure);
* :mod:`~fesknee.safety.sensor` -- plausibility of each angle sample;
* :mod:`~fesknee.safety.supervisor` -- any controller behind sensor checks, fault fallback and the envelope;
* :mod:`~fesknee.safety.faults` -- fault specs and the wrappers that inject them.

The real-time loop, the devices and the sensors are in :mod:`fesknee.lab`; the fault matrix is
:mod:`fesknee.studies.fault_matrix`. See ``docs/safety.md``.
"""

from .._lazy import lazy_exports

_EXPORTS = {
    "Envelope": "envelope",
    "Supervisor": "supervisor",
    "SupervisorConfig": "supervisor",
    "safety_chain": "chain",
}
__all__ = sorted(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
