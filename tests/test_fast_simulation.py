"""The fast full-model integrator: validated against the adaptive reference, backends agree."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fesknee.model.params import load_subject
from fesknee.model.stimulation import OFF, Stim
from fesknee.simulation import integrate
from fesknee.simulation.plant import PlantState, advance, initial_state, muscle_timing, step_schedule
from fesknee.simulation.simulate import simulate_closed_loop


def _commands(n, seed=3):
    """Random stimulation per 10 ms sample: quadriceps mostly on, hamstrings sometimes, frequencies vary."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        q = (
            Stim(60.0, float(150 + 300 * rng.random()), float(rng.choice([25.0, 40.0, 50.0])))
            if rng.random() < 0.7
            else OFF
        )
        h = Stim(40.0, 300.0, 33.0) if rng.random() < 0.15 else OFF
        out.append((q, h))
    return out


def _run(subject, commands, method, theta0=None):
    st = initial_state(np.radians(90) if theta0 is None else theta0)
    p = subject.vector()
    xs = [st.x]
    for k, c in enumerate(commands):
        st = advance(st, c, 0.01 * (k + 1), subject, method=method, p=p)
        xs.append(st.x)
    return np.array(xs), st


@pytest.fixture(scope="module")
def random_runs(healthy):
    cmds = _commands(150)
    return _run(healthy, cmds, "rk4"), _run(healthy, cmds, "reference")


def test_rk4_matches_reference_within_0_1_deg(random_runs):
    (fast, st_f), (ref, st_r) = random_runs
    err = np.degrees(np.abs(fast[:, 4] - ref[:, 4]))
    assert err.max() < 0.1, err.max()
    np.testing.assert_allclose(fast[:, 2], ref[:, 2], rtol=0, atol=0.5)  # quadriceps force [N]
    assert st_f.quad == st_r.quad and st_f.ham == st_r.ham


def test_closed_loop_rk4_matches_reference(healthy):
    from fesknee.control.registry import make_controller

    c = make_controller("pid", healthy)
    runs = [simulate_closed_loop(healthy, c, lambda t: np.radians(45.0), 1.5, method=m) for m in ("rk4", "reference")]
    err = np.abs(runs[0].result.theta_deg - runs[1].result.theta_deg)
    assert err.max() < 0.1


def test_virtual_machine_backend_agrees(healthy, monkeypatch, random_runs):
    (fast, _), _ = random_runs
    monkeypatch.setenv("FESKNEE_CODEGEN", "0")
    monkeypatch.setattr(integrate, "_BACKEND", {})
    assert integrate.backend() == "casadi-vm"
    vm, _ = _run(healthy, _commands(150), "rk4")
    np.testing.assert_allclose(vm, fast, rtol=1e-10, atol=1e-9)


def test_integrate_segment_is_one_call_and_matches_reference(healthy):
    p = healthy.vector()
    x0 = [50.0, 0.0, 40.0, 0.0, 1.0, -0.5]
    u = [20.0, 0.4, -5.0, 0.0, 1.0]
    a = integrate.integrate_segment(x0, u, p, 0.023)
    b = integrate.integrate_segment(x0, u, p, 0.023, method="reference")
    np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-6)
    np.testing.assert_array_equal(integrate.integrate_segment(x0, u, p, 0.0), x0)
    with pytest.raises(ValueError, match="unknown integration method"):
        integrate.integrate_segment(x0, u, p, 0.01, method="euler")


def test_schedule_splits_at_pulse_and_window_edges():
    q = load_subject("healthy-v0").quadriceps  # the box input: a window of 20 ms after each pulse
    timing = (muscle_timing(q),) * 2
    s = step_schedule(0.05, (-math.inf, -math.inf), (0.025, None), timing, 0.002)
    # pulses at 0 and 25 ms, windows end at 20 and 45 ms
    assert s.segments == (0.0, 0.02, 0.025, 0.045, 0.05)
    assert s.last_pulse[0] == pytest.approx(0.025) and s.last_pulse[1] is None
    assert np.all(s.h <= 0.002 + 1e-15) and s.h.sum() == pytest.approx(0.05)
    assert set(s.u_ch[:, 0]) == {q.contraction_rate, -q.relaxation_rate}
    assert not s.h.flags.writeable
    # cached: the same object for the same arguments
    assert step_schedule(0.05, (-math.inf, -math.inf), (0.025, None), timing, 0.002) is s


def test_advance_is_pure_and_checks_time(healthy):
    st = initial_state(np.radians(80))
    x = st.x.copy()
    new = advance(st, (Stim(60, 300, 40), OFF), 0.01, healthy)
    np.testing.assert_array_equal(st.x, x)
    assert new.t == 0.01 and new.quad.last_pulse == 0.0
    assert isinstance(new, PlantState)
    with pytest.raises(ValueError, match="before"):
        advance(new, (OFF, OFF), 0.0, healthy)
    with pytest.raises(ValueError, match="unknown integration method"):
        advance(st, (OFF, OFF), 0.01, healthy, method="euler")
