"""Speed of the one loop at population scale, beside the previous path measured in the same run.

Sections (called by ``benchmarks/run.py``; ``python benchmarks/bench_scale.py`` runs them alone):

- ``loop``: a single 10 s closed-loop run on ``mpc-steps`` per controller, simulated seconds per wall
  second, on the calibrated subject and on ``healthy-v0`` (fesknee 0.1's muscle, the previous path's
  model), beside the previous path (fesknee as of ``BASELINE``, checked out from git into a temporary
  folder and run in a child process on the same machine, back to back);
- ``sweeps``: 1,000 x 10 s Monte-Carlo runs (+-25 %, m, com, I, F_v) with ``fesknee robustness``'s
  library call on 2 local worker processes, per controller, beside the previous path's sweep (48 runs,
  extrapolated linearly); time against N (10 ... 10,000) for one process; the same sweep on a local Dask
  cluster of 2 workers listening on 127.0.0.1.

Every timed process runs with single-threaded BLAS (``threadpoolctl`` and ``OPENBLAS_NUM_THREADS=1``).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tarfile
import tempfile
import time
from io import BytesIO
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402
from threadpoolctl import threadpool_limits  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))

BASELINE = "ddc2a90"
"""The previous path: fesknee before this round's loop (one Python loop per plant, OSQP MPC)."""

CONTROLLERS = ("pid", "hosm", "pp", "mpc", "nmpc")
SWEEP_CONTROLLERS = ("mpc", "nmpc", "hosm", "pid")

_CHILD = r"""
import json, os, sys, time
os.environ["OPENBLAS_NUM_THREADS"] = "1"
import numpy as np
from threadpoolctl import threadpool_limits
threadpool_limits(1)
from fesknee.control.registry import make_controller
from fesknee.model.params import load_subject
from fesknee.simulation.simulate import simulate_closed_loop
from fesknee.studies.scenarios import load_scenario
from fesknee.studies.robustness import SweepSpec, run_sweep
args = json.loads(sys.argv[1])
out = {"single": {}, "sweep": {}}
s, sc = load_subject("healthy"), load_scenario("mpc-steps")
ref = lambda t: float(np.radians(sc.reference_deg(t)))
for name in args["controllers"]:
    c = make_controller(name, s)
    simulate_closed_loop(s, c, ref, 1.0)
    best = min(
        (lambda t0: (simulate_closed_loop(s, c, ref, sc.duration), time.perf_counter() - t0)[1])(time.perf_counter())
        for _ in range(2)
    )
    out["single"][name] = sc.duration / best
for name in args["sweep_controllers"]:
    spec = SweepSpec(controller=name, scenario="mpc-steps", n=args["n"], spread=0.25, seed=0)
    t0 = time.perf_counter()
    run_sweep(spec, os.path.join(args["tmp"], name), workers=2)
    out["sweep"][name] = time.perf_counter() - t0
print("RESULT " + json.dumps(out))
"""


def previous_path(controllers=CONTROLLERS, sweep_controllers=SWEEP_CONTROLLERS, n: int = 48) -> dict | None:
    """The previous path's figures: fesknee at :data:`BASELINE`, in a child process (None if git fails)."""
    try:
        blob = subprocess.run(
            ["git", "archive", "--format=tar", BASELINE, "src"], cwd=ROOT, check=True, capture_output=True
        ).stdout
    except (OSError, subprocess.CalledProcessError):
        return None
    with tempfile.TemporaryDirectory() as tmp:
        with tarfile.open(fileobj=BytesIO(blob)) as tar:
            tar.extractall(tmp, filter="data")
        env = {**os.environ, "PYTHONPATH": str(Path(tmp) / "src"), "OPENBLAS_NUM_THREADS": "1"}
        arg = json.dumps(
            {"controllers": list(controllers), "sweep_controllers": list(sweep_controllers), "n": n, "tmp": tmp}
        )
        res = subprocess.run([sys.executable, "-c", _CHILD, arg], env=env, capture_output=True, text=True)
    for line in res.stdout.splitlines():
        if line.startswith("RESULT "):
            out = json.loads(line[7:])
            out["n"] = n
            return out
    print(res.stderr[-3000:], file=sys.stderr)
    return None


