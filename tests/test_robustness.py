"""``fesknee robustness``: the draws, determinism across backends (one process, a process pool, a real
Dask scheduler with two worker processes), resume after a killed sweep, and bad arguments.

Every sweep here is tiny (6 runs of a 2 s scenario) so the file runs in well under 90 s on 2 cores.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

import fesknee.cli.robustness  # noqa: F401  (registers the command until cli/__init__ imports it)
from fesknee.cli import app
from fesknee.studies.robustness import TIMING_COLUMNS, SweepSpec, draw_factors, factor_column, run_seed, run_sweep

TINY = """\
name = "tiny-steps"
description = "test: a 45 deg extension at 0.3 s, 2 s long"
kind = "closed-loop"
duration = 2.0
theta0_deg = 90.0
reference_default_deg = 90.0
steps = [{ start = 0.3, value_deg = 45.0 }]
"""

N = 6
SEED = 11
CONTROLLER = "hosm"
LAUNCH = "import sys, fesknee.cli.robustness; from fesknee.cli import app; sys.argv[0] = 'fesknee'; app()"


@pytest.fixture(scope="module")
def tiny(tmp_path_factory) -> Path:
    """A 2 s closed-loop scenario file with one step."""
    p = tmp_path_factory.mktemp("scenario") / "tiny.toml"
    p.write_text(TINY)
    return p


def _spec(tiny: Path, **kw) -> SweepSpec:
    return SweepSpec(**{"controller": CONTROLLER, "scenario": str(tiny), "n": N, "spread": 0.25, "seed": SEED, **kw})


def _args(tiny: Path, out: Path, *extra: str, seed: int = SEED) -> list[str]:
    return [
        "robustness",
        "--controller",
        CONTROLLER,
        "--scenario",
        str(tiny),
        "--n",
        str(N),
        "--spread",
        "0.25",
        "--seed",
        str(seed),
        "--out",
        str(out),
        *extra,
    ]


def _det(df: pd.DataFrame) -> pd.DataFrame:
    """The columns that must not depend on the backend."""
    return df.drop(columns=list(TIMING_COLUMNS))


@pytest.fixture(scope="module")
def reference(tiny, tmp_path_factory):
    """The sweep run in this process, one run after another."""
    out = tmp_path_factory.mktemp("ref") / "sweep"
    res = run_sweep(_spec(tiny), out, workers=1)
    return out, res


# --------------------------------------------------------------------------- draws


def test_run_draw_depends_only_on_seed_and_index(tiny):
    small, big = _spec(tiny), _spec(tiny, n=1000)
    children = np.random.SeedSequence(SEED).spawn(1000)
    for i in (0, 3, 5):
        assert draw_factors(small, i) == draw_factors(big, i)
        assert run_seed(small, i) == run_seed(big, i)
        rng = np.random.default_rng(children[i])
        assert draw_factors(small, i) == {p: 1 + 0.25 * rng.uniform(-1, 1) for p in small.params}
    assert draw_factors(small, 0) != draw_factors(small, 1)
    assert draw_factors(small, 0) != draw_factors(_spec(tiny, seed=SEED + 1), 0)


@pytest.mark.parametrize(
    "distribution, spread, lo, hi", [("uniform", 0.9, 0.1, 1.9), ("normal", 0.3, 0.4, 1.6), ("normal", 0.9, 0.1, 1.9)]
)
def test_factors_stay_in_their_bounds(tiny, distribution, spread, lo, hi):
    spec = _spec(tiny, distribution=distribution, spread=spread, params=("m", "segment.inertia", "K_e"))
    f = np.array([list(draw_factors(spec, i).values()) for i in range(300)])
    assert f.shape == (300, 3)
    assert lo - 1e-12 <= f.min() and f.max() <= hi + 1e-12
    assert abs(np.mean(f) - 1) < 0.1


# --------------------------------------------------------------------------- outputs


def test_outputs_and_summary(reference):
    out, res = reference
    for name in ("runs.parquet", "summary.json", "rmse_hist.png", "settling_hist.png", "params_vs_rmse.png"):
        assert (out / name).stat().st_size > 0, name
    assert not (out / ".partial").exists()
    df = pd.read_parquet(out / "runs.parquet")
    assert list(df["run"]) == list(range(N))
    assert {factor_column(p) for p in ("m", "com", "I", "F_v")} <= set(df.columns)
    assert df["error"].eq("").all()
    s = json.loads((out / "summary.json").read_text(), parse_constant=lambda c: pytest.fail(f"{c} in JSON"))
    assert s["runs"] == N and s["success_rate"] == pytest.approx(df["success"].mean())
    assert s["rmse_deg"]["max"] == pytest.approx(df["rmse_deg"].max())
    assert s["rmse_deg"]["p5"] <= s["rmse_deg"]["median"] <= s["rmse_deg"]["p95"] <= s["rmse_deg"]["max"]
    worst = s["worst_rmse"][0]
    row = df.loc[df["rmse_deg"].idxmax()]
    assert (worst["run"], worst["seed"]) == (row["run"], row["seed"])
    assert s["never_settled"] == int(df["settling_time_s"].isna().sum())
    # success = settled on every step and steady-state error < 1 deg
    expected = df["settling_time_s"].notna() & (df["steady_state_error_deg"] < 1.0)
    assert (df["success"] == expected).all()
    assert s["sweep"]["seed"] == SEED and s["sweep"]["n"] == N


# --------------------------------------------------------------------------- backends


def test_process_pool_gives_the_same_table(reference, tiny, tmp_path):
    _, ref = reference
    res = run_sweep(_spec(tiny), tmp_path / "pool", workers=2)
    pd.testing.assert_frame_equal(_det(res.table), _det(ref.table))
    pd.testing.assert_frame_equal(pd.read_parquet(tmp_path / "pool" / "runs.parquet"), res.table)
    assert res.summary["backend"] == {"kind": "local", "workers": 2}


def test_pid_same_table_in_process_and_in_a_pool(tiny, tmp_path):
    spec = _spec(tiny, controller="pid", distribution="normal", params=("m", "segment.inertia", "K_e"))
    one = run_sweep(spec, tmp_path / "one", workers=1)
    two = run_sweep(spec, tmp_path / "two", workers=2)
    pd.testing.assert_frame_equal(_det(one.table), _det(two.table))
    assert list(one.table.columns[2:5]) == ["factor_m", "factor_segment.inertia", "factor_K_e"]
    assert set(one.summary["worst_rmse"][0]["factors"]) == {"m", "segment.inertia", "K_e"}


def _dask_cli() -> list[str]:
    exe = Path(sys.executable).with_name("dask")
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "dask"]


def _stop(procs: list[subprocess.Popen]) -> None:
    for p in procs:
        if p.poll() is None:
            p.terminate()
    for p in procs:
        try:
            p.wait(timeout=15)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(timeout=5)


@pytest.fixture(scope="module")
def dask_cluster(tmp_path_factory):
    """A real Dask scheduler and two single-threaded workers, each its own process, on 127.0.0.1."""
    distributed = pytest.importorskip("distributed")
    d = tmp_path_factory.mktemp("dask")
    info = d / "scheduler.json"
    logs = []
    procs: list[subprocess.Popen] = []

    def start(args, name):
        log = open(d / f"{name}.log", "w")
        logs.append(log)
        procs.append(subprocess.Popen(_dask_cli() + args, cwd=d, stdout=log, stderr=subprocess.STDOUT))

    try:
        start(
            ["scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard", "--scheduler-file", str(info)],
            "scheduler",
        )
        deadline = time.monotonic() + 60
        while not (info.exists() and info.stat().st_size):
            if time.monotonic() > deadline or procs[0].poll() is not None:
                pytest.fail(f"dask scheduler did not start: {(d / 'scheduler.log').read_text()[-2000:]}")
            time.sleep(0.1)
        address = json.loads(info.read_text())["address"]
        assert address.startswith("tcp://127.0.0.1:")
        for k in range(2):
            start(
                [
                    "worker",
                    address,
                    "--host",
                    "127.0.0.1",
                    "--nthreads",
                    "1",
                    "--nworkers",
                    "1",
                    "--no-dashboard",
                    "--name",
                    f"w{k}",
                    "--memory-limit",
                    "0",
                ],
                f"worker{k}",
            )
        with distributed.Client(address, timeout="30s") as client:
            client.wait_for_workers(2, timeout=90)
        yield address
    finally:
        _stop(procs[1:])
        _stop(procs[:1])
        for log in logs:
            log.close()


def test_dask_cluster_gives_the_same_table(reference, tiny, tmp_path, dask_cluster):
    _, ref = reference
    out = tmp_path / "dask"
    result = CliRunner().invoke(app, _args(tiny, out, "--scheduler", dask_cluster))
    assert result.exit_code == 0, result.output
    df = pd.read_parquet(out / "runs.parquet")
    pd.testing.assert_frame_equal(_det(df), _det(ref.table))
    pids = {w.rsplit(":", 1)[1] for w in df["worker"]}
    assert str(os.getpid()) not in pids  # computed by the workers, not here
    s = json.loads((out / "summary.json").read_text())
    assert s["backend"] == {"kind": "dask", "scheduler": dask_cluster, "workers": 2}
    assert s["success_rate"] == ref.summary["success_rate"]


# --------------------------------------------------------------------------- resume


def _journal_lines(path: Path) -> list[dict]:
    if not path.exists():
        return []
    rows = []
    for line in path.read_text().splitlines():
        try:
            rows.append(json.loads(line))
        except json.JSONDecodeError:
            pass
    return rows


def test_killed_sweep_resumes_without_recomputing(reference, tiny, tmp_path, monkeypatch):
    _, ref = reference
    out = tmp_path / "killed"
    journal = out / ".partial" / "journal.jsonl"
    proc = subprocess.Popen(
        [sys.executable, "-c", LAUNCH, *_args(tiny, out, "--workers", "1")],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        start_new_session=True,
    )
    try:
        deadline = time.monotonic() + 60
        while len(_journal_lines(journal)) < 2:
            if proc.poll() is not None:
                pytest.fail(
                    f"the sweep ended (rc {proc.returncode}) before it could be killed: "
                    f"{proc.stderr.read().decode()[-1000:]}"
                )
            if time.monotonic() > deadline:
                pytest.fail("no run was journaled within 60 s")
            time.sleep(0.01)
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=10)
        proc.stderr.close()
    assert proc.returncode == -signal.SIGKILL
    before = {r["run"]: r for r in _journal_lines(journal)}
    assert 2 <= len(before) < N, "the kill came too late to test a resume"
    assert not (out / "runs.parquet").exists()

    runner = CliRunner()
    # other arguments on top of a partial sweep: refused, journal untouched
    bad = runner.invoke(app, _args(tiny, out, "--workers", "1", seed=SEED + 1))
    assert bad.exit_code == 2
    assert "partial sweep with other arguments" in bad.output and "seed" in bad.output
    assert {r["run"] for r in _journal_lines(journal)} == set(before)

    ok = runner.invoke(app, _args(tiny, out, "--workers", "1"))
    assert ok.exit_code == 0, ok.output
    assert f"{N - len(before)} computed, {len(before)} resumed" in ok.output
    df = pd.read_parquet(out / "runs.parquet")
    pd.testing.assert_frame_equal(_det(df), _det(ref.table))
    for i, r in before.items():  # the journaled runs kept their stamps: not recomputed
        assert df.loc[i, "finished_at"] == r["finished_at"]
        assert df.loc[i, "worker"] == r["worker"]
    kill_time = max(r["finished_at"] for r in before.values())
    assert all(df.loc[i, "finished_at"] > kill_time for i in range(N) if i not in before)
    assert not (out / ".partial").exists()

    # a finished sweep rerun with the same arguments computes nothing
    again = runner.invoke(app, _args(tiny, out, "--workers", "1"))
    assert again.exit_code == 0, again.output
    assert f"0 computed, {N} resumed" in again.output
    pd.testing.assert_frame_equal(pd.read_parquet(out / "runs.parquet"), df)
    other = runner.invoke(app, _args(tiny, out, "--workers", "1", seed=SEED + 1))
    assert other.exit_code == 2 and "finished sweep with other arguments" in other.output
    # nor over a sweep computed by other code
    monkeypatch.setattr("fesknee.studies.robustness.code_digest", lambda: "0" * 64)
    edited = runner.invoke(app, _args(tiny, out, "--workers", "1"))
    assert edited.exit_code == 2 and "code has changed" in edited.output
    assert "seed" not in edited.output


def test_systematic_failure_stops_the_sweep_and_failed_runs_are_retried(reference, tiny, tmp_path, monkeypatch):
    _, ref = reference
    out = tmp_path / "broken"

    def broken(*args, **kwargs):
        raise AttributeError("'Segment' object has no attribute 'thigh_inclination'")

    monkeypatch.setattr("fesknee.studies.closed_loop.run_closed_loop", broken)
    result = CliRunner().invoke(app, _args(tiny, out, "--workers", "1"))
    assert result.exit_code == 1
    assert "the first 5 runs all failed with: AttributeError" in result.output
    assert len(_journal_lines(out / ".partial" / "journal.jsonl")) == 5 and not (out / "runs.parquet").exists()
    monkeypatch.undo()
    res = run_sweep(_spec(tiny), out, workers=1)  # the failed runs are not taken as finished
    assert res.computed == N and res.reused == 0
    pd.testing.assert_frame_equal(_det(res.table), _det(ref.table))


# --------------------------------------------------------------------------- bad arguments


@pytest.mark.parametrize(
    "change, message",
    [
        ({"--controller": "nope"}, "unknown controller 'nope'"),
        ({"--scenario": "nope"}, "unknown scenario 'nope'"),
        ({"--scenario": "pendulum"}, "closed-loop scenario"),
        ({"--params": "m,zz"}, "unknown parameter 'zz'"),
        ({"--params": "m,segment.mass"}, "same parameter more than once"),
        (
            {"--params": "m,passive.flexion_stop_deg", "--spread": "0.5"},
            "takes 'passive.flexion_stop_deg' out of its allowed",
        ),
        ({"--n": "0"}, "--n must be a positive"),
        ({"--n": "-3"}, "--n must be a positive"),
        ({"--spread": "0"}, "--spread must be within (0, 0.9]"),
        ({"--spread": "0.95"}, "--spread must be within (0, 0.9]"),
        ({"--spread": "-0.1"}, "--spread must be within (0, 0.9]"),
        ({"--distribution": "cauchy"}, "--distribution must be 'uniform' or 'normal'"),
        ({"--seed": "-1"}, "--seed must be a non-negative"),
        ({"--workers": "2", "--scheduler": "tcp://127.0.0.1:8786"}, "either --workers or --scheduler"),
        ({"--workers": "0"}, "--workers must be >= 1"),
        ({"--scheduler": "127.0.0.1:8786"}, "tcp://HOST:PORT"),
    ],
)
def test_bad_arguments_exit_2_and_write_nothing(tiny, tmp_path, change, message):
    out = tmp_path / "never"
    opts = {"--controller": "pid", "--scenario": str(tiny), "--n": "4", "--spread": "0.25", "--out": str(out)}
    opts.update(change)
    args = ["robustness"] + [x for kv in opts.items() for x in kv]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 2, result.output
    assert message in result.output
    assert len(result.output.strip().splitlines()) == 1
    assert not out.exists()
