"""Benchmark: a 10 s full-model open-loop simulation with a 40 Hz pulse train, RK4 against the reference.

Run::

    python benchmarks/bench_simulation.py [--repeats 7] [--reference-repeats 3] [--no-write]

Both integrators of :func:`fesknee.simulation.open_loop.simulate_open_loop` run the same case in the same
process: the healthy subject from rest at 90 deg, the quadriceps stimulated for the whole 10 s at
35 mA, 300 us, 40 Hz (the chapter's Fig. 11 stimulation), results sampled at 100 Hz. ``"rk4"`` is the
pulse-aligned fixed-step integrator (steps <= 2 ms); ``"reference"`` is scipy's DOP853 at rtol 1e-10
on the same segments. One untimed warm-up run of each comes first (CasADi / compiled-code loading).

It prints a Markdown table (median wall time of the repeats, simulated seconds per wall second, the
speed ratio) and the largest angle difference between the two trajectories, and writes the same into
``BENCHMARKS.md`` between ``<!-- bench_simulation:start -->`` and ``<!-- bench_simulation:end -->``
(the file is created if absent; everything outside the markers is left as it is).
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

import casadi
import numpy as np
import sections

from fesknee.model.params import load_subject
from fesknee.model.stimulation import Stim
from fesknee.simulation.open_loop import constant, simulate_open_loop

COMMAND = "python benchmarks/bench_simulation.py"
DURATION = 10.0
STIM = Stim(current=35.0, pulse_width=300.0, frequency=40.0)
BENCHMARKS_MD = Path(__file__).resolve().parent.parent / "BENCHMARKS.md"


def run(method: str, duration: float = DURATION):
    subject = load_subject("healthy")
    return simulate_open_loop(subject, constant(quadriceps=STIM), duration=duration, theta0_deg=90.0, method=method)


def timed(method: str, repeats: int) -> tuple[list[float], object]:
    run(method, duration=0.5)  # warm-up: loads CasADi functions / compiled code
    times, result = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        result = run(method)
        times.append(time.perf_counter() - t0)
    return times, result


def backend() -> str:
    try:
        from fesknee.simulation.integrate import backend as b

        return b()
    except ImportError:  # older integrator without a compiled back-end
        return "casadi-vm"


def section(rk4_times, ref_times, max_dtheta, max_dforce) -> str:
    m_rk4, m_ref = statistics.median(rk4_times), statistics.median(ref_times)
    load = " / ".join(f"{v:.1f}" for v in os.getloadavg()) if hasattr(os, "getloadavg") else "n/a"
    rows = [
        ("`rk4` (pulse-aligned, steps <= 2 ms)", rk4_times, m_rk4),
        ("`reference` (DOP853, rtol 1e-10)", ref_times, m_ref),
    ]
    lines = [
        "## Open-loop simulation: 10 s of the full model under a 40 Hz pulse train",
        "",
        f"Command: `{COMMAND}`. Healthy subject, from rest at 90 deg, quadriceps at 35 mA, 300 us, 40 Hz "
        "for the whole 10 s (Fig. 11's stimulation: 400 pulses, 800 window edges), 100 Hz output. "
        "Both integrators in the same run; wall time of `simulate_open_loop` only, after one warm-up run each.",
        "",
        "| integrator | repeats | median wall time [s] | min [s] | simulated s per wall s | time / rk4 time |",
        "|---|---|---|---|---|---|",
    ]
    for name, times, med in rows:
        lines.append(
            f"| {name} | {len(times)} | {med:.3f} | {min(times):.3f} | {DURATION / med:.1f} | {med / m_rk4:.1f}x |"
        )
    verdict = "met" if m_rk4 < 0.5 else ("under 1 s but not by 2x" if m_rk4 < 1.0 else "NOT met")
    lines += [
        "",
        f"`rk4` is **{m_ref / m_rk4:.1f}x** faster than the reference; 10 s simulated in {m_rk4:.3f} s "
        f"(issue 2's target, well under 1 s, read as < 0.5 s: {verdict}).",
        f"Largest difference between the two trajectories over the 10 s: angle {max_dtheta:.2e} deg, "
        f"quadriceps force {max_dforce:.2e} N.",
        "",
        f"_Measured {datetime.now(UTC):%Y-%m-%d %H:%M} UTC: {platform.machine()}, {os.cpu_count()} cores, "
        f"Python {platform.python_version()}, CasADi {casadi.__version__}, integrator backend `{backend()}`; "
        f"load average at the end {load} (1 / 5 / 15 min)._",
    ]
    return "\n".join(lines)


def write_section(text: str, path: Path = BENCHMARKS_MD) -> None:
    """This benchmark's section of ``path`` (:func:`sections.write_section`)."""
    sections.write_section("bench_simulation", text, path)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=7, help="timed runs of rk4 (default 7)")
    ap.add_argument("--reference-repeats", type=int, default=3, help="timed runs of the reference (default 3)")
    ap.add_argument("--no-write", action="store_true", help="print only; leave BENCHMARKS.md alone")
    args = ap.parse_args(argv)
    if args.repeats < 1 or args.reference_repeats < 1:
        ap.error("repeats must be >= 1")
    rk4_times, rk4 = timed("rk4", args.repeats)
    ref_times, ref = timed("reference", args.reference_repeats)
    max_dtheta = float(np.max(np.abs(rk4.theta_deg - ref.theta_deg)))
    max_dforce = float(np.max(np.abs(rk4.force_q - ref.force_q)))
    text = section(rk4_times, ref_times, max_dtheta, max_dforce)
    print(text)
    if not args.no_write:
        write_section(text)
        print(f"\nwritten to {BENCHMARKS_MD}, section bench_simulation", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
