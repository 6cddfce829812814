"""Where a sweep's runs are computed: worker processes on this machine or a Dask cluster (``tls://``
with Dask's TLS security; ``tcp://`` only to this machine, or to another with an explicit
``--insecure``: Dask unpickles what the scheduler sends, so plain tcp lets whoever answers at the
address run code here).
"""

from __future__ import annotations

import os
import time
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import asdict
from typing import TYPE_CHECKING

from ...files import read_input_file
from ...model.params import Subject
from ..scenarios import Scenario

if TYPE_CHECKING:
    pass
from .runs import DEFAULT_BATCH, _run_batch_dict, batches, run_batch
from .spec import SchedulerSecurityWarning, SweepFailed, SweepSpec, code_digest

__all__ = ["check_backend", "dask_security"]


def _is_loopback(host: str) -> bool:
    """True for a loopback address written as such (``127.0.0.1``, ``[::1]``) or ``localhost``; a
    name is not resolved: what it resolves to when Dask connects may differ from what it did here."""
    import ipaddress

    host = host.strip("[]")
    if host.lower() == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def check_backend(
    workers: int | None, scheduler: str | None, security: dict | None = None, insecure: bool = False
) -> None:
    """Raise :class:`ValueError` unless at most one backend is given and it is well formed, and a
    plain-tcp scheduler is on this machine; with ``insecure`` one on another machine only warns
    (:class:`SchedulerSecurityWarning`)."""
    import warnings

    if workers is not None and scheduler is not None:
        raise ValueError("give either --workers or --scheduler, not both")
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 1):
        raise ValueError(f"--workers must be >= 1, got {workers}")
    security = {k: v for k, v in (security or {}).items() if v is not None}
    if scheduler is None:
        if security:
            raise ValueError("--tls-ca-file, --tls-cert and --tls-key go with --scheduler tls://HOST:PORT")
        if insecure:
            raise ValueError("--insecure goes with --scheduler tcp://HOST:PORT")
        return
    proto, _, rest = scheduler.partition("://")
    host, _, port = rest.rpartition(":")
    if proto not in ("tcp", "tls") or not (host and port.isdigit()):
        raise ValueError(f"--scheduler must look like tcp://HOST:PORT or tls://HOST:PORT, got '{scheduler}'")
    if proto == "tcp":
        if security:
            raise ValueError("--tls-ca-file, --tls-cert and --tls-key need --scheduler tls://HOST:PORT, not tcp://")
        if not _is_loopback(host):
            risk = (
                f"--scheduler {scheduler} is plain tcp to another machine: Dask unpickles what it receives, "
                "so whoever answers at that address can run code here"
            )
            if not insecure:
                raise ValueError(
                    f"{risk}: refused; use tls:// with --tls-ca-file, --tls-cert and --tls-key, or give "
                    "--insecure on a network you trust"
                )
            warnings.warn(f"{risk} (--insecure)", SchedulerSecurityWarning, stacklevel=2)
    else:
        if insecure:
            raise ValueError("--insecure is for a plain tcp:// scheduler; tls:// is checked by its certificates")
        dask_security(security)


def dask_security(security: dict | None):
    """A ``distributed.security.Security`` requiring TLS: ``ca_file`` (the CA that signed the scheduler's
    certificate) and this client's ``cert`` and ``key`` (PEM files; the key may be inside the cert file).

    Each file is checked to exist before connecting."""
    security = {k: v for k, v in (security or {}).items() if v is not None}
    unknown = set(security) - {"ca_file", "cert", "key"}
    if unknown:
        raise ValueError(f"unknown TLS option(s) {sorted(unknown)}: use ca_file, cert, key")
    if "ca_file" not in security or "cert" not in security:
        raise ValueError(
            "--scheduler tls://... needs --tls-ca-file (the CA of the scheduler's certificate) and --tls-cert "
            "(this client's certificate, PEM; with --tls-key unless the key is in the same file)"
        )
    for key in ("ca_file", "cert", "key"):
        if key in security:  # a missing or unreadable file is named now, not as a TLS error later
            read_input_file(security[key], what="PEM certificate or key", max_bytes=1 << 20)
    from distributed.security import Security

    return Security(
        require_encryption=True,
        tls_ca_file=str(security["ca_file"]),
        tls_client_cert=str(security["cert"]),
        tls_client_key=str(security["key"]) if "key" in security else None,
    )


