"""Linear MPC of the knee angle with the quadriceps (Section 4, Eq. 27-28) on a condensed QP.

Model: the reduced model (Eq. 29) linearised at rest at the reference (Eq. 30),
discretised at the observation's period, on (F, θ, ω) with the disturbance
torque d of :mod:`fesknee.control.estimator` (steady-state Kalman filter). The
target (x_s, α_s) is the linear model's steady state at θ_d with d̂ (offset-free).
Every sample, in U = (α_0 .. α_{Hu-1}) (held after Hu) and one slack s >= 0::

    min  Σ_{i=1}^{Hp-1} |x_i - x_s|²_Q + |x_Hp - x_s|²_P + Σ_{i<Hp} r (α_i - α_s)²
         + Σ_{i<Hu} r_Δ (α_i - α_{i-1})² + ρ₁ s + ρ₂ s²
    s.t. 0 <= α_i <= 1,   θ_min - s <= θ_i <= θ_max + s  (i = constraint_start .. Hp)

Q = diag(0, q_θ, q_ω), P the discrete Riccati solution of (A, B, Q, r). The states are
eliminated (condensed QP: Hu + 1 variables, 2 (Hp - constraint_start + 1) rows), solved by
DAQP (cold start: the working set is rewritten before every solve) or OSQP (``qp_solver``;
warm start in the state). Per (operating angle, period) the matrices -- estimator, target
map, QP data as fixed products of (x̂, d̂, θ_d, α_prev, 1) -- and the solver workspace live
in a :class:`~fesknee.control.design_cache.DesignCache`. Tuning and results: ``docs/control-mpc-pp.md``.

>>> import numpy as np
>>> from fesknee.model.params import load_subject
>>> from fesknee.control.base import Observation
>>> c = design(load_subject("healthy"))
>>> c.config.horizon, c.config.control_horizon
(30, 10)
>>> obs = Observation(t=0.0, theta=np.radians(90), theta_ref=np.radians(45), period=0.01)
>>> (q, h), state, info = c.step(c.reset(obs), obs)
>>> q.current, 0 < info["alpha"] <= 1, h.on, info["solver_ok"]   # 85 mA: full recruitment at 500 us
(85.0, True, False, 1.0)
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace
from types import MappingProxyType
from typing import Any, ClassVar, TypeAlias

import daqp
import numpy as np
import osqp
import scipy.linalg as sla
import scipy.sparse as sp

from ..model.params import Subject
from ..model.reduced import SV_MODES
from ..model.stimulation import OFF, Stim
from .actuation import MIN_ALPHA, Actuation, for_subject, signed_to_array, signed_to_command
from .base import Observation, ObservationBatch
from .config import check_angle_bounds, check_int, check_nonnegative, check_positive, config_from_options, takes_options
from .design_cache import DesignCache
from .estimator import KalmanNoise, LinearModel, holdable_range, kalman_gain, linear_model

__all__ = [
    "MPC",
    "MPCConfig",
    "MPCState",
    "MPCBatchState",
    "MPCPlan",
    "MPCLinearization",
    "QPWorkspace",
    "QP_SOLVERS",
    "condensed_prediction",
    "condensed_cost",
    "design",
]

QP_SOLVERS = ("daqp", "osqp")
"""Solvers of the condensed QP: DAQP (default) and OSQP."""

INF = 1e30
"""DAQP's infinity (an inactive bound)."""

DAQP_SETTINGS = MappingProxyType({"iter_limit": 1000})
"""DAQP settings (merged under ``solver_settings``)."""

OSQP_SETTINGS = MappingProxyType(
    {
        "verbose": False,
        "eps_abs": 1e-7,
        "eps_rel": 1e-7,
        "max_iter": 4000,
        "polishing": True,
        "warm_starting": True,
        "adaptive_rho": True,
        "adaptive_rho_interval": 25,
        "rho": 0.1,
    }
)
"""OSQP settings; ``adaptive_rho_interval`` fixed (OSQP's automatic choice depends on timings)."""

_P_NAMES = ("F", "theta", "omega", "d", "theta_target", "alpha_prev", "one")
"""The parameter vector p of the fixed matrix products (see :class:`MPCLinearization`)."""


