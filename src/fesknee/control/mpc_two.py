"""Linear MPC with both muscles (``mpc``): one recruitment per muscle, a co-contraction cost, one muscle at a time.

Model: the two-muscle reduced model linearised at rest at the reference
(:func:`~fesknee.control.estimator.linear_model_two`), discretised at the observation's period,
on (F_q, F_h, θ, ω) with the disturbance torque d (steady-state Kalman filter). The target
(x_s, α_s) is the steady state at θ_d with d̂, held by one muscle: the quadriceps where it needs a
recruitment >= 0, else the hamstrings (:func:`~fesknee.control.estimator.two_muscle_targets`).
Every sample, in U = (α_q,0 .. α_q,Hu-1, α_h,0 .. α_h,Hu-1) (held after Hu) and one slack s >= 0::

    min  Σ_{i=1}^{Hp-1} |x_i - x_s|²_Q + |x_Hp - x_s|²_P + Σ_{i<Hp} r |α_i - α_s|²
         + Σ_{i<Hu} r_Δ |α_i - α_{i-1}|² + c Σ_{i<Hp} α_q,i α_h,i + ρ₁ s + ρ₂ s²
    s.t. 0 <= α <= 1,   θ_min - s <= θ_i <= θ_max + s  (i = constraint_start .. Hp)

The co-contraction term c α_q α_h is exact in the QP's Hessian, which stays positive definite for
c < 2 r (checked). Unless ``co_contraction`` is set, the command never stimulates both muscles: when
the optimum's first move does, the QP is solved again with either muscle's first move at 0 and the
cheaper plan is applied (the two branches of "which muscle now"). The condensed QP is
:mod:`fesknee.control.mpc`'s (:func:`~fesknee.control.mpc.condensed_prediction`,
:class:`~fesknee.control.mpc.QPWorkspace`, DAQP by default). Results: ``docs/control-mpc-pp.md``.

>>> import numpy as np
>>> from fesknee.model.params import load_subject
>>> from fesknee.control.base import Observation
>>> c = design(load_subject("healthy"))
>>> obs = Observation(t=0.0, theta=np.radians(90), theta_ref=np.radians(130), period=0.01)
>>> (q, h), state, info = c.step(c.reset(obs), obs)
>>> q.on, h.on, info["alpha"] < 0, info["solver_ok"]       # flexion above rest: the hamstrings
(False, True, True, 1.0)
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace
from typing import Any, ClassVar

import numpy as np
import scipy.linalg as sla

from ..model.params import Subject
from ..model.reduced import SV_MODES
from ..model.stimulation import OFF, Stim
from .actuation import MIN_ALPHA, Actuation, for_subject, pair_to_command
from .base import Observation, ObservationBatch, reset_each, stack_commands, stack_info
from .config import check_angle_bounds, check_int, check_nonnegative, check_positive, config_from_options, takes_options
from .design_cache import DesignCache
from .estimator import (
    KalmanNoise,
    TwoMuscleLinearModel,
    TwoMuscleTargets,
    holdable_range_two,
    kalman_gain,
    linear_model_two,
    two_muscle_targets,
)
from .mpc import DAQP_SETTINGS, OSQP_SETTINGS, QP_SOLVERS, QPWorkspace, condensed_cost, condensed_prediction

__all__ = ["TwoMuscleMPC", "TwoMuscleMPCConfig", "TwoMuscleMPCState", "TwoMuscleLinearization", "design"]

_P_NAMES = ("F_q", "F_h", "theta", "omega", "d", "theta_target", "alpha_q_prev", "alpha_h_prev", "one")
"""The parameter vector p of the fixed matrix products (see :class:`TwoMuscleLinearization`)."""

THETA_MAX_DEG = 140.0
"""Default upper soft bound of the angle [deg]: the stimulation envelope's default flexion guard."""


