"""fesknee: closed-loop control of the FES-driven knee.

Layout (one folder per role; imports run from the bottom up):

- :mod:`fesknee.model` -- parameters, geometry (Eq. 1-4), muscle (Eq. 6-8, 12), full model
  (Eq. 9-10), reduced model and linearisation (Eq. 29-30), stimulation mapping;
- :mod:`fesknee.control` -- the controller protocol and the controllers;
- :mod:`fesknee.safety` -- the envelope, sensor checks, supervisor and fault injection;
- :mod:`fesknee.simulation` -- the one closed loop (N plants in lockstep) and the public simulate beside it;
- :mod:`fesknee.identification` -- pendulum test, anthropometrics, geometry, force-length;
- :mod:`fesknee.lab` -- the real-time loop, stimulators and sensors;
- :mod:`fesknee.studies` -- scenarios, the chapter's studies and the report;
- :mod:`fesknee.cli` -- the ``fesknee`` command, a thin layer over the above.

The names most scripts need are importable from here (loaded on first use)::

    from fesknee import load_subject, make_controller, simulate_closed_loop, tracking_metrics
"""

from importlib import import_module
from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("fesknee")
except PackageNotFoundError:  # pragma: no cover - running from a source tree
    __version__ = "0.0.0"

_EXPORTS = {
    "load_subject": "fesknee.model.params",
    "Subject": "fesknee.model.params",
    "Stim": "fesknee.model.stimulation",
    "Observation": "fesknee.control.base",
    "make_controller": "fesknee.control.registry",
    "register_controller": "fesknee.control.registry",
    "controller_names": "fesknee.control.registry",
    "simulate_closed_loop": "fesknee.simulation.simulate",
    "simulate_batch": "fesknee.simulation.simulate",
    "simulate_open_loop": "fesknee.simulation.open_loop",
    "tracking_metrics": "fesknee.simulation.metrics",
    "load_scenario": "fesknee.studies.scenarios",
}

__all__ = ["__version__", *_EXPORTS]


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'fesknee' has no attribute {name!r}")


def __dir__():
    return sorted(__all__)
