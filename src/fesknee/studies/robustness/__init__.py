"""Monte-Carlo robustness: the plant's parameters drawn around the controller's model (``fesknee robustness``).

A sweep designs the controller on the nominal subject, then runs the scenario ``n`` times on plants whose
parameters are the model's times random factors; run ``i``'s factors come from its own generator
(``SeedSequence(seed, spawn_key=(i,))``), so they depend on neither the backend, the order the runs
finish in, nor ``n``. Results are journaled as they arrive, a rerun resumes, and ``runs.parquet``,
``summary.json`` and the figures are written when every run is done. The draws, the success rule, the
backends (local processes, Dask over ``tls://``, or ``tcp://`` on this machine: plain tcp to another
machine is refused unless ``insecure``) and resuming: ``docs/robustness.md``.

One module per part: :mod:`.spec` (the arguments, the draws, a run's row), :mod:`.runs` (a run, a
batch of runs in lockstep), :mod:`.journal` (resuming), :mod:`.summary` (the table, the summary, the
figures), :mod:`.backends` (local processes, Dask) and :mod:`.sweep` (:func:`run_sweep`).
"""

from ..._lazy import lazy_exports

_EXPORTS = {
    "SweepSpec": "spec",
    "SweepResult": "summary",
    "DEFAULT_PARAMS": "spec",
    "SUCCESS_SSE_DEG": "spec",
    "TIMING_COLUMNS": "spec",
    "draw_factors": "spec",
    "run_one": "runs",
    "run_sweep": "sweep",
    "summarize": "summary",
    "plot_sweep": "summary",
    "SweepMismatch": "spec",
    "SweepFailed": "spec",
    "check_backend": "backends",
    "code_digest": "spec",
    "FAILURE_CAUSES": "spec",
    "classify": "spec",
    "sweep_row": "spec",
    "dask_security": "backends",
    "SchedulerSecurityWarning": "spec",
}
__all__ = sorted(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
