"""A researcher's first hour: a plugin controller, files a user writes, the shipped examples."""

from __future__ import annotations

import doctest
import importlib.util
import json
import math
import os
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest
from typer.testing import CliRunner

from fesknee import load_subject, make_controller, register_controller, simulate_closed_loop, tracking_metrics
from fesknee.cli.app import app
from fesknee.control.base import INFO_KEYS, REQUIRED_INFO, Observation
from fesknee.control.registry import ENTRY_POINT_GROUP, controller_names

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "docs" / "examples" / "fesknee-pd-example"
FESKNEE = shutil.which("fesknee") or str(Path(sys.executable).with_name("fesknee"))
runner = CliRunner()


def _example_module():
    spec = importlib.util.spec_from_file_location("fesknee_pd_example", EXAMPLE / "fesknee_pd_example.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # its dataclasses look their module up
    spec.loader.exec_module(module)
    return module


def _install_plugin(site: Path) -> str:
    """Install the example as a distribution would be: its module and a ``*.dist-info`` with the
    entry points its ``pyproject.toml`` declares (the wheel's content, without a build backend)."""
    project = tomllib.loads((EXAMPLE / "pyproject.toml").read_text())["project"]
    site.mkdir()
    for module in tomllib.loads((EXAMPLE / "pyproject.toml").read_text())["tool"]["setuptools"]["py-modules"]:
        shutil.copy(EXAMPLE / f"{module}.py", site)
    info = site / f"{project['name'].replace('-', '_')}-{project['version']}.dist-info"
    info.mkdir()
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {project['name']}\nVersion: {project['version']}\n")
    groups = project["entry-points"]
    (info / "entry_points.txt").write_text(
        "".join(f"[{g}]\n" + "".join(f"{k} = {v}\n" for k, v in eps.items()) for g, eps in groups.items())
    )
    assert ENTRY_POINT_GROUP in groups
    return next(iter(groups[ENTRY_POINT_GROUP]))


def test_the_example_controller_follows_the_protocol_and_tracks():
    ex = _example_module()
    assert doctest.testmod(ex).failed == 0
    healthy = load_subject("healthy")
    ctrl = ex.design(healthy)
    obs = Observation(t=0.0, theta=math.radians(90), theta_ref=math.radians(45), period=0.01)
    state = ctrl.reset(obs)
    first = ctrl.step(state, obs)
    assert ctrl.step(state, obs) == first  # a pure step: the same state and observation, the same answer
    (quad, ham), _, info = first
    assert quad.on and not ham.on  # too flexed: extend with the quadriceps
    assert set(REQUIRED_INFO) <= set(info) <= set(INFO_KEYS)
    (quad, ham), _, _ = ctrl.step(state, Observation(0.0, math.radians(30), math.radians(45), period=0.01))
    assert ham.on and not quad.on
    (quad, ham), _, _ = ctrl.step(state, Observation(0.0, math.nan, math.radians(45), period=0.01))
    assert not quad.on and not ham.on  # no valid sample: nothing
    with pytest.raises(ValueError, match="kp must be"):
        ex.design(healthy, kp=-1)

    register_controller("example-pd-inproc", ex.design, replace=True)
    run = simulate_closed_loop(
        healthy,
        make_controller("example-pd-inproc", healthy),
        lambda t: math.radians(45.0 if t >= 1.0 else 88.4),
        5.0,
        theta0=math.radians(88.4),
    )
    m = tracking_metrics(run)
    assert m["steps"][0]["settling_time_s"] is not None and m["steps"][0]["settling_time_s"] < 3.0, m["steps"]
    assert abs(m["steady_state_error_deg"]) < 1.0 and m["overshoot_deg"] < 5.0
    assert not any(k.endswith("angle_guard") for k in m["envelope_clamps"]), m["envelope_clamps"]


def test_a_plugin_distribution_is_used_by_simulate_compare_robustness_and_run(tmp_path):
    name = _install_plugin(tmp_path / "site")
    assert name not in controller_names()  # not on this process's path: only the plugin brings it
    scenario = tmp_path / "short.toml"
    scenario.write_text(
        'name = "short"\nkind = "closed-loop"\nduration = 2.0\nreference_default_deg = "rest"\n'
        "steps = [{ start = 0.5, value_deg = 60.0 }]\n"  # no controller named: the command must get one
    )
    env = {**os.environ, "PYTHONPATH": str(tmp_path / "site"), "MPLBACKEND": "Agg", "OPENBLAS_NUM_THREADS": "1"}

    def fesknee(*args):
        done = subprocess.run(
            [FESKNEE, *map(str, args)], capture_output=True, text=True, env=env, cwd=tmp_path, timeout=300
        )
        assert done.returncode == 0, (args, done.stdout, done.stderr)
        return done.stdout

    assert name in fesknee("simulate", "--help")
    fesknee("simulate", "--scenario", scenario, "--controller", name, "--out", "sim")
    metrics = json.loads((tmp_path / "sim" / "metrics.json").read_text())
    assert metrics["controller"] == name and metrics["safety"] == "supervised"
    assert math.isfinite(metrics["rmse_deg"])

    fesknee("compare", "--scenario", scenario, "--controllers", f"pid,{name}", "--out", "cmp")
    assert (tmp_path / "cmp" / f"trajectory_{name}.csv").is_file()
    assert name in (tmp_path / "cmp" / "metrics.csv").read_text()

    fesknee("robustness", "--controller", name, "--scenario", scenario, "--n", 2, "--workers", 1, "--out", "rob")
    summary = json.loads((tmp_path / "rob" / "summary.json").read_text())
    assert summary["sweep"]["controller"] == name and summary["runs"] == 2 and summary["safety"] == "supervised"
    assert summary["successes"] + summary["failures"]["count"] == 2

    fesknee(
        "run", "--controller", name, "--device", "virtual", "--duration-s", 1, "--reference", 60, "--report", "r.json"
    )
    report = json.loads((tmp_path / "r.json").read_text())
    assert report["controller"] == name and report["exit_code"] == 0 and report["commands_sent"] >= 90
    assert report["commands_inside_envelope"] is True


def test_extending_md_documents_every_info_key_and_observation_field():
    text = (ROOT / "docs" / "extending.md").read_text()
    for key in INFO_KEYS:
        assert f"| `{key}` |" in text, key
    for field in ("t", "theta", "theta_ref", "theta_ref_rate", "period"):
        assert f"| `{field}` |" in text, field


def _make_files_doc():
    spec = importlib.util.spec_from_file_location("make_files_doc", ROOT / "scripts" / "make_files_doc.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_files_md_is_generated_from_the_schemas_and_up_to_date():
    from fesknee.model.params import Muscle, Segment
    from fesknee.studies.scenarios import Scenario, Sine

    text = (ROOT / "docs" / "files.md").read_text()
    assert text == _make_files_doc().render(), "docs/files.md is stale: run python scripts/make_files_doc.py"
    for model in (Segment, Muscle, Scenario, Sine):  # every field, with its unit
        for name, info in model.model_fields.items():
            unit = (info.json_schema_extra or {}).get("unit") if isinstance(info.json_schema_extra, dict) else None
            row = next((line for line in text.splitlines() if line.startswith(f"| `{name}` |")), None)
            assert row is not None, (model.__name__, name)
            if unit:
                assert f"| {unit} |" in row, (name, unit, row)


def test_the_scenario_example_of_files_md_runs(tmp_path):
    import re

    block = re.search(r"```toml\n(.*?)```", (ROOT / "docs" / "files.md").read_text(), re.S).group(1)
    (tmp_path / "my-moves.toml").write_text(block)
    res = runner.invoke(
        app,
        ["simulate", "--scenario", str(tmp_path / "my-moves.toml"), "--duration-s", "12", "--out", str(tmp_path / "o")],
    )
    assert res.exit_code == 0, res.output
    m = json.loads((tmp_path / "o" / "metrics.json").read_text())
    assert m["controller"] == "pid" and math.isfinite(m["rmse_deg"])


def test_a_dumped_subject_simulates_identically_to_the_shipped_one(tmp_path):
    res = runner.invoke(app, ["subjects", "healthy", "--toml"])
    assert res.exit_code == 0, res.output
    (tmp_path / "me.toml").write_text(res.stdout)
    assert load_subject(tmp_path / "me.toml") == load_subject("healthy")
    outs = {}
    for name, subject in (("shipped", "healthy"), ("dumped", str(tmp_path / "me.toml"))):
        out = tmp_path / name
        args = ["simulate", "--scenario", "extension-45", "--subject", subject, "--duration-s", "3", "--out", str(out)]
        res = runner.invoke(app, args)
        assert res.exit_code == 0, res.output
        outs[name] = {p: (out / p).read_bytes() for p in ("trajectory.csv", "metrics.json")}
    assert outs["shipped"] == outs["dumped"]
    # and the copy is a copy: an edited value changes the result
    edited = (tmp_path / "me.toml").read_text().replace("inertia = 0.1682", "inertia = 0.2", 1)
    assert "inertia = 0.2 " in edited
    (tmp_path / "me2.toml").write_text(edited)
    args = ["simulate", "--scenario", "extension-45", "--subject", str(tmp_path / "me2.toml"), "--duration-s", "3"]
    res = runner.invoke(app, [*args, "--out", str(tmp_path / "edited")])
    assert res.exit_code == 0, res.output
    assert (tmp_path / "edited" / "trajectory.csv").read_bytes() != outs["shipped"]["trajectory.csv"]


def test_the_readme_python_example_prints_a_settling_time(capsys):
    import re

    readme = (ROOT / "README.md").read_text()
    code = re.search(r"```python\n(.*?)```", readme, re.S).group(1)
    assert "from fesknee import load_subject, make_controller, simulate_closed_loop, tracking_metrics" in code
    exec(compile(code, "README.md", "exec"), {})
    printed = capsys.readouterr().out.strip()
    assert re.fullmatch(
        r"settled \d+\.\d+ s after the step, RMSE \d+\.\d deg, steady-state error \d\.\d\d deg", printed
    )
    assert f"prints `{printed}`" in readme  # the README shows what it prints