@dataclass(frozen=True)
class MPCConfig:
    """Options of the linear MPC (the defaults are written here only). Angles [rad].

    Attributes
    ----------
    horizon, control_horizon : Hp and Hu [samples], 1 <= Hu <= Hp; the input is held after Hu
    q_theta, q_omega : weights on the angle [1/rad²] and rate [s²/rad²] errors
    r, r_delta : weights on α - α_s (> 0) and on the moves α_i - α_{i-1}
    slack_linear, slack_quadratic : penalties ρ₁ [1/rad], ρ₂ [1/rad²] on the output slack
    theta_bounds : soft output constraint (θ_min, θ_max) [rad]
    constraint_start : first predicted sample (1..Hp) the output constraint applies to
    sv : reduced model form, one of :data:`fesknee.model.reduced.SV_MODES`
    kalman : noise levels of the Kalman filter
    qp_solver : one of :data:`QP_SOLVERS`
    solver_settings : settings of the QP solver, merged over :data:`DAQP_SETTINGS` / :data:`OSQP_SETTINGS`
    actuation : how α becomes stimulation; its frequency is the one the reduced model averages over;
        the fixed current None (default): the subject's full-recruitment current at 500 us
        (:func:`~fesknee.control.actuation.for_subject`, set at design)
    """

    horizon: int = 30
    control_horizon: int = 10
    q_theta: float = 20.0
    q_omega: float = 1.0
    r: float = 50.0
    r_delta: float = 50.0
    slack_linear: float = 1e4
    slack_quadratic: float = 1e6
    theta_bounds: tuple[float, float] = (0.0, math.pi / 2)
    constraint_start: int = 3
    sv: str = "resolved"
    kalman: KalmanNoise = KalmanNoise(disturbance_sd=0.1)
    qp_solver: str = "daqp"
    solver_settings: Any = field(default_factory=dict)
    actuation: Actuation = Actuation(mode="pulse_width", current=None)

    def __post_init__(self) -> None:
        hp = check_int("horizon", self.horizon, 1)
        check_int("control_horizon", self.control_horizon, 1, hp)
        check_int("constraint_start", self.constraint_start, 1, hp)
        for name in ("q_theta", "q_omega", "r_delta", "slack_linear", "slack_quadratic"):
            object.__setattr__(self, name, check_nonnegative(name, getattr(self, name)))
        object.__setattr__(self, "r", check_positive("r (the terminal Riccati weight needs r > 0)", self.r))
        object.__setattr__(self, "theta_bounds", check_angle_bounds("theta_bounds", self.theta_bounds))
        if self.sv not in SV_MODES:
            raise ValueError(f"sv must be one of {SV_MODES}, got {self.sv!r}")
        if not isinstance(self.kalman, KalmanNoise):
            raise ValueError(f"kalman must be a KalmanNoise, got {self.kalman!r}")
        if self.qp_solver not in QP_SOLVERS:
            raise ValueError(f"qp_solver must be one of {QP_SOLVERS}, got {self.qp_solver!r}")
        if not isinstance(self.actuation, Actuation):
            raise ValueError(f"actuation must be an Actuation, got {self.actuation!r}")
        defaults = DAQP_SETTINGS if self.qp_solver == "daqp" else OSQP_SETTINGS
        unknown = set(self.solver_settings) - set(defaults)
        if unknown:
            raise ValueError(f"solver_settings: unknown {self.qp_solver} setting(s) {sorted(unknown)}")
        object.__setattr__(self, "solver_settings", MappingProxyType({**defaults, **dict(self.solver_settings)}))


_Warm: TypeAlias = "tuple[np.ndarray, np.ndarray]"
"""OSQP's warm start of the next solve: (primal, dual)."""


@dataclass(frozen=True)
class MPCState:
    """The MPC's state (immutable).

    Attributes
    ----------
    estimate : the Kalman prediction x̂(k|k-1) = (F, θ, ω, d) [N, rad, rad/s, N m]
    alpha_prev : the recruitment applied at the previous sample
    theta_ref : the reference the linearisation was made for [rad] (None before the first step)
    theta_op : the operating angle of the linearisation [rad]
    warm : OSQP's warm start (primal, dual) of the next solve, None after a reset (unused by DAQP)
    """

    estimate: tuple[float, float, float, float]
    alpha_prev: float
    theta_ref: float | None
    theta_op: float
    warm: _Warm | None = None


