"""Scenario files: the shipped ones, a user's file, and bad files with clear errors."""

from __future__ import annotations

import pytest
from typer.testing import CliRunner

from fesknee.cli.app import app
from fesknee.model.params import ParameterError
from fesknee.studies.scenarios import list_scenarios, load_scenario

GOOD = """
name = "my-step"
kind = "closed-loop"
duration = 2.0
theta0_deg = 90.0
reference_default_deg = 90.0
steps = [{ start = 0.5, value_deg = 60.0 }]
perturbations = [{ start = 1.0, duration = 0.1, torque = 2.0 }]
"""


def test_shipped_scenarios():
    names = list_scenarios()
    for n in ("pendulum", "reduced-vs-full", "hosm-steps", "mpc-steps", "extension-45", "perturbation", "robustness"):
        assert n in names
        load_scenario(n)


def test_eq26_and_fig12_references():
    sc = load_scenario("hosm-steps")
    assert [float(sc.reference_deg(t)) for t in (0.5, 1.0, 3.9, 4.0, 6.5, 9.0)] == [90, 130, 130, 90, 50, 90]
    sc = load_scenario("mpc-steps")
    assert [float(sc.reference_deg(t)) for t in (1.9, 2.0, 5.9, 6.0, 9.9)] == [90, 45, 45, 60, 60]
    assert sc.reference_changes() == [2.0, 6.0]


def test_perturbation_torque_is_limited_in_time():
    sc = load_scenario("perturbation")
    assert sc.torque(4.99) == 0 and sc.torque(5.05) == 3.0 and sc.torque(5.21) == 0


def test_user_file_loads_and_runs(tmp_path):
    p = tmp_path / "my.toml"
    p.write_text(GOOD)
    sc = load_scenario(p)
    assert sc.torque(1.05) == 2.0
    out = tmp_path / "out"
    res = CliRunner().invoke(app, ["simulate", "--scenario", str(p), "--controller", "pid", "--out", str(out)])
    assert res.exit_code == 0, res.output
    assert (out / "trajectory.csv").exists()


@pytest.mark.parametrize(
    "text, field, words",
    [
        (GOOD.replace("duration = 2.0", "duration = -2.0"), "duration", "greater than 0"),
        (GOOD.replace('kind = "closed-loop"', 'kind = "teleport"'), "kind", "closed-loop"),
        (GOOD + "\nspeed = 3\n", "speed", "unknown field"),
        (GOOD.replace("reference_default_deg = 90.0", ""), "(top level)", "reference_default_deg"),
        (GOOD.replace("value_deg = 60.0", "value_deg = 400.0"), "steps.0.value_deg", "160"),
        (GOOD.replace("torque = 2.0", 'torque = "big"'), "perturbations.0.torque", "number"),
        ("name = [", "", "not valid TOML"),
    ],
)
def test_bad_scenario_files_name_file_field_and_range(tmp_path, text, field, words):
    p = tmp_path / "bad.toml"
    p.write_text(text)
    with pytest.raises(ParameterError) as err:
        load_scenario(p)
    msg = str(err.value)
    assert str(p) in msg and field in msg and words in msg, msg


def test_bad_scenario_file_on_the_cli_exits_2_and_writes_nothing(tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text(GOOD.replace("duration = 2.0", "duration = 0"))
    out = tmp_path / "out"
    res = CliRunner().invoke(app, ["simulate", "--scenario", str(p), "--out", str(out)])
    assert res.exit_code == 2
    assert "duration" in res.output and isinstance(res.exception, SystemExit)  # a clean exit, no exception
    assert not out.exists()


def test_unknown_controller_on_the_cli(tmp_path):
    res = CliRunner().invoke(
        app, ["simulate", "--scenario", "extension-45", "--controller", "magic", "--out", str(tmp_path / "o")]
    )
    assert res.exit_code == 2 and "unknown controller" in res.output
    assert not (tmp_path / "o").exists()


def test_compare_writes_table_and_overlays(tmp_path):
    p = tmp_path / "my.toml"
    p.write_text(GOOD)
    out = tmp_path / "cmp"
    res = CliRunner().invoke(app, ["compare", "--scenario", str(p), "--controllers", "pid,hosm", "--out", str(out)])
    assert res.exit_code == 0, res.output
    for f in ("metrics.csv", "metrics.md", "theta.png", "current_q.png", "current_h.png", "alpha.png"):
        assert (out / f).exists(), f
    assert "| pid" in (out / "metrics.md").read_text()