@dataclass(frozen=True)
class TwoMuscleMPCConfig:
    """Options of the two-muscle MPC (the defaults are written here only). Angles [rad].

    Attributes
    ----------
    horizon, control_horizon : Hp and Hu [samples], 1 <= Hu <= Hp; the inputs are held after Hu
    q_theta, q_omega : weights on the angle [1/rad²] and rate [s²/rad²] errors
    r, r_delta : weights on each α - α_s (> 0) and on each muscle's moves α_i - α_{i-1}
    cocontraction : weight c of α_q α_h per predicted sample, 0 <= c < 2 r (the QP stays convex); None: r
    co_contraction : allow both muscles in one command (the envelope must allow it too)
    slack_linear, slack_quadratic : penalties ρ₁ [1/rad], ρ₂ [1/rad²] on the output slack
    theta_bounds : soft output constraint (θ_min, θ_max) [rad]
    constraint_start : first predicted sample (1..Hp) the output constraint applies to
    sv : reduced model form, one of :data:`fesknee.model.reduced.SV_MODES`
    kalman : noise levels of the Kalman filter (``force_sd`` on each force)
    qp_solver : one of :data:`fesknee.control.mpc.QP_SOLVERS`
    solver_settings : settings of the QP solver, merged over the defaults of :mod:`fesknee.control.mpc`
    actuation : how α becomes stimulation (both muscles); its frequency is the reduced model's;
        the fixed current None (default): the subject's full-recruitment current at 500 us
    """

    horizon: int = 30
    control_horizon: int = 10
    q_theta: float = 20.0
    q_omega: float = 1.0
    r: float = 50.0
    r_delta: float = 50.0
    cocontraction: float | None = None
    co_contraction: bool = False
    slack_linear: float = 1e4
    slack_quadratic: float = 1e6
    theta_bounds: tuple[float, float] = (0.0, math.radians(THETA_MAX_DEG))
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
        c = self.r if self.cocontraction is None else check_nonnegative("cocontraction", self.cocontraction)
        object.__setattr__(self, "cocontraction", c)
        if not c < 2.0 * self.r:
            raise ValueError(
                f"cocontraction must be < 2 r = {2.0 * self.r:g} (the QP must stay convex), got {self.cocontraction:g}"
            )
        if not isinstance(self.co_contraction, bool):
            raise ValueError(f"co_contraction must be true or false, got {self.co_contraction!r}")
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
        object.__setattr__(self, "solver_settings", {**defaults, **dict(self.solver_settings)})


@dataclass(frozen=True)
class TwoMuscleMPCState:
    """The two-muscle MPC's state (immutable).

    Attributes
    ----------
    estimate : the Kalman prediction x̂(k|k-1) = (F_q, F_h, θ, ω, d) [N, N, rad, rad/s, N m]
    alpha_prev : the recruitments (α_q, α_h) applied at the previous sample
    theta_ref : the reference the linearisation was made for [rad] (None before the first step)
    theta_op : the operating angle of the linearisation [rad]
    warm : OSQP's warm start of the next solve, None after a reset (unused by DAQP)
    """

    estimate: tuple[float, float, float, float, float]
    alpha_prev: tuple[float, float]
    theta_ref: float | None
    theta_op: float
    warm: tuple[np.ndarray, np.ndarray] | None = None


@dataclass(frozen=True, eq=False)
class TwoMuscleLinearization:
    """Everything precomputed for one (operating angle, period): pure data, read-only arrays.

    With p = :data:`_P_NAMES` after the Kalman correction and the target's mode m (0: the
    quadriceps holds, 1: the hamstrings), the QP is ``min ½ z'Hz + (Gf[m] p)'z`` over
    z = (α_q (Hu), α_h (Hu), s) with ``lb <= z <= ub`` and ``θ_min - Gc[m] p <= A_con z <=
    θ_max - Gc[m] p`` (upper rows, then lower rows); ``Pm @ (F̂_q, F̂_h, θ̂, ω̂, d̂, α_q, α_h, 1)``
    is the next prediction.
    """

    lin: TwoMuscleLinearModel
    targets: TwoMuscleTargets
    M: np.ndarray
    H: np.ndarray
    Gf: np.ndarray
    Gc: np.ndarray
    A_con: np.ndarray
    Pm: np.ndarray