@dataclass(frozen=True, eq=False)
class MPCBatchState:
    """The state of N MPCs in lockstep (read-only arrays; row i is plant i's :class:`MPCState`).

    ``theta_ref`` is NaN where :class:`MPCState` has None; ``warm`` is None or
    a tuple of N OSQP warm starts.
    """

    estimate: np.ndarray
    alpha_prev: np.ndarray
    theta_ref: np.ndarray
    theta_op: np.ndarray
    warm: tuple[_Warm | None, ...] | None = None


@dataclass(frozen=True, eq=False)
class MPCLinearization:
    """Everything precomputed for one (operating angle, period): pure data, read-only arrays.

    With p = (F̂, θ̂, ω̂, d̂, θ_target, α_prev, 1) after the Kalman correction, the
    QP is ``min ½ z'Hz + (Gf p)'z`` over z = (α_0 .. α_{Hu-1}, s) subject to
    ``lb <= z <= ub`` and ``θ_min - Gc p <= A_con z <= θ_max - Gc p`` (upper
    rows, then lower rows); ``Pm @ (F̂, θ̂, ω̂, d̂, α, 1)`` is the next prediction
    and ``alpha_s @ p`` the target recruitment.
    """

    lin: LinearModel
    M: np.ndarray
    H: np.ndarray
    Gf: np.ndarray
    Gc: np.ndarray
    A_con: np.ndarray
    Pm: np.ndarray
    alpha_s: np.ndarray


@dataclass(frozen=True)
class MPCPlan:
    """A QP's raw result, before anything is clipped (see :meth:`MPC.plan`).

    Attributes
    ----------
    alphas : the planned recruitments (α_0 .. α_{Hu-1}) as the solver returned them
    slack : the output slack s [rad]
    ok : the solver reported an optimal solution and it is finite
    status : the solver's own code (DAQP exitflag 1 = optimal; OSQP status_val 1 = solved)
    iterations : the solver's iterations
    lower, upper : the simple bounds of (α, s) given to the solver
    rows, row_lower, row_upper : the output-constraint rows and their bounds (±1e30: inactive)
    """

    alphas: tuple[float, ...]
    slack: float
    ok: bool
    status: int
    iterations: int
    lower: tuple[float, ...]
    upper: tuple[float, ...]
    rows: np.ndarray
    row_lower: np.ndarray
    row_upper: np.ndarray