def _single(subject: str, name: str, duration: float) -> float:
    """Simulated seconds per wall second of one closed-loop run (best of 2, after a warm-up)."""
    from fesknee.control.registry import make_controller
    from fesknee.model.params import load_subject
    from fesknee.simulation.simulate import run_description
    from fesknee.studies.closed_loop import scenario_description
    from fesknee.studies.scenarios import load_scenario

    s, sc = load_subject(subject), load_scenario("mpc-steps")
    c = make_controller(name, s)
    run_description(scenario_description(sc, [s], s, c, duration=1.0, safety="envelope"))
    desc = scenario_description(sc, [s], s, c, duration=duration, safety="envelope")
    best = np.inf
    for _ in range(2):
        t0 = time.perf_counter()
        run_description(desc)
        best = min(best, time.perf_counter() - t0)
    return duration / best


def bench_loop(quick: bool, old: dict | None) -> tuple[str, dict]:
    """The ``loop`` section."""
    T = 2.0 if quick else 10.0
    res: dict = {}
    lines = [
        "## One closed-loop run: simulated seconds per wall second",
        "",
        f"`simulate_closed_loop` on `mpc-steps` ({T:g} s, full-model plant, envelope chain), best of 2 after a "
        f"warm-up; the previous path is fesknee at `{BASELINE}` (its `simulate_closed_loop`, healthy = the 0.1 "
        "muscle), run in a child process in the same session. `healthy-v0` is the same muscle as the previous "
        "path's `healthy`; the calibrated `healthy` takes about 1.4x the RK4 steps under stimulation.",
        "",
        "| controller | previous path | this path, `healthy-v0` | this path, `healthy` (calibrated) | ratio (v0) |",
        "|---|---:|---:|---:|---:|",
    ]
    for name in CONTROLLERS:
        v0, cal = _single("healthy-v0", name, T), _single("healthy", name, T)
        prev = (old or {}).get("single", {}).get(name)
        res[name] = {"v0": v0, "calibrated": cal, "previous": prev}
        ratio = f"{v0 / prev:.1f}x" if prev else "-"
        lines.append(
            f"| `{name}` | {prev:,.0f} | {v0:,.0f} | {cal:,.0f} | {ratio} |"
            if prev
            else f"| `{name}` | - | {v0:,.0f} | {cal:,.0f} | - |"
        )
        print(f"  loop {name}: {v0:.0f}x (v0), {cal:.0f}x (calibrated), previous {prev}", flush=True)
    m = res["mpc"]["calibrated"]
    lines += [
        "",
        f"Target (issue 16): a single 10 s run with `mpc` >= 200x real time: {m:.0f}x "
        f"({'met' if m >= 200 else 'MISSED'}).",
    ]
    return "\n".join(lines), res


def _sweep(name: str, n: int, out: Path, **backend) -> tuple[float, dict]:
    from fesknee.studies.robustness.spec import SweepSpec
    from fesknee.studies.robustness.sweep import run_sweep

    spec = SweepSpec(controller=name, scenario="mpc-steps", n=n, spread=0.25, seed=0, safety="envelope")
    t0 = time.perf_counter()
    r = run_sweep(spec, out, **backend)
    return time.perf_counter() - t0, r.summary