def _stop_on_systematic_failure(record, first: int = 5):
    """Wrap ``record``: if the first ``first`` runs computed all raise the same error, stop the sweep (it is a
    broken installation or code, not a property of the plants: invalid or diverging plants do not count)."""
    seen: list[str] = []

    def wrapped(row: dict) -> None:
        record(row)
        if len(seen) < first:
            seen.append(row["error"] if row.get("failure") == "error" else "")
            if len(seen) == first and seen[0] and len(set(seen)) == 1:
                raise SweepFailed(f"the first {first} runs all failed with: {seen[0]}")

    return wrapped


def _run_local(
    spec: SweepSpec, scenario: Scenario, model: Subject, todo: list[int], workers: int, record, batch: int
) -> dict:
    chunks = batches(todo, batch, workers)
    if workers == 1:
        for chunk in chunks:
            for row in run_batch(spec, chunk, scenario, model):
                record(row)
        return {"kind": "local", "workers": 1, "batch": batch, "batches": len(chunks)}
    d = asdict(spec)
    pool = ProcessPoolExecutor(max_workers=workers)
    pending: set[Future[list[dict]]] = set()
    queue = list(chunks)
    try:
        while queue or pending:
            while queue and len(pending) < 2 * workers:
                pending.add(pool.submit(_run_batch_dict, d, queue.pop(0), scenario, model))
            finished, pending = wait(pending, return_when=FIRST_COMPLETED)
            for f in finished:
                for row in f.result():
                    record(row)
    except BaseException:  # Ctrl-C, a failed run: stop now, the journal keeps what finished
        for proc in list((getattr(pool, "_processes", None) or {}).values()):
            proc.terminate()
        pool.shutdown(wait=True, cancel_futures=True)
        raise
    pool.shutdown(wait=True)
    return {"kind": "local", "workers": workers, "batch": batch, "batches": len(chunks)}


def _run_dask(
    spec: SweepSpec,
    scenario: Scenario,
    model: Subject,
    todo: list[int],
    address: str,
    record,
    security=None,
    batch: int = DEFAULT_BATCH,
) -> dict:
    try:
        from dask.distributed import Client, as_completed
    except ImportError:  # pragma: no cover
        raise ValueError("--scheduler needs dask[distributed]: pip install 'dask[distributed]'") from None
    kwargs = {"security": dask_security(security)} if address.startswith("tls://") else {}
    try:
        client = Client(address, timeout="10s", **kwargs)
    except (OSError, TimeoutError) as exc:
        raise ValueError(f"cannot reach the Dask scheduler at {address}: {exc}") from None
    d = asdict(spec)
    try:
        nworkers = len(client.scheduler_info().get("workers", {}))
        ours = code_digest()
        theirs = client.run(code_digest)
        other = sorted(w for w, digest in theirs.items() if digest != ours)
        if other:
            raise ValueError(
                f"Dask worker(s) {', '.join(other)} run another version of fesknee than this "
                "machine: install the same code on every worker"
            )
        tag = f"{os.getpid()}-{time.time_ns()}"
        chunks = batches(todo, batch, max(1, nworkers))
        futures = [
            client.submit(_run_batch_dict, d, c, scenario, model, pure=False, key=f"fesknee-robustness-{tag}-{c[0]}")
            for c in chunks
        ]
        try:
            for f in as_completed(futures):
                for row in f.result():
                    record(row)
        except BaseException:
            client.cancel(futures)
            raise
    finally:
        client.close()
    return {"kind": "dask", "scheduler": address, "workers": nworkers, "batch": batch, "batches": len(chunks)}
