"""The OpenSim plant on a small seated knee the tests build with the OpenSim API (no ../shared needed).

Every simulated run here is short (at most a few simulated seconds): the OpenSim plant costs about a
CPU second per simulated second. The study itself runs outside the default profile.
"""

from __future__ import annotations

import math
import pickle
import re
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fesknee.model.params import ParameterError, load_subject
from fesknee.model.stimulation import Stim, recruitment
from fesknee.simulation import opensim as osim_pkg
from fesknee.simulation.opensim.plant import OpenSimPlant, excitation, load_opensim_plant
from fesknee.simulation.opensim.subject import load_opensim_subject

needs_opensim = pytest.mark.skipif(
    not osim_pkg.available(), reason="the opensim extra is not installed (pip install 'fesknee[opensim]')"
)


@pytest.fixture(scope="module")
def knee_dir(tmp_path_factory) -> Path:
    if not osim_pkg.available():
        pytest.skip("the opensim extra is not installed (pip install 'fesknee[opensim]')")
    from fesknee.simulation.opensim.seated_knee import write_seated_knee

    folder = tmp_path_factory.mktemp("seated_knee")
    write_seated_knee(folder)
    return folder


@pytest.fixture(scope="module")
def plant(knee_dir) -> OpenSimPlant:
    p = load_opensim_plant(knee_dir / "seated_knee.toml")
    yield p
    p.close()


def _toml(folder: Path, name: str, **changes: str) -> Path:
    text = (folder / "seated_knee.toml").read_text()
    for old, new in changes.items():
        assert old in text
        text = text.replace(old, new)
    path = folder / f"{name}.toml"
    path.write_text(text)
    return path


# ---------------------------------------------------------------- stimulation to excitation (no OpenSim)


@settings(max_examples=60, deadline=None)
@given(
    i=st.floats(0.0, 150.0),
    pw=st.floats(0.0, 600.0),
    f=st.floats(1.0, 120.0),
)
def test_excitation_is_recruitment_times_the_force_frequency_gain(i, pw, f):
    from fesknee.model.fatigue import fatigue_activation
    from fesknee.simulation.plant import stim_alpha

    q = load_subject("healthy").quadriceps
    e = excitation(Stim(i, pw, f), q)
    assert 0.0 <= e <= 1.0
    # the fused activation of fesknee's own muscle model: recruitment times the force-frequency gain
    assert e == pytest.approx(fatigue_activation(stim_alpha(Stim(i, pw, f), q), f, q), rel=1e-12, abs=1e-15)
    a = recruitment(i, pw, q) if i > 0 and pw > 0 else 0.0
    assert e <= a + 1e-12  # the gain is below 1: a train never excites more than it recruits
    if a > 0:
        assert excitation(Stim(i, pw, 2 * f), q) >= e - 1e-12  # faster trains fuse more


def test_excitation_off_is_zero_and_low_frequency_is_weak():
    q = load_subject("healthy").quadriceps
    assert excitation(Stim(0.0, 300.0, 40.0), q) == 0.0
    assert excitation(Stim(100.0, 500.0, 5.0), q) < 0.5 * excitation(Stim(100.0, 500.0, 50.0), q)


# ---------------------------------------------------------------- the subject file


def test_subject_file_fields_are_checked(tmp_path):
    good = tmp_path / "a.toml"
    good.write_text(
        'name = "a"\n[opensim]\nmodel = "x.osim"\nknee = "k"\nflexion_sign = -1\n'
        'quadriceps = ["q"]\nhamstrings = ["h"]\n'
    )
    s = load_opensim_subject(good)
    assert s.model_path == tmp_path / "x.osim"
    bad = tmp_path / "b.toml"
    bad.write_text(good.read_text().replace("flexion_sign = -1", "flexion_sign = 2"))
    with pytest.raises(ParameterError, match=r"b\.toml: field 'opensim\.flexion_sign'"):
        load_opensim_subject(bad)
    both = tmp_path / "c.toml"
    both.write_text(good.read_text().replace('hamstrings = ["h"]', 'hamstrings = ["q"]'))
    with pytest.raises(ParameterError, match="in both quadriceps and hamstrings"):
        load_opensim_subject(both)
    locked = tmp_path / "d.toml"
    locked.write_text(good.read_text() + "[opensim.locked_deg]\nk = 10.0\n")
    with pytest.raises(ParameterError, match="knee coordinate 'k' is locked"):
        load_opensim_subject(locked)


