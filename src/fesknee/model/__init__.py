"""The muscle-knee model: parameters, geometry, muscle, full and reduced models."""

from .._lazy import lazy_exports
from . import consistency  # noqa: F401  (registers the subject's physics checks with params)

_EXPORTS = {
    "load_subject": "params",
    "Subject": "params",
    "Stim": "stimulation",
    "passive_equilibrium": "passive",
}
__all__ = sorted(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
