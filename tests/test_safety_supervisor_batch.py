"""The batched supervisor: run i of a batch is the scalar supervisor on run i alone, faults included."""

from __future__ import annotations

import numpy as np
import pytest

from fesknee.control.registry import make_controller
from fesknee.safety.sensor import SensorConfig
from fesknee.safety.supervisor import SupervisorConfig
from fesknee.simulation.simulate import simulate_batch, simulate_closed_loop
from fesknee.studies.fault_matrix import SIMULATED_KINDS


def ref(t):
    return np.radians(90.0 if t < 0.3 else 45.0 if t < 1.2 else 100.0)


@pytest.fixture(scope="module")
def plants(healthy):
    f = [0.8, 1.0, 1.2]
    return [healthy.with_scaled({"m": a, "I": 2 - a}) for a in f]


def _same(batch, i, single):
    """Equal to rounding (a vectorised controller sums in another order: 1e-9, the issue's bound)."""
    np.testing.assert_allclose(batch.stim[i], single.result.stim, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(batch.states[i], single.result.states, rtol=1e-9, atol=1e-9)
    assert batch.run(i).events == single.events
    for k, v in single.info.items():
        if k.endswith("time_ms"):
            continue
        np.testing.assert_allclose(batch.info[k][i], v, rtol=1e-9, atol=1e-9, err_msg=k)


@pytest.mark.parametrize("fault", [None, *SIMULATED_KINDS])
def test_batched_supervisor_equals_scalar_under_every_fault(healthy, plants, fault):
    faults = [] if fault is None else [f"{fault}@0.5:0.3"]
    c = make_controller("pid", healthy)
    kw = dict(safety="supervised", faults=faults, noise_deg=0.2)
    b = simulate_batch(plants, c, ref, 2.0, seeds=[3, 4, 5], **kw)
    for i, pl in enumerate(plants):
        _same(b, i, simulate_closed_loop(pl, c, ref, 2.0, seed=[3, 4, 5][i], **kw))


def test_batched_supervisor_with_latch_frozen_check_and_lasting_fault(healthy, plants):
    cfg = SupervisorConfig(sensor=SensorConfig(max_frozen_s=0.05), latch=False, max_fault_onsets=2)
    c = make_controller("pid", healthy)
    kw = dict(
        safety="supervised", supervisor=cfg, faults=["sensor-spike@0.4:0.05", "sensor-nan@0.8:0.05", "sensor-stuck@1.2"]
    )
    b = simulate_batch(plants, c, ref, 2.0, **kw)
    for i, pl in enumerate(plants):
        single = simulate_closed_loop(pl, c, ref, 2.0, **kw)
        _same(b, i, single)
    assert any(e == "supervisor:latched" for _, e in single.events)


def test_batched_supervisor_angle_guard_and_slew(healthy, plants):
    """A reference past the guard range: the guard and the slew limit act, identically."""
    c = make_controller("pid", healthy)
    far = lambda t: np.radians(-20.0 if t > 0.2 else 90.0)  # noqa: E731
    b = simulate_batch(plants, c, far, 1.5, safety="supervised")
    kinds = set()
    for i, pl in enumerate(plants):
        single = simulate_closed_loop(pl, c, far, 1.5, safety="supervised")
        _same(b, i, single)
        kinds |= {e for _, e in single.events}
    assert "quadriceps:slew_limit" in kinds


@pytest.mark.parametrize("name", ["mpc", "pp", "hosm"])
def test_batched_supervisor_other_controllers(healthy, plants, name):
    c = make_controller(name, healthy)
    kw = dict(safety="supervised", faults=["sensor-dropout@0.6:0.2"], noise_deg=0.1)
    b = simulate_batch(plants, c, ref, 1.5, seeds=[1, 2, 3], **kw)
    for i, pl in enumerate(plants):
        _same(b, i, simulate_closed_loop(pl, c, ref, 1.5, seed=[1, 2, 3][i], **kw))


def test_batched_supervisor_with_the_response_check_and_a_held_dropout(healthy, plants):
    """The response window and the freshness rule (a 20 ms dropout is held, a 0.3 s one is not)."""
    from fesknee.safety.response import ResponseCheck

    cfg = SupervisorConfig(response=ResponseCheck.from_subject(healthy))
    c = make_controller("pid", healthy)
    kw = dict(safety="supervised", supervisor=cfg, faults=["sensor-dropout@0.4:0.02", "sensor-dropout@0.9:0.3"])
    b = simulate_batch(plants, c, ref, 1.6, **kw)
    for i, pl in enumerate(plants):
        single = simulate_closed_loop(pl, c, ref, 1.6, **kw)
        _same(b, i, single)
    dropouts = [t for t, e in single.events if e == "sensor:dropout"]
    assert dropouts and min(dropouts) >= 0.9
