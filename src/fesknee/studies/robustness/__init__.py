"""Monte-Carlo robustness: the plant's parameters drawn around the controller's model.

A sweep designs the controller on the nominal subject (the controller's model),
then runs the scenario ``n`` times on plants whose parameters are the model's
multiplied by random factors. Run ``i``'s factors are drawn from its own
generator, ``numpy.random.default_rng(SeedSequence(seed).spawn(n)[i])`` (built
directly as ``SeedSequence(seed, spawn_key=(i,))``, which is the same thing), so
they depend on neither the backend, the order the runs finish in, nor ``n``.

Factors are ``1 + spread * u`` with ``u`` uniform on [-1, 1] (``spread`` is the
half-width) or ``1 + spread * z`` with ``z`` standard normal (``spread`` is the
standard deviation), ``z`` redrawn until ``|spread * z| <= min(2 * spread, 0.9)``:
a normal truncated at two standard deviations, and symmetrically narrower when
that would reach below a factor of 0.1 (a plant with a negative mass is no plant).

A run *succeeds* when its plant is valid, its state stayed finite, it has at least
one step (:func:`~fesknee.simulation.metrics.reference_steps`), the angle settled
(stayed within :data:`~fesknee.simulation.metrics.SETTLING_BAND_DEG` of the reference)
on every step and the steady-state error is below :data:`SUCCESS_SSE_DEG`; otherwise
its ``failure`` column names the first cause of :data:`FAILURE_CAUSES` that applies,
and ``summary.json`` counts failures by cause.

The scheduler may be ``tcp://`` (a warning when it is not on this machine: Dask
unpickles what it is sent, so whoever answers runs code here) or ``tls://`` with
Dask's TLS security (:func:`dask_security`).

Results are journaled as they arrive in ``DIR/.partial/journal.jsonl`` (one JSON
line per finished run, flushed and fsynced); a rerun with the same arguments
skips the journaled runs, a rerun with other arguments is refused. When every
run is done, ``runs.parquet``, ``summary.json`` and the figures are written and
the journal removed.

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
