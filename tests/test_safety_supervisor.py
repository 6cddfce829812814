"""The supervisor: sensor plausibility, controller faults, fallback; property tests over any input."""

import math
from dataclasses import dataclass

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fesknee.control.base import Observation
from fesknee.control.registry import make_controller
from fesknee.model.params import load_subject
from fesknee.model.stimulation import OFF, Stim
from fesknee.safety.envelope import Envelope
from fesknee.safety.sensor import Measurement, SensorConfig, SensorState, check_sample
from fesknee.safety.supervisor import Supervisor, SupervisorConfig

S = load_subject("healthy")
ENV = Envelope.from_subject(S)
STIM = Stim(60.0, 300.0, 40.0)


@dataclass(frozen=True)
class Scripted:
    """A controller replaying ``script[k]`` at sample k = t / 10 ms: a command, (command, info) or an exception."""

    script: tuple
    name: str = "scripted"

    def reset(self, obs):
        return 0

    def step(self, state, obs):
        item = self.script[min(int(round(obs.t / 0.01)), len(self.script) - 1)]
        if isinstance(item, BaseException):
            raise item
        cmd, info = item if isinstance(item, tuple) and len(item) == 2 and isinstance(item[1], dict) else (item, {})
        return cmd, state + 1, info


def run(sup, thetas, times=None):
    """Supervised commands and infos over a sequence of angles (rad) and sample times."""
    times = times or [0.01 * k for k in range(len(thetas))]
    obs0 = Observation(0.0, 1.0, 0.8)
    state, out = sup.reset(obs0), []
    for k, (th, ts) in enumerate(zip(thetas, times, strict=True)):
        cmd, state, info = sup.step(state, Measurement(t=0.01 * k, theta=th, theta_ref=0.8, sample_time=ts))
        out.append((cmd, info))
    return out, state


def steady(n=40):
    return Scripted(tuple([(STIM, OFF)] * n))


@pytest.mark.parametrize(
    "theta, ts, reason",
    [
        (math.nan, 0.01, "sensor:non_finite"),
        (math.inf, 0.01, "sensor:non_finite"),
        ("1.0", 0.01, "sensor:non_finite"),
        (1.0, None, "sensor:dropout"),
        (1.0, 0.0, "sensor:stale_timestamp"),
        (1.0, -1.0, "sensor:stale_timestamp"),
        (math.radians(175), 0.01, "sensor:out_of_range"),
        (1.3, 0.01, "sensor:jump"),
        (1.05, 0.01, ""),
    ],
)
def test_each_sensor_check_decides_on_the_sample(theta, ts, reason):
    prev = SensorState(theta=1.0, sample_time=0.0)
    ok, new, why = check_sample(SensorConfig(), prev, Measurement(0.01, theta, 0.8, sample_time=ts))
    assert (ok, why) == (reason == "", reason)
    assert (new.theta == prev.theta) != ok


def test_frozen_value_check_is_optional():
    cfg = SensorConfig(max_frozen_s=0.03)  # 4 identical samples 10 ms apart span 30 ms
    state, reasons = SensorState(), []
    for k in range(5):
        ok, state, why = check_sample(cfg, state, Measurement(0.01 * k, 1.0, 0.8, sample_time=0.01 * k))
        reasons.append(why)
    assert reasons == ["", "", "", "sensor:frozen", "sensor:frozen"]


def test_sensor_fault_holds_then_ramps_to_zero_then_recovers(supervisor_form):
    sup = supervisor_form(steady(), ENV, SupervisorConfig(hold_periods=3, ramp_periods=4, recovery_periods=2))
    thetas = [1.0] * 6 + [math.nan] * 9 + [1.0] * 4
    out, _ = run(sup, thetas)
    currents = [c[0].current for c, _ in out]
    assert currents[5] == 60.0  # ramped up by the slew limit: 20, 40, 60
    assert currents[6:15] == [60.0, 60.0, 60.0, 45.0, 30.0, 15.0, 0.0, 0.0, 0.0]
    events = [info["events"] for _, info in out]
    assert events[6] == ("sensor:non_finite",) and all("sensor:non_finite" not in e for e in events[7:])
    assert [info["fallback"] for _, info in out][15:] == [1.0, 0.0, 0.0, 0.0]  # 2 good samples, then resume
    assert "supervisor:recovered" in events[16]


@pytest.mark.parametrize(
    "bad, reason",
    [
        (RuntimeError("boom"), "controller:exception"),
        (ZeroDivisionError(), "controller:exception"),
        ((Stim(math.nan, 300.0, 40.0), OFF), "controller:non_finite"),
        ((Stim(60.0, 300.0, 40.0), "off"), "controller:non_finite"),
        (None, "controller:non_finite"),
        (((STIM, OFF), {"solver_ok": 0.0}), "controller:solver_failure"),
        (((STIM, OFF), {"solver_ok": math.nan}), "controller:solver_failure"),
        (((STIM, OFF), {"solver_ok": "yes"}), "controller:solver_failure"),
        (((STIM, OFF), {"solver_ok": 1.0, "u": math.nan}), "controller:solver_failure"),
        (((STIM, OFF), {"solver_ok": 1.0, "alpha": math.inf}), "controller:solver_failure"),
    ],
)
def test_controller_faults_fall_back_at_once(bad, reason, supervisor_form):
    script = tuple([(STIM, OFF)] * 5 + [bad] * 30)
    sup = supervisor_form(Scripted(script), ENV, SupervisorConfig(ramp_periods=4))
    out, state = run(sup, [1.0] * 12)
    currents = [c[0].current for c, _ in out]
    assert out[5][1]["events"][0] == reason
    assert currents[4:10] == [60.0, 45.0, 30.0, 15.0, 0.0, 0.0]
    assert all(info["fallback"] == 1.0 for _, info in out[5:])


