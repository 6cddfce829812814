"""Scenarios, the chapter's studies, the sweeps and the report."""

from .._lazy import lazy_exports

_EXPORTS = {
    "simulate_closed_loop": "simulate",
    "simulate_batch": "simulate",
    "load_scenario": "scenarios",
    "run_sweep": "robustness",
    "SweepSpec": "robustness",
    "build_report": "report",
}
__all__ = sorted(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
