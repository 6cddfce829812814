"""Benchmark: time per simulated second of the OpenSim plant, beside fesknee's plant, in the same run.

Run::

    python benchmarks/bench_opensim.py [--leg PATH.osim] [--repeats 2] [--no-write]

Cases (each from rest at 90 deg, results sampled every 10 ms, the fesknee period):

- open loop: the quadriceps at 35 mA, 300 us, 40 Hz for 10 s (the chapter's Fig. 11 stimulation);
- closed loop: ``pp`` (designed on ``healthy``) on ``extension-45`` (6 s) behind the supervisor.

Plants: the small seated knee the tests build (:mod:`fesknee.simulation.opensim.seated_knee`), OpenSim's
leg6dof9musc seated (``--leg``, default ``../shared/data/opensim/leg6dof9musc.osim``; skipped when absent),
and fesknee's own plant with the ``healthy`` subject. Time is CPU time of this process and of the
OpenSim worker process (the model runs there), per simulated second, median of the repeats after one
warm-up; wall time beside it. BLAS is single-threaded (threadpoolctl here, ``OPENBLAS_NUM_THREADS=1`` for
the worker). The result goes into ``BENCHMARKS.md`` between ``<!-- bench_opensim:start -->`` and
``<!-- bench_opensim:end -->``.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import tempfile
import time
from datetime import UTC, datetime
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # the OpenSim worker inherits it

import sections
from threadpoolctl import threadpool_limits

from fesknee.model.params import load_subject
from fesknee.model.stimulation import Stim
from fesknee.simulation.open_loop import constant, simulate_open_loop
from fesknee.studies.closed_loop import run_closed_loop
from fesknee.studies.scenarios import load_scenario

COMMAND = "python benchmarks/bench_opensim.py"
BENCHMARKS_MD = Path(__file__).resolve().parent.parent / "BENCHMARKS.md"
DEFAULT_LEG = Path(__file__).resolve().parents[2] / "shared" / "data" / "opensim" / "leg6dof9musc.osim"
STIM = Stim(35.0, 300.0, 40.0)
OPEN_S = 10.0
LEG_TOML = """name = "leg6dof9musc-seated"
[opensim]
model = "{model}"
knee = "knee_angle_r"
flexion_sign = -1
quadriceps = ["rect_fem_r", "vas_int_r"]
hamstrings = ["bifemlh_r", "bifemsh_r"]
[opensim.locked_deg]
pelvis_tilt = 0.0
hip_flexion_r = 90.0
ankle_angle_r = 0.0
[opensim.locked_m]
pelvis_tx = 0.0
pelvis_ty = 1.0
"""


def _worker_cpu(plant) -> float:
    if plant is None or not hasattr(plant, "_worker"):
        return 0.0
    fields = Path(f"/proc/{plant._worker._proc.pid}/stat").read_text().split(")")[-1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _cpu() -> float:
    return time.process_time()


def measure(plant, case: str, repeats: int) -> tuple[float, float]:
    """(CPU s, wall s) per simulated second, medians."""
    healthy = load_subject("healthy")
    sc = load_scenario("extension-45")

    def once() -> float:
        if case == "open":
            simulate_open_loop(plant, constant(quadriceps=STIM), duration=OPEN_S, theta0_deg=90.0)
            return OPEN_S
        run_closed_loop(sc, plant, controller="pp", model=healthy)
        return sc.duration

    once()  # warm-up: compiled code, the worker's first integrations
    cpu, wall = [], []
    for _ in range(repeats):
        c0, w0, t0 = _cpu(), _worker_cpu(plant), time.perf_counter()
        sim = once()
        wall.append((time.perf_counter() - t0) / sim)
        cpu.append((_cpu() - c0 + _worker_cpu(plant) - w0) / sim)
    return statistics.median(cpu), statistics.median(wall)


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--leg", type=Path, default=DEFAULT_LEG)
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--no-write", action="store_true")
    args = ap.parse_args(argv)
    from fesknee.simulation.opensim.plant import load_opensim_plant
    from fesknee.simulation.opensim.seated_knee import write_seated_knee

    rows = []
    with threadpool_limits(limits=1), tempfile.TemporaryDirectory() as tmp:
        plants = [("fesknee plant, `healthy`", load_subject("healthy"))]
        plants.append(("OpenSim, seated knee (2 muscles)", load_opensim_plant(write_seated_knee(tmp))))
        if args.leg.is_file():
            toml = Path(tmp) / "leg.toml"
            toml.write_text(LEG_TOML.format(model=args.leg.resolve()))
            plants.append(("OpenSim, leg6dof9musc seated (9 muscles)", load_opensim_plant(toml)))
        for name, plant in plants:
            got = {case: measure(plant, case, args.repeats) for case in ("open", "closed")}
            rows.append((name, got))
            print(name, got, flush=True)
    ref = rows[0][1]
    lines = [
        "## OpenSim plant: time per simulated second beside fesknee's plant",
        "",
        f"`{COMMAND}`: from rest at 90 deg, 10 ms periods; open loop = the quadriceps at 35 mA, 300 us, 40 Hz "
        "for 10 s; closed loop = `pp` (designed on `healthy`) on `extension-45` (6 s) behind the supervisor. "
        "CPU seconds of this process and of the OpenSim worker per simulated second (median of "
        f"{args.repeats} after a warm-up; wall time in brackets), single-threaded BLAS (threadpoolctl, "
        "`OPENBLAS_NUM_THREADS=1`). Above 1 is slower than real time on one core.",
        "",
        "| plant | open loop: CPU s per simulated s (wall) | closed loop: CPU s per simulated s (wall) | "
        "closed loop vs fesknee's plant |",
        "|---|---:|---:|---:|",
    ]
    for name, got in rows:
        (oc, ow), (cc, cw) = got["open"], got["closed"]
        lines.append(f"| {name} | {oc:.3f} ({ow:.3f}) | {cc:.3f} ({cw:.3f}) | {cc / ref['closed'][0]:.0f}x |")
    load = os.getloadavg()
    lines += [
        "",
        f"_Measured {datetime.now(UTC):%Y-%m-%d %H:%M} UTC: {platform.machine()}, {os.cpu_count()} cores, Python "
        f"{platform.python_version()}; load average at the end {load[0]:.1f} / {load[1]:.1f} / {load[2]:.1f} "
        "(1 / 5 / 15 min)._",
    ]
    body = "\n".join(lines)
    print(body)
    if not args.no_write:
        sections.write_section("bench_opensim", body, BENCHMARKS_MD)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
