"""The ``fesknee`` CLI end to end (issue 2, item 8): subjects, scenarios, simulate; user errors exit 2."""

from __future__ import annotations

import json
import math
import os
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import tomli_w
from typer.testing import CliRunner

from fesknee.cli.app import app
from fesknee.model.params import load_subject
from fesknee.model.stimulation import recruitment

COLUMNS = "t_s,theta_deg,theta_ref_deg,omega_deg_s,F_q_N,F_h_N,alpha_q,alpha_h,I_q_mA,I_h_mA,PW_q_us,PW_h_us"
PNG = b"\x89PNG\r\n\x1a\n"

runner = CliRunner()


def invoke(*args):
    return runner.invoke(app, [str(a) for a in args], catch_exceptions=False)


def check_outputs(out: Path, duration: float) -> tuple[pd.DataFrame, dict]:
    """The three files exist; the CSV has exactly the columns, 100 Hz, finite values, empty reference."""
    assert {"trajectory.csv", "metrics.json", "figure.png"} <= {p.name for p in out.iterdir()}
    assert not [p for p in out.parent.iterdir() if ".fesknee-" in p.name]  # no temporary left over
    text = (out / "trajectory.csv").read_text()
    assert text.splitlines()[0] == COLUMNS
    df = pd.read_csv(out / "trajectory.csv")
    assert tuple(df.columns) == tuple(COLUMNS.split(","))
    assert len(df) == int(round(duration * 100)) + 1
    np.testing.assert_allclose(df["t_s"], np.arange(len(df)) * 0.01, atol=1e-9)
    assert df["theta_ref_deg"].isna().all()
    assert all(line.split(",")[2] == "" for line in text.splitlines()[1:])  # empty, not "nan"
    values = df.drop(columns="theta_ref_deg").to_numpy(float)
    assert np.all(np.isfinite(values))
    metrics = json.loads((out / "metrics.json").read_text(), parse_constant=lambda c: pytest.fail(f"{c} in JSON"))
    # the required keys are numbers (not nulls standing for NaN) and agree with the trajectory itself
    for key in ("theta0_deg", "first_swing_peak_deg", "final_deg") if "first_swing_peak_deg" in metrics else ():
        assert isinstance(metrics[key], float) and math.isfinite(metrics[key]), key
    if "final_deg" in metrics:
        assert metrics["final_deg"] == pytest.approx(df["theta_deg"].iloc[-1], abs=1e-3)
        assert metrics["theta0_deg"] == pytest.approx(df["theta_deg"].iloc[0], abs=1e-3)
        assert np.min(np.abs(df["theta_deg"] - metrics["first_swing_peak_deg"])) < 1e-3
    assert set(metrics) - {"definitions"} <= set(metrics["definitions"])
    assert (out / "figure.png").read_bytes()[:8] == PNG and (out / "figure.png").stat().st_size > 10_000
    return df, metrics


# ---------------------------------------------------------------- simulate


def test_simulate_pendulum(tmp_path):
    out = tmp_path / "pendulum"
    r = invoke("simulate", "--scenario", "pendulum", "--out", out)
    assert r.exit_code == 0, r.output
    df, metrics = check_outputs(out, 10.0)
    assert df["theta_deg"].iloc[0] == pytest.approx(45.0)
    assert df["theta_deg"].max() == pytest.approx(127.0, abs=1.0)
    assert (df[["F_q_N", "F_h_N", "alpha_q", "alpha_h", "I_q_mA", "I_h_mA", "PW_q_us", "PW_h_us"]] == 0).all().all()
    assert metrics["first_swing_peak_deg"] == pytest.approx(127.0, abs=1.0)
    assert metrics["first_swing_deg"] == pytest.approx(127.0 - 45.0, abs=1.0)  # as identify says it
    assert metrics["first_swing_time_s"] == pytest.approx(0.43, abs=0.011)