def test_a_fesknee_subject_loader_refuses_an_opensim_file(tmp_path):
    path = tmp_path / "leg.toml"
    path.write_text('name = "a"\n[opensim]\nmodel = "x.osim"\n')
    with pytest.raises(ParameterError, match="an OpenSim plant"):
        load_subject(path)


# ---------------------------------------------------------------- the model checks


@needs_opensim
def test_refuses_names_the_model_lacks(knee_dir):
    with pytest.raises(
        ParameterError, match=r"opensim\.quadriceps'.*no muscle 'rectus'.*its muscles: vasti, hamstrings"
    ):
        load_opensim_plant(_toml(knee_dir, "no-muscle", **{'["vasti"]': '["vasti", "rectus"]'}))
    with pytest.raises(ParameterError, match=r"opensim\.knee'.*no coordinate 'knee_r'.*knee_angle"):
        load_opensim_plant(_toml(knee_dir, "no-coordinate", **{'knee = "knee_angle"': 'knee = "knee_r"'}))
    with pytest.raises(ParameterError, match=r"coordinate\(s\) ankle_angle .* are free"):
        load_opensim_plant(_toml(knee_dir, "free-ankle", **{"ankle_angle = 0.0": ""}))
    with pytest.raises(ParameterError, match="muscle 'hamstrings' flexes"):
        load_opensim_plant(
            _toml(
                knee_dir,
                "swapped",
                **{'["vasti"]': '["hamstrings"]', 'hamstrings = ["hamstrings"]': 'hamstrings = ["vasti"]'},
            )
        )


@needs_opensim
def test_refuses_a_model_whose_knee_is_locked(knee_dir):
    text = (knee_dir / "seated_knee.osim").read_text()
    block = re.search(r'<Coordinate name="knee_angle">.*?</Coordinate>', text, re.S).group(0)
    assert "<locked>" not in block  # the default, unlocked, is not written
    (knee_dir / "locked.osim").write_text(
        text.replace(block, block.replace("</Coordinate>", "<locked>true</locked></Coordinate>"))
    )
    path = _toml(knee_dir, "locked", **{'model = "seated_knee.osim"': 'model = "locked.osim"'})
    with pytest.raises(ParameterError, match="coordinate 'knee_angle' is locked in locked.osim"):
        load_opensim_plant(path)


# ---------------------------------------------------------------- the transition


@needs_opensim
def test_step_is_state_in_state_out(plant):
    s0 = plant.initial(math.radians(70.0))
    y0 = s0.y.copy()
    cmd = np.array([[40.0, 300.0, 40.0], [0.0, 0.0, 0.0]])
    a = plant.advance(s0, cmd, 0.01)
    b = plant.advance(s0, cmd, 0.01)
    assert np.array_equal(s0.y, y0), "the input state changed"
    assert np.array_equal(a.y, b.y) and a.t == b.t == 0.01
    c = plant.advance(s0, np.zeros((2, 3)), 0.01)
    assert not np.array_equal(c.y, a.y)
    with pytest.raises(ValueError, match="must be after"):
        plant.advance(a, cmd, 0.01)
    again = pickle.loads(pickle.dumps(plant))  # a plant travels as its subject; rebuilt, it steps alike
    try:
        assert np.allclose(again.advance(s0, cmd, 0.01).y, a.y, rtol=0, atol=1e-12)
    finally:
        again.close()


