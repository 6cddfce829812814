"""Freshness, not arrival: a held sample is usable while young; every sample of a chunk is checked;
the angle must respond to stimulation (``sensor:unresponsive``)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from fesknee.control.base import Measurement
from fesknee.control.registry import make_controller
from fesknee.model.params import load_subject
from fesknee.model.stimulation import OFF, Stim, current_for
from fesknee.safety.envelope import Envelope
from fesknee.safety.response import ResponseCheck
from fesknee.safety.sensor import SensorConfig, SensorState, check_period
from fesknee.safety.supervisor import Supervisor, SupervisorConfig
from fesknee.simulation.simulate import simulate_closed_loop
from fesknee.simulation.virtual import VirtualDevice

S = load_subject("healthy")
ENV = Envelope.from_subject(S)
P = 0.01


class Seen:
    """A controller that records the angle and time stamp it is given, and stimulates a little."""

    name = "seen"

    def __init__(self):
        self.seen = []

    def reset(self, obs):
        return None

    def step(self, state, obs):
        self.seen.append((obs.t, obs.theta, obs.sample_time, obs.earlier))
        return (Stim(30.0, 300.0, 40.0), OFF), state, {"u": 0.1, "saturated": 0.0, "solver_ok": 1.0, "solve_time_ms": 0}


def drive(sup, periods):
    """Step ``sup`` over ``periods``: lists of (sample_time, theta) arriving in each period."""
    state, out = None, []
    for k, samples in enumerate(periods):
        t = k * P
        if samples:
            *earlier, (ts, th) = samples
            obs = Measurement(t, th, 1.0, period=P, sample_time=ts, earlier=tuple(earlier))
        else:
            obs = Measurement(t, math.nan, 1.0, period=P, sample_time=None)
        state = sup.reset(obs) if state is None else state
        cmd, state, info = sup.step(state, obs)
        out.append(info)
    return out


def test_a_sensor_slower_than_the_loop_is_held_not_a_fault():
    ctrl = Seen()
    sup = Supervisor(ctrl, ENV)
    # 40 Hz: a sample every 25 ms, the loop at 100 Hz: 1 or 2 periods without one, within 30 ms
    periods = [[(k * P, 1.0 + 0.001 * k)] if k % 5 in (0, 2) else [] for k in range(100)]
    info = drive(sup, periods)
    assert sum(i["fallback"] for i in info) == 0
    # the controller got the newest sample, held between samples (its own time stamp, no extrapolation)
    for t, theta, ts, earlier in ctrl.seen:
        k_last = max(k for k in range(int(round(t / P)) + 1) if k % 5 in (0, 2))
        assert (ts, theta, earlier) == (k_last * P, 1.0 + 0.001 * k_last, ())


def test_a_stale_stream_is_a_dropout_exactly_past_the_age_bound():
    sup = Supervisor(Seen(), ENV)
    periods = [[(k * P, 1.0)] for k in range(10)] + [[] for _ in range(10)]
    info = drive(sup, periods)
    first = next(k for k, i in enumerate(info) if "sensor:dropout" in i["events"])
    assert first == 9 + 4  # the last sample at 90 ms: 30 ms old at k = 12 is usable, 40 ms at k = 13 is not
    narrower = Supervisor(Seen(), ENV, SupervisorConfig(sensor=SensorConfig(max_sample_age_ms=15)))
    info = drive(narrower, periods)
    assert next(k for k, i in enumerate(info) if "sensor:dropout" in i["events"]) == 9 + 2


def test_a_chunk_is_read_whole_the_newest_drives_and_every_sample_is_checked():
    ctrl = Seen()
    sup = Supervisor(ctrl, ENV)
    chunk = [(0.000, 1.00), (0.0025, 1.01), (0.005, 1.02), (0.0075, 1.03)]
    drive(sup, [chunk])
    assert ctrl.seen[-1][1:3] == (1.03, 0.0075) and ctrl.seen[-1][3] == ()  # the newest, alone
    for bad, reason in (((0.0025, math.nan), "sensor:non_finite"), ((0.0025, 1.6), "sensor:jump")):
        info = drive(Supervisor(Seen(), ENV), [[chunk[0], bad, *chunk[2:]]])
        assert reason in info[0]["events"] and info[0]["fallback"] == 1.0
    info = drive(Supervisor(Seen(), ENV), [[chunk[0], (0.0, 1.0)]])  # a repeated stamp inside a chunk
    assert "sensor:stale_timestamp" in info[0]["events"]


@given(
    gaps=st.lists(st.integers(min_value=1, max_value=6), min_size=5, max_size=40),
    age_ms=st.sampled_from([15.0, 30.0, 45.0]),
)
def test_usable_exactly_while_the_newest_sample_is_young(gaps, age_ms):
    """Any arrival pattern: a period is a dropout iff its newest sample is older than the bound."""
    arrivals = set(np.cumsum(gaps).tolist())
    n = max(arrivals) + 8
    cfg = SensorConfig(max_sample_age_ms=age_ms)
    state = SensorState()
    for k in range(n):
        obs = Measurement(k * P, 1.0 + 1e-4 * k, 1.0, period=P, sample_time=k * P if k in arrivals else None)
        ok, state, reason, fresh = check_period(cfg, state, obs)
        last = max((a for a in arrivals if a <= k), default=None)
        young = last is not None and (k - last) * P <= age_ms / 1e3 + 1e-9
        assert ok == young and reason == ("" if young else "sensor:dropout") and fresh == (k in arrivals)


def test_frozen_values_with_fresh_time_stamps_latch():
    sup = Supervisor(Seen(), ENV, SupervisorConfig(sensor=SensorConfig(max_frozen_s=0.25)))
    periods = [[(k * P, 1.0 + 0.001 * k)] for k in range(20)] + [[(k * P, 1.0 + 0.001 * 19)] for k in range(20, 80)]
    info = drive(sup, periods)
    first = next(k for k, i in enumerate(info) if "sensor:frozen" in i["events"])
    assert first == 19 + 25  # the value stood from k = 19: 250 ms later
    assert "supervisor:latched" in info[first]["events"]
    assert all(i["fallback"] == 1.0 for i in info[first:])


def _motion_after_rise(subject, channel: int, base: float, fitness: float) -> tuple[float, float]:
    """(knee angle at the base recruitment [deg], its range in the 0.5 s after a 0.25 rise [deg])."""
    muscles = {
        m: getattr(subject, m).model_copy(update={"max_force": getattr(subject, m).max_force * fitness})
        for m in ("quadriceps", "hamstrings")
    }
    plant = subject.model_copy(update=muscles)
    m = muscles["quadriceps" if channel == 0 else "hamstrings"]

    def cmd(a):
        s = Stim(float(current_for(min(a, 1.0), 300.0, m)), 300.0, 40.0) if a > 0 else OFF
        return (s, OFF) if channel == 0 else (OFF, s)

    dev = VirtualDevice(plant, theta0_deg=90.0)
    dev.send(cmd(base), 0.0)
    t = 3.0
    theta0 = math.degrees(dev.read(t).theta)  # settled
    dev.send(cmd(base + 0.25), t)
    thetas = [theta0] + [math.degrees(dev.read(t + 0.01 * (k + 1)).theta) for k in range(50)]
    return theta0, max(thetas) - min(thetas)


def test_the_models_response_to_the_rule_s_rise_is_far_above_its_threshold(subjects):
    """The rule's premise, from the chapter's model: a 0.25 recruitment rise held 0.5 s moves the
    knee by more than 5x ``min_motion_deg``, from rest and from held angles inside the envelope's
    guard range, on every subject, at full fitness and at the fatigue model's lowest."""
    check = ResponseCheck.from_subject(S)
    lo, hi = ENV.angle_range_deg
    smallest = math.inf
    for subject in subjects.values():
        mu_min = subject.fatigue.min_fitness if subject.fatigue is not None else 0.16
        for channel in (0, 1):
            for base in (0.0, 0.3, 0.6):
                for fitness in (1.0, mu_min):
                    theta0, motion = _motion_after_rise(subject, channel, base, fitness)
                    if lo <= theta0 <= hi:  # outside, the envelope's guard stops that muscle
                        smallest = min(smallest, motion)
    assert smallest > 5 * check.min_motion_deg, smallest