def test_simulate_pendulum_options_and_subject_file(tmp_path):
    out = tmp_path / "p2"
    subject_file = tmp_path / "mine.toml"
    from fesknee.model.params import subject_path

    subject_file.write_text(subject_path("paraplegic1").read_text())
    r = invoke(
        "simulate",
        "--scenario",
        "pendulum",
        "--subject",
        subject_file,
        "--theta0-deg",
        30,
        "--duration-s",
        2,
        "--out",
        out,
    )
    assert r.exit_code == 0, r.output
    df, metrics = check_outputs(out, 2.0)
    assert df["theta_deg"].iloc[0] == pytest.approx(30.0)
    assert metrics["theta0_deg"] == 30.0


def test_simulate_reduced_vs_full(tmp_path):
    out = tmp_path / "fig11"
    r = invoke("simulate", "--scenario", "reduced-vs-full", "--duration-s", 2, "--out", out)
    assert r.exit_code == 0, r.output
    df, metrics = check_outputs(out, 2.0)
    assert (df["I_q_mA"] == 35.0).all() and (df["PW_q_us"] == 300.0).all() and (df["I_h_mA"] == 0).all()
    # the CSV carries the recruitment of 35 mA x 300 us on the shipped quadriceps (the model's curve)
    np.testing.assert_allclose(df["alpha_q"], recruitment(35.0, 300.0, load_subject("healthy").quadriceps), rtol=1e-5)
    assert (df["alpha_h"] == 0).all()
    assert df["theta_deg"].iloc[-1] < 80.0  # the quadriceps extended the knee
    assert metrics["max_angle_difference_deg"] < 3.0
    assert metrics["max_force_difference_percent"] < 10.0
    assert metrics["ripple_peak_hz"] == pytest.approx(40.0, abs=1.0)
    # the reduced model's trajectory is written beside the full one, same columns
    reduced = pd.read_csv(out / "trajectory_reduced.csv")
    assert tuple(reduced.columns) == tuple(COLUMNS.split(","))
    assert np.abs(reduced["theta_deg"] - df["theta_deg"]).max() < 3.0


def test_simulate_twice_gives_identical_files(tmp_path):
    for name in ("a", "b"):
        assert invoke("simulate", "--scenario", "pendulum", "--duration-s", 1, "--out", tmp_path / name).exit_code == 0
    assert (tmp_path / "a" / "trajectory.csv").read_bytes() == (tmp_path / "b" / "trajectory.csv").read_bytes()
    assert (tmp_path / "a" / "metrics.json").read_text() == (tmp_path / "b" / "metrics.json").read_text()


# ---------------------------------------------------------------- listing


def test_subjects_lists_the_three(tmp_path):
    r = invoke("subjects")
    assert r.exit_code == 0
    names = [line.split("\t")[0] for line in r.stdout.splitlines()]
    assert names == ["healthy", "healthy-v0", "paraplegic1", "paraplegic1-v0", "paraplegic2", "paraplegic2-v0"]


def test_subjects_show_one_with_units_and_sources(monkeypatch):
    from rich.console import Console

    from fesknee.cli import commands

    monkeypatch.setattr(commands, "console", Console(width=250))  # wide enough that no cell is folded
    r = runner.invoke(app, ["subjects", "healthy"])
    assert r.exit_code == 0, r.output
    out = r.stdout
    for text in (
        "segment.mass",
        "4.8852",
        "kg",
        "Table 2",
        "passive.viscosity",
        "N m s/rad",
        "Table 3",
        "quadriceps.max_force",
        "assumed",
        "geometry.pulley_radius",
        "Table 1",
    ):
        assert text in out, text


def test_scenarios_lists_the_foundation_scenarios():
    r = invoke("scenarios")
    assert r.exit_code == 0
    rows = {line.split("\t")[0]: line.split("\t")[1] for line in r.stdout.splitlines()}
    assert rows["pendulum"] == "open-loop" and rows["reduced-vs-full"] == "reduced-vs-full"


# ---------------------------------------------------------------- user errors


def _bad_subject_file(tmp_path):
    from fesknee.model.params import subject_path

    data = tomllib.loads(subject_path("healthy").read_text())
    data["segment"]["mass"] = -1.0
    path = tmp_path / "negative_mass.toml"
    path.write_text(tomli_w.dumps(data))
    return path