@needs_opensim
def test_quadriceps_extend_gravity_and_stops_hold(plant):
    from fesknee.simulation.open_loop import constant, simulate_open_loop

    rest = math.degrees(plant.rest_angle())
    assert 60.0 < rest < 95.0  # a seated, relaxed shank hangs near vertical
    still = simulate_open_loop(plant, duration=0.5, theta0_deg=rest)
    assert np.ptp(still.theta_deg) < 0.05  # at rest it stays
    on = simulate_open_loop(plant, constant(Stim(40.0, 300.0, 40.0)), duration=1.0, theta0_deg=rest)
    assert np.all(np.isfinite(on.states))
    assert on.theta_deg[-1] < rest - 20.0  # the quadriceps extend the knee
    rate = np.gradient(on.theta_deg, on.time)  # the recorded speed is the angle's derivative
    assert np.max(np.abs(on.omega_deg_s - rate)[1:-1]) < 0.05 * np.max(np.abs(rate)) + 1.0
    assert on.force_q[-1] > 10 * max(still.force_q[-1], 1.0)  # with an active force


@needs_opensim
def test_what_the_plant_cannot_do_is_refused(plant):
    from fesknee.simulation.loop import run_loop
    from fesknee.simulation.open_loop import ScheduleController, no_stimulation

    ctrl = ScheduleController(no_stimulation)
    with pytest.raises(ValueError, match="runs alone"):
        run_loop([plant, plant], ctrl, lambda t: 1.0, 0.02)
    with pytest.raises(ValueError, match="integrates itself"):
        run_loop(plant, ctrl, lambda t: 1.0, 0.02, method="reference")
    with pytest.raises(ParameterError, match="outside the range"):
        plant.initial(math.radians(170.0))
    with pytest.raises(ParameterError, match="no parameter max_force"):
        plant.subject.with_scaled({"max_force": 1.1})


# ---------------------------------------------------------------- identification on the leg


@needs_opensim
def test_pendulum_identifies_the_models_own_inertia(plant):
    from fesknee.identification.opensim import fit_segment, own_values, run_experiments

    own = own_values(plant)
    # the model's bodies, by hand (de Leva's figures in seated_knee): shank and foot about the knee
    shank = 3.161 * (0.255 * 0.434) ** 2 + 3.161 * (0.4459 * 0.434) ** 2
    foot = 1.0 * (0.257 * 0.2581) ** 2 + 1.0 * (0.06**2 + (0.434 + 0.04) ** 2)
    assert own["inertia"] == pytest.approx(shank + foot, rel=1e-6)
    exp = run_experiments(plant, pendulum_s=4.0, muscles=False, seed=3)
    seg = fit_segment(exp, own["thigh_inclination_deg"], own["mass"])
    assert seg["inertia"] == pytest.approx(own["inertia"], rel=0.05)
    assert seg["pendulum_residual_rms_Nm"] < 0.2 * seg["pendulum_torque_rms_Nm"]


# ---------------------------------------------------------------- the commands


def _cli(*args: str):
    from typer.testing import CliRunner

    from fesknee.cli import app

    return CliRunner().invoke(app, list(args))


@needs_opensim
def test_simulate_runs_a_short_closed_loop_on_the_leg(knee_dir, tmp_path):
    import json

    out = tmp_path / "run"
    got = _cli(
        "simulate", "--scenario", "extension-45", "--subject", str(knee_dir / "seated_knee.toml"),
        "--model-subject", "healthy", "--controller", "pp", "--duration-s", "2", "--out", str(out),
    )  # fmt: skip
    assert got.exit_code == 0, got.output
    m = json.loads((out / "metrics.json").read_text())
    assert m["plant"] == "seated-knee" and m["model"] == "healthy" and m["safety"] == "supervised"
    traj = np.loadtxt(out / "trajectory.csv", delimiter=",", skiprows=1)
    header = (out / "trajectory.csv").read_text().splitlines()[0].split(",")
    th, i_q = traj[:, header.index("theta_deg")], traj[:, header.index("I_q_mA")]
    assert th[0] == pytest.approx(90.0) and th[-1] < 80.0  # extends towards 45 deg once the step comes at 1 s
    assert np.all(i_q <= load_subject("healthy").quadriceps.max_current + 1e-9)  # behind the envelope


