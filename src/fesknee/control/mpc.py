"""Linear MPC of the knee angle with the quadriceps (Section 4), QP solved by OSQP.

Model. The reduced model (Eq. 29, our convention) linearised at rest at an
operating angle and discretised with a zero-order hold at Ts = 0.01 s, on the
states (F, θ, ω) (see :mod:`fesknee.control.estimator` for why K is dropped),
input alpha, plus the estimator's disturbance torque d.

Estimation. Only the angle is measured: a steady-state Kalman filter with a
disturbance state (:func:`~fesknee.control.estimator.kalman_gain`) gives
(F, θ, ω) and d. The target (x_s, alpha_s) is the steady state of the linear
model *with* d at θ = θ_d, so that the tracking is offset-free under model
mismatch (zero steady-state error while alpha_s is inside [0, 1]). A reference
the quadriceps cannot hold (past the passive rest angle, such as the 90 deg
rest) is aimed at the nearest holdable angle instead (the passive rest): alpha
would sit at 0 either way, and aiming exactly at the 90 deg output bound made
the QP degenerate (up to OSQP's 4000-iteration limit with angle noise).

Problem (Eq. 27-28), at every sample, in the recruitments
U = (alpha_0 ... alpha_{Hu-1}) -- the input is held at alpha_{Hu-1} from Hu to
Hp -- and one slack s >= 0::

    min  sum_{i=1}^{Hp-1} |x_i - x_s|_Q^2 + |x_Hp - x_s|_P^2
         + sum_{i=0}^{Hp-1} r (alpha_i - alpha_s)^2 + sum_{i=0}^{Hu-1} r_d (alpha_i - alpha_{i-1})^2
         + rho_1 s + rho_2 s^2
    s.t. 0 <= alpha_i <= 1                       (hard input constraint)
         0 deg - s <= θ_i <= 90 deg + s, i = 3..Hp (soft output constraint)

with Q = diag(0, q_theta, q_omega) on (F, θ, ω), alpha_{-1} the previous
command, and the terminal weight P the solution of the discrete Riccati
equation of (A, B, Q, r) (the infinite-horizon cost of the unconstrained LQ
controller). The slack keeps the QP feasible whatever the state (exact penalty:
rho_1 is large, so the output constraint holds whenever it can). The output
constraint starts at the third predicted sample (``constraint_start``): alpha
acts on θ through the force and the rate (relative degree 3), so θ_1 and θ_2
are all but fixed by the current state and constraining them only forces the
slack (and, at the 90 deg start, a degenerate QP). The output constraint is
imposed while the reference is one the quadriceps can hold: at the 90 deg rest
reference, which lies beyond the passive rest angle, the only action the
quadriceps has -- extending -- moves away from the reference, and with angle
noise around 90 deg the exact penalty made the MPC kick alpha to about 0.75 at
rest (and OSQP hit its iteration limit). The QP is kept
in its sparse form -- the predicted states are variables and the model is an
equality constraint (3 Hp + Hu + 1 = 101 variables, 161 constraints with the
defaults) -- because OSQP (ADMM) converged slowly on the condensed form, whose
30 angle rows are nearly parallel and nearly active at the 90 deg rest
reference (thousands of iterations; the sparse form needs tens to hundreds).

Weights (defaults; θ in rad, alpha in [0, 1]): q_theta = 20, q_omega = 1,
r = 50, r_d = 50, rho_1 = 1e4, rho_2 = 1e6. The angle weight sets the speed; the
rate weight q_omega adds the damping the plant lacks (F_v ≈ 0.08 N m s/rad); r
keeps alpha near its steady-state value alpha_s and r_d keeps it from
chattering against the 17 1/s force lag and the angle noise. They were chosen
among about twenty combinations (q_theta 20 or 50, q_omega 1 to 5, r 1 to 50,
r_d 20 to 100) on generic criteria -- worst settling time and overshoot over
``extension-45``, ``mpc-steps`` and the two symmetric ``robustness`` cases --
not on the chapter's claims. With small r the optimum is a short kick of
alpha ≈ 0.4 and a ballistic swing of the lightly damped shank, fast on the
nominal plant but 20-65 deg of overshoot when the plant is lighter than the
model; r = 50 brings that to 18 deg, and no weighting tried removes it (a
reference trajectory of 0.15-0.3 s did not either). The Kalman filter's disturbance
random walk (0.1 N m per sample) puts the disturbance pole near -13 1/s, next to
the pole-placement observer's -12.
See ``docs/control-mpc-pp.md`` for the figures obtained with them.

Re-linearisation. The controller's state remembers the reference it last saw.
When the reference changes (by more than 1e-9 rad, i.e. at every step of a
piecewise-constant reference, and at the first sample), the model is
linearised again at the equilibrium of the new reference -- the reference
clipped to the angles the quadriceps can hold at rest
(:func:`~fesknee.control.estimator.holdable_range`; the 90 deg rest reference
is linearised at the passive rest angle, alpha = 0) -- and the terminal
weight, the Kalman gain, the target map and the QP matrices are rebuilt from
it. Between reference changes the linearisation is fixed (the chapter's
"controller parameters calculated offline"). The estimate is kept in absolute
units, so it carries over unchanged.

Determinism. Each linearisation's QP matrices and its OSQP solver object are
memoised in the design (a pure cache: what is cached depends only on the
operating angle). Every solve then starts from the same solver data: the
vectors q, l, u are rewritten, rho is reset to its initial value (OSQP adapts
it during a solve) and the iterate is warm-started from the primal and dual
solution carried in the controller's state (zeros after ``reset``). OSQP's
automatic rho-update interval depends on timings, so a fixed interval is set.
The command is therefore a pure function of (state, obs).

``info`` records per step: ``alpha`` (applied), ``saturated`` (the first move
is at the upper bound alpha = 1: full recruitment, the saturation the chapter
speaks of, and the same meaning as |v| >= 1 for the signed PID),
``saturated_lower`` (the first move is held at alpha = 0 by its bound: the
optimum would need a flexing muscle, as at the 90 deg rest reference),
``solve_time_ms`` (wall time of the QP solve, OSQP update + solve),
``solve_cpu_ms`` (the same in process CPU time, less sensitive to a loaded machine),
``step_time_ms`` (the whole step, including a re-linearisation: about 5 ms of
CPU with single-threaded BLAS, several times more when a multi-threaded
OpenBLAS competes for a loaded machine -- set ``OPENBLAS_NUM_THREADS=1`` for
real-time use),
``qp_iterations``, ``qp_status`` (OSQP's code, 1 = solved; 1 also when no QP
is needed because there is no reference, and nothing is stimulated), ``slack`` [rad],
``disturbance`` [N m] (d̂) and ``relinearized``.

Examples
--------
>>> import numpy as np
>>> from fesknee.model.params import load_subject
>>> from fesknee.control.base import Observation
>>> c = design(load_subject("healthy"))
>>> c.name, c.horizon, c.control_horizon
('mpc', 30, 10)
>>> obs = Observation(t=0.0, theta=np.radians(90), theta_ref=np.radians(45))
>>> (q, h), state, info = c.step(c.reset(obs), obs)
>>> q.current, 0 <= info["alpha"] <= 1, h.on
(60.0, True, False)
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import osqp
import scipy.linalg as sla
import scipy.sparse as sp

from ..model.params import Subject
from ..model.stimulation import OFF
from .actuation import MIN_ALPHA, Actuation, signed_to_command
from .base import Observation
from .estimator import (
    EstimatorState,
    LinearModel,
    correct,
    holdable_range,
    initial_estimate,
    kalman_gain,
    linear_model,
    memoised,
    operating_angle,
    predict,
)

__all__ = ["MPC", "MPCState", "design"]

"""Linearisations kept in memory per design (evicted ones are rebuilt identically)."""


@dataclass(frozen=True)
class MPCState:
    """The MPC's state: estimate, last command, linearisation in use, warm start.

    Attributes
    ----------
    estimate : the estimator's prediction x̂(k|k-1), d̂
    alpha_prev : the command applied at the previous sample
    theta_ref : the reference the linearisation was made for [rad] (None before the first step)
    theta_op : the operating angle of the linearisation [rad]
    warm_x, warm_y : OSQP primal and dual warm start (None: cold start)
    """

    estimate: EstimatorState
    alpha_prev: float
    theta_ref: float | None
    theta_op: float
    warm_x: tuple | None = None
    warm_y: tuple | None = None


@dataclass(frozen=True, eq=False)
class _Linear:
    """Everything built from one linearisation: model, Kalman gain, target map, QP solver."""

    lin: LinearModel
    M: np.ndarray  # Kalman gain
    target: np.ndarray  # (x_s - x_op, alpha_s - alpha_op) from (-E d, θ_d - θ_op)
    solver: osqp.OSQP
    nx: int  # number of predicted-state variables (3 Hp)
    m: int  # number of constraints


@dataclass(frozen=True, eq=False)
class MPC:
    """A linear MPC design (see the module docstring). Build it with :func:`design`."""

    name: str
    model: Subject
    horizon: int
    control_horizon: int
    period: float
    q_theta: float
    q_omega: float
    r: float
    r_delta: float
    slack_linear: float
    slack_quadratic: float
    theta_min: float
    theta_max: float
    constraint_start: int
    frequency: float
    sv: str
    kalman: dict
    osqp_settings: dict
    actuation: Actuation
    holdable: tuple[float, float]
    _cache: dict = field(default_factory=dict, repr=False, compare=False)

    # --- design for one operating angle -------------------------------------------------------
    def linearization(self, theta_op: float) -> _Linear:
        """The memoised design at the operating angle ``theta_op`` [rad]."""
        return memoised(self._cache, float(theta_op), self._build)

    def _build(self, theta_op: float) -> _Linear:
        lin = linear_model(self.model, theta_op, self.period, self.frequency, self.sv)
        A, B = lin.A, lin.B
        n, Hp, Hu = 3, self.horizon, self.control_horizon
        Q = np.diag([0.0, self.q_theta, self.q_omega])
        P = sla.solve_discrete_are(A, B[:, None], Q, np.array([[self.r]]))
        nx, nz = Hp * n, Hp * n + Hu + 1
        # cost 1/2 z' P z + q' z, z = (x̃_1..x̃_Hp, alpha_0..alpha_{Hu-1}, s), x̃ = x - x_s
        # (assembled densely: the QP is small, and scipy.sparse assembly cost more than the rest)
        D = np.eye(Hu) - np.eye(Hu, k=-1)
        Pd = np.zeros((nz, nz))
        for i in range(Hp):
            Pd[i * n : (i + 1) * n, i * n : (i + 1) * n] = Q if i < Hp - 1 else P
        Pd[nx : nx + Hu, nx : nx + Hu] = self.r * np.diag(_held_weights(Hp, Hu)) + self.r_delta * D.T @ D
        Pd[-1, -1] = self.slack_quadratic
        Pd *= 2.0
        # dynamics: x̃_{i+1} - A x̃_i - B alpha_{j(i)} = -B alpha_s (i = 0: right side A x̃_0 - B alpha_s)
        m = nx + Hu + 1 + 2 * Hp
        Ad = np.zeros((m, nz))
        for i in range(Hp):
            rows = slice(i * n, (i + 1) * n)
            Ad[rows, rows] = np.eye(n)
            if i > 0:
                Ad[rows, (i - 1) * n : i * n] = -A
            Ad[rows, nx + min(i, Hu - 1)] = -B
        Ad[nx : nx + Hu, nx : nx + Hu] = np.eye(Hu)  # 0 <= alpha <= 1
        Ad[nx + Hu, -1] = 1.0  # s >= 0
        for i in range(Hp):
            Ad[nx + Hu + 1 + i, i * n + 1], Ad[nx + Hu + 1 + i, -1] = 1.0, -1.0  # θ̃ - s <= θmax - θ_d
            Ad[nx + Hu + 1 + Hp + i, i * n + 1], Ad[nx + Hu + 1 + Hp + i, -1] = 1.0, 1.0  # θ̃ + s >= θmin - θ_d
        P_qp = sp.csc_matrix(np.triu(Pd))
        A_qp = sp.csc_matrix(Ad)
        # target: [[A - I, B], [C, 0]] [dx; dalpha] = [-E d; θ_d - θ_op]
        Mt = np.zeros((4, 4))
        Mt[:3, :3], Mt[:3, 3], Mt[3, :3] = A - np.eye(3), B, lin.C
        target = np.linalg.inv(Mt)
        solver = osqp.OSQP()
        solver.setup(
            P=P_qp, q=np.zeros(nz), A=A_qp, l=-np.inf * np.ones(m), u=np.inf * np.ones(m), **self.osqp_settings
        )
        M = kalman_gain(lin, **{"disturbance_sd": 0.1, **self.kalman})
        return _Linear(lin, M, target, solver, nx, m)

    # --- protocol ---------------------------------------------------------------------------
    def reset(self, obs: Observation) -> MPCState:
        """Start again: estimate at rest at the measured angle, no warm start."""
        lin = self.linearization(operating_angle(obs.theta_ref, self.holdable)).lin
        return MPCState(initial_estimate(lin, obs.theta), 0.0, None, lin.theta_op)

    def step(self, state: MPCState, obs: Observation):
        """One sample: estimate, (re-linearise), solve the QP, apply the first move."""
        t0 = time.perf_counter()
        Hp, Hu = self.horizon, self.control_horizon
        if not np.isfinite(obs.theta_ref):  # no reference: stimulate nothing
            L = self.linearization(state.theta_op)
            x, d, _ = correct(L.lin, L.M, state.estimate, obs.theta)
            new = MPCState(predict(L.lin, x, d, 0.0), 0.0, state.theta_ref, state.theta_op)
            return (
                (OFF, OFF),
                new,
                {
                    "alpha": 0.0,
                    "saturated": 0.0,
                    "saturated_lower": 0.0,
                    "u": 0.0,
                    "solver_ok": 1.0,
                    "solve_time_ms": 0.0,
                    "step_time_ms": 0.0,
                    "qp_iterations": 0.0,
                    "slack_rad": 0.0,
                    "disturbance_Nm": d,
                    "relinearized": 0.0,
                },
            )
        relin = state.theta_ref is None or not abs(obs.theta_ref - state.theta_ref) <= 1e-9
        theta_op = operating_angle(obs.theta_ref, self.holdable) if relin else state.theta_op
        L = self.linearization(theta_op)
        lin = L.lin
        x, d, innovation = correct(lin, L.M, state.estimate, obs.theta)
        # target steady state with the disturbance
        theta_target = float(np.clip(obs.theta_ref, *self.holdable))
        sol = L.target @ np.array([*(-lin.E * d), theta_target - lin.theta_op])
        x_s = lin.x_op + sol[:3]
        alpha_s = lin.alpha_op + sol[3]
        nx, n = L.nx, 3
        q = np.zeros(nx + Hu + 1)
        q[nx : nx + Hu] = -2.0 * self.r * alpha_s * _held_weights(Hp, Hu)
        q[nx] -= 2.0 * self.r_delta * state.alpha_prev
        q[-1] = self.slack_linear
        beq = np.tile(-lin.B * alpha_s, Hp)
        beq[:n] += lin.A @ (x - x_s)
        inf = np.inf
        holdable = self.holdable[0] <= obs.theta_ref <= self.holdable[1]
        window = (np.arange(1, Hp + 1) >= self.constraint_start) & holdable
        lo = np.concatenate(
            [beq, np.zeros(Hu), [0.0], -inf * np.ones(Hp), np.where(window, self.theta_min - theta_target, -inf)]
        )
        hi = np.concatenate(
            [beq, np.ones(Hu), [inf], np.where(window, self.theta_max - theta_target, inf), inf * np.ones(Hp)]
        )
        ts, tc = time.perf_counter(), time.process_time()
        S = L.solver
        S.update(q=q, l=lo, u=hi)
        S.update_settings(rho=self.osqp_settings.get("rho", 0.1))
        m = len(lo)
        wx = np.asarray(state.warm_x) if state.warm_x is not None else np.zeros(nx + Hu + 1)
        wy = np.asarray(state.warm_y) if state.warm_y is not None else np.zeros(m)
        S.warm_start(x=wx, y=wy)
        res = S.solve(raise_error=False)
        solve_ms = (time.perf_counter() - ts) * 1e3
        solve_cpu = (time.process_time() - tc) * 1e3
        z = np.asarray(res.x, dtype=float)
        status = int(res.info.status_val)
        if not np.all(np.isfinite(z)):  # never happens with the slack; be safe
            z = np.concatenate([np.zeros(nx), np.full(Hu, np.clip(alpha_s, 0, 1)), [0.0]])
        y = np.asarray(res.y, dtype=float)
        U = z[nx : nx + Hu]
        alpha = float(np.clip(U[0], 0.0, 1.0))
        applied = alpha if alpha >= MIN_ALPHA else 0.0
        command = signed_to_command(applied, self.model, self.actuation)
        estimate = predict(lin, x, d, applied)
        X = z[:nx].reshape(Hp, n)
        warm_x = tuple(np.concatenate([X[1:].ravel(), X[-1], U[1:], U[-1:], z[-1:]]).tolist())  # shifted
        warm_y = tuple(np.nan_to_num(y).tolist())
        new = MPCState(estimate, applied, float(obs.theta_ref), theta_op, warm_x, warm_y)
        upper = U[0] >= 1.0 - 1e-6 or y[nx] > 1e-7  # OSQP: y > 0 on an active upper bound
        lower = U[0] <= 1e-6 and y[nx] < -1e-7
        info = {
            "alpha": applied,
            "u": float(U[0]),
            "saturated": float(upper),
            "saturated_lower": float(lower),
            "solve_time_ms": solve_ms,
            "step_time_ms": (time.perf_counter() - t0) * 1e3,
            "qp_iterations": float(res.info.iter),
            "solver_ok": float(status in (1, 2)),
            "slack_rad": float(max(z[-1], 0.0)),
            "disturbance_Nm": d,
            "relinearized": float(relin),
        }
        return command, new, info


def _held_weights(Hp: int, Hu: int) -> np.ndarray:
    w = np.ones(Hu)
    w[-1] = Hp - Hu + 1
    return w


DEFAULT_OSQP = {
    "verbose": False,
    "eps_abs": 1e-5,
    "eps_rel": 1e-5,
    "max_iter": 4000,
    "polishing": True,
    "warm_starting": True,
    "adaptive_rho": True,
    "adaptive_rho_interval": 25,
    "rho": 0.1,
}
"""OSQP settings; ``adaptive_rho_interval`` fixed (OSQP's automatic choice depends on timings)."""


def design(
    model: Subject,
    horizon: int = 30,
    control_horizon: int = 10,
    period: float = 0.01,
    q_theta: float = 20.0,
    q_omega: float = 1.0,
    r: float = 50.0,
    r_delta: float = 50.0,
    slack_linear: float = 1e4,
    slack_quadratic: float = 1e6,
    theta_min_deg: float = 0.0,
    theta_max_deg: float = 90.0,
    constraint_start: int = 3,
    frequency: float = 40.0,
    sv: str = "resolved",
    kalman: dict | None = None,
    osqp_settings: dict | None = None,
    actuation: Actuation = Actuation(mode="pulse_width", current=60.0),
) -> MPC:
    """Design the linear MPC on the controller's ``model`` (see the module docstring).

    Parameters
    ----------
    model : the controller's model of the subject
    horizon, control_horizon : Hp and Hu [samples]; the input is held after Hu
    period : sampling period Ts [s]; the controller must be stepped at this period
    q_theta, q_omega : weights on the angle [1/rad^2] and rate [s^2/rad^2] errors
    r, r_delta : weights on alpha - alpha_s and on the moves alpha_i - alpha_{i-1}
    slack_linear, slack_quadratic : penalties on the output-constraint slack [1/rad, 1/rad^2]
    theta_min_deg, theta_max_deg : soft output constraint [deg]
    constraint_start : first predicted sample (1..Hp) the output constraint applies to
    frequency : stimulation frequency the reduced model averages over [Hz]
    sv : reduced model form (``"resolved"`` or ``"chapter"``), see :mod:`fesknee.model.reduced`
    kalman : keyword arguments of :func:`~fesknee.control.estimator.kalman_gain`
             (default here: ``disturbance_sd=0.1``)
    osqp_settings : OSQP settings, merged over :data:`DEFAULT_OSQP`
    actuation : how alpha becomes stimulation (default: pulse width at 60 mA, 40 Hz)
    """
    if not (isinstance(horizon, int) and isinstance(control_horizon, int) and 1 <= control_horizon <= horizon):
        raise ValueError(f"need integers 1 <= control_horizon <= horizon, got {control_horizon}, {horizon}")
    if not period > 0:
        raise ValueError(f"period must be > 0 s, got {period}")
    if not (isinstance(constraint_start, int) and 1 <= constraint_start <= horizon):
        raise ValueError(f"constraint_start must be an integer in [1, horizon], got {constraint_start}")
    if not theta_min_deg < theta_max_deg:
        raise ValueError(f"theta_min_deg must be < theta_max_deg, got {theta_min_deg}, {theta_max_deg}")
    for name, v in (
        ("q_theta", q_theta),
        ("q_omega", q_omega),
        ("r", r),
        ("r_delta", r_delta),
        ("slack_linear", slack_linear),
        ("slack_quadratic", slack_quadratic),
    ):
        if not v >= 0:
            raise ValueError(f"{name} must be >= 0, got {v}")
    if not r > 0:
        raise ValueError(f"r must be > 0 (the terminal Riccati weight needs it), got {r}")
    settings = {**DEFAULT_OSQP, **(osqp_settings or {})}
    return MPC(
        "mpc",
        model,
        horizon,
        control_horizon,
        float(period),
        float(q_theta),
        float(q_omega),
        float(r),
        float(r_delta),
        float(slack_linear),
        float(slack_quadratic),
        float(np.radians(theta_min_deg)),
        float(np.radians(theta_max_deg)),
        constraint_start,
        float(frequency),
        sv,
        dict(kalman or {}),
        settings,
        actuation,
        holdable_range(model, frequency),
    )
