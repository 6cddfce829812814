"""Batched steps of ``mpc``, ``pp``, ``pp-classic`` and ``nmpc`` in closed loop: plant i's numbers are the
scalar step's to 1e-9, whatever N and whichever batch plant i ran in.

Each plant is the full model (its own mass and inertia) driven through its own reference (steps to
different angles, a stretch without reference), with missing samples and seeded angle noise; the loop
is written here with :func:`fesknee.simulation.plant.advance` so that the check does not depend on the
simulator's batching.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from fesknee.control.base import Observation, ObservationBatch
from fesknee.control.registry import make_controller
from fesknee.model.knee import param_vector
from fesknee.model.stimulation import Stim
from fesknee.simulation.plant import advance, initial_state

PERIOD = 0.01
STEPS = 220
CONTROLLERS = [
    ("mpc-q", {}),
    ("mpc-q", {"qp_solver": "osqp"}),
    ("pp-q", {}),
    ("pp-classic", {}),
    ("nmpc-q", {}),
    ("mpc", {}),
    ("mpc", {"qp_solver": "osqp"}),
    ("pp", {}),
    ("nmpc", {}),
]
COMPARED = ("alpha", "u", "saturated", "solver_ok", "disturbance_Nm", "slack_rad", "relinearized", "feedforward")


def _plants(healthy, n):
    f = np.linspace(0.85, 1.2, n)
    return [healthy.with_scaled({"m": float(a), "I": float(2.05 - a)}) for a in f]


def _reference(i: int, t: float) -> float:
    """Plant i: rest, a step to its own angle, a stretch without reference, another step."""
    if t < 0.3:
        return math.radians(90.0)
    if t < 1.2:
        return math.radians(40.0 + 7.0 * i)
    if t < 1.4:
        return float("nan")
    return math.radians(65.0 - 4.0 * i)


def _measure(i: int, k: int, theta: float, rng) -> float:
    noise = math.radians(0.1) * rng.standard_normal()
    return float("nan") if (k + i) % 37 == 5 else theta + noise


def _scalar(ctrl, plant, i):
    p = param_vector(plant)
    rng = np.random.default_rng(100 + i)
    x = initial_state(math.radians(90.0))
    state, out = None, []
    for k in range(STEPS):
        t = k * PERIOD
        obs = Observation(t, _measure(i, k, float(x.x[4]), rng), _reference(i, t), 0.0, PERIOD)
        state = ctrl.reset(obs) if state is None else state
        cmd, state, info = ctrl.step(state, obs)
        out.append(([[c.current, c.pulse_width, c.frequency] for c in cmd], info))
        x = advance(x, cmd, (k + 1) * PERIOD, plant, p=p)
    return out


def _batched(ctrl, plants, ids):
    ps = [param_vector(pl) for pl in plants]
    rngs = [np.random.default_rng(100 + i) for i in ids]
    xs = [initial_state(math.radians(90.0)) for _ in plants]
    state, out = None, []
    for k in range(STEPS):
        t = k * PERIOD
        theta = np.array([_measure(i, k, float(x.x[4]), r) for i, x, r in zip(ids, xs, rngs, strict=True)])
        ref = np.array([_reference(i, t) for i in ids])
        obs = ObservationBatch(t, theta, ref, np.zeros(len(ids)), PERIOD)
        state = ctrl.reset_batch(obs) if state is None else state
        cmds, state, info = ctrl.step_batch(state, obs)
        assert cmds.shape == (len(ids), 2, 3)
        assert all(np.shape(v) == (len(ids),) for v in info.values())
        out.append((cmds.copy(), {key: np.asarray(v).copy() for key, v in info.items()}))
        for j, pl in enumerate(plants):
            cmd = (Stim(*cmds[j, 0]), Stim(*cmds[j, 1]))
            xs[j] = advance(xs[j], cmd, (k + 1) * PERIOD, pl, p=ps[j])
    return out


@pytest.mark.parametrize(
    "name, options", CONTROLLERS, ids=[n + "".join(f"-{v}" for v in o.values()) for n, o in CONTROLLERS]
)
def test_batched_closed_loop_equals_scalar_runs_whatever_n(healthy, name, options):
    ctrl = make_controller(name, healthy, **options)
    n = 4
    plants = _plants(healthy, n)
    scalar = [_scalar(ctrl, plants[i], i) for i in range(n)]
    full = _batched(ctrl, plants, list(range(n)))
    sub_ids = [3, 1]
    sub = _batched(ctrl, [plants[i] for i in sub_ids], sub_ids)  # another N, another order
    moved = False
    for k in range(STEPS):
        for i in range(n):
            cmd_s, info_s = scalar[i][k]
            np.testing.assert_allclose(full[0 + k][0][i], cmd_s, rtol=0, atol=1e-9, err_msg=f"plant {i}, sample {k}")
            for key in COMPARED:
                if key in info_s:
                    np.testing.assert_allclose(full[k][1][key][i], info_s[key], rtol=0, atol=1e-9, err_msg=key)
            moved |= cmd_s[0][0] > 0
        for j, i in enumerate(sub_ids):
            np.testing.assert_allclose(sub[k][0][j], scalar[i][k][0], rtol=0, atol=1e-9)
    assert moved  # the run did stimulate (the comparison is not of zeros)
    # different plants, different commands: the batch does not just repeat plant 0
    assert not np.allclose(full[150][0][0], full[150][0][2])


def test_batched_mpc_solves_every_qp_and_reports_per_plant_timings(healthy):
    ctrl = make_controller("mpc-q", healthy)
    out = _batched(ctrl, _plants(healthy, 3), [0, 1, 2])
    ok = np.array([o[1]["solver_ok"] for o in out])
    assert np.all(ok == 1.0)
    solve = np.array([o[1]["solve_time_ms"] for o in out])
    assert np.all(np.isfinite(solve)) and np.all(solve >= 0.0)