def bench_sweeps(quick: bool, old: dict | None) -> tuple[str, dict]:
    """The ``sweeps`` section."""
    from fesknee.studies.robustness.runs import run_batch
    from fesknee.studies.robustness.spec import SweepSpec

    n = 100 if quick else 1000
    res: dict = {}
    tmp = Path(tempfile.mkdtemp(prefix="fesknee-bench-"))
    lines = [
        "## Monte-Carlo sweeps on the batched loop",
        "",
        f"{n:,} runs of `mpc-steps` (10 s), plants drawn uniformly within +-25 % of the controller's model "
        "(healthy) on m, com, I and F_v, seed 0: `fesknee.studies.robustness.sweep.run_sweep` (what `fesknee "
        "robustness` calls) with 2 local worker processes, runs in batches of 250 through the one loop, "
        "the envelope chain (`--raw`: the previous path's; the supervisor is the default of the command). "
        "The previous path's sweep (one run per task, one Python loop per run) is measured on "
        f"{(old or {}).get('n', 48)} runs in the same session and extrapolated linearly.",
        "",
        "| controller | wall [s] | runs per wall s | success (valid plants) | previous path, extrapolated "
        f"to {n:,} runs [s] | speed-up |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    for name in SWEEP_CONTROLLERS:
        wall, s = _sweep(name, n, tmp / name, workers=2)
        prev = (old or {}).get("sweep", {}).get(name)
        prev_n = prev * n / old["n"] if prev else None
        res[name] = {"wall": wall, "success_valid": s.get("success_rate_valid_plants"), "previous": prev_n}
        rate = s.get("success_rate_valid_plants")
        lines.append(
            f"| `{name}` | {wall:.1f} | {n / wall:.0f} | {100 * rate:.1f} % | "
            + (f"{prev_n:,.0f} | {prev_n / wall:.0f}x |" if prev_n else "- | - |")
        )
        print(f"  sweep {name}: {wall:.1f} s", flush=True)
    lines += [
        "",
        "Target (issue 16): 1,000 x 10 s runs in <= 20 s on the 2 cores: "
        + ", ".join(f"`{k}` {v['wall']:.1f} s ({'met' if v['wall'] <= 20 else 'missed'})" for k, v in res.items())
        + ".",
    ]
    # time against N, one process (2 s runs, to keep 10,000 runs practical)
    Ns = [10, 100, 1000] if quick else [10, 100, 1000, 10000]
    spec = SweepSpec(controller="mpc", scenario="mpc-steps", n=max(Ns), spread=0.25, seed=0, safety="envelope")
    sc, model = spec.validate()
    from fesknee.studies.scenarios import Scenario

    short = Scenario.model_validate({**sc.model_dump(), "duration": 4.0, "steps": [{"start": 1.0, "value_deg": 45.0}]})
    walls = []
    with threadpool_limits(1):
        run_batch(spec, range(10), short, model)
        for N in Ns:
            t0 = time.perf_counter()
            for k in range(0, N, 1000):
                run_batch(spec, range(k, min(N, k + 1000)), short, model)
            walls.append(time.perf_counter() - t0)
            print(f"  scaling N={N}: {walls[-1]:.1f} s", flush=True)
    slope, icpt = np.polyfit(Ns, walls, 1)
    lines += [
        "",
        "Time against N, one process, `mpc`, 4 s runs (a step to 45 deg at 1 s), batches of 1,000:",
        "",
        "| N | wall [s] | wall per run [ms] |",
        "|---:|---:|---:|",
        *[f"| {N:,} | {w:.2f} | {1e3 * w / N:.2f} |" for N, w in zip(Ns, walls, strict=True)],
        "",
        f"Linear fit: {icpt:.2f} s + {1e3 * slope:.2f} ms x N (per-run cost constant from N = 100 on).",
    ]
    res["scaling"] = {"N": Ns, "wall": walls, "slope": slope, "intercept": icpt}
    # Dask
    from dask.distributed import LocalCluster

    with LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=None
    ) as cluster:
        wall, _ = _sweep("mpc", n, tmp / "dask", scheduler=cluster.scheduler_address)
    res["dask"] = wall
    lines += [
        "",
        f"The same `mpc` sweep on a local Dask cluster (2 worker processes, 1 thread each, "
        f"127.0.0.1): {wall:.1f} s ({res['mpc']['wall']:.1f} s with local processes).",
    ]
    print(f"  dask: {wall:.1f} s", flush=True)
    return "\n".join(lines), res


if __name__ == "__main__":
    sys.path.insert(0, str(ROOT / "benchmarks"))
    from run import machine_line, write_section

    quick = "--quick" in sys.argv
    old = previous_path(n=12 if quick else 48)
    stamp = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    for name, fn in (("loop", bench_loop), ("sweeps", bench_sweeps)):
        body, _ = fn(quick, old)
        write_section(
            f"scale-{name}", body + f"\n\n_Measured {stamp}{' (--quick)' if quick else ''}: {machine_line()}._"
        )
