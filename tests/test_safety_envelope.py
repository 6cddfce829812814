"""The stimulation envelope: limits, slew, charge, angle guard; property tests with hypothesis.

The properties are judged by literal limits -- the clinical current limit read from the shipped
subject file itself, the RehaStim2's ranges and the assumed 50 uC charge limit written here as
numbers -- as well as by the envelope's own :meth:`~Envelope.contains`, so an envelope whose
limits drifted (or whose ``contains`` agreed with a wrong ``apply``) would fail them.
"""

import math
import tomllib

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fesknee.model.params import load_subject, subject_path
from fesknee.model.stimulation import OFF, Stim
from fesknee.safety.envelope import Envelope, EnvelopeState

ENV = Envelope.from_subject(load_subject("healthy"))

_FILE = tomllib.loads(subject_path("healthy").read_text())
LIMIT_MA = (_FILE["quadriceps"]["max_current"], _FILE["hamstrings"]["max_current"])  # the file's own numbers
DEVICE_MAX_MA, PW_US, FREQ_HZ, CHARGE_UC = 126.0, (20.0, 500.0), (1.0, 100.0), 50.0  # RehaStim2; clinical


def test_literal_limits_are_the_shipped_files():
    assert LIMIT_MA == (100.0, 100.0)  # what healthy.toml says; the envelope must not exceed it


def within_literal_limits(command, co_contraction: bool = False) -> bool:
    """Each channel off (all zeros), or on with current in (0, min(file, 126)] mA, pulse width in
    [20, 500] us, frequency in [1, 100] Hz, charge I PW <= 50 uC; not both on unless co-contraction."""
    if not isinstance(command, tuple) or len(command) != 2:
        return False
    for s, limit in zip(command, LIMIT_MA, strict=True):
        values = (s.current, s.pulse_width, s.frequency)
        if not all(type(v) is float and math.isfinite(v) for v in values):
            return False
        if values == (0.0, 0.0, 0.0):
            continue
        if not (
            0.0 < s.current <= min(limit, DEVICE_MAX_MA)
            and PW_US[0] <= s.pulse_width <= PW_US[1]
            and FREQ_HZ[0] <= s.frequency <= FREQ_HZ[1]
            and s.current * s.pulse_width * 1e-3 <= CHARGE_UC * (1 + 1e-12)
        ):
            return False
    return co_contraction or not (command[0].current > 0 and command[1].current > 0)


values = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.floats(-1e3, 1e3),
    st.sampled_from([0.0, -0.0, 1e308, -1e308, math.inf, -math.inf, math.nan, 20.0, 126.0, 500.0]),
    st.integers(-(10**30), 10**30),
    st.none(),
    st.text(max_size=3),
    st.booleans(),
    st.complex_numbers(max_magnitude=10),
)
stims = st.one_of(
    st.builds(Stim, values, values, values), st.builds(Stim, st.floats(0, 300), st.floats(0, 800), st.floats(0, 200))
)
commands = st.one_of(
    st.tuples(stims, stims),
    st.none(),
    st.just(()),
    st.tuples(stims),
    st.tuples(stims, stims, stims),
    st.lists(stims, min_size=2, max_size=2),
    st.just("command"),
    st.integers(),
)
angles = st.one_of(st.none(), st.floats(allow_nan=True, allow_infinity=True), st.floats(-1.0, 3.0), st.text(max_size=2))


def _check_step_sequence(env, sequence):
    state = env.reset()
    for command, theta in sequence:
        safe, new, events = env.step(state, command, theta)
        assert env.contains(safe), (command, safe)
        assert within_literal_limits(safe, env.co_contraction), (command, safe)
        assert all(isinstance(v, float) for s in safe for v in (s.current, s.pulse_width, s.frequency))
        lo, hi = env.angle_range_deg
        for i, (s, last) in enumerate(zip(safe, state.last, strict=True)):
            base = last.current if last.on else 0.0
            assert s.current <= base + env.max_current_step + 1e-9
            guarded = theta is not None and (
                not isinstance(theta, float)
                or not math.isfinite(theta)
                or (i == 0 and math.degrees(theta) < lo)
                or (i == 1 and math.degrees(theta) > hi)
            )
            if guarded:
                assert s.current <= max(0.0, base - env.guard_ramp) + 1e-9 or not s.on
        assert new.interventions == state.interventions + len(events)
        state = new


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(commands)
def test_apply_output_inside_envelope(command):
    safe, events = ENV.apply(command)
    assert ENV.contains(safe)
    assert within_literal_limits(safe), (command, safe)
    assert ENV.apply(safe) == (safe, ())  # idempotent: a safe command passes unchanged


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.tuples(commands, angles), max_size=12), st.booleans())
def test_step_output_inside_envelope(sequence, co):
    env = Envelope.from_subject(load_subject("healthy"), co_contraction=co)
    _check_step_sequence(env, sequence)


@pytest.mark.slow
@settings(max_examples=10_000, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.tuples(commands, angles), max_size=12), st.booleans())
def test_step_output_inside_envelope_10k(sequence, co):
    env = Envelope.from_subject(load_subject("healthy"), co_contraction=co)
    _check_step_sequence(env, sequence)


