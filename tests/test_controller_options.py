"""Controller options from text (``--set KEY=VALUE``): parsed by type, nested keys, checked, recorded, documented."""

from __future__ import annotations

import importlib.util
import math
from pathlib import Path

import numpy as np
import pytest

from fesknee.control.options import ControllerSpec, design_options, option_keys, parse_settings
from fesknee.control.registry import register_controller, shipped_names
from fesknee.model.params import load_subject

ROOT = Path(__file__).resolve().parents[1]
SUBJECT = load_subject("healthy")


def _text(value) -> str:
    """A default value as a user would type it."""
    if value is None:
        return "none"
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, tuple):
        return ",".join(_text(v) for v in value)
    if isinstance(value, complex):
        return str(value).strip("()")
    return str(value)


def _value(name, key):
    from fesknee.control.config import options_class
    from fesknee.control.options import option_fields
    from fesknee.control.registry import design_function

    fields = option_fields(options_class(design_function(name)) or design_function(name))
    *groups, last = key.split(".")
    for g in groups:
        fields = option_fields(fields[g].type)
    return fields[last].default


@pytest.mark.parametrize("name", shipped_names())
def test_every_key_takes_its_default_typed_as_text(name):
    """Each key of each shipped controller: its default, written as text, parses back to the default."""
    keys = [k.key for k in option_keys(name) if not k.key.endswith("KEY")]
    assert keys, name
    for key in keys:
        default = _value(name, key)
        options = parse_settings(name, [f"{key}={_text(default)}"])
        node = options
        for part in key.split("."):
            node = node[part]
        if isinstance(default, float) and math.isnan(default):
            assert math.isnan(node)
        elif isinstance(default, tuple):
            assert tuple(complex(v) if isinstance(v, complex) else v for v in node) == default, key
        else:
            assert node == default, key


def test_nested_keys_reach_the_design():
    spec = ControllerSpec.parse(
        "mpc", ["actuation.mode=pulse_width", "actuation.frequency=20", "horizon=30", "control_horizon=8"]
    )
    c = spec.build(SUBJECT)
    assert c.config.actuation.frequency == 20.0 and c.config.actuation.mode == "pulse_width"
    assert c.config.horizon == 30 and c.config.control_horizon == 8
    assert (
        c.config.actuation.current == 85.0
    )  # the untouched field keeps the controller's default (None: the subject's)
    assert spec.to_json() == {
        "name": "mpc",
        "options": {"actuation": {"mode": "pulse_width", "frequency": 20.0}, "horizon": 30, "control_horizon": 8},
    }


@pytest.mark.parametrize(
    "name, setting, says",
    [
        ("mpc", "horizn=30", "no option 'horizn'"),
        ("mpc", "horizon=0", "horizon must be an integer"),
        ("mpc", "horizon=3.5", "horizon=3.5"),
        ("mpc", "horizon", "expected KEY=VALUE"),
        ("mpc", "=3", "expected KEY=VALUE"),
        ("mpc", "actuation=20", "'actuation' is a group"),
        ("mpc", "actuation.freq=20", "no option 'freq'"),
        ("mpc", "actuation.frequency=-20", "frequency must be a finite number > 0"),
        ("mpc", "actuation.mode=voltage", "unknown actuation mode"),
        ("mpc", "horizon.x=3", "single value"),
        ("mpc", "theta_bounds=0,140", "degrees?"),
        ("mpc", "theta_bounds=0", "needs 2 comma-separated values"),
        ("mpc", "co_contraction=maybe", "co_contraction=maybe"),
        ("mpc", "cocontraction=nan", "cocontraction"),
        ("mpc", "solver_settings.nope=1", "unknown daqp setting"),
        ("nmpc", "weights.ekf_sd=1,2", "ekf_sd needs 7 values"),
        ("pp", "poles=-1,-2", "needs 3 values"),
        ("pid", "kp=-1", "kp"),
    ],
)
def test_a_bad_setting_is_refused_naming_it(name, setting, says):
    with pytest.raises(ValueError, match="--set") as err:
        parse_settings(name, [setting])
    assert says in str(err.value), str(err.value)


def test_a_users_controller_is_checked_against_its_signature():
    """A design function without a config dataclass: its keyword parameters, typed by their annotations."""

    def design(model, gain: float = 1.0, on: bool = True):
        return ("designed", gain, on)

    register_controller("opts-sig-test", design, replace=True)
    assert parse_settings("opts-sig-test", ["gain=2.5", "on=false"]) == {"gain": 2.5, "on": False}
    assert ControllerSpec.parse("opts-sig-test", ["gain=2"]).build(SUBJECT) == ("designed", 2.0, True)
    with pytest.raises(ValueError, match="no option 'gane'"):
        parse_settings("opts-sig-test", ["gane=2"])
    with pytest.raises(ValueError, match="gain=fast"):
        parse_settings("opts-sig-test", ["gain=fast"])


def test_plain_options_rebuild_the_same_design():
    """What a run records (the plain options) designs the same controller again."""
    spec = ControllerSpec.parse("nmpc", ["weights.cocontraction=5", "theta_bounds=0,2.2", "codegen=false"])
    again = ControllerSpec(spec.name, spec.to_json()["options"])
    assert design_options(again.name, again.options)["weights"] == design_options(spec.name, spec.options)["weights"]
    assert again.build(SUBJECT).config == spec.build(SUBJECT).config