@dataclass(frozen=True, eq=False)
class TwoMuscleMPC:
    """A two-muscle linear MPC design (see the module docstring). Build it with :func:`design`.

    Attributes
    ----------
    model : the controller's model of the subject
    config : the options
    holdable : angles [rad] the muscles can hold, one at a time; references are clipped to it
    cache : the pure cache of per-(angle, period) linearisations and their solver workspaces
    """

    name: ClassVar[str] = "mpc"
    model: Subject
    config: TwoMuscleMPCConfig
    holdable: tuple[float, float]
    cache: DesignCache = field(default_factory=DesignCache, repr=False, compare=False)

    def linearization(self, theta_op: float, period: float) -> TwoMuscleLinearization:
        """The memoised design at the operating angle ``theta_op`` [rad] and sampling ``period`` [s]."""
        return self._entry(float(theta_op), float(period))[0]

    def _entry(self, theta_op: float, period: float) -> tuple[TwoMuscleLinearization, QPWorkspace]:
        return self.cache.get((theta_op, period), self._build)

    def _build(self, key: tuple[float, float]) -> tuple[TwoMuscleLinearization, QPWorkspace]:
        theta_op, period = key
        cfg = self.config
        L = _condense(linear_model_two(self.model, theta_op, period, cfg.actuation.frequency, cfg.sv), cfg)
        return L, QPWorkspace(L, cfg)

    def operating_angle(self, theta_ref: float) -> float:
        """The linearisation angle [rad] for ``theta_ref``: clipped to the holdable range (NaN: the upper end)."""
        lo, hi = self.holdable
        return hi if not math.isfinite(theta_ref) else lo if theta_ref < lo else hi if theta_ref > hi else theta_ref

    def reset(self, obs: Observation) -> TwoMuscleMPCState:
        """Start again from the observation alone: at rest at the measured angle, no disturbance, cold start."""
        theta = float(obs.theta) if math.isfinite(obs.theta) else self.operating_angle(math.nan)
        return TwoMuscleMPCState((0.0, 0.0, theta, 0.0, 0.0), (0.0, 0.0), None, self.operating_angle(obs.theta_ref))

    def step(
        self, state: TwoMuscleMPCState, obs: Observation
    ) -> tuple[tuple[Stim, Stim], TwoMuscleMPCState, dict[str, float]]:
        """One sample: correct the estimate, (re-linearise), solve the QP (and its two branches), predict."""
        t0 = time.perf_counter()
        ref = float(obs.theta_ref)
        period = float(obs.period)
        has_ref = math.isfinite(ref)
        relin = has_ref and (state.theta_ref is None or not abs(ref - state.theta_ref) <= 1e-9)
        theta_op = self.operating_angle(ref) if relin else state.theta_op
        L, W = self._entry(theta_op, period)
        est = np.array(state.estimate)
        innov = obs.theta - est[2] if math.isfinite(obs.theta) else 0.0
        xc = est + L.M * innov
        if not has_ref:  # no reference: stimulate nothing, keep estimating
            new = TwoMuscleMPCState(_predict(L, xc, 0.0, 0.0), (0.0, 0.0), state.theta_ref, state.theta_op, None)
            info = _info(0.0, 0.0, 0.0, 0.0, True, 0.0, t0, 0, 0.0, float(xc[4]), False)
            return (OFF, OFF), new, info
        lo, hi = self.holdable
        p = W.p
        p[:5] = xc
        p[5] = lo if ref < lo else hi if ref > hi else ref
        p[6], p[7], p[8] = state.alpha_prev[0], state.alpha_prev[1], 1.0
        mode = L.targets.mode(np.array([p[4], p[5], 1.0]))
        np.dot(L.Gf[mode], p, out=W.f)
        np.dot(L.Gc[mode], p, out=W.c)
        nz, nr = W.f.shape[0], W.c.shape[0]
        th_min, th_max = self.config.theta_bounds
        np.subtract(th_max, W.c, out=W.bu[nz : nz + nr])
        np.subtract(th_min, W.c, out=W.bl[nz + nr :])
        hu = self.config.control_horizon
        ts = time.perf_counter()
        z, _, ok, iters, _, warm = W.solve(state.warm)
        if ok and not self.config.co_contraction and z[0] >= MIN_ALPHA and z[hu] >= MIN_ALPHA:
            z, ok, more = _one_muscle(L, W, z, hu, state.warm)
            iters += more
        solve_ms = (time.perf_counter() - ts) * 1e3
        if ok:
            uq, uh, s = float(z[0]), float(z[hu]), float(z[-1])
        else:  # never seen with the slack; be safe: hold the target recruitments, report the failure
            a_s = L.targets.alpha[mode] @ np.array([p[4], p[5], 1.0])
            uq, uh, s = float(a_s[0]), float(a_s[1]), 0.0
        aq, ah = _clip(uq), _clip(uh)
        command = pair_to_command(aq, ah, self.model, self.config.actuation)
        new = TwoMuscleMPCState(_predict(L, xc, aq, ah), (aq, ah), ref, theta_op, warm)
        return command, new, _info(aq, ah, uq, uh, ok, solve_ms, t0, iters, max(s, 0.0), float(xc[4]), relin)

    def reset_batch(
        self,
        obs: ObservationBatch,
        state: tuple[TwoMuscleMPCState, ...] | None = None,
        where: np.ndarray | None = None,
    ) -> tuple[TwoMuscleMPCState, ...]:
        """:meth:`reset` of N plants (a tuple of N states); with ``state`` and ``where``, only the runs ``where``."""
        return reset_each(self, obs, state, where)

    def step_batch(
        self, state: tuple[TwoMuscleMPCState, ...], obs: ObservationBatch
    ) -> tuple[np.ndarray, tuple[TwoMuscleMPCState, ...], dict[str, Any]]:
        """:meth:`step` of N plants: the scalar step in a loop (the N QPs are solved one by one either way)."""
        out = [self.step(state[i], obs.item(i)) for i in range(obs.n)]
        return stack_commands([o[0] for o in out]), tuple(o[1] for o in out), stack_info([o[2] for o in out])


