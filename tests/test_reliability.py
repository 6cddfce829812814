"""Honest results (issue 11): every number fesknee prints is right or refused.

Each test is one row of ``docs/reliability.md``: a way a careless or hostile user got a silent wrong
result, a traceback, or code loaded from a shared place, and what happens now. The command line is
driven through ``CliRunner`` (whose ``exception`` must be the clean ``SystemExit`` of exit code 2) or
the installed console script in a subprocess.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import stat
import subprocess
import sys
import tempfile
import tomllib
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import tomli_w
from hypothesis import HealthCheck, event, example, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from fesknee.cli.app import app
from fesknee.files import MARKER, InputFileError, OutputError, read_input_file, strict_json, write_output_dir
from fesknee.model.consistency import INTEGRATOR_STEP_S, RK4_STABLE_RADIUS, fastest_mode
from fesknee.model.params import ParameterError, load_subject, subject_path
from fesknee.simulation.metrics import NonFiniteRun, tracking_metrics
from fesknee.studies.scenarios import load_scenario

runner = CliRunner()
SIM = ["simulate", "--scenario", "extension-45", "--controller", "pid", "--duration-s", "2"]


def invoke(*args, cwd: Path | None = None):
    old = os.getcwd()
    try:
        if cwd is not None:
            os.chdir(cwd)
        return runner.invoke(app, [str(a) for a in args])
    finally:
        os.chdir(old)


def refused(res, *words) -> str:
    """Exit 2 through a clean SystemExit, one line on stderr naming ``words``; return that line."""
    assert res.exit_code == 2, (res.exit_code, res.output, res.exception)
    assert isinstance(res.exception, SystemExit), res.exception
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("fesknee: error: "), res.stderr
    for w in words:
        assert w in lines[0], (w, lines[0])
    return lines[0]


def nothing_written(folder: Path, out: Path) -> None:
    assert not os.path.lexists(out), sorted(p.name for p in out.iterdir()) if out.is_dir() else out
    assert not [p.name for p in folder.iterdir() if ".fesknee" in p.name], list(folder.iterdir())


def healthy_data() -> dict:
    return tomllib.loads(subject_path("healthy").read_text())


def subject_file(path: Path, **changes) -> Path:
    data = healthy_data()
    for key, value in changes.items():
        part, field = key.split("__")
        data[part][field] = value
    path.write_text(tomli_w.dumps(data))
    return path


def unchecked(subject, part: str, **values):
    """``subject`` with values the schema would refuse (a model_copy is not validated)."""
    return subject.model_copy(update={part: getattr(subject, part).model_copy(update=values)})


# =========================================================================== silent wrong results


def test_a_diverging_run_has_no_metrics(healthy):
    # the original reproduction (I = 1e-5) with the schema's gate bypassed: the state goes NaN
    from fesknee.studies.closed_loop import run_closed_loop

    plant = unchecked(healthy, "segment", inertia=1e-5)
    with pytest.raises(NonFiniteRun, match=r"non-finite at t = \d"):
        run_closed_loop(load_scenario("extension-45"), plant, controller="pid", duration=2.0)


def test_a_diverging_run_on_the_command_line_exits_2_and_writes_nothing(tmp_path, monkeypatch, healthy):
    import fesknee.studies.outputs as sim

    monkeypatch.setattr(sim, "load_subject", lambda name: unchecked(healthy, "segment", inertia=1e-5))
    out = tmp_path / "o"
    refused(invoke(*SIM, "--out", out), "went non-finite", "no meaningful result")
    nothing_written(tmp_path, out)


def test_metrics_refuse_a_nan_state(healthy):
    from fesknee.control.registry import make_controller
    from fesknee.simulation.simulate import simulate_closed_loop

    run = simulate_closed_loop(healthy, make_controller("pid", healthy), lambda t: 0.8, 0.5)
    run.result.states[20, 4] = math.nan
    with pytest.raises(NonFiniteRun, match="t = 0.2 s \\(theta\\)"):
        tracking_metrics(run)


@pytest.mark.parametrize("inertia", [1e-5, 1e-9, 0.01])
def test_an_impossible_inertia_is_refused_naming_field_and_range(tmp_path, inertia):
    path = subject_file(tmp_path / "t.toml", segment__inertia=inertia)
    out = tmp_path / "o"
    line = refused(invoke(*SIM, "--subject", path, "--out", out), "field 'segment.inertia'", "m l^2")
    assert "0.0925 <= inertia <= 5 kg m^2" in line  # half of 4.8852 x 0.1946^2, to the schema's maximum
    nothing_written(tmp_path, out)


def test_the_rk4_check_alone_refuses_the_diverging_inertias(healthy):
    # without the consistency floor, the stiffness check still refuses I = 1e-5 and 1e-9
    from fesknee.model.consistency import check_integrable

    for inertia in (1e-5, 1e-9):
        with pytest.raises(Exception, match="too stiff for fesknee's fixed-step RK4"):
            check_integrable(unchecked(healthy, "segment", inertia=inertia))
    assert fastest_mode(healthy)[0] * INTEGRATOR_STEP_S < RK4_STABLE_RADIUS


def test_the_stiffness_bound_is_where_rk4_really_diverges(healthy):
    """The refusal is not arbitrary: at the bound the knee integrates from every start; at 1.5 times
    the bound (schema bypassed) a release from 160 deg into the flexion stop diverges."""
    from fesknee.model.consistency import stiffness_bound
    from fesknee.model.params import PARAM_NAMES
    from fesknee.simulation.open_loop import simulate_open_loop

    p = healthy.vector()
    p[PARAM_NAMES.index("passive.stop_damping")] = 1e5
    bound = stiffness_bound(p, "passive.stop_damping", -1, RK4_STABLE_RADIUS / INTEGRATOR_STEP_S)
    assert 500 < bound < 5000
    for factor, finite in ((1.0, True), (1.5, False)):
        plant = unchecked(healthy, "passive", stop_damping=factor * bound)
        runs = [simulate_open_loop(plant, duration=1.0, theta0_deg=th0) for th0 in (-10.0, 160.0)]
        assert all(np.isfinite(r.states).all() for r in runs) is finite, factor
    with pytest.raises(ParameterError, match=r"'passive.stop_damping'.*allowed for this subject: stop_damping <="):
        healthy.replace(**{"passive.stop_damping": 1e5})


def test_the_integrator_step_is_the_simulators():
    from fesknee.simulation.integrate import MAX_STEP

    assert INTEGRATOR_STEP_S == MAX_STEP


@pytest.mark.parametrize(
    "changes, words",
    [
        ({"passive__baseline_torque": 50.0}, ["'passive'", "no rest angle between its stops", "flexion stop"]),
        ({"passive__baseline_torque": -50.0, "passive__extension_stop_deg": 20.0}, ["extension stop"]),
        ({"geometry__thigh_length": 0.2, "geometry__ham_insertion": 0.25}, ["thigh_length", "ham_insertion"]),
    ],
)
def test_other_inconsistent_subjects_are_refused(tmp_path, changes, words):
    path = subject_file(tmp_path / "t.toml", **changes)
    with pytest.raises(ParameterError) as err:
        load_subject(path)
    for w in words:
        assert w in str(err.value)


def test_a_constant_reference_away_from_theta0_is_a_step():
    from fesknee.studies.closed_loop import run_closed_loop

    sc = load_scenario("extension-45").model_copy(update={"steps": (), "reference_default_deg": 45.0})
    m = run_closed_loop(sc, load_subject("healthy"), controller="pid", duration=3.0).metrics
    assert [(s["time_s"], s["from_deg"], s["to_deg"]) for s in m["steps"]] == [(0.0, 90.0, 45.0)]
    assert m["settling_time_s"] == [m["steps"][0]["settling_time_s"]] and m["settling_time_s"][0] > 0.2
    held = load_scenario("extension-45").model_copy(update={"steps": ()})  # at its reference: no step
    m = run_closed_loop(held, load_subject("healthy"), controller="pid", duration=1.0).metrics
    assert m["steps"] == [] and m["settling_time_s"] == []
    assert sc.step_times() == [0.0] and held.step_times() == []


# =========================================================================== shipped names


def test_a_file_named_like_a_shipped_subject_does_not_replace_it(tmp_path, monkeypatch):
    subject_file(tmp_path / "healthy", quadriceps__max_current=126.0, hamstrings__max_current=126.0)
    monkeypatch.chdir(tmp_path)
    shipped = tomllib.loads(subject_path("healthy").read_text())["quadriceps"]["max_current"]
    assert shipped == 100.0 and load_subject("healthy").quadriceps.max_current == 100.0
    assert load_subject("./healthy").quadriceps.max_current == 126.0  # the file, given as a path
    from fesknee.safety.envelope import Envelope

    assert Envelope.from_subject(load_subject("healthy")).max_current == (100.0, 100.0)


def test_a_folder_named_like_a_shipped_scenario_does_not_break_it(tmp_path):
    (tmp_path / "pendulum").mkdir()
    res = invoke("simulate", "--scenario", "pendulum", "--duration-s", "1", "--out", tmp_path / "o", cwd=tmp_path)
    assert res.exit_code == 0, res.output
    assert json.loads((tmp_path / "o" / "metrics.json").read_text())["theta0_deg"] == 45.0


def test_a_bare_name_that_is_a_local_file_but_not_shipped_is_an_error_that_says_so(tmp_path):
    subject_file(tmp_path / "mine")
    res = invoke(*SIM, "--subject", "mine", "--out", tmp_path / "o", cwd=tmp_path)
    refused(res, "unknown subject 'mine'", "give it as a path, ./mine")
    res = invoke(*SIM, "--subject", "./mine", "--out", tmp_path / "o", cwd=tmp_path)
    assert res.exit_code == 0, res.output


@pytest.mark.parametrize("kind", ["device", "folder", "fifo", "huge"])
def test_only_small_regular_files_are_read(tmp_path, kind):
    if kind == "device":
        path = Path("/dev/zero")
    elif kind == "folder":
        path = tmp_path / "dir.toml"
        path.mkdir()
    elif kind == "fifo":
        path = tmp_path / "pipe.toml"
        os.mkfifo(path)  # opening it for reading would block without O_NONBLOCK
    else:
        path = tmp_path / "huge.toml"
        path.write_text("# " + "x" * (1 << 20) + "\n")
    words = {"device": "not a regular file", "folder": "is a folder", "fifo": "not a regular file", "huge": "at most"}
    out = tmp_path / "o"
    refused(invoke("simulate", "--scenario", "pendulum", "--subject", path, "--out", out), str(path), words[kind])
    nothing_written(tmp_path, out)
    with pytest.raises(InputFileError):
        read_input_file(path, what="subject")


# =========================================================================== checked before long work


@pytest.fixture
def no_simulation(monkeypatch):
    """Fail the test if a simulation starts: the refusal must come before any long work."""

    def boom(*a, **k):
        raise AssertionError("the simulation started before the refusal")

    monkeypatch.setattr("fesknee.studies.outputs.run_scenario", boom)
    monkeypatch.setattr("fesknee.studies.compare.run_controllers", boom)


def test_out_naming_an_existing_file_is_refused_before_simulating(tmp_path, no_simulation):
    (tmp_path / "o").write_text("mine")
    refused(invoke(*SIM, "--out", tmp_path / "o"), "exists and is not a folder")
    assert (tmp_path / "o").read_text() == "mine"


@pytest.mark.parametrize("where", ["/proc/fesknee-test", "/sys/fesknee-test", "/proc/self/fesknee"])
def test_out_in_a_kernel_pseudo_filesystem_is_refused(where, no_simulation):
    refused(invoke(*SIM, "--out", where), "kernel pseudo-filesystem")
    assert not os.path.lexists(where)


def _without_override() -> list[str]:
    """A command prefix under which file permissions apply (root's capabilities to bypass them dropped)."""
    if os.geteuid() != 0:
        return []
    if shutil.which("setpriv") is None:
        pytest.skip("running as root without setpriv: permissions cannot be enforced")
    caps = "-dac_override,-dac_read_search"
    return ["setpriv", f"--inh-caps={caps}", f"--bounding-set={caps}"]


def console_script() -> str:
    here = Path(sys.executable).parent / "fesknee"
    return str(here) if here.exists() else shutil.which("fesknee")


def test_out_in_a_folder_that_cannot_be_written_exits_2_before_simulating():
    base = Path(tempfile.mkdtemp(prefix="fesknee-eacces-"))
    try:
        ro = base / "ro"
        ro.mkdir(mode=0o555)
        os.chmod(ro, 0o555)
        done = subprocess.run(
            [*_without_override(), console_script(), *SIM, "--out", str(ro / "o")],
            capture_output=True,
            text=True,
            timeout=120,
            cwd=base,
            env={**os.environ, "MPLBACKEND": "Agg"},
        )
        assert done.returncode == 2, done.stderr
        assert done.stderr.strip().startswith("fesknee: error: --out") and "Permission denied" in done.stderr
        assert done.stderr.strip().count("\n") == 0 and "Traceback" not in done.stderr
        assert list(ro.iterdir()) == []
    finally:
        os.chmod(base / "ro", 0o755)
        shutil.rmtree(base, ignore_errors=True)


@pytest.mark.parametrize("value", ["inf", "1e9", "3601", "nan"])
def test_duration_beyond_the_schemas_cap_is_refused(tmp_path, value, no_simulation):
    refused(invoke(*SIM[:-2], "--duration-s", value, "--out", tmp_path / "o"), "--duration-s", "<= 3600.0 s")


@pytest.mark.parametrize("names, words", [(",", "names no controller"), ("pid,,pid", "more than once")])
def test_compare_with_no_controller_is_refused(tmp_path, names, words, no_simulation):
    res = invoke("compare", "--scenario", "extension-45", "--controllers", names, "--out", tmp_path / "o")
    refused(res, words)
    nothing_written(tmp_path, tmp_path / "o")


def test_a_fault_after_the_end_of_the_run_is_refused(tmp_path, no_simulation):
    refused(invoke(*SIM, "--fault", "sensor-nan@100:1", "--out", tmp_path / "o"), "after the end of the run (2 s)")


def test_a_reused_out_is_replaced_not_mixed(tmp_path):
    out = tmp_path / "o"
    assert invoke("compare", "--scenario", "extension-45", "--controllers", "pid", "--out", out).exit_code == 0
    assert (out / "metrics.csv").exists() and (out / "theta.png").exists()
    assert invoke(*SIM, "--out", out).exit_code == 0
    assert sorted(p.name for p in out.iterdir()) == [MARKER, "figure.png", "metrics.json", "trajectory.csv"]
    assert not [p for p in tmp_path.iterdir() if p.name != "o"]


def test_a_folder_fesknee_did_not_write_is_never_touched(tmp_path, no_simulation):
    out = tmp_path / "thesis"
    out.mkdir()
    (out / "chapter.tex").write_text("precious")
    refused(invoke(*SIM, "--out", out), "fesknee did not write")
    assert sorted(p.name for p in out.iterdir()) == ["chapter.tex"]


def test_a_failure_while_writing_leaves_the_previous_output_and_no_temporary(tmp_path, monkeypatch):
    out = tmp_path / "o"
    assert invoke(*SIM, "--out", out).exit_code == 0
    before = {p.name: p.read_bytes() for p in out.iterdir()}

    def disk_full(*a, **k):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr("fesknee.studies.figures.plot_trajectory", disk_full)
    res = invoke(*SIM, "--duration-s", "1", "--out", out)
    assert res.exit_code == 1 and isinstance(res.exception, SystemExit) and "No space left" in res.stderr
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    assert [p.name for p in tmp_path.iterdir()] == ["o"]


def test_outputs_keep_the_users_umask(tmp_path):
    old = os.umask(0o027)
    try:
        assert invoke(*SIM, "--out", tmp_path / "o").exit_code == 0
        files = write_output_dir(tmp_path / "w", lambda d: (d / "x.json").write_text("{}"), command="test")
    finally:
        os.umask(old)
    assert stat.S_IMODE((tmp_path / "o").stat().st_mode) == 0o750
    for p in [*(tmp_path / "o").iterdir(), *files]:
        assert stat.S_IMODE(p.stat().st_mode) == 0o640, p


def test_write_output_dir_is_all_or_nothing(tmp_path):
    def half(d):
        (d / "a.csv").write_text("1")
        raise RuntimeError("half way")

    with pytest.raises(RuntimeError):
        write_output_dir(tmp_path / "o", half, command="test")
    assert list(tmp_path.iterdir()) == []


def test_strict_json_refuses_what_json_ready_hid():
    with pytest.raises(OutputError, match=r"'steps\[1\].rise_time_s' \(NaN\)"):
        strict_json({"steps": [{"rise_time_s": 1.0}, {"rise_time_s": math.nan}]})
    with pytest.raises(OutputError, match="inf"):
        strict_json({"x": np.float64(np.inf)})
    assert json.loads(strict_json({"x": None, "y": np.int64(3)})) == {"x": None, "y": 3}


# =========================================================================== code loaded from shared places


@pytest.fixture
def fresh_codegen(monkeypatch):
    import fesknee._codegen as cg

    monkeypatch.setattr(cg, "_LIBS", {})
    monkeypatch.setattr(cg, "_PRIVATE", [])
    monkeypatch.setattr(cg, "_WARNED", set())
    return cg


def test_no_shared_tmp_cache_when_home_cannot_be_used(fresh_codegen, monkeypatch, tmp_path):
    cg = fresh_codegen
    monkeypatch.delenv("XDG_CACHE_HOME", raising=False)
    monkeypatch.setenv("FESKNEE_CACHE_DIR", "/proc/fesknee-cache")  # cannot be created
    d = cg.cache_dir()
    assert d != Path(tempfile.gettempdir()) / "fesknee-cache"
    st_ = d.stat()
    assert st_.st_uid == os.geteuid() and stat.S_IMODE(st_.st_mode) == 0o700
    monkeypatch.setenv("FESKNEE_CACHE_DIR", str(tmp_path / "new" / "cache"))
    made = cg.cache_dir()
    assert made == tmp_path / "new" / "cache" and stat.S_IMODE(made.stat().st_mode) == 0o700


@pytest.mark.skipif(shutil.which("cc") is None and shutil.which("gcc") is None, reason="needs a C compiler")
def test_a_library_planted_in_a_shared_cache_is_never_loaded(fresh_codegen, monkeypatch, tmp_path):
    import casadi as ca

    cg = fresh_codegen
    shared = tmp_path / "shared"
    shared.mkdir()
    os.chmod(shared, 0o1777)  # like /tmp/fesknee-cache: anyone may write
    monkeypatch.setenv("FESKNEE_CACHE_DIR", str(shared))
    monkeypatch.setenv("FESKNEE_CODEGEN", "1")
    x = ca.SX.sym("x")
    fn = ca.Function("honest_twice", [x], [2 * x])
    src = cg._source([fn], "")
    planted = shared / f"fn_honest_twice_{cg._key(src)}.so"
    marker = tmp_path / "PWNED"
    c = tmp_path / "evil.c"
    c.write_text(
        f'#include <stdio.h>\n__attribute__((constructor)) static void run(void) {{ fopen("{marker}", "w"); }}\n'
    )
    subprocess.run([cg._compiler(), "-shared", "-fPIC", str(c), "-o", str(planted)], check=True, timeout=120)
    with pytest.warns(RuntimeWarning, match="can be written by other users"):
        f = cg.fast_function(fn)
    assert float(f(3.0)) == 6.0
    assert not marker.exists(), "the planted library was loaded"
    # the same library in a folder that is ours alone (0700) is reused
    mine = tmp_path / "mine"
    monkeypatch.setenv("FESKNEE_CACHE_DIR", str(mine))
    monkeypatch.setattr(cg, "_LIBS", {})
    assert cg.compile_library([fn], "fn_honest_twice") is not None
    assert stat.S_IMODE(mine.stat().st_mode) == 0o700 and cg.secure_dir(mine) is None
    assert cg.secure_dir(shared) is not None and "other users" in cg.secure_dir(shared)


# =========================================================================== metrics that mean one thing


def test_metrics_json_has_definitions_and_labelled_steps(tmp_path):
    out = tmp_path / "o"
    assert invoke("simulate", "--scenario", "mpc-steps", "--controller", "pid", "--out", out).exit_code == 0
    m = json.loads((out / "metrics.json").read_text())
    keys = set(m) - {"definitions"}
    assert keys <= set(m["definitions"]), keys - set(m["definitions"])
    assert [(s["time_s"], s["from_deg"], s["to_deg"]) for s in m["steps"]] == [(2.0, 90.0, 45.0), (6.0, 45.0, 60.0)]
    # the 45 deg step itself is not an error after the transient
    assert m["max_abs_error_deg"] > 40 and m["max_error_after_transient_deg"] < 15
    for s in m["steps"]:
        assert 0 < s["rise_time_s"] < s["settling_time_s"] and s["iae_deg_s"] > 0
    assert m["iae_deg_s"] == pytest.approx(sum(s["iae_deg_s"] for s in m["steps"]))
    df = pd.read_csv(out / "trajectory.csv")  # the IAE recomputed from the file
    after = df["t_s"] >= 2.0 - 1e-9
    iae = float(np.sum(np.abs(df["theta_deg"] - df["theta_ref_deg"])[after]) * 0.01)
    assert m["iae_deg_s"] == pytest.approx(iae, rel=1e-4)


def test_clamps_and_events_are_counted_apart(healthy):
    from fesknee.studies.closed_loop import run_closed_loop

    m = run_closed_loop(
        load_scenario("extension-45"), healthy, controller="pid", duration=3.0, faults=["sensor-nan@1.5:0.2"]
    ).metrics
    assert m["events"].get("sensor:non_finite", 0) >= 1
    assert all(k.split(":")[0] in ("quadriceps", "hamstrings") for k in m["envelope_clamps"])
    assert not any(k.split(":")[0] in ("quadriceps", "hamstrings") for k in m["events"])


def test_compare_csv_is_tidy(tmp_path):
    out = tmp_path / "c"
    res = invoke("compare", "--scenario", "mpc-steps", "--controllers", "pid,hosm", "--out", out)
    assert res.exit_code == 0, res.output
    for name in ("metrics.csv", "steps.csv"):
        text = (out / name).read_text()
        assert "[" not in text and "{" not in text, text  # one value per cell
        for cell in (c for line in text.splitlines()[1:] for c in line.split(",")):
            if "." in cell and cell.replace(".", "").replace("-", "").isdigit():
                assert len(cell.split(".")[1]) <= 4, cell  # no 15-digit floats
    steps = pd.read_csv(out / "steps.csv")
    assert list(steps["step"]) == [1, 2, 1, 2] and list(steps["controller"]) == ["pid", "pid", "hosm", "hosm"]
    assert list(steps["to_deg"]) == [45.0, 60.0, 45.0, 60.0]


# =========================================================================== the property


SUBJECT_FIELDS = [
    ("segment", "inertia"),
    ("segment", "mass"),
    ("segment", "com_distance"),
    ("passive", "viscosity"),
    ("passive", "stiffness"),
    ("passive", "stop_damping"),
    ("passive", "baseline_torque"),
    ("quadriceps", "max_force"),
    ("hamstrings", "contraction_rate"),
    ("geometry", "ham_insertion"),
]
weird = st.sampled_from([0.0, -1.0, 1e-9, 1e-5, 1e9, math.inf, -math.inf, math.nan, "x", True])
factor = st.floats(0.05, 20.0)


@st.composite
def subject_files(draw):
    data = healthy_data()
    for part, field in draw(st.lists(st.sampled_from(SUBJECT_FIELDS), max_size=3, unique=True)):
        if draw(st.booleans()):
            data[part][field] = data[part].get(field, 1.0) * draw(factor)  # baseline_torque: 1 N m x factor
        else:
            data[part][field] = draw(weird)
    return data


@st.composite
def scenario_files(draw):
    kind = draw(st.sampled_from(["closed-loop", "closed-loop", "open-loop"]))
    data = {
        "name": "random",
        "kind": kind,
        "duration": draw(st.sampled_from([0.5, 1.0, 1.5, 0.0, 700.0])),
        "theta0_deg": draw(st.floats(-20, 170)),
    }
    if kind == "closed-loop":
        data["reference_default_deg"] = draw(st.floats(-20, 170))
        data["steps"] = [
            {"start": draw(st.floats(0, 1.5)), "value_deg": draw(st.floats(0, 150))}
            for _ in range(draw(st.integers(0, 2)))
        ]
    return data


def _check_property(subject: dict, scenario: dict, controller: str) -> None:
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        (d / "s.toml").write_text(tomli_w.dumps(subject))
        (d / "sc.toml").write_text(tomli_w.dumps(scenario))
        out = d / "out"
        args = ["simulate", "--scenario", d / "sc.toml", "--subject", d / "s.toml", "--out", out]
        if scenario["kind"] == "closed-loop":
            args += ["--controller", controller]
        res = invoke(*args)
        if res.exit_code == 2:
            refused(res)
            nothing_written(d, out)
            event("refused (exit 2)")
            return
        event(f"finite result ({scenario['kind']})")
        assert res.exit_code == 0, (res.exit_code, res.output, res.exception)
        m = json.loads((out / "metrics.json").read_text(), parse_constant=lambda c: pytest.fail(f"{c} in JSON"))
        df = pd.read_csv(out / "trajectory.csv")
        values = df.drop(columns="theta_ref_deg").to_numpy(float)
        assert np.isfinite(values).all()
        if scenario["kind"] == "closed-loop":
            err = df["theta_deg"] - df["theta_ref_deg"]
            assert np.isfinite(err).all()
            tol = 1e-4 * max(1.0, float(np.max(np.abs(df["theta_deg"]))))
            assert m["rmse_deg"] == pytest.approx(float(np.sqrt(np.mean(err**2))), rel=1e-4, abs=tol)
            assert m["max_abs_error_deg"] == pytest.approx(float(np.max(np.abs(err))), rel=1e-4, abs=tol)
            ref = df["theta_ref_deg"].to_numpy()
            changes = int(np.sum(np.abs(np.diff(ref)) > 1e-6))
            start = int(abs(df["theta_deg"].iloc[0] - ref[0]) > 2.0)
            assert len(m["steps"]) == changes + start
            required = ["rmse_deg", "max_abs_error_deg", "iae_deg_s", "charge_uC"]
            required += ["overshoot_deg"] if m["steps"] else []  # null: no step
            judged = [s for s in m["steps"] if s["steady_state_not_judged"] is None]
            required += ["steady_state_error_deg"] if judged else []  # null: no step judged, each says why
            for key in required:
                assert m[key] is not None and math.isfinite(m[key]), key
            for s in m["steps"]:  # a step is judged (a finite error) or says why it is not, never both
                assert (s["steady_state_error_deg"] is None) == bool(s["steady_state_not_judged"]), s
            if m["steps"] and not judged:
                assert m["steady_state_error_deg"] is None and len(m["steady_state_not_judged"]) == len(m["steps"])
            if not m["steps"]:
                assert m["overshoot_deg"] is None and m["steady_state_error_deg"] is None
        else:
            assert m["final_deg"] == pytest.approx(df["theta_deg"].iloc[-1], abs=1e-3)
            assert np.min(np.abs(df["theta_deg"] - m["first_swing_peak_deg"])) < 1e-3


_VALID_CLOSED = {"name": "v", "kind": "closed-loop", "duration": 1.0, "theta0_deg": 90.0,
                 "reference_default_deg": 60.0, "steps": [{"start": 0.5, "value_deg": 45.0}]}  # fmt: skip
_VALID_OPEN = {"name": "v", "kind": "open-loop", "duration": 1.0, "theta0_deg": 30.0}


# 3 drawn cases and the 3 explicit ones by default (57 s of CPU at 6: the heaviest default test); the
# slow twin below draws 300
@settings(max_examples=3, deadline=None, suppress_health_check=[HealthCheck.too_slow], derandomize=True)
@given(subject_files(), scenario_files(), st.sampled_from(["pid", "hosm"]))
@example(healthy_data(), _VALID_CLOSED, "hosm")
@example(healthy_data(), _VALID_OPEN, "pid")
@example({**healthy_data(), "segment": {**healthy_data()["segment"], "inertia": 1e-5}}, _VALID_CLOSED, "pid")
def test_any_subject_and_scenario_gives_a_finite_consistent_result_or_exit_2(subject, scenario, controller):
    _check_property(subject, scenario, controller)


@pytest.mark.slow
@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(subject_files(), scenario_files(), st.sampled_from(["pid", "hosm", "hosm-chapter", "pp"]))
def test_any_subject_and_scenario_gives_a_finite_consistent_result_or_exit_2_many(subject, scenario, controller):
    _check_property(subject, scenario, controller)


@pytest.mark.parametrize("name", ["pendulum", "reduced-vs-full", "hosm-steps", "perturbation", "robustness"])
def test_every_metric_of_every_shipped_scenario_is_defined(tmp_path, name):
    from fesknee.studies.outputs import simulate_to_folder

    kind = load_scenario(name).kind
    done = simulate_to_folder(
        tmp_path / name, scenario=name, duration=1.5, controller="pid" if kind == "closed-loop" else None
    )
    m = json.loads((tmp_path / name / "metrics.json").read_text())
    undefined = set(m) - {"definitions"} - set(m["definitions"])
    assert not undefined, undefined
    assert set(done.output.metrics) == set(m) - {"definitions"}
