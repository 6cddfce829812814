"""Controllers (HOSM, MPC, pole placement, PID, ILC) sharing one step protocol (:mod:`~fesknee.control.base`).

The registry (:mod:`~fesknee.control.registry`) names every controller; ``docs/extending.md`` adds one.
"""

from .._lazy import lazy_exports

_EXPORTS = {
    "make_controller": "registry",
    "register_controller": "registry",
    "controller_names": "registry",
    "design_function": "registry",
    "Observation": "base",
    "ObservationBatch": "base",
    "Measurement": "base",
    "Controller": "base",
    "BatchController": "base",
    "as_batch": "base",
    "INFO_KEYS": "base",
    "Actuation": "actuation",
}
__all__ = sorted(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
