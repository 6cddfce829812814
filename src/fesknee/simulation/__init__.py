"""Simulation: one closed loop (N plants in lockstep) that owns time; pulse windows are never stepped over."""

from .._lazy import lazy_exports

_EXPORTS = {
    "run_loop": "loop",
    "simulate_closed_loop": "simulate",
    "simulate_batch": "simulate",
    "LoopResult": "loop",
    "NoisySensor": "loop",
    "PerfectLink": "loop",
    "simulate_open_loop": "open_loop",
    "simulate_clamped": "plant",
    "tracking_metrics": "metrics",
    "NonFiniteRun": "metrics",
    "VirtualDevice": "virtual",
}
__all__ = sorted(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
