"""Scenarios, the chapter's studies, the sweeps and the report."""

from .._lazy import lazy_exports

_EXPORTS = {
    "load_scenario": "scenarios",
    "run_sweep": "robustness.sweep",
    "build_report": "report.build",
}
__all__ = sorted(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
