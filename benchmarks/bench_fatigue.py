"""Benchmark: the 30-minute ``session`` (fatigue simulated) per controller: wall time and simulated s per wall s.

Run::

    python benchmarks/bench_fatigue.py [--controllers pid,pp,hosm,mpc,ilc,fatigue-mpc] [--subject paraplegic1]
                                       [--repeats 1] [--no-write]

Each controller runs the shipped ``session`` scenario (6 sets of 10 knee extensions to 30 deg with rests,
1800 s, Ts = 10 ms, the subject's ``[fatigue]`` table switched on) through
:func:`fesknee.studies.closed_loop.run_closed_loop` -- the path of ``fesknee simulate`` without the files
-- after one untimed 5 s warm-up (CasADi functions, compiled plant, controller designs). BLAS is held to
one thread (``threadpoolctl``). It prints a Markdown table (median wall time, this process's CPU time,
simulated seconds per wall second, time to failure, fitness at the end, charge) and writes it into
``BENCHMARKS.md`` between ``<!-- bench_fatigue:start -->`` and ``<!-- bench_fatigue:end -->`` (other
sections kept).
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import time
from datetime import UTC, datetime
from pathlib import Path

import sections
from threadpoolctl import threadpool_limits

from fesknee.model.params import load_subject
from fesknee.studies.closed_loop import run_closed_loop
from fesknee.studies.scenarios import load_scenario

COMMAND = "python benchmarks/bench_fatigue.py"
CONTROLLERS = ("pid", "pp", "hosm", "mpc", "ilc", "fatigue-mpc")
BENCHMARKS_MD = Path(__file__).resolve().parent.parent / "BENCHMARKS.md"


def timed(
    controller: str, subject, repeats: int, duration: float | None = None
) -> tuple[list[float], list[float], dict]:
    """Wall and CPU times of ``repeats`` sessions with ``controller`` (the first ``duration`` s of it when
    given), and the last run's metrics."""
    sc = load_scenario("session")
    run_closed_loop(sc, subject, controller=controller, duration=5.0)  # warm-up
    times, cpu, metrics = [], [], {}
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        out = run_closed_loop(sc, subject, controller=controller, duration=duration)
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
        metrics = out.metrics
    return times, cpu, metrics


def section(subject: str, results: dict, duration: float, stamp: bool = True) -> str:
    load = " / ".join(f"{v:.1f}" for v in os.getloadavg()) if hasattr(os, "getloadavg") else "n/a"
    lines = [
        "## Fatigue: the 30-minute session per controller",
        "",
        f"Command: `{COMMAND}`. `session` scenario ({duration:g} s"
        f"{'' if duration >= 1800 else ' of its 1800'}: 6 sets of 10 extensions to 30 deg, 200 s rests), "
        f"subject `{subject}` with its fatigue simulated, Ts = 10 ms, full-model plant, `run_closed_loop` "
        "(no files written), one BLAS thread, after a 5 s warm-up.",
        "",
        "| controller | repeats | median wall time [s] | CPU time [s] | simulated s per wall s "
        "| time to failure [s] | fitness at the end | charge [uC] |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for name, (times, cpu, m) in results.items():
        med = statistics.median(times)
        ttf = m.get("time_to_failure_s")
        fit = (m.get("fitness_end") or {}).get("quadriceps")
        lines.append(
            f"| {name} | {len(times)} | {med:.1f} | {statistics.median(cpu):.1f} | {duration / med:.0f} "
            f"| {'held' if ttf is None else f'{ttf:.1f}'} | {fit:.3f} | {m['charge_uC']:.3g} |"
        )
    worst = max(statistics.median(t) for t, _, _ in results.values())
    lines += [
        "",
        f"Slowest: {worst:.1f} s for {duration / 60:g} simulated minutes (the target: well under a minute with "
        "the cheap controllers).",
    ]
    if not stamp:
        return "\n".join(lines)
    lines += [
        "",
        f"_Measured {datetime.now(UTC):%Y-%m-%d %H:%M} UTC: {platform.machine()}, {os.cpu_count()} cores, "
        f"Python {platform.python_version()}; load average at the end {load} (1 / 5 / 15 min): a shared "
        "machine, so the times are rough; the CPU time is this process's own._",
    ]
    return "\n".join(lines)


def bench(quick: bool = False, subject: str = "paraplegic1", controllers=CONTROLLERS) -> tuple[str, dict]:
    """(Markdown section without its machine line, results): ``benchmarks/run.py --only fatigue``'s entry.
    ``quick``: the first 120 s of the session with ``pid`` and ``pp`` only (a smoke run)."""
    subj = load_subject(subject)
    duration = 120.0 if quick else load_scenario("session").duration
    names = ("pid", "pp") if quick else tuple(controllers)
    results = {}
    with threadpool_limits(limits=1):
        for name in names:
            results[name] = timed(name, subj, 1, duration if quick else None)
            print(f"  fatigue {name}: {statistics.median(results[name][0]):.1f} s", flush=True)
    return section(subj.name, results, duration, stamp=False), results


def write_section(text: str, path: Path = BENCHMARKS_MD) -> None:
    """This benchmark's section of ``path`` (:func:`sections.write_section`)."""
    sections.write_section("bench_fatigue", text, path)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--controllers", default=",".join(CONTROLLERS), help="comma-separated controller names")
    ap.add_argument("--subject", default="paraplegic1", help="shipped subject name or file")
    ap.add_argument("--repeats", type=int, default=1, help="timed sessions per controller (default 1)")
    ap.add_argument("--no-write", action="store_true", help="print only; leave BENCHMARKS.md alone")
    args = ap.parse_args(argv)
    if args.repeats < 1:
        ap.error("--repeats must be >= 1")
    subject = load_subject(args.subject)
    names = [c.strip() for c in args.controllers.split(",") if c.strip()]
    results = {}
    with threadpool_limits(limits=1):
        for name in names:
            results[name] = timed(name, subject, args.repeats)
            print(f"{name}: {statistics.median(results[name][0]):.1f} s", file=sys.stderr)
    text = section(subject.name, results, load_scenario("session").duration)
    print(text)
    if not args.no_write:
        write_section(text)
        print(f"\nwritten to {BENCHMARKS_MD}, section bench_fatigue", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