@needs_opensim
def test_commands_refuse_what_an_opensim_plant_cannot_do(knee_dir, tmp_path):
    toml = str(knee_dir / "seated_knee.toml")
    got = _cli("simulate", "--scenario", "extension-45", "--subject", toml, "--out", str(tmp_path / "a"))
    assert got.exit_code == 2 and "--model-subject" in got.output
    got = _cli(
        "simulate", "--scenario", "hold-45-fatigue", "--subject", toml, "--model-subject", "healthy",
        "--out", str(tmp_path / "b"),
    )  # fmt: skip
    assert got.exit_code == 2 and "has no fatigue" in got.output
    got = _cli("simulate", "--scenario", "pendulum", "--subject", toml, "--out", str(tmp_path / "c"))
    assert got.exit_code == 2 and "closed-loop" in got.output
    got = _cli(
        "simulate",
        "--scenario",
        "extension-45",
        "--subject",
        "healthy",
        "--model-subject",
        toml,
        "--out",
        str(tmp_path / "d"),
    )
    assert got.exit_code == 2 and "an OpenSim plant" in got.output
    assert not any((tmp_path / x).exists() for x in "abcd")


@needs_opensim
def test_identify_refuses_missing_names_with_exit_2(knee_dir, tmp_path):
    bad = _toml(knee_dir, "cli-no-muscle", **{'["vasti"]': '["vastus_lateralis"]'})
    got = _cli("identify", "opensim", str(bad), "--out", str(tmp_path / "id"))
    assert got.exit_code == 2 and "vastus_lateralis" in got.output and "Traceback" not in got.output
    bad = _toml(knee_dir, "cli-no-knee", **{'knee = "knee_angle"': 'knee = "knee_flexion"'})
    got = _cli("identify", "opensim", str(bad), "--out", str(tmp_path / "id"))
    assert got.exit_code == 2 and "knee_flexion" in got.output
    assert not (tmp_path / "id").exists()


# ---------------------------------------------------------------- the validation study's verdict (no OpenSim)


def _row(plant, scenario, rmse, settled=True, hold=True):
    return {
        "plant": plant,
        "scenario": scenario,
        "rmse_deg": rmse,
        "settling_time_s": [1.0 if settled else None],
        "hold_success": hold if scenario == "hold-45-60s" else None,
    }


def test_verdict_separates_holding_degrading_and_failing():
    from fesknee.studies.validation import verdict

    good = [_row(p, s, 2.0) for p in ("opensim", "fesknee") for s in ("extension-45", "mpc-steps", "hold-45-60s")]
    assert verdict(good)[0] == "holds"
    worse = [dict(r, rmse_deg=4.5) if r["plant"] == "opensim" and r["scenario"] == "mpc-steps" else r for r in good]
    v, why = verdict(worse)
    assert v == "degrades" and "mpc-steps: 4.50 vs 2.00" in why
    dropped = [
        dict(r, hold_success=False) if r["plant"] == "opensim" and r["scenario"] == "hold-45-60s" else r for r in good
    ]
    assert verdict(dropped)[0] == "fails"
    both = [dict(r, settling_time_s=[None]) if r["scenario"] == "extension-45" else r for r in good]
    assert verdict(both)[0] == "fails on both"


