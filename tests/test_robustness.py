"""``fesknee robustness``: the draws, determinism across backends (one process, a process pool, a real
Dask scheduler with two worker processes), resume after a killed sweep, and bad arguments.

Every sweep here is tiny (6 runs of a 2 s scenario) so the file runs in well under 90 s on 2 cores.
"""

from __future__ import annotations

import contextlib
import json
import math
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
from fesknee.cli.app import app
from fesknee.studies.robustness.backends import check_backend
from fesknee.studies.robustness.spec import (
    FAILURE_CAUSES,
    TIMING_COLUMNS,
    SchedulerSecurityWarning,
    SweepSpec,
    draw_factors,
    factor_column,
    run_seed,
)
from fesknee.studies.robustness.sweep import run_sweep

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
    # the failures are counted by cause, and every run is a success or has exactly one cause
    assert s["failures"]["count"] == N - s["successes"] == sum(s["failures"]["by_cause"].values())
    assert set(s["failures"]["by_cause"]) == set(FAILURE_CAUSES)
    assert ((df["failure"] == "") == df["success"]).all()
    assert s["never_settled"] == int((df["failure"] == "not_settled").sum())
    assert set(s["definitions"]["failure_causes"]) == set(FAILURE_CAUSES)
    assert s["sweep"]["seed"] == SEED and s["sweep"]["n"] == N
    assert (out / ".fesknee-output.json").exists()


# --------------------------------------------------------------------------- backends


def test_process_pool_gives_the_same_table(reference, tiny, tmp_path):
    _, ref = reference
    res = run_sweep(_spec(tiny), tmp_path / "pool", workers=2)
    pd.testing.assert_frame_equal(_det(res.table), _det(ref.table))
    pd.testing.assert_frame_equal(pd.read_parquet(tmp_path / "pool" / "runs.parquet"), res.table)
    assert {k: res.summary["backend"][k] for k in ("kind", "workers")} == {"kind": "local", "workers": 2}


def test_pid_same_table_in_process_and_in_a_pool(tiny, tmp_path):
    spec = _spec(tiny, controller="pid", distribution="normal", spread=0.2, params=("m", "segment.inertia", "K_e"))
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
        log = open(d / f"{name}.log", "w")  # noqa: SIM115  (closed in the finally below)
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
    assert {k: s["backend"][k] for k in ("kind", "scheduler", "workers")} == {
        "kind": "dask",
        "scheduler": dask_cluster,
        "workers": 2,
    }
    assert s["success_rate"] == ref.summary["success_rate"]


# --------------------------------------------------------------------------- resume


def _journal_lines(path: Path) -> list[dict]:
    if not path.exists():
        return []
    rows = []
    for line in path.read_text().splitlines():
        with contextlib.suppress(json.JSONDecodeError):  # a line cut short by the kill
            rows.append(json.loads(line))
    return rows