def _doc_module():
    spec = importlib.util.spec_from_file_location("make_options_doc", ROOT / "scripts" / "make_options_doc.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_docs_list_every_key_of_every_controller():
    """docs/extending.md's table is the generated one: a key added to a config without a description, or
    without regenerating the page, fails here (python scripts/make_options_doc.py)."""
    doc = _doc_module()
    text = (ROOT / "docs" / "extending.md").read_text()
    assert doc.render(text) == text, "docs/extending.md is stale: run python scripts/make_options_doc.py"
    for name in shipped_names():
        for k in option_keys(name):
            assert f"| `{k.key}` |" in text, (name, k.key)


# -- the commands ----------------------------------------------------------------------------------


def _cli(*args):
    from typer.testing import CliRunner

    from fesknee.cli import app

    return CliRunner().invoke(app, [str(a) for a in args], catch_exceptions=False)


def test_simulate_passes_the_options_and_records_them(tmp_path):
    import json

    out = tmp_path / "o"
    r = _cli(
        "simulate", "--scenario", "extension-45", "--controller", "mpc-q", "--duration-s", "1.2", "--raw",
        "--set", "actuation.frequency=20", "--set", "horizon=25", "--out", out,
    )  # fmt: skip
    assert r.exit_code == 0, r.output
    m = json.loads((out / "metrics.json").read_text())
    assert m["controller_options"] == {"actuation": {"frequency": 20.0}, "horizon": 25}
    assert "controller_options" in m["definitions"]
    freq = np.loadtxt(out / "trajectory.csv", delimiter=",", skiprows=1, usecols=[8, 10])  # I_q_mA, PW_q_us
    assert np.any(freq[:, 0] > 0)  # it stimulated: the option's 20 Hz reached the plant (golden runs: 40 Hz)


@pytest.mark.parametrize(
    "command",
    [
        ("simulate", "--scenario", "extension-45", "--controller", "mpc"),
        ("compare", "--scenario", "extension-45", "--controllers", "mpc-q,mpc"),
        ("robustness", "--controller", "mpc", "--scenario", "extension-45", "--n", "2", "--workers", "1"),
        ("run", "--controller", "mpc", "--device", "virtual", "--duration-s", "1", "--reference", "60"),
    ],
)
def test_a_bad_setting_exits_2_naming_it_before_any_work(tmp_path, command):
    out = tmp_path / "o"
    r = _cli(*command, "--set", "horizon=20", "--set", "horizn=20", "--out", out)
    assert r.exit_code == 2
    assert "horizn" in r.output and "Traceback" not in r.output
    assert not out.exists()


def test_compare_sets_one_controllers_option_or_every_ones():
    from fesknee.studies.compare import controller_settings, settings_text

    opts = controller_settings(["pid", "pp-q"], ["pid:kp=0.2", "actuation.frequency=30"])
    assert opts == {"pid": {"kp": 0.2, "actuation": {"frequency": 30.0}}, "pp-q": {"actuation": {"frequency": 30.0}}}
    assert settings_text(opts["pid"]) == "kp=0.2 actuation.frequency=30.0"  # metrics.csv's options column
    assert ControllerSpec.parse("pid", settings_text(opts["pid"]).split()).options == opts["pid"]
    with pytest.raises(ValueError, match="'mpc' is not among --controllers"):
        controller_settings(["pid", "pp-q"], ["mpc:horizon=3"])
    with pytest.raises(ValueError, match="controller 'pid' has no option 'horizon'"):
        controller_settings(["pid", "pp-q"], ["horizon=3"])


def test_the_options_reach_every_command_record():
    """What metrics.json (via the studies), summary.json and run.json record, from the same spec."""
    from fesknee.lab.session import RunOptions, check
    from fesknee.studies.robustness.spec import SweepSpec

    sweep = SweepSpec(controller="mpc", scenario="extension-45", n=2, spread=0.2, controller_options=("r=20",))
    sweep.validate()
    assert sweep.controller_spec().options == {"r": 20.0}
    assert sweep.fingerprint()["controller_options"] == ["r=20"]
    p = check(RunOptions(controller="pp", controller_options=("sv=chapter",), duration_s=1.0))
    assert p["spec"].options == {"sv": "chapter"}
    assert p["description"].controller.config.sv == "chapter"  # the run's controller is designed with it


def test_run_frequency_from_set_or_frequency_but_not_two_different_ones():
    """``fesknee run``: ``--set actuation.frequency`` is the run's one frequency unless ``--frequency``
    gives it; both, different: refused before any device is opened."""
    from fesknee.lab.session import RunOptions, check

    p = check(RunOptions(controller="pid", controller_options=("actuation.frequency=30",), duration_s=1.0))
    assert p["description"].frequency == 30.0
    assert p["description"].controller.config.actuation.frequency == 30.0
    p = check(RunOptions(controller="pid", frequency_hz=25.0, duration_s=1.0))
    assert p["description"].controller.config.actuation.frequency == 25.0
    with pytest.raises(ValueError, match="--set actuation.frequency=30 and --frequency 25 disagree"):
        check(
            RunOptions(
                controller="pid", controller_options=("actuation.frequency=30",), frequency_hz=25.0, duration_s=1.0
            )
        )
