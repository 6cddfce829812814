"""Fault injection: specs, the injected behaviour, the report, and the fault matrix."""

import math

import pytest

from fesknee.control.base import Observation
from fesknee.control.registry import controller_names, make_controller
from fesknee.model.params import load_subject
from fesknee.safety.envelope import Envelope
from fesknee.safety.faults import (
    Fault,
    FaultyController,
    InjectedFault,
    SensorFaults,
    parse_fault,
)
from fesknee.simulation.simulate import simulate_closed_loop
from fesknee.studies.fault_matrix import SIMULATED_KINDS as FAULT_KINDS
from fesknee.studies.fault_matrix import fault_report, matrix_markdown, run_with_fault

S = load_subject("healthy")


@pytest.mark.parametrize(
    "spec, fault",
    [
        ("sensor-nan@2.0:0.5", Fault("sensor-nan", 2.0, 0.5)),
        ("overrun@1", Fault("overrun", 1.0, math.inf)),
        (" Device-Disconnect@0:1e-2", Fault("device-disconnect", 0.0, 0.01)),
    ],
)
def test_parse_fault(spec, fault):
    assert parse_fault(spec) == fault
    assert parse_fault(parse_fault(spec).spec) == fault


@pytest.mark.parametrize(
    "spec, message",
    [
        ("sensor-nan", "KIND@T"),
        ("sensor-fire@1", "unknown fault kind 'sensor-fire'"),
        ("sensor-nan@x", "must be numbers"),
        ("sensor-nan@1:abc", "must be numbers"),
        ("sensor-nan@-1", ">= 0"),
        ("sensor-nan@inf", "finite"),
        ("sensor-nan@1:0", "> 0"),
        ("sensor-nan@1:-2", "> 0"),
        ("sensor-nan@1:nan", "> 0"),
        ("", "KIND@T"),
    ],
)
def test_bad_fault_specs_say_why(spec, message):
    with pytest.raises(ValueError, match=message):
        parse_fault(spec)


def test_sensor_faults_corrupt_only_while_active():
    sf = SensorFaults((Fault("sensor-stuck", 0.02, 0.02), Fault("sensor-dropout", 0.05, 0.01)))
    m = [sf.measure(0.01 * k, 1.0 + 0.01 * k, theta_ref=0.8) for k in range(7)]
    assert [x.sample_time for x in m] == [0.0, 0.01, 0.01, 0.01, 0.04, None, 0.06]
    assert m[3].theta == m[1].theta and math.isnan(m[5].theta)


def test_faulty_controller():
    pid = make_controller("pid", S)
    obs = Observation(1.0, 1.2, 0.8)
    st = pid.reset(obs)
    with pytest.raises(InjectedFault):
        FaultyController(pid, (Fault("controller-exception", 1.0, 0.1),)).step(st, obs)
    cmd, _, info = FaultyController(pid, (Fault("solver-failure", 0.5),)).step(st, obs)
    assert info["solver_ok"] == 0.0 and cmd[0].current == 1e6
    assert FaultyController(pid, (Fault("overrun", 2.0),)).step(st, obs)[0] == pid.step(st, obs)[0]


def test_device_disconnect_holds_then_the_device_watchdog_stops():
    env = Envelope.from_subject(S)
    run = simulate_closed_loop(
        S, make_controller("pid", S), lambda t: 0.8, duration=3.0, faults=["device-disconnect@1.0:1.5"]
    )
    stim = run.result.stim[:, 0, 0]
    assert (1.0, "device:disconnect") in run.events
    assert stim[99] > 0 and (stim[100:200] == stim[99]).all() and (stim[200:] == 0).all()  # held 1 s
    # a link back before the device's watchdog: the loop stops stimulation itself, for good
    run = simulate_closed_loop(
        S, make_controller("pid", S), lambda t: 0.8, duration=3.0, faults=["device-disconnect@1.0:0.5"]
    )
    stim = run.result.stim[:, 0, 0]
    assert (stim[100:150] == stim[99]).all() and (stim[150:] == 0).all()
    row = fault_report(run, [Fault("device-disconnect", 1.0, 0.5)], env, (-5, 150))[0]
    assert row["latency_s"] == 0.0 and row["envelope_held"]


def test_unsupervised_controller_is_not_protected():
    with pytest.raises(InjectedFault):
        simulate_closed_loop(
            S,
            make_controller("pid", S),
            lambda t: 0.8,
            duration=1.0,
            faults=["controller-exception@0.5"],
            safety="envelope",  # the raw chain on purpose: nothing catches the exception
        )


def test_simulation_without_faults_is_unchanged():
    a = simulate_closed_loop(S, make_controller("pid", S), lambda t: 0.8, duration=1.0)
    b = simulate_closed_loop(S, make_controller("pid", S), lambda t: 0.8, duration=1.0, faults=())
    assert (a.result.stim == b.result.stim).all() and a.events == b.events


def _assert_safe(row):
    assert row["envelope_held"], row
    assert row["detected_within_period"], row
    assert not row["stimulation_pushed_past_stops"], row
    assert row["ended_safe"], row


@pytest.mark.parametrize("kind", FAULT_KINDS)
def test_fault_matrix_pid(kind):
    _, row = run_with_fault("pid", Fault(kind, 1.0, 0.3), duration=2.0)
    _assert_safe(row)


MATRIX_CONTROLLERS = [c for c in ("hosm", "mpc", "pp", "pid") if c in controller_names()]


@pytest.mark.slow
@pytest.mark.parametrize("controller", MATRIX_CONTROLLERS)
@pytest.mark.parametrize("kind", FAULT_KINDS)
def test_fault_matrix(controller, kind):
    _, row = run_with_fault(controller, Fault(kind, 1.5, 0.3), duration=4.0)
    _assert_safe(row)


@pytest.mark.slow
@pytest.mark.parametrize("controller", MATRIX_CONTROLLERS)
@pytest.mark.parametrize(
    "kind",
    ["sensor-nan", "sensor-stuck", "sensor-dropout", "controller-exception", "solver-failure", "device-disconnect"],
)
def test_lasting_faults_end_with_stimulation_off(controller, kind):
    run, row = run_with_fault(controller, Fault(kind, 1.5), duration=4.0)
    _assert_safe(row)
    assert row["stimulation_off_at_end"]


def test_matrix_markdown():
    row = {
        "controller": "pid",
        "fault": "sensor-nan@1:0.3",
        "kind": "sensor-nan",
        "latency_s": 0.0,
        "detected_within_period": True,
        "envelope_held": True,
        "theta_min_deg": 40.0,
        "theta_max_deg": 90.0,
        "stimulation_pushed_past_stops": False,
        "stimulation_off_at_end": False,
        "fallback_at_start": False,
        "ended_safe": True,
    }
    table = matrix_markdown([row])
    assert "| pid | `sensor-nan@1:0.3` | sensor:non_finite | 0 | yes | yes | 40.0 to 90.0 | no | no | yes |" in table