def _clip(u: float) -> float:
    a = 0.0 if not u > 0.0 else 1.0 if u > 1.0 else u
    return a if a >= MIN_ALPHA else 0.0


def _one_muscle(
    L: TwoMuscleLinearization, W: QPWorkspace, z: np.ndarray, hu: int, warm: Any
) -> tuple[np.ndarray, bool, int]:
    """The cheaper of the two plans whose first move stimulates one muscle (hamstrings off, then quadriceps off)."""
    best: tuple[float, np.ndarray] | None = None
    iters = 0
    for off in (hu, 0):
        W.bu[off] = 0.0
        zb, _, ok_b, it, _, _ = W.solve(warm)
        W.bu[off] = 1.0
        iters += it
        if ok_b:
            cost = float(0.5 * zb @ L.H @ zb + W.f @ zb)
            if best is None or cost < best[0]:
                best = (cost, zb)
    return (z, False, iters) if best is None else (best[1], True, iters)


def _predict(
    L: TwoMuscleLinearization, xc: np.ndarray, aq: float, ah: float
) -> tuple[float, float, float, float, float]:
    x = L.Pm @ np.array([*xc, aq, ah, 1.0])
    return (float(x[0]), float(x[1]), float(x[2]), float(x[3]), float(xc[4]))


def _info(
    aq: float,
    ah: float,
    uq: float,
    uh: float,
    ok: bool,
    solve_ms: float,
    t0: float,
    iters: int,
    slack: float,
    d: float,
    relin: bool,
) -> dict[str, float]:
    return {
        "alpha": aq - ah,
        "u": uq - uh,
        "saturated": 1.0 if max(uq, uh) >= 1.0 - 1e-6 else 0.0,
        "solver_ok": 1.0 if ok else 0.0,
        "solve_time_ms": solve_ms,
        "step_time_ms": (time.perf_counter() - t0) * 1e3,
        "qp_iterations": float(iters),
        "slack_rad": slack,
        "disturbance_Nm": d,
        "relinearized": 1.0 if relin else 0.0,
    }


def _ro(a: np.ndarray) -> np.ndarray:
    a = np.ascontiguousarray(a, dtype=float)
    a.flags.writeable = False
    return a