@pytest.mark.parametrize("status", [1.0, 1])
def test_successful_solves_pass(status, supervisor_form):
    sup = supervisor_form(Scripted((((STIM, OFF), {"solver_ok": status, "u": 0.5}),)), ENV)
    out, _ = run(sup, [1.0] * 3)
    assert all(info["fallback"] == 0.0 for _, info in out)


def test_overrun_on_an_injected_clock_discards_the_late_command(supervisor_form):
    ticks = iter([0.0, 0.001, 1.0, 1.02, 2.0, 2.001])
    sup = supervisor_form(steady(), ENV, clock=lambda: next(ticks))
    out, _ = run(sup, [1.0] * 3)
    assert [i["events"][:1] for _, i in out] == [
        ("quadriceps:slew_limit",),
        ("controller:overrun",),
        ("supervisor:recovered",),
    ]
    assert out[1][0][0].current == pytest.approx(20.0 * 0.95)


def test_a_transient_controller_fault_resets_the_controller_on_resume(supervisor_form):
    resets = []

    @dataclass(frozen=True)
    class Counting(Scripted):
        def reset(self, obs):
            resets.append(obs.t)
            return 0

    script = tuple([(STIM, OFF)] * 3 + [RuntimeError()] + [(STIM, OFF)] * 10)
    out, _ = run(supervisor_form(Counting(script), ENV), [1.0] * 8)
    assert [i["fallback"] for _, i in out] == [0, 0, 0, 1, 0, 0, 0, 0]
    assert len(resets) == 2


def test_latched_fallback_stays_off(supervisor_form):
    script = tuple([(STIM, OFF)] * 5 + [RuntimeError()] + [(STIM, OFF)] * 40)
    sup = supervisor_form(Scripted(script), ENV, SupervisorConfig(latch=True, ramp_periods=4))
    out, _ = run(sup, [1.0] * 20)
    assert all(c == (OFF, OFF) for c, _ in out[9:])


def test_repeated_faults_latch(supervisor_form):
    thetas = [1.0] * 5 + [math.nan, 1.0, 1.0, 1.0, 1.0] * 3 + [1.0] * 20
    out, state = run(supervisor_form(steady(60), ENV), thetas)
    assert state.latched and out[-1][0] == (OFF, OFF)
    assert any("supervisor:latched" in i["events"] for _, i in out)


def test_supervised_pid_without_faults_is_the_pid_through_the_envelope():
    from fesknee.simulation.simulate import simulate_closed_loop

    sup = Supervisor(make_controller("pid", S), ENV, SupervisorConfig(deadline=math.inf))
    a = simulate_closed_loop(S, sup, lambda t: 0.8, duration=1.0)
    assert not any(e.startswith(("sensor", "controller", "supervisor")) for _, e in a.events)
    assert set(a.info["fallback"]) == {0.0}
    b = simulate_closed_loop(S, sup, lambda t: 0.8, duration=1.0)
    assert (a.result.stim == b.result.stim).all()  # deterministic


# -- property: whatever the controller returns and whatever the sensor says, the output is safe --

floats = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True), st.floats(-5.0, 5.0), st.sampled_from([1e308, -1e308, 0.0])
)
anything = st.one_of(st.none(), st.text(max_size=2), st.integers(), st.booleans())
stims = st.one_of(
    st.builds(Stim, floats, floats, floats), st.builds(Stim, st.floats(0, 200), st.floats(0, 800), st.floats(0, 200))
)
commands = st.one_of(st.tuples(stims, stims), anything)
infos = st.dictionaries(
    st.sampled_from(["solver_ok", "u", "alpha", "s", "saturated"]),
    st.one_of(floats, anything),
    max_size=3,
)
outputs = st.one_of(st.tuples(commands, infos), st.sampled_from([RuntimeError("x"), ValueError("y")]))
samples = st.tuples(
    st.one_of(floats, st.floats(-0.3, 2.9), anything),
    st.one_of(st.none(), st.floats(-1.0, 1.0), st.floats(allow_nan=True, allow_infinity=True)),
)


def _check(make, script, sensor):
    sup = make(Scripted(tuple(script) or ((OFF, OFF),)), ENV, SupervisorConfig(deadline=math.inf))
    state = sup.reset(Observation(0.0, 1.0, 0.8))
    for k, (theta, dt) in enumerate(sensor):
        ts = None if dt is None else 0.01 * k + dt
        cmd, state, info = sup.step(state, Measurement(0.01 * k, theta, 0.8, sample_time=ts))
        assert ENV.contains(cmd), cmd
        assert all(isinstance(v, float) for k_, v in info.items() if k_ != "events")


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(outputs, max_size=10), st.lists(samples, max_size=15))
def test_supervised_output_inside_envelope(supervisor_form, script, sensor):
    _check(supervisor_form, script, sensor)


@pytest.mark.slow
@settings(max_examples=10_000, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(outputs, max_size=10), st.lists(samples, max_size=15))
def test_supervised_output_inside_envelope_10k(supervisor_form, script, sensor):
    _check(supervisor_form, script, sensor)