class QPWorkspace:
    """A solver and its buffers for one condensed QP (a cache entry; overwritten before every solve).

    The variables are recruitments in [0, 1] and a last one, the slack, in [0, inf).
    """

    def __init__(self, L: Any, cfg: Any) -> None:
        nz, nr = L.H.shape[0], L.A_con.shape[0]
        self.p = np.zeros(L.Gf.shape[-1])
        self.q = np.zeros(L.Pm.shape[1])
        self.f = np.zeros(nz)
        self.c = np.zeros(nr // 2)
        self.bu = np.concatenate([np.ones(nz - 1), [INF], np.full(nr, INF)])
        self.bl = np.concatenate([np.zeros(nz), np.full(nr, -INF)])
        self.sense = np.zeros(nz + nr, dtype=np.intc)
        self.kind = cfg.qp_solver
        self.settings = dict(cfg.solver_settings)
        self.control_horizon = int(cfg.control_horizon)
        self.inputs = (nz - 1) // self.control_horizon
        self.solver: Any  # daqp.Model or osqp.OSQP (neither package ships type information)
        if self.kind == "daqp":
            self.solver = daqp.Model()
            self.solver.settings = self.settings
            flag, _ = self.solver.setup(L.H.copy(), self.f, L.A_con.copy(), self.bu, self.bl, self.sense)
            if flag < 0:
                raise ValueError(f"DAQP could not set up the MPC's QP (exitflag {flag}): check the weights")
        else:
            self.solver = osqp.OSQP()
            A = sp.csc_matrix(np.vstack([np.eye(nz), L.A_con]))
            self.solver.setup(P=sp.csc_matrix(np.triu(L.H)), q=self.f, A=A, l=self.bl, u=self.bu, **self.settings)

    def _shifted(self, z: np.ndarray) -> np.ndarray:
        """The plan one sample on: each input's moves shifted by one (the last repeated), the slack kept."""
        hu = self.control_horizon
        parts = [
            np.concatenate([z[b * hu + 1 : (b + 1) * hu], z[(b + 1) * hu - 1 : (b + 1) * hu]])
            for b in range(self.inputs)
        ]
        return np.concatenate([*parts, z[-1:]])

    def solve(self, warm: _Warm | None) -> tuple[np.ndarray, int, bool, int, float, _Warm | None]:
        """Solve with the current buffers: (z, status, ok, iterations, first multiplier, next warm start)."""
        if self.kind == "daqp":
            self.solver.update(f=self.f, bupper=self.bu, blower=self.bl, sense=self.sense)
            z, _, flag, info = self.solver.solve()
            ok = bool(flag == 1 and math.isfinite(z.sum()))
            return np.asarray(z, dtype=float), int(flag), ok, int(info["iterations"]), float(info["lam"][0]), None
        S = self.solver
        S.update(q=self.f, l=self.bl, u=self.bu)
        S.update_settings(rho=self.settings["rho"])
        n, m = self.f.shape[0], self.bu.shape[0]
        S.warm_start(x=np.zeros(n) if warm is None else warm[0], y=np.zeros(m) if warm is None else warm[1])
        res = S.solve(raise_error=False)
        z, y = np.asarray(res.x, dtype=float), np.asarray(res.y, dtype=float)
        status = int(res.info.status_val)
        ok = status in (1, 2) and math.isfinite(z.sum())
        nxt = (self._shifted(z), np.nan_to_num(y)) if ok else None
        return z, status, ok, int(res.info.iter), float(y[0]) if ok else 0.0, nxt


@dataclass(frozen=True, eq=False)
class MPC:
    """A linear MPC design (see the module docstring). Build it with :func:`design`.

    Attributes
    ----------
    model : the controller's model of the subject
    config : the options
    holdable : angles [rad] the quadriceps alone can hold (α_eq in [0, 1]); references are clipped to it
    cache : the pure cache of per-(angle, period) linearisations and their solver workspaces
    """

    name: ClassVar[str] = "mpc-q"
    model: Subject
    config: MPCConfig
    holdable: tuple[float, float]
    cache: DesignCache = field(default_factory=DesignCache, repr=False, compare=False)

    # --- design for one operating angle and period ----------------------------------------------
    def linearization(self, theta_op: float, period: float) -> MPCLinearization:
        """The memoised design at the operating angle ``theta_op`` [rad] and sampling ``period`` [s]."""
        return self._entry(float(theta_op), float(period))[0]

    def _entry(self, theta_op: float, period: float) -> tuple[MPCLinearization, QPWorkspace]:
        return self.cache.get((theta_op, period), self._build)

    def _build(self, key: tuple[float, float]) -> tuple[MPCLinearization, QPWorkspace]:
        theta_op, period = key
        cfg = self.config
        lin = linear_model(self.model, theta_op, period, cfg.actuation.frequency, cfg.sv)
        L = _condense(lin, cfg)
        return L, QPWorkspace(L, cfg)

    def operating_angle(self, theta_ref: float) -> float:
        """The linearisation angle [rad] for ``theta_ref``: clipped to the holdable range (NaN: passive rest)."""
        lo, hi = self.holdable
        return hi if not math.isfinite(theta_ref) else lo if theta_ref < lo else hi if theta_ref > hi else theta_ref

    # --- protocol ---------------------------------------------------------------------------------
    def reset(self, obs: Observation) -> MPCState:
        """Start again from the observation alone: at rest at the measured angle, no disturbance, cold start."""
        theta = float(obs.theta) if math.isfinite(obs.theta) else self.holdable[1]
        return MPCState((0.0, theta, 0.0, 0.0), 0.0, None, self.operating_angle(obs.theta_ref))

    def plan(self, state: MPCState, obs: Observation) -> MPCPlan:
        """The QP of this sample and its raw solution (what :meth:`step` would solve), nothing clipped."""
        ref = float(obs.theta_ref)
        relin = state.theta_ref is None or not abs(ref - state.theta_ref) <= 1e-9
        L, W = self._entry(self.operating_angle(ref) if relin else state.theta_op, float(obs.period))
        self._parameters(L, W, state, obs.theta, ref)
        z, status, ok, iters, _, _ = self._solve(L, W, ref, state.warm)
        nz = L.H.shape[0]
        return MPCPlan(
            tuple(z[: nz - 1].tolist()),
            float(z[nz - 1]),
            bool(ok),
            status,
            iters,
            tuple(W.bl[:nz].tolist()),
            tuple(W.bu[:nz].tolist()),
            L.A_con.copy(),
            W.bl[nz:].copy(),
            W.bu[nz:].copy(),
        )

    def _parameters(
        self, L: MPCLinearization, W: QPWorkspace, state: MPCState, theta: float, ref: float
    ) -> tuple[float, float, float, float]:
        x0, x1, x2, d = state.estimate
        innov = theta - x1 if math.isfinite(theta) else 0.0
        M0, M1, M2, M3 = L.M.tolist()
        lo, hi = self.holdable
        target = lo if ref < lo else hi if ref > hi else ref
        xc = (x0 + M0 * innov, x1 + M1 * innov, x2 + M2 * innov, d + M3 * innov)
        p = W.p
        p[0], p[1], p[2], p[3], p[4], p[5], p[6] = (*xc, target, state.alpha_prev, 1.0)
        return xc

    def _solve(
        self, L: MPCLinearization, W: QPWorkspace, ref: float, warm: _Warm | None
    ) -> tuple[np.ndarray, int, bool, int, float, _Warm | None]:
        """The linear term and the output bounds from ``W.p``, then the solve."""
        np.dot(L.Gf, W.p, out=W.f)
        np.dot(L.Gc, W.p, out=W.c)
        self._bounds(W, ref)
        return W.solve(warm)

    def _bounds(self, W: QPWorkspace, ref: float) -> None:
        """Output-constraint bounds from the free response ``W.c``, while the quadriceps can hold ``ref``."""
        nz, nr = W.f.shape[0], W.c.shape[0]
        lo, hi = self.holdable
        if lo <= ref <= hi:
            th_min, th_max = self.config.theta_bounds
            np.subtract(th_max, W.c, out=W.bu[nz : nz + nr])
            np.subtract(th_min, W.c, out=W.bl[nz + nr :])
        else:
            W.bu[nz : nz + nr] = INF
            W.bl[nz + nr :] = -INF

    def step(self, state: MPCState, obs: Observation) -> tuple[tuple[Stim, Stim], MPCState, dict[str, float]]:
        """One sample: correct the estimate, (re-linearise), solve the QP, apply the first move, predict."""
        t0 = time.perf_counter()
        ref = float(obs.theta_ref)
        period = float(obs.period)
        if not math.isfinite(ref):  # no reference: stimulate nothing, keep estimating
            L, W = self._entry(state.theta_op, period)
            xc = self._parameters(L, W, state, obs.theta, self.holdable[1])
            new = MPCState(self._predict(L, W, xc, 0.0), 0.0, state.theta_ref, state.theta_op, None)
            return (OFF, OFF), new, _info(0.0, 0.0, False, False, True, 0.0, t0, 0, 0.0, xc[3], False)
        relin = state.theta_ref is None or not abs(ref - state.theta_ref) <= 1e-9
        theta_op = self.operating_angle(ref) if relin else state.theta_op
        L, W = self._entry(theta_op, period)
        xc = self._parameters(L, W, state, obs.theta, ref)
        ts = time.perf_counter()
        z, status, ok, iters, lam0, warm = self._solve(L, W, ref, state.warm)
        solve_ms = (time.perf_counter() - ts) * 1e3
        if ok:
            u, s = float(z[0]), float(z[-1])
        else:  # never seen with the slack; be safe: hold the target recruitment, report the failure
            u, s = float(L.alpha_s @ W.p), 0.0
        alpha = 0.0 if not u > 0.0 else 1.0 if u > 1.0 else u
        applied = alpha if alpha >= MIN_ALPHA else 0.0
        command = signed_to_command(applied, self.model, self.config.actuation)
        new = MPCState(self._predict(L, W, xc, applied), applied, ref, theta_op, warm)
        upper = u >= 1.0 - 1e-6
        lower = u <= 1e-6 and lam0 < 0.0
        return command, new, _info(applied, u, upper, lower, ok, solve_ms, t0, iters, max(s, 0.0), xc[3], relin)

    @staticmethod
    def _predict(
        L: MPCLinearization, W: QPWorkspace, xc: tuple[float, float, float, float], alpha: float
    ) -> tuple[float, float, float, float]:
        q = W.q
        q[0], q[1], q[2], q[3], q[4], q[5] = (*xc, alpha, 1.0)
        x = (L.Pm @ q).tolist()
        return (x[0], x[1], x[2], xc[3])

    # --- batched protocol -------------------------------------------------------------------------
    def reset_batch(self, obs: ObservationBatch) -> MPCBatchState:
        """:meth:`reset` of N plants."""
        theta = np.asarray(obs.theta, dtype=float)
        n = theta.shape[0]
        est = np.zeros((n, 4))
        est[:, 1] = np.where(np.isfinite(theta), theta, self.holdable[1])
        ops = np.array([self.operating_angle(float(r)) for r in np.asarray(obs.theta_ref, dtype=float)])
        return MPCBatchState(_ro(est), _ro(np.zeros(n)), _ro(np.full(n, np.nan)), _ro(ops), None)

    def step_batch(
        self, state: MPCBatchState, obs: ObservationBatch
    ) -> tuple[np.ndarray, MPCBatchState, dict[str, np.ndarray]]:
        """:meth:`step` of N plants: vectorised estimator and target, the N QPs in a loop.

        N = 1 (a single run through the batched loop) takes the scalar step: the same numbers, less overhead.
        """
        if obs.n == 1:
            return self._step_one(state, obs)
        t0 = time.perf_counter()
        ref = np.asarray(obs.theta_ref, dtype=float)
        theta = np.asarray(obs.theta, dtype=float)
        period = float(obs.period)
        n = ref.shape[0]
        has_ref = np.isfinite(ref)
        relin = has_ref & ~(np.abs(ref - state.theta_ref) <= 1e-9)
        lo, hi = self.holdable
        clipped = np.clip(np.where(has_ref, ref, hi), lo, hi)
        theta_op = np.where(relin, clipped, state.theta_op)
        innov = np.where(np.isfinite(theta), theta - state.estimate[:, 1], 0.0)
        xc = np.empty((n, 4))
        est = np.empty((n, 4))
        u = np.zeros(n)
        slack = np.zeros(n)
        ok = np.ones(n, dtype=bool)
        iters = np.zeros(n)
        lam0 = np.zeros(n)
        solve_ms = np.zeros(n)
        warm_in = state.warm
        warm_out: list[_Warm | None] = [None] * n
        for op in np.unique(theta_op):
            idx = np.flatnonzero(theta_op == op)
            L, W = self._entry(float(op), period)
            xc[idx] = state.estimate[idx] + innov[idx, None] * L.M
            P = np.empty((idx.shape[0], len(_P_NAMES)))
            P[:, :4] = xc[idx]
            P[:, 4] = clipped[idx]
            P[:, 5] = state.alpha_prev[idx]
            P[:, 6] = 1.0
            F = P @ L.Gf.T
            C = P @ L.Gc.T
            target = P @ L.alpha_s
            for j, i in enumerate(idx):
                if not has_ref[i]:
                    continue
                ts = time.perf_counter()
                W.f[:] = F[j]
                W.c[:] = C[j]
                self._bounds(W, ref[i])
                z, _, ok_i, it, l0, warm_out[i] = W.solve(None if warm_in is None else warm_in[i])
                solve_ms[i] = (time.perf_counter() - ts) * 1e3
                ok[i], iters[i], lam0[i] = ok_i, it, l0
                u[i], slack[i] = (z[0], z[-1]) if ok_i else (target[j], 0.0)
            alpha = np.where(u[idx] > 0.0, np.minimum(u[idx], 1.0), 0.0)
            applied = np.where(alpha >= MIN_ALPHA, alpha, 0.0)
            Q = np.empty((idx.shape[0], 6))
            Q[:, :4] = xc[idx]
            Q[:, 4] = applied
            Q[:, 5] = 1.0
            est[idx, :3] = Q @ L.Pm.T
            est[idx, 3] = xc[idx, 3]
        alpha = np.where(u > 0.0, np.minimum(u, 1.0), 0.0)
        applied = np.where(has_ref & (alpha >= MIN_ALPHA), alpha, 0.0)
        commands = signed_to_array(applied, self.model, self.config.actuation)
        new_ref = np.where(has_ref, ref, state.theta_ref)
        new = MPCBatchState(
            _ro(est),
            _ro(applied),
            _ro(new_ref),
            _ro(theta_op),
            None if self.config.qp_solver == "daqp" else tuple(warm_out),
        )
        step_ms = (time.perf_counter() - t0) * 1e3
        info = {
            "alpha": applied,
            "u": u,
            "saturated": (has_ref & (u >= 1.0 - 1e-6)).astype(float),
            "saturated_lower": (has_ref & (u <= 1e-6) & (lam0 < 0.0)).astype(float),
            "solver_ok": ok.astype(float),
            "solve_time_ms": solve_ms,
            "step_time_ms": np.full(n, step_ms / max(n, 1)),
            "qp_iterations": iters,
            "slack_rad": np.maximum(slack, 0.0),
            "disturbance_Nm": xc[:, 3].copy(),
            "relinearized": relin.astype(float),
        }
        return commands, new, info

    def _step_one(
        self, state: MPCBatchState, obs: ObservationBatch
    ) -> tuple[np.ndarray, MPCBatchState, dict[str, np.ndarray]]:
        ref0 = float(state.theta_ref[0])
        one = MPCState(
            tuple(state.estimate[0].tolist()),
            float(state.alpha_prev[0]),
            None if math.isnan(ref0) else ref0,
            float(state.theta_op[0]),
            None if state.warm is None else state.warm[0],
        )
        (q, h), new, info = self.step(one, obs.item(0))
        cmds = np.array([[[q.current, q.pulse_width, q.frequency], [h.current, h.pulse_width, h.frequency]]])
        batch = MPCBatchState(
            _ro(np.array([new.estimate])),
            _ro(np.array([new.alpha_prev])),
            _ro(np.array([math.nan if new.theta_ref is None else new.theta_ref])),
            _ro(np.array([new.theta_op])),
            None if new.warm is None else (new.warm,),
        )
        return cmds, batch, {k: np.array([v]) for k, v in info.items()}


def _ro(a: np.ndarray) -> np.ndarray:
    a.flags.writeable = False
    return a


def _info(
    alpha: float,
    u: float,
    upper: bool,
    lower: bool,
    ok: bool,
    solve_ms: float,
    t0: float,
    iters: int,
    slack: float,
    d: float,
    relin: bool,
) -> dict[str, float]:
    return {
        "alpha": alpha,
        "u": u,
        "saturated": 1.0 if upper else 0.0,
        "saturated_lower": 1.0 if lower else 0.0,
        "solver_ok": 1.0 if ok else 0.0,
        "solve_time_ms": solve_ms,
        "step_time_ms": (time.perf_counter() - t0) * 1e3,
        "qp_iterations": float(iters),
        "slack_rad": slack,
        "disturbance_Nm": d,
        "relinearized": 1.0 if relin else 0.0,
    }


def condensed_prediction(
    A: np.ndarray, B: np.ndarray, horizon: int, control_horizon: int
) -> tuple[np.ndarray, np.ndarray]:
    """(Phi (Hp, n, n), G (Hp, n, m Hu)): x̃_{i+1} = Phi[i] x̃_0 + G[i] w of x̃_{k+1} = A x̃_k + B w_k.

    w stacks each input's Hu moves (input 0's first, then input 1's ...); each input is held after Hu.
    """
    n, m = B.shape
    Hp, Hu = horizon, control_horizon
    Phi, G = np.zeros((Hp, n, n)), np.zeros((Hp, n, m * Hu))
    Ai, Gi = np.eye(n), np.zeros((n, m * Hu))
    for i in range(Hp):
        Ai, Gi = A @ Ai, A @ Gi
        for j in range(m):
            Gi[:, j * Hu + min(i, Hu - 1)] += B[:, j]
        Phi[i], G[i] = Ai, Gi
    return Phi, G


def condensed_cost(
    Phi: np.ndarray, G: np.ndarray, Q: np.ndarray, P: np.ndarray, r: np.ndarray, control_horizon: int
) -> tuple[np.ndarray, np.ndarray]:
    """(Hw, Fx) of Σ_{i<Hp} x̃_{i+1}' Q_i x̃_{i+1} + Σ_{i<Hp} r_j w_{j,i}² = w'Hw w + 2 x̃_0'Fx'w + ... (Q_i: P at Hp).

    ``r`` holds one weight per input; each input's last move is weighted Hp - Hu + 1 times (it is held).
    """
    Hp, Hu = Phi.shape[0], control_horizon
    held = np.ones(Hu)
    held[-1] = Hp - Hu + 1
    Hw = np.diag(np.concatenate([rj * held for rj in r]))
    Fx = np.zeros((G.shape[2], Phi.shape[1]))
    for i in range(Hp):
        Qi = P if i == Hp - 1 else Q
        Hw += G[i].T @ Qi @ G[i]
        Fx += G[i].T @ Qi @ Phi[i]
    return Hw, Fx


def _condense(lin: LinearModel, cfg: MPCConfig) -> MPCLinearization:
    """The condensed QP of one linearisation (see :class:`MPCLinearization`)."""
    A, B, E = lin.A, lin.B, lin.E
    n, Hp, Hu, cs = 3, cfg.horizon, cfg.control_horizon, cfg.constraint_start
    Q = np.diag([0.0, cfg.q_theta, cfg.q_omega])
    P = sla.solve_discrete_are(A, B[:, None], Q, np.array([[cfg.r]]))
    # x̃_{i+1} = Phi[i] x̃_0 + G[i] w, w = α - α_s (Hu), x̃ = x - x_s; the input is held after Hu
    Phi, G = condensed_prediction(A, B[:, None], Hp, Hu)
    Hw, Fx = condensed_cost(Phi, G, Q, P, np.array([cfg.r]), Hu)
    D = np.eye(Hu) - np.eye(Hu, k=-1)
    nz = Hu + 1
    H = np.zeros((nz, nz))
    H[:Hu, :Hu] = 2.0 * (Hw + cfg.r_delta * D.T @ D)
    H[Hu, Hu] = 2.0 * cfg.slack_quadratic
    H = 0.5 * (H + H.T)
    # target: [[A - I, B], [C, 0]] (x_s - x_op, α_s - α_op) = (-E d, θ_t - θ_op), affine in p
    Mt = np.zeros((4, 4))
    Mt[:3, :3], Mt[:3, 3], Mt[3, :3] = A - np.eye(3), B, lin.C
    T = np.linalg.inv(Mt)
    dx_d, dx_t = -T[:3, :3] @ E, T[:3, 3]
    da_d, da_t = float(-T[3, :3] @ E), float(T[3, 3])
    npar = len(_P_NAMES)
    X0 = np.zeros((n, npar))  # x̃_0 = x̂ - x_s
    X0[:, :3] = np.eye(3)
    X0[:, 3] = -dx_d
    X0[:, 4] = -dx_t
    X0[:, 6] = -(lin.x_op - dx_t * lin.theta_op)
    a_s = np.zeros(npar)  # α_s
    a_s[3], a_s[4], a_s[6] = da_d, da_t, lin.alpha_op - da_t * lin.theta_op
    e_prev = np.zeros(npar)
    e_prev[5] = 1.0
    Gf = np.zeros((nz, npar))
    Gf[:Hu] = 2.0 * (Fx @ X0 - np.outer(Hw @ np.ones(Hu), a_s))
    Gf[0] -= 2.0 * cfg.r_delta * e_prev
    Gf[Hu, 6] = cfg.slack_linear
    # predicted angle of the free response, θ_i = c_i(p) + G_θ[i] α, for i = cs .. Hp
    rows = range(cs - 1, Hp)
    e_t = np.zeros(npar)
    e_t[4] = 1.0
    Gc = np.array([e_t + Phi[i][1] @ X0 - G[i][1].sum() * a_s for i in rows])
    Gth = np.array([G[i][1] for i in rows])
    ones = np.ones((len(rows), 1))
    A_con = np.vstack([np.hstack([Gth, -ones]), np.hstack([Gth, ones])])
    Pm = np.zeros((n, 6))  # x̂(k+1|k) from (x̂(k|k), d̂, α, 1)
    Pm[:, :3], Pm[:, 3], Pm[:, 4] = A, E, B
    Pm[:, 5] = lin.x_op - A @ lin.x_op - B * lin.alpha_op
    M = kalman_gain(lin, cfg.kalman)
    return MPCLinearization(lin, *(_ro(np.ascontiguousarray(a)) for a in (M, H, Gf, Gc, A_con, Pm, a_s)))


@takes_options(MPCConfig)
def design(model: Subject, **options: Any) -> MPC:
    """Design the linear MPC on the controller's ``model``; ``options`` are the fields of :class:`MPCConfig`.

    >>> from fesknee.model.params import load_subject
    >>> design(load_subject("healthy"), horizon=20, control_horizon=5).config.horizon
    20
    """
    cfg = config_from_options("mpc-q", MPCConfig, options)
    cfg = replace(cfg, actuation=for_subject(cfg.actuation, model))
    return MPC(model, cfg, holdable_range(model, cfg.actuation.frequency))
