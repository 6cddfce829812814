"""Start-up of ``fesknee run``: from the command to the loop's first period, cold and warm.

Each run is ``fesknee run --controller C --device virtual --reference 60 --duration-s 0.05 --report
R`` in a process of its own; the time is from just before the process is started to the loop's run
time 0 (``clock_epoch_s`` in the report: the monotonic clock, the machine's, at the first period).
*Cold*: the first run with an empty fesknee code-generation cache (``FESKNEE_CACHE_DIR`` a new folder:
the CasADi functions compiled again) and no bytecode cache (``PYTHONPYCACHEPREFIX`` a new folder);
*warm*: the runs after it, with both caches filled. The controllers' designs are then built in the
warm-up, before the clock starts (``fesknee.lab.prefetch``). Single-threaded BLAS
(``OPENBLAS_NUM_THREADS=1`` etc. in the child's environment), as the other benchmarks.

Command: ``python benchmarks/bench_startup.py`` (writes its section of ``BENCHMARKS.md``).
"""

from __future__ import annotations

import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from sections import write_section  # noqa: E402

FESKNEE = str(Path(sys.executable).with_name("fesknee"))
CONTROLLERS = ("pid", "mpc", "nmpc", "hosm")
WARM_RUNS = 5


def first_period_s(controller: str, env: dict, folder: Path) -> float:
    report = folder / f"{controller}-{time.monotonic_ns()}.json"
    args = [FESKNEE, "run", "--controller", controller, "--device", "virtual", "--reference", "60"]
    args += ["--duration-s", "0.05", "--report", str(report)]
    start = time.monotonic()
    p = subprocess.run(args, env=env, capture_output=True, text=True, timeout=600)
    if p.returncode != 0:
        raise RuntimeError(f"{' '.join(args)}: exit {p.returncode}: {p.stderr[-500:]}")
    return json.loads(report.read_text())["clock_epoch_s"] - start


def main() -> None:
    rows = []
    with tempfile.TemporaryDirectory() as d:
        folder = Path(d)
        for c in CONTROLLERS:
            env = dict(
                os.environ, FESKNEE_CACHE_DIR=str(folder / f"cache-{c}"), PYTHONPYCACHEPREFIX=str(folder / f"pyc-{c}")
            )
            env.update(OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
            (folder / f"cache-{c}").mkdir(mode=0o700)
            cold = first_period_s(c, env, folder)
            warm = [first_period_s(c, env, folder) for _ in range(WARM_RUNS)]
            rows.append((c, cold, statistics.median(warm), min(warm), max(warm)))
            print(rows[-1], flush=True)
    load = " / ".join(f"{x:.1f}" for x in os.getloadavg())
    body = (
        "## Start-up of `fesknee run`: from the command to the first period\n\n"
        "Command: `python benchmarks/bench_startup.py`. `fesknee run --controller C --device virtual --reference 60 "
        "--duration-s 0.05` in a process of its own; from just before the process starts to the loop's run time 0 "
        "(`clock_epoch_s`). Cold: empty code-generation and bytecode caches; warm: the median of the "
        f"{WARM_RUNS} runs after it (min, max). Single-threaded BLAS.\n\n"
        "| controller | cold [s] | warm median [s] | warm min / max [s] |\n|---|---|---|---|\n"
        + "".join(f"| {c} | {cold:.2f} | {med:.2f} | {lo:.2f} / {hi:.2f} |\n" for c, cold, med, lo, hi in rows)
        + f"\n_Measured {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}: {platform.machine()}, "
        f"{os.cpu_count()} cores, Python {platform.python_version()}; load average at the end {load}._\n"
    )
    write_section("startup", body, Path(__file__).parents[1] / "BENCHMARKS.md")


if __name__ == "__main__":
    main()