def _bad_scenario_file(tmp_path):
    from fesknee.studies.scenarios import scenario_path

    data = tomllib.loads(scenario_path("pendulum").read_text())
    data["duration"] = -10.0
    path = tmp_path / "negative_duration.toml"
    path.write_text(tomli_w.dumps(data))
    return path


BAD_ARGS = [
    ("unknown-subject", lambda tmp: ["--scenario", "pendulum", "--subject", "nobody"], "unknown subject 'nobody'"),
    ("unknown-scenario", lambda tmp: ["--scenario", "nothing"], "unknown scenario 'nothing'"),
    (
        "negative-duration",
        lambda tmp: ["--scenario", "pendulum", "--duration-s", "-1"],
        "--duration-s -1: outside the allowed range 0 < value <= 3600.0 s",
    ),
    (
        "zero-duration",
        lambda tmp: ["--scenario", "pendulum", "--duration-s", "0"],
        "--duration-s 0: outside the allowed",
    ),
    ("infinite-duration", lambda tmp: ["--scenario", "pendulum", "--duration-s", "inf"], "--duration-s inf: outside"),
    ("huge-duration", lambda tmp: ["--scenario", "pendulum", "--duration-s", "1e9"], "--duration-s 1e+09: outside"),
    ("noise-out-of-range", lambda tmp: ["--scenario", "extension-45", "--noise-deg", "11"], "--noise-deg 11: outside"),
    ("theta0-out-of-range", lambda tmp: ["--scenario", "pendulum", "--theta0-deg", "200"], "--theta0-deg"),
    (
        "bad-subject-file",
        lambda tmp: ["--scenario", "pendulum", "--subject", str(_bad_subject_file(tmp))],
        "'segment.mass'",
    ),
    ("bad-scenario-file", lambda tmp: ["--scenario", str(_bad_scenario_file(tmp))], "'duration'"),
    (
        "missing-subject-file",
        lambda tmp: ["--scenario", "pendulum", "--subject", str(tmp / "none.toml")],
        "no such file",
    ),
]


@pytest.mark.parametrize("make_args,expected", [b[1:] for b in BAD_ARGS], ids=[b[0] for b in BAD_ARGS])
def test_bad_arguments_exit_2_with_one_line_and_write_nothing(tmp_path, make_args, expected):
    out = tmp_path / "out"
    r = runner.invoke(app, ["simulate", *make_args(tmp_path), "--out", str(out)])
    assert r.exit_code == 2, r.output
    assert r.stdout == ""
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("fesknee: error: "), r.stderr
    assert expected in lines[0]
    assert isinstance(r.exception, SystemExit)  # a clean exit: no exception escaped the command
    assert not out.exists()


def test_bad_subject_name_in_subjects_command_exits_2():
    r = runner.invoke(app, ["subjects", "nobody"])
    assert r.exit_code == 2 and "unknown subject 'nobody'" in r.stderr and isinstance(r.exception, SystemExit)


# ---------------------------------------------------------------- the installed console script


def console_script():
    """The ``fesknee`` script of this interpreter's environment, else whatever PATH has."""
    here = Path(sys.executable).parent / "fesknee"
    return str(here) if here.exists() else shutil.which("fesknee")


@pytest.mark.skipif(console_script() is None, reason="the fesknee console script is not installed")
def test_console_script_end_to_end(tmp_path):
    exe = console_script()
    env = {**os.environ, "MPLBACKEND": "Agg"}
    out = tmp_path / "run"
    done = subprocess.run(
        [exe, "simulate", "--scenario", "pendulum", "--duration-s", "2", "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=120,
        env=env,
    )
    assert done.returncode == 0, done.stderr
    check_outputs(out, 2.0)
    bad = subprocess.run(
        [exe, "simulate", "--scenario", "pendulum", "--duration-s", "-1", "--out", str(tmp_path / "never")],
        capture_output=True,
        text=True,
        timeout=120,
        env=env,
    )
    assert bad.returncode == 2
    assert bad.stderr.strip().count("\n") == 0 and "Traceback" not in bad.stderr
    assert not (tmp_path / "never").exists()
