"""`fesknee simulate --fault`: injection end to end, and bad specs."""

from __future__ import annotations

import json

from typer.testing import CliRunner

from fesknee.cli.app import app


def test_fault_injection_reports_detection_and_envelope(tmp_path):
    out = tmp_path / "f"
    res = CliRunner().invoke(
        app,
        [
            "simulate",
            "--scenario",
            "extension-45",
            "--controller",
            "pid",
            "--duration-s",
            "3",
            "--fault",
            "sensor-nan@1.5:0.2",
            "--fault",
            "sensor-spike@2.2",
            "--out",
            str(out),
        ],
    )
    assert res.exit_code == 0, res.output
    faults = json.loads((out / "metrics.json").read_text())["faults"]
    assert [f["kind"] for f in faults] == ["sensor-nan", "sensor-spike"]
    assert all(f["detected_within_period"] and f["envelope_held"] for f in faults)


def test_bad_fault_spec_exits_2_and_writes_nothing(tmp_path):
    for spec in ("bogus@1", "sensor-nan", "sensor-nan@-1", "sensor-nan@1:0"):
        out = tmp_path / spec.replace("@", "_").replace(":", "_")
        res = CliRunner().invoke(app, ["simulate", "--scenario", "extension-45", "--fault", spec, "--out", str(out)])
        assert res.exit_code == 2, (spec, res.output)
        assert isinstance(res.exception, SystemExit) and not out.exists()  # a clean exit, no exception


def test_fault_on_an_open_loop_scenario_is_refused(tmp_path):
    res = CliRunner().invoke(
        app, ["simulate", "--scenario", "pendulum", "--fault", "sensor-nan@1", "--out", str(tmp_path / "o")]
    )
    assert res.exit_code == 2 and "open loop" in res.output