def test_killed_sweep_resumes_without_recomputing(reference, tiny, tmp_path, monkeypatch):
    _, ref = reference
    out = tmp_path / "killed"
    journal = out / ".partial" / "journal.jsonl"
    proc = subprocess.Popen(
        [sys.executable, "-c", LAUNCH, *_args(tiny, out, "--workers", "1", "--batch", "1")],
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
    monkeypatch.setattr("fesknee.studies.robustness.spec.code_digest", lambda: "0" * 64)
    edited = runner.invoke(app, _args(tiny, out, "--workers", "1"))
    assert edited.exit_code == 2 and "code has changed" in edited.output
    assert "seed" not in edited.output


def test_systematic_failure_stops_the_sweep_and_failed_runs_are_retried(reference, tiny, tmp_path, monkeypatch):
    _, ref = reference
    out = tmp_path / "broken"

    def broken(*args, **kwargs):
        raise AttributeError("'Segment' object has no attribute 'thigh_inclination'")

    monkeypatch.setattr("fesknee.studies.closed_loop.run_closed_loop", broken)  # runs alone
    monkeypatch.setattr("fesknee.simulation.simulate.run_description", broken)  # runs in batches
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
        ({"--scheduler": "127.0.0.1:8786"}, "tcp://HOST:PORT or tls://HOST:PORT"),
        ({"--scheduler": "tls://127.0.0.1:8786"}, "needs --tls-ca-file"),
        ({"--scheduler": "tcp://127.0.0.1:8786", "--tls-ca-file": "ca.pem"}, "need --scheduler tls://"),
        ({"--tls-cert": "c.pem"}, "go with --scheduler tls://"),
        ({"--subject": "nobody"}, "unknown subject 'nobody'"),
        ({"--spread": "0.9", "--params": "I"}, "takes 'I' out of its allowed range"),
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


def test_a_foreign_out_folder_is_refused_before_any_run(tiny, tmp_path, monkeypatch):
    out = tmp_path / "thesis"
    out.mkdir()
    (out / "chapter.tex").write_text("precious")
    monkeypatch.setattr("fesknee.studies.robustness.runs.run_one", lambda *a, **k: pytest.fail("a run was started"))
    result = CliRunner().invoke(app, _args(tiny, out, "--workers", "1"))
    assert result.exit_code == 2 and isinstance(result.exception, SystemExit)
    assert "fesknee did not write" in result.output
    assert sorted(p.name for p in out.iterdir()) == ["chapter.tex"]


# --------------------------------------------------------------------------- success judged on known outcomes

STEADY = """\
name = "hold-at-rest"
kind = "closed-loop"
duration = 1.0
theta0_deg = 90.0
reference_default_deg = 90.0
"""

FROM_THETA0 = """\
name = "from-theta0"
kind = "closed-loop"
duration = 3.0
theta0_deg = 90.0
reference_default_deg = 60.0
"""


def _weak_subject(path: Path) -> Path:
    """healthy with a quadriceps of 100 N: holding 45 deg needs m g l cos(45 deg) / r = 166 N of force."""
    import tomllib

    import tomli_w

    from fesknee.model.params import subject_path

    data = tomllib.loads(subject_path("healthy").read_text())
    data["quadriceps"]["max_force"] = 100.0
    path.write_text(tomli_w.dumps(data))
    return path


def test_a_plant_that_cannot_reach_the_target_fails(tiny, tmp_path):
    weak = _weak_subject(tmp_path / "weak.toml")
    spec = SweepSpec(controller="pid", scenario=str(tiny), n=3, spread=0.05, seed=1, subject=str(weak))
    res = run_sweep(spec, tmp_path / "weak", workers=1)
    df = res.table
    assert (df["failure"] == "not_settled").all() and not df["success"].any(), df[["failure", "rmse_deg"]]
    assert (df["rmse_deg"] > 5).all()  # it really did not get there
    assert res.summary["success_rate"] == 0.0 and res.summary["failures"]["by_cause"]["not_settled"] == 3


def test_a_diverging_plant_fails_as_non_finite(tiny, tmp_path, monkeypatch):
    from fesknee.model.params import Subject

    def unchecked(self, factors):  # the plant the schema would refuse: I = 1e-5 kg m^2 (it diverges)
        return self.model_copy(update={"segment": self.segment.model_copy(update={"inertia": 1e-5})})

    monkeypatch.setattr(Subject, "with_scaled", unchecked)
    spec = SweepSpec(controller="pid", scenario=str(tiny), n=2, spread=0.1, seed=0)
    res = run_sweep(spec, tmp_path / "nan", workers=1)
    df = res.table
    assert (df["failure"] == "non_finite").all() and not df["success"].any()
    assert df["rmse_deg"].isna().all() and df["error"].str.contains("non-finite").all()
    assert res.summary["failures"]["by_cause"]["non_finite"] == 2


def test_a_plant_the_schema_refuses_fails_as_invalid_and_is_counted_apart(tiny, tmp_path):
    spec = SweepSpec(controller="pid", scenario=str(tiny), n=40, spread=0.3, seed=3, params=("m", "com", "I"))
    res = run_sweep(spec, tmp_path / "bad", workers=2)
    df = res.table
    ratio = 0.1682 * df["factor_I"] / (4.8852 * df["factor_m"] * (0.1946 * df["factor_com"]) ** 2)
    invalid = ratio < 0.5  # I < m l^2 / 2: no rigid shank
    assert invalid.any() and (~invalid).any()
    assert ((df["failure"] == "invalid_plant") == invalid).all()
    assert df.loc[invalid, "error"].str.contains("segment.inertia").all()
    s = res.summary
    assert s["invalid_plants"] == int(invalid.sum())
    assert s["success_rate"] == pytest.approx(s["successes"] / 40)
    assert s["success_rate_valid_plants"] == pytest.approx(s["successes"] / (40 - s["invalid_plants"]))


def test_a_run_without_a_step_fails_and_a_step_from_theta0_counts(tmp_path):
    steady, start = tmp_path / "steady.toml", tmp_path / "start.toml"
    steady.write_text(STEADY)
    start.write_text(FROM_THETA0)
    res = run_sweep(SweepSpec(controller="pid", scenario=str(steady), n=2, spread=0.1), tmp_path / "a", workers=1)
    assert (res.table["failure"] == "never_stepped").all() and (res.table["steps"] == 0).all()
    res = run_sweep(SweepSpec(controller="pid", scenario=str(start), n=2, spread=0.1), tmp_path / "b", workers=1)
    assert (res.table["steps"] == 1).all() and res.table["success"].all(), res.table[["failure", "rmse_deg"]]


def test_hosm_chapter_on_a_constant_reference_is_no_longer_a_success(tmp_path):
    # issue 11: 100 % success with RMSE 39.5 deg before; the step from theta0 now has to settle
    sc = tmp_path / "const.toml"
    sc.write_text(FROM_THETA0.replace("60.0", "45.0").replace("3.0", "4.0"))
    res = run_sweep(SweepSpec(controller="hosm-chapter", scenario=str(sc), n=2, spread=0.1), tmp_path / "c", workers=1)
    assert (res.table["rmse_deg"] > 30).all()
    assert not res.table["success"].any() and (res.table["failure"] == "not_settled").all()


def test_subject_option_designs_on_it_and_draws_plants_around_it(tiny, tmp_path, monkeypatch):
    from fesknee.model.params import load_subject

    seen = []

    def spy(scenario, plant, controller=None, model=None, seed=0, **kw):
        seen.append((plant, model))
        raise RuntimeError("stop here")

    monkeypatch.setattr("fesknee.studies.closed_loop.run_closed_loop", spy)
    spec = SweepSpec(controller="pid", scenario=str(tiny), n=2, spread=0.2, seed=5, subject="paraplegic1")
    from fesknee.studies.robustness.runs import run_one

    _, model = spec.validate()
    run_one(spec, 1, *spec.validate())
    plant, used = seen[0]
    p1 = load_subject("paraplegic1")
    assert used == p1 == model
    f = draw_factors(spec, 1)
    assert plant.segment.mass == pytest.approx(p1.segment.mass * f["m"])
    assert plant.passive.viscosity == pytest.approx(p1.passive.viscosity * f["F_v"])
    assert spec.fingerprint()["subject"] == "paraplegic1"


def test_subject_option_on_the_command_line(tiny, tmp_path):
    out = tmp_path / "p2"
    r = CliRunner().invoke(app, _args(tiny, out, "--workers", "1", "--subject", "paraplegic2"))
    assert r.exit_code == 0, r.output
    s = json.loads((out / "summary.json").read_text())
    assert s["sweep"]["subject"] == "paraplegic2"
    assert "failures by cause" in r.output


# --------------------------------------------------------------------------- a scheduler that can be trusted


@pytest.mark.parametrize("address", ["tcp://10.20.30.40:8786", "tcp://scheduler.lab:8786", "tcp://0.0.0.0:8786"])
def test_plain_tcp_to_another_machine_is_refused_unless_insecure(address):
    with pytest.raises(ValueError, match="whoever answers.*refused.*--insecure"):
        check_backend(None, address)  # a name is not resolved: it may resolve elsewhere when Dask connects
    with pytest.warns(SchedulerSecurityWarning, match="whoever answers"):
        check_backend(None, address, insecure=True)
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_backend(None, "tcp://127.0.0.1:8786")
        check_backend(None, "tcp://localhost:8786")
        check_backend(None, "tcp://[::1]:8786")
    with pytest.raises(ValueError, match="--insecure is for a plain tcp"):
        check_backend(None, "tls://10.20.30.40:8786", {"ca_file": "ca.pem", "cert": "me.pem"}, insecure=True)


def test_plain_tcp_to_another_machine_exits_2_before_anything_runs(tmp_path):
    out = tmp_path / "o"
    args = ["robustness", "--controller", "pid", "--scenario", "extension-45", "--n", "4", "--out", str(out)]
    res = CliRunner().invoke(app, [*args, "--scheduler", "tcp://10.20.30.40:8786"])
    assert res.exit_code == 2 and "refused" in res.output and "--insecure" in res.output, res.output
    assert isinstance(res.exception, SystemExit) and not out.exists()


def _openssl(*args, cwd):
    subprocess.run(["openssl", *args], cwd=cwd, check=True, capture_output=True, timeout=60)


def _throwaway_pki(d: Path, ca: str = "ca") -> None:
    """A CA and certificates for scheduler, worker and client (P-256, one day, SAN 127.0.0.1)."""
    ec = ["-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes"]
    _openssl("req", "-x509", *ec, "-keyout", f"{ca}.key", "-out", f"{ca}.pem", "-days", "1", "-subj", "/CN=t", cwd=d)
    (d / "san.ext").write_text("subjectAltName=IP:127.0.0.1\n")
    for name in ("scheduler", "worker", "client"):
        _openssl("req", *ec, "-keyout", f"{name}.key", "-out", f"{name}.csr", "-subj", "/CN=127.0.0.1", cwd=d)
        _openssl(
            "x509", "-req", "-in", f"{name}.csr", "-CA", f"{ca}.pem", "-CAkey", f"{ca}.key", "-CAcreateserial",
            "-out", f"{name}.pem", "-days", "1", "-extfile", "san.ext", cwd=d,
        )  # fmt: skip


@pytest.fixture(scope="module")
def tls_cluster(tmp_path_factory):
    """A Dask scheduler and one worker speaking TLS only, on 127.0.0.1, with throw-away certificates."""
    distributed = pytest.importorskip("distributed")
    d = tmp_path_factory.mktemp("tls")
    _throwaway_pki(d)
    info, procs, logs = d / "scheduler.json", [], []

    def start(args, name):
        log = open(d / f"{name}.log", "w")  # noqa: SIM115  (closed in the finally below)
        logs.append(log)
        procs.append(subprocess.Popen(_dask_cli() + args, cwd=d, stdout=log, stderr=subprocess.STDOUT))

    tls = ["--tls-ca-file", str(d / "ca.pem")]
    try:
        start(
            ["scheduler", "--host", "127.0.0.1", "--port", "0", "--protocol", "tls", "--no-dashboard",
             "--scheduler-file", str(info), *tls, "--tls-cert", str(d / "scheduler.pem"),
             "--tls-key", str(d / "scheduler.key")],
            "scheduler",
        )  # fmt: skip
        deadline = time.monotonic() + 60
        while not (info.exists() and info.stat().st_size):
            if time.monotonic() > deadline or procs[0].poll() is not None:
                pytest.fail(f"TLS scheduler did not start: {(d / 'scheduler.log').read_text()[-2000:]}")
            time.sleep(0.1)
        address = json.loads(info.read_text())["address"]
        assert address.startswith("tls://127.0.0.1:")
        start(
            ["worker", address, "--host", "127.0.0.1", "--nthreads", "1", "--nworkers", "1", "--no-dashboard",
             "--memory-limit", "0", *tls, "--tls-cert", str(d / "worker.pem"), "--tls-key", str(d / "worker.key")],
            "worker",
        )  # fmt: skip
        sec = distributed.security.Security(
            tls_ca_file=str(d / "ca.pem"),
            tls_client_cert=str(d / "client.pem"),
            tls_client_key=str(d / "client.key"),
            require_encryption=True,
        )
        with distributed.Client(address, security=sec, timeout="30s") as client:
            client.wait_for_workers(1, timeout=90)
        yield address, d
    finally:
        _stop(procs[1:])
        _stop(procs[:1])
        for log in logs:
            log.close()


def test_tls_scheduler_runs_the_sweep_and_refuses_a_client_it_does_not_know(reference, tiny, tmp_path, tls_cluster):
    _, ref = reference
    address, d = tls_cluster
    creds = [
        "--tls-ca-file",
        str(d / "ca.pem"),
        "--tls-cert",
        str(d / "client.pem"),
        "--tls-key",
        str(d / "client.key"),
    ]
    out = tmp_path / "tls"
    result = CliRunner().invoke(app, _args(tiny, out, "--scheduler", address, *creds))
    assert result.exit_code == 0, result.output
    df = pd.read_parquet(out / "runs.parquet")
    pd.testing.assert_frame_equal(_det(df), _det(ref.table))
    assert json.loads((out / "summary.json").read_text())["backend"]["scheduler"] == address
    # a client whose certificate the cluster's CA did not sign is not let in (nothing written)
    other = tmp_path / "pki"
    other.mkdir()
    _throwaway_pki(other, ca="rogue")
    bad = ["--tls-ca-file", str(d / "ca.pem"), "--tls-cert", str(other / "client.pem"), "--tls-key",
           str(other / "client.key")]  # fmt: skip
    refused = CliRunner().invoke(app, _args(tiny, tmp_path / "never", "--scheduler", address, *bad))
    assert refused.exit_code == 2 and isinstance(refused.exception, SystemExit), refused.output
    assert "cannot reach the Dask scheduler" in refused.output
    assert not (tmp_path / "never" / "runs.parquet").exists()


# --------------------------------------------------------------------------- batches of the one loop (issue 16.4)


@pytest.mark.parametrize("controller", ["pid", "mpc", "hosm"])
def test_a_batch_gives_each_run_its_own_row(controller):
    """Rows from a batch of the loop equal the rows of each run alone (run_one), to 1e-9."""
    from fesknee.studies.robustness.runs import run_batch, run_one

    spec = SweepSpec(controller=controller, scenario="extension-45", n=6, spread=0.25, seed=3)
    scenario, model = spec.validate()
    together = run_batch(spec, range(6), scenario, model)
    for row in together:
        alone = run_one(spec, row["run"], scenario, model)
        for col in (
            "rmse_deg",
            "max_abs_error_deg",
            "settling_time_s",
            "overshoot_deg",
            "steady_state_error_deg",
            "charge_uC",
            "input_saturation_fraction",
        ):
            a, b = row[col], alone[col]
            assert (math.isnan(a) and math.isnan(b)) or a == pytest.approx(b, rel=1e-9, abs=1e-9), (col, a, b)
        assert (row["success"], row["failure"], row["steps"]) == (alone["success"], alone["failure"], alone["steps"])


def test_sweep_tables_do_not_depend_on_the_batch_size(tmp_path):
    spec = SweepSpec(controller="pid", scenario="extension-45", n=8, spread=0.3, seed=1)
    one = run_sweep(spec, tmp_path / "one", workers=1, batch=1).table
    many = run_sweep(spec, tmp_path / "many", workers=2, batch=3).table
    cols = [c for c in one.columns if c not in TIMING_COLUMNS]
    pd.testing.assert_frame_equal(one[cols], many[cols], rtol=1e-9, atol=1e-9)
    assert many["worker"].nunique() >= 1