@pytest.mark.slow
@settings(max_examples=10_000, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(commands)
def test_apply_output_inside_envelope_10k(command):
    safe, _ = ENV.apply(command)
    assert ENV.contains(safe)
    assert within_literal_limits(safe), (command, safe)


@pytest.mark.parametrize(
    "stim, expected, event",
    [
        (Stim(250.0, 300.0, 40.0), Stim(100.0, 300.0, 40.0), "quadriceps:current_limit"),
        (Stim(100.0, 500.0, 40.0), Stim(100.0, 500.0, 40.0), None),
        (Stim(60.0, 900.0, 40.0), Stim(60.0, 500.0, 40.0), "quadriceps:pulse_width_limit"),
        (Stim(60.0, 10.0, 40.0), OFF, "quadriceps:pulse_width_below_min"),
        (Stim(60.0, 300.0, 400.0), Stim(60.0, 300.0, 100.0), "quadriceps:frequency_limit"),
        (Stim(-1.0, 300.0, 40.0), OFF, "quadriceps:negative"),
        (Stim(math.inf, 300.0, 40.0), OFF, "quadriceps:non_finite"),
        (Stim("60", 300.0, 40.0), OFF, "quadriceps:malformed"),
    ],
)
def test_apply_limits(stim, expected, event):
    env = Envelope.from_subject(load_subject("healthy"), max_charge=(60.0, 60.0))
    safe, events = env.apply((stim, OFF))
    assert safe[0] == expected
    assert events == ((event,) if event else ())


def test_charge_per_phase_lowers_the_current():
    env = Envelope.from_subject(load_subject("healthy"), max_charge=(30.0, 30.0))
    (q, _), events = env.apply((Stim(100.0, 500.0, 40.0), OFF))
    assert q.current * q.pulse_width * 1e-3 == pytest.approx(30.0)
    assert q.pulse_width == 500.0 and events == ("quadriceps:charge_limit",)


def test_co_contraction_keeps_the_stronger_unless_enabled():
    both = (Stim(30.0, 300.0, 40.0), Stim(60.0, 300.0, 40.0))
    assert ENV.apply(both) == ((OFF, both[1]), ("quadriceps:co_contraction",))
    env = Envelope.from_subject(load_subject("healthy"), co_contraction=True)
    assert env.apply(both) == (both, ())


def test_slew_limit_ramps_up_and_cuts_immediately():
    state, currents = ENV.reset(), []
    for _ in range(6):
        (q, _), state, _ = ENV.step(state, (Stim(90.0, 300.0, 40.0), OFF), theta=1.0)
        currents.append(q.current)
    assert currents == [20.0, 40.0, 60.0, 80.0, 90.0, 90.0]
    (q, _), state, events = ENV.step(state, (OFF, OFF), theta=1.0)
    assert q == OFF and events == ()  # switching off is never delayed
    assert state.counts["quadriceps:slew_limit"] == 4


@pytest.mark.parametrize("theta_deg, muscle", [(-3.0, 0), (148.0, 1)])
def test_angle_guard_ramps_off_the_muscle_driving_past_the_range(theta_deg, muscle):
    state = EnvelopeState(last=tuple(Stim(60.0, 300.0, 40.0) if i == muscle else OFF for i in range(2)))
    cmd = state.last
    currents = []
    for _ in range(8):
        safe, state, events = ENV.step(state, cmd, theta=math.radians(theta_deg))
        currents.append(safe[muscle].current)
        assert events == (f"{('quadriceps', 'hamstrings')[muscle]}:angle_guard",) or not cmd[muscle].on
    assert currents == [40.0, 20.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    # the antagonist, which brings the knee back into range, is not guarded
    other = tuple(Stim(40.0, 300.0, 40.0) if i != muscle else OFF for i in range(2))
    safe, state, events = ENV.step(ENV.reset(), other, theta=math.radians(theta_deg))
    assert safe[1 - muscle].on and not any("angle_guard" in e for e in events)


def test_unknown_angle_ramps_both_off():
    state = EnvelopeState(last=(Stim(60.0, 300.0, 40.0), OFF))
    safe, _, events = ENV.step(state, state.last, theta=math.nan)
    assert safe[0].current == 40.0 and events == ("quadriceps:angle_unknown",)


def test_angle_guard_looks_ahead_at_the_rate_of_change():
    cmd = (Stim(60.0, 300.0, 40.0), OFF)
    state = EnvelopeState(last=cmd, theta=math.radians(12.0))
    # at 10 deg but extending by 2 deg per period: past 0 deg within 10 periods
    safe, _, events = ENV.step(state, cmd, theta=math.radians(10.0))
    assert safe[0].current == 40.0 and events == ("quadriceps:angle_guard",)
    state = EnvelopeState(last=cmd, theta=math.radians(9.0))  # flexing: not guarded
    assert ENV.step(state, cmd, theta=math.radians(10.0))[0] == cmd


def test_step_is_pure():
    state = ENV.reset()
    a = ENV.step(state, (Stim(90.0, 300.0, 40.0), OFF), 1.0)
    b = ENV.step(state, (Stim(90.0, 300.0, 40.0), OFF), 1.0)
    assert a == b and state == ENV.reset() and dict(state.counts) == {}


@pytest.mark.parametrize(
    "options",
    [
        {"max_current": (math.nan, 10.0)},
        {"max_current_step": 0.0},
        {"angle_range_deg": (10.0, 5.0)},
        {"max_charge": (10.0,)},
    ],
)
def test_bad_configuration_is_rejected(options):
    base = {"max_current": (100.0, 100.0)}
    with pytest.raises(ValueError):
        Envelope(**{**base, **options})