def test_an_angle_that_does_not_respond_latches_and_a_healthy_knee_never_trips():
    cfg = SupervisorConfig(response=ResponseCheck.from_subject(S))
    sup = Supervisor(make_controller("pid", S), ENV, cfg)
    rng = np.random.default_rng(1)
    state, currents, events = None, [], []
    for k in range(400):  # a goniometer lying on the table: noise around 90 deg, the reference 45 deg
        obs = Measurement(
            k * P, math.radians(90 + 0.2 * rng.standard_normal()), math.radians(45), period=P, sample_time=k * P
        )
        state = sup.reset(obs) if state is None else state
        cmd, state, info = sup.step(state, obs)
        currents.append(cmd[0].current)
        events += [(k, e) for e in info["events"]]
    fired = [k for k, e in events if e == "sensor:unresponsive"]
    assert fired and fired[0] * P < 2.0 and (fired[0], "supervisor:latched") in events
    assert currents[-1] == 0.0 and max(currents) < ENV.max_current[0]
    for name in ("healthy", "paraplegic1", "paraplegic2"):  # big steps: rises past the rule's 0.25, and movement
        plant = load_subject(name)
        check = ResponseCheck.from_subject(plant)
        ref = lambda t: math.radians(90.0 if t < 0.5 else 15.0 if t < 3.0 else 135.0 if t < 5.0 else 60.0)  # noqa: E731
        run = simulate_closed_loop(
            plant,
            make_controller("pid", plant),
            ref,
            6.0,
            safety="supervised",
            supervisor=SupervisorConfig(response=check),
            noise_deg=0.2,
        )
        assert not any(e in ("sensor:unresponsive", "supervisor:latched") for _, e in run.events), name
        a = np.array([check.recruitments((Stim(*q), Stim(*h))) for q, h in run.result.stim])
        rise = max((a[k - 50 : k + 1].min(0) - a[k - 150 : k + 1].min(0)).max() for k in range(150, len(a)))
        assert rise > check.min_rise  # the rule was probed: only the knee's movement kept it quiet


@pytest.mark.parametrize("bad", [math.nan, 1e9])
def test_response_check_ignores_what_it_cannot_read(bad):
    check = ResponseCheck.from_subject(S)
    assert check.recruitments((Stim(bad, 300.0, 40.0), None)) in ((0.0, 0.0), (1.0, 0.0))