@needs_opensim
def test_robustness_draws_on_the_models_own_parameters(knee_dir, tmp_path):
    from fesknee.simulation.opensim.subject import load_opensim_subject
    from fesknee.studies.robustness.spec import SweepSpec

    toml = str(knee_dir / "seated_knee.toml")
    leg = load_opensim_subject(toml)
    heavier = OpenSimPlant(leg.with_scaled({"shank_mass": 1.3, "quadriceps_max_isometric_force": 1.2}))
    try:
        base = OpenSimPlant(leg)
        try:
            a, b = base.facts([45.0]), heavier.facts([45.0])
            assert b["inertia"][0] == pytest.approx(1.3 * a["inertia"][0], rel=1e-9)
            assert b["gravity_torque"][0] == pytest.approx(1.3 * a["gravity_torque"][0], rel=1e-6)
            assert (
                heavier.max_force[0] == pytest.approx(1.2 * base.max_force[0])
                and heavier.max_force[1] == base.max_force[1]
            )
        finally:
            base.close()
    finally:
        heavier.close()
    spec = SweepSpec("pp", "extension-45", 2, 0.2, params=("m", "I"), subject="healthy", plant=toml)
    with pytest.raises(ValueError, match="its model's own parameters: shank_mass"):
        spec.validate()
    got = _cli(
        "robustness",
        "--controller",
        "pp",
        "--scenario",
        "extension-45",
        "--n",
        "2",
        "--subject",
        toml,
        "--out",
        str(tmp_path / "r"),
    )
    assert got.exit_code == 2 and "--model-subject" in got.output


# ---------------------------------------------------------------- slow: the card, the whole identification


@pytest.mark.slow
@needs_opensim
def test_physiology_card_on_the_leg(plant):
    from fesknee.studies.physiology import measure

    m = measure(plant)  # the card's own protocols at the leg's dynamometer
    ff = m.card["force_frequency"]
    freqs = sorted(ff, key=float)
    assert all(ff[a] <= ff[b] + 1e-9 for a, b in zip(freqs, freqs[1:], strict=False))  # faster trains, more force
    tv = m.card["torque_velocity_q"]
    speeds = sorted(tv, key=float)
    assert all(tv[a] >= tv[b] - 1e-9 for a, b in zip(speeds, speeds[1:], strict=False))  # faster shortening, less
    assert 100.0 < m.card["max_torque_q_Nm"] < 250.0  # the vasti's 4530 N at 40 mm, fused at 50 Hz


@pytest.mark.slow
@needs_opensim
def test_identification_on_the_leg_end_to_end(plant):
    from fesknee.identification.opensim import identify_opensim, run_experiments

    exp = run_experiments(plant, pendulum_s=10.0, isometric_s=10.0, free_shank_s=10.0, seed=1)
    out = identify_opensim(plant, exp)
    j = out["json"]
    assert j["segment"]["relative_error"]["inertia"] == pytest.approx(0.0, abs=0.05)
    assert j["pendulum_rms_deg"] < 3.0
    q = out["subject"].quadriceps
    arm = j["moment_arm_m"]
    assert arm["identified"]["quadriceps"]["45"] == pytest.approx(arm["opensim"]["quadriceps"]["45"], rel=0.1)
    assert 2000.0 < q.max_force < 10000.0


@pytest.mark.slow
@needs_opensim
def test_validate_writes_the_table_and_a_verdict_per_controller(knee_dir, tmp_path):
    import json

    out = tmp_path / "val"
    got = _cli(
        "validate", "opensim", str(knee_dir / "seated_knee.toml"), "--model-subject", "healthy",
        "--controllers", "pid", "--workers", "1", "--out", str(out),
    )  # fmt: skip
    assert got.exit_code == 0, got.output
    v = json.loads((out / "validation.json").read_text())
    rows = {(r["plant"], r["scenario"]): r for r in v["rows"]}
    assert set(rows) == {(p, s) for p in ("opensim", "fesknee") for s in ("extension-45", "mpc-steps", "hold-45-60s")}
    assert all(math.isfinite(r["rmse_deg"]) and r["rmse_deg"] > 0 for r in rows.values())
    # the two plants are different legs: the same controller does not give the same trajectory
    assert rows[("opensim", "extension-45")]["rmse_deg"] != rows[("fesknee", "extension-45")]["rmse_deg"]
    assert v["verdicts"]["pid"]["verdict"] in ("holds", "degrades", "fails", "fails on both")
    md = (out / "validation.md").read_text()
    assert "| pid | hold-45-60s |" in md and "**pid**" in md
    assert {p.name for p in out.glob("validation-*.png")} == {
        f"validation-{s}.png" for s in ("extension-45", "mpc-steps", "hold-45-60s")
    }