def _condense(lin: TwoMuscleLinearModel, cfg: TwoMuscleMPCConfig) -> TwoMuscleLinearization:
    """The condensed QP of one linearisation, both target modes (see :class:`TwoMuscleLinearization`)."""
    A, B = lin.A, lin.B
    n, Hp, Hu, cs = 4, cfg.horizon, cfg.control_horizon, cfg.constraint_start
    Q = np.diag([0.0, 0.0, cfg.q_theta, cfg.q_omega])
    R = np.array([cfg.r, cfg.r])
    targets = two_muscle_targets(lin)
    acts = np.array(targets.available, dtype=float)  # a muscle that cannot act there: out of the terminal cost's
    P = sla.solve_discrete_are(A, B * acts, Q, np.diag(R))  # LQR (its vanishing column made the DARE fail)
    Phi, G = condensed_prediction(A, B, Hp, Hu)
    Hw, Fx = condensed_cost(Phi, G, Q, P, R, Hu)
    D = np.eye(Hu) - np.eye(Hu, k=-1)
    DD = np.kron(np.eye(2), D.T @ D)
    held = np.ones(Hu)
    held[-1] = Hp - Hu + 1
    nz = 2 * Hu + 1
    H = np.zeros((nz, nz))
    H[: 2 * Hu, : 2 * Hu] = 2.0 * (Hw + cfg.r_delta * DD)
    c = float(cfg.cocontraction if cfg.cocontraction is not None else cfg.r)
    H[:Hu, Hu : 2 * Hu] += c * np.diag(held)
    H[Hu : 2 * Hu, :Hu] += c * np.diag(held)
    H[-1, -1] = 2.0 * cfg.slack_quadratic
    H = 0.5 * (H + H.T)
    npar = len(_P_NAMES)
    S = np.kron(np.eye(2), np.ones((Hu, 1)))  # (α_q, α_h) -> the stacked U
    Gf, Gc = np.zeros((2, nz, npar)), np.zeros((2, Hp - cs + 1, npar))
    rows = range(cs - 1, Hp)
    Gth = np.array([G[i][2] for i in rows])
    for m in (0, 1):
        xs, a_s = np.zeros((n, npar)), np.zeros((2, npar))  # x_s, α_s over p
        xs[:, [4, 5, 8]] = targets.x[m]
        a_s[:, [4, 5, 8]] = targets.alpha[m]
        X0 = -xs  # x̃_0 = x̂ - x_s
        X0[:, :4] += np.eye(4)
        Gf[m, : 2 * Hu] = 2.0 * (Fx @ X0 - Hw @ S @ a_s)
        Gf[m, 0, 6] -= 2.0 * cfg.r_delta
        Gf[m, Hu, 7] -= 2.0 * cfg.r_delta
        Gf[m, -1, 8] = cfg.slack_linear
        e_t = np.zeros(npar)
        e_t[5] = 1.0
        Gc[m] = np.array([e_t + Phi[i][2] @ X0 - G[i][2] @ S @ a_s for i in rows])
    ones = np.ones((len(rows), 1))
    A_con = np.vstack([np.hstack([Gth, -ones]), np.hstack([Gth, ones])])
    Pm = np.zeros((n, 8))  # x̂(k+1|k) from (x̂(k|k), d̂, α_q, α_h, 1)
    Pm[:, :4], Pm[:, 4], Pm[:, 5:7] = A, lin.E, B
    Pm[:, 7] = lin.x_op - A @ lin.x_op - B @ lin.alpha_op
    M = kalman_gain(lin, cfg.kalman)
    return TwoMuscleLinearization(lin, targets, *(_ro(a) for a in (M, H, Gf, Gc, A_con, Pm)))


@takes_options(TwoMuscleMPCConfig)
def design(model: Subject, **options: Any) -> TwoMuscleMPC:
    """Design the two-muscle MPC on the controller's ``model``; ``options`` are the fields of
    :class:`TwoMuscleMPCConfig`.

    >>> from fesknee.model.params import load_subject
    >>> design(load_subject("healthy"), horizon=20, control_horizon=5).config.horizon
    20
    """
    cfg = config_from_options("mpc", TwoMuscleMPCConfig, options)
    cfg = replace(cfg, actuation=for_subject(cfg.actuation, model))
    return TwoMuscleMPC(model, cfg, holdable_range_two(model, cfg.actuation.frequency))
