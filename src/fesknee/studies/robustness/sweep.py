""":func:`run_sweep`: the runs not journaled yet, on a backend, then the table, the summary and the
figures written.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ...files import check_output_dir, open_output_dir, strict_json, write_output_dir

if TYPE_CHECKING:
    pass
from .backends import _run_dask, _run_local, _stop_on_systematic_failure, check_backend
from .journal import _existing, _partial, _to_json
from .runs import DEFAULT_BATCH
from .spec import SweepSpec
from .summary import SweepResult, _table, plot_sweep, summarize

__all__ = ["run_sweep"]

# --------------------------------------------------------------------------- the sweep


def run_sweep(
    spec: SweepSpec,
    out: str | Path,
    workers: int | None = None,
    scheduler: str | None = None,
    progress: Callable[[int, int], None] | None = None,
    security: dict | None = None,
    batch: int = DEFAULT_BATCH,
    insecure: bool = False,
) -> SweepResult:
    """Run the sweep ``spec`` and write ``runs.parquet``, ``summary.json`` and figures into ``out``.

    Parameters
    ----------
    spec : the sweep's arguments (validated here)
    out : output folder (new, empty, or a fesknee output: a partial sweep there is resumed, a finished
        one with the same arguments reused); its ``.partial`` journal makes an interrupted sweep resumable
    workers : local worker processes (default: the number of CPUs); 1 runs in this process
    scheduler : ``tcp://HOST:PORT`` or ``tls://HOST:PORT`` of a Dask distributed scheduler (instead of
        ``workers``)
    progress : called as ``progress(done, total)`` after each finished run (and once at the start)
    security : for ``tls://``: ``{"ca_file", "cert", "key"}`` paths (see :func:`dask_security`)
    batch : runs simulated together in one batch (:func:`run_batch`); the rows do not depend on it
    insecure : allow a plain ``tcp://`` scheduler on another machine (refused otherwise:
        :func:`~fesknee.studies.robustness.backends.check_backend`)

    Returns
    -------
    SweepResult : ``.table`` (pandas, sorted by run), ``.summary`` (the JSON), ``.files``, and how many
    runs were ``computed`` now and ``reused`` from the journal.
    """
    check_backend(workers, scheduler, security, insecure)
    if isinstance(batch, bool) or not isinstance(batch, (int, np.integer)) or batch < 1:
        raise ValueError(f"--batch must be a positive number of runs, got {batch!r}")
    scenario, model = spec.validate()
    if spec.plant is not None:
        batch = 1  # an OpenSim plant runs alone: one run per task spreads them over the workers
    fp = spec.fingerprint()
    out = check_output_dir(out)
    done = _existing(out, fp) if out.exists() else {}
    done = {i: r for i, r in done.items() if r.get("failure", "error" if r.get("error") else "") != "error"}
    reused = len(done)  # runs that raised are retried (a broken installation since fixed); others are results
    todo = [i for i in range(spec.n) if i not in done]
    t0 = time.perf_counter()
    if progress:
        progress(len(done), spec.n)
    backend: dict
    if todo:
        open_output_dir(out, command="robustness")
        part = _partial(out)
        part.mkdir(parents=True, exist_ok=True)
        (part / "sweep.json").write_text(json.dumps(fp, indent=2))
        with open(part / "journal.jsonl", "a") as journal:

            def record(row: dict) -> None:
                journal.write(_to_json(row) + "\n")
                journal.flush()
                os.fsync(journal.fileno())
                done[row["run"]] = row
                if progress:
                    progress(len(done), spec.n)

            record = _stop_on_systematic_failure(record)
            if scheduler is not None:
                backend = _run_dask(spec, scenario, model, todo, scheduler, record, security, batch)
            else:
                backend = _run_local(spec, scenario, model, todo, workers or os.cpu_count() or 1, record, batch)
    else:
        backend = {"kind": "none", "note": "every run was already finished"}
    elapsed = time.perf_counter() - t0
    df = _table(spec, done.values())
    summary = summarize(spec, df, fp, elapsed_s=elapsed, backend=backend)
    summary["computed_now"] = len(todo)
    summary["reused"] = reused
    files = _write_outputs(spec, df, summary, out)
    return SweepResult(df, summary, files, computed=len(todo), reused=reused)


def _write_outputs(spec: SweepSpec, df, summary: dict, out: Path) -> list[Path]:
    """Replace ``out`` (journal included) by the final files, all or nothing."""

    def write(tmp: Path) -> None:
        df.to_parquet(tmp / "runs.parquet", engine="pyarrow", index=False)
        (tmp / "summary.json").write_text(strict_json(summary) + "\n")
        plot_sweep(spec, df, tmp)

    return write_output_dir(out, write, command="robustness")
