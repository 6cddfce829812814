"""Nonlinear MPC on the reduced model (Eq. 29): multiple shooting, Gauss-Newton SQP, real-time iterations.

Two designs: ``nmpc-q`` (:func:`design`), the quadriceps alone as below, and ``nmpc``
(:func:`design_two`), both muscles: the two-muscle reduced model
(:func:`~fesknee.model.reduced.reduced_two_rhs_expr`), one recruitment per muscle, r_Δ on each
muscle's moves and a co-contraction cost c Σ_k α_q,k α_h,k (its convex part in the Gauss-Newton
Hessian); unless ``co_contraction`` is set, a first move stimulating both muscles is replaced by the
cheaper of the two QPs with either muscle's first move at 0.

Problem every sample (Ts = the observation's period, horizon N, Nu free moves)::

    min   Σ_{k=1..N} q_θ,k (θ_k - θ_d)² + q_ω ω_k² + r_Δ Σ_{j<Nu} (α_j - α_{j-1})² + ρ₁ ε + ρ₂ ε²
    s.t.  s_0 = x̂,  s_{k+1} = F(s_k, α_k, d̂)           (reduced model, RK4 over Ts: ``rk4_expr``)
          0 <= α_j <= 1,  α_k = α_{Nu-1} for k >= Nu
          θ_min - ε <= θ_k <= θ_max + ε,  ε >= 0

q_θ,N = ``terminal_factor`` q_θ; d̂ is the EKF's input-disturbance torque, held
over the horizon (offset-free). One real-time iteration per sample (Diehl et
al. 2005): linearise along the shifted guess (CasADi AD), condense to a dense
QP in the Nu increments and ε, solve it (``qp_solver``, default DAQP), take the
full step. The EKF estimates (K, F, θ, ω, d) from θ alone (current-estimator form).

A step's three parts -- ``prepare`` (EKF correction, linearisation, condensing), the QP,
``update`` (step, shift, EKF prediction) -- are CasADi functions
(:mod:`fesknee.control.nmpc_functions`) called through their buffer interface, generated C when a
compiler is there (:mod:`fesknee._codegen`), kept in a pure :class:`FunctionCache` (keyed by
structure); their buffers are scratch in the design's
:class:`~fesknee.control.design_cache.DesignCache`. :class:`NMPCState` carries the estimate, the
guess and the QP's multipliers; ``reset`` clears them. Weights, results: ``docs/control-mpc-pp.md``.

>>> import numpy as np
>>> from fesknee.model.params import load_subject
>>> from fesknee.control.base import Observation
>>> c = design(load_subject("healthy"), codegen=False)   # the default, codegen=True, compiles once per machine
>>> obs = Observation(t=0.0, theta=np.radians(90), theta_ref=np.radians(45), period=0.01)
>>> cmd, st, info = c.step(c.reset(obs), obs)
>>> cmd[0].on, bool(0 < info["alpha"] <= 1), info["solver_ok"]
(True, True, 1.0)
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace
from typing import Any, ClassVar

import casadi as ca
import numpy as np
import numpy.typing as npt

from ..model.knee import param_vector
from ..model.params import Subject
from ..model.reduced import SV_MODES
from ..model.stimulation import Stim
from .actuation import MIN_ALPHA, Actuation, for_subject, pair_to_command, signed_to_array, signed_to_command
from .base import Observation, ObservationBatch, reset_each, stack_commands, stack_info
from .config import check_angle_bounds, check_int, check_nonnegative, config_from_options, takes_options
from .design_cache import DesignCache
from .nmpc_functions import FUNCTIONS, MUSCLE_STATES, Buffered, FunctionCache, discrete_model

__all__ = [
    "NMPC",
    "NMPCConfig",
    "NMPCState",
    "NMPCWeights",
    "TwoMuscleNMPCConfig",
    "TwoMuscleNMPCWeights",
    "FunctionCache",
    "FUNCTIONS",
    "discrete_model",
    "prediction_model",
    "design",
    "design_two",
    "QP_SOLVERS",
]

QP_SOLVERS = ("daqp", "qpoases", "qrqp", "osqp")
"""CasADi conic plugins accepted as ``qp_solver``. Measured on ``mpc-steps`` (``benchmarks/run.py``):
DAQP and qpOASES are equally fast (qpOASES keeps a hidden hot-start memory and prints a
banner), qrqp is about 4x slower, OSQP (first order) often stops at its iteration limit on
the condensed QP. DAQP is the default."""
_QP_TOL = 1e-6
"""Largest bound violation [rad or -] of a QP solution taken as a success."""
_MISSING_SD = 1e8
"""Angle noise sd [rad] standing for a missing sample in the EKF correction (gain ~ 1e-16)."""
STATUS_OK, STATUS_QP_FAILED, STATUS_NON_FINITE, STATUS_RESTARTED = 0, 1, 2, 3
"""Internal step outcomes: success; QP failed (the shifted plan applied); non-finite α (nothing sent);
the prediction diverged (guess restarted from the estimate). Only success gives ``solver_ok`` = 1."""


@dataclass(frozen=True)
class NMPCWeights:
    """Cost weights, soft-bound penalties and EKF noise levels.

    Attributes
    ----------
    q_theta : weight of the angle error [1/rad²]
    q_omega : weight of the angular rate [s²/rad²]
    r_delta : weight of the recruitment increments [-]
    terminal_factor : terminal angle weight as a multiple of ``q_theta``
    slack_linear, slack_quadratic : penalties of the soft-bound violation ε [1/rad, 1/rad²]
    ekf_sd : process noise per sample of (K [N/m], F [N], θ [rad], ω [rad/s], d [N m])
    angle_sd : measurement noise of the angle [rad] (0.1 deg)
    """

    q_theta: float = 20.0
    q_omega: float = 1.0
    r_delta: float = 60.0
    terminal_factor: float = 10.0
    slack_linear: float = 1e3
    slack_quadratic: float = 1e5
    ekf_sd: tuple[float, ...] = (20.0, 5.0, 1e-4, 0.02, 0.05)
    angle_sd: float = math.radians(0.1)

    def vector(self) -> np.ndarray:
        """The weights as the numeric input of the generated functions (``nmpc_functions.n_weights`` long)."""
        return np.array(
            [
                self.q_theta,
                self.q_omega,
                self.r_delta,
                self.terminal_factor,
                self.slack_linear,
                self.slack_quadratic,
                *self.ekf_sd,
                self.angle_sd,
            ],
            dtype=float,
        )


@dataclass(frozen=True)
class TwoMuscleNMPCWeights(NMPCWeights):
    """:class:`NMPCWeights` of the two-muscle NMPC.

    Attributes
    ----------
    ekf_sd : process noise per sample of (K_q, F_q, K_h, F_h [N/m, N], θ [rad], ω [rad/s], d [N m])
    cocontraction : weight c of α_q α_h per predicted sample [-]
    """

    ekf_sd: tuple[float, ...] = (20.0, 5.0, 20.0, 5.0, 1e-4, 0.02, 0.05)
    cocontraction: float = 10.0

    def vector(self) -> np.ndarray:
        """The weights as the numeric input of the generated functions, the co-contraction weight last."""
        return np.append(super().vector(), self.cocontraction)


def prediction_model(model: Subject) -> Subject:
    """The controller's model as the NMPC predicts with it: the reduced model without the joint stops.

    The stops (at -5 and 150 deg for the shipped subjects) lie outside the soft angle bounds, so a
    feasible plan never reaches them, but a real-time iteration's guess does during a fast
    extension, and there they are a stiff impact: the quadratic spring k_stop δ² and the
    Hunt-Crossley damping c_stop δ ω give rates up to c_stop δ / I ≈ 900 1/s at 0.3 rad of
    penetration, beyond what the prediction's RK4 (``substeps`` steps of Ts, 5 ms: stable up to
    about 560 1/s) integrates. Such a guess diverged (θ of 10⁴ rad) and was restarted;
    ``docs/control-mpc-pp.md`` 3b has the figures. The plant keeps its stops.

    >>> from fesknee.model.params import load_subject
    >>> prediction_model(load_subject("healthy")).passive.stop_stiffness
    0.0
    """
    return model.replace(**{"passive.stop_stiffness": 0.0, "passive.stop_damping": 0.0})


@dataclass(frozen=True, eq=False)
class NMPCState:
    """Everything the controller carries from one sample to the next (immutable arrays).

    Attributes
    ----------
    x : EKF prediction x̂(k|k-1): (K, F, θ, ω, d), or (K_q, F_q, K_h, F_h, θ, ω, d) with two muscles
    P : its covariance
    S : shooting nodes of the warm start (states, N + 1)
    A : controls of the warm start, each muscle's Nu moves in turn (m Nu,)
    alpha : recruitments applied at the previous sample (m,)
    lam_x, lam_a : QP multipliers of the previous solve (warm start of active-set solvers)
    """

    x: np.ndarray
    P: np.ndarray
    S: np.ndarray
    A: np.ndarray
    alpha: np.ndarray
    lam_x: np.ndarray
    lam_a: np.ndarray


def _frozen(a: npt.ArrayLike) -> np.ndarray:
    out: np.ndarray = np.array(a, dtype=float)
    out.flags.writeable = False
    return out


@dataclass(frozen=True)
class NMPCConfig:
    """Options of the nonlinear MPC of the quadriceps (``nmpc-q``; the defaults are written here only). Angles [rad].

    Attributes
    ----------
    horizon : prediction horizon N [samples]
    control_horizon : Nu free recruitments (held after Nu), 1 <= Nu <= N; None: min(10, N), the
        chapter's Hu. Nu = N (no move blocking) is the problem do-mpc solves: about 2x slower,
        ``mpc-steps`` RMSE 0.1 deg better.
    theta_bounds : soft bounds of the knee angle (θ_min, θ_max) [rad]
    weights : cost weights, soft-bound penalties and EKF noise levels
    qp_solver : CasADi conic plugin for the condensed QP, one of :data:`QP_SOLVERS`
    substeps : RK4 steps per sample in the prediction model
    sv : reduced-model form, one of :data:`fesknee.model.reduced.SV_MODES`
    actuation : how α becomes stimulation; its frequency is the one the reduced model averages over;
        the fixed current None (default): the subject's full-recruitment current at 500 us
        (:func:`~fesknee.control.actuation.for_subject`, set at design)
    codegen : compile the generated functions to C when a compiler is available
    """

    MUSCLES: ClassVar[int] = 1
    WEIGHTS: ClassVar[type[NMPCWeights]] = NMPCWeights
    horizon: int = 30
    control_horizon: int | None = None
    theta_bounds: tuple[float, float] = (0.0, math.pi / 2)
    weights: NMPCWeights = NMPCWeights()
    qp_solver: str = "daqp"
    substeps: int = 2
    sv: str = "resolved"
    actuation: Actuation = Actuation(mode="pulse_width", current=None)
    codegen: bool = True

    def __post_init__(self) -> None:
        n = check_int("horizon", self.horizon, 1)
        nu = min(10, n) if self.control_horizon is None else check_int("control_horizon", self.control_horizon, 1, n)
        object.__setattr__(self, "horizon", n)
        object.__setattr__(self, "control_horizon", nu)
        object.__setattr__(self, "theta_bounds", check_angle_bounds("theta_bounds", self.theta_bounds))
        if not isinstance(self.weights, self.WEIGHTS):
            raise ValueError(f"weights must be a {self.WEIGHTS.__name__}, got {self.weights!r}")
        states = MUSCLE_STATES[self.MUSCLES] + 1
        if len(self.weights.ekf_sd) != states:
            raise ValueError(f"weights.ekf_sd needs {states} values (one per EKF state), got {self.weights.ekf_sd!r}")
        for i, v in enumerate(self.weights.vector()):
            check_nonnegative(f"weights[{i}]", v)
        if self.qp_solver not in QP_SOLVERS:
            raise ValueError(f"qp_solver must be one of {QP_SOLVERS}, got {self.qp_solver!r}")
        object.__setattr__(self, "substeps", check_int("substeps", self.substeps, 1, 64))
        if self.sv not in SV_MODES:
            raise ValueError(f"sv must be one of {SV_MODES}, got {self.sv!r}")
        if not isinstance(self.actuation, Actuation):
            raise ValueError(f"actuation must be an Actuation, got {self.actuation!r}")
        object.__setattr__(self, "codegen", bool(self.codegen))


@dataclass(frozen=True)
class TwoMuscleNMPCConfig(NMPCConfig):
    """Options of the two-muscle NMPC (``nmpc``): :class:`NMPCConfig` with both muscles.

    Attributes
    ----------
    theta_bounds : soft bounds of the knee angle [rad]; the upper one the envelope's default flexion guard
    weights : :class:`TwoMuscleNMPCWeights` (the co-contraction weight among them)
    co_contraction : allow both muscles in one command (the envelope must allow it too)
    """

    MUSCLES: ClassVar[int] = 2
    WEIGHTS: ClassVar[type[NMPCWeights]] = TwoMuscleNMPCWeights
    theta_bounds: tuple[float, float] = (0.0, math.radians(140.0))
    weights: NMPCWeights = TwoMuscleNMPCWeights()
    co_contraction: bool = False

    def __post_init__(self) -> None:
        super().__post_init__()
        if not isinstance(self.co_contraction, bool):
            raise ValueError(f"co_contraction must be true or false, got {self.co_contraction!r}")


def _control_horizon(cfg: NMPCConfig) -> int:
    """Nu of ``cfg`` (``NMPCConfig.__post_init__`` has resolved None to min(10, N))."""
    if cfg.control_horizon is None:
        raise ValueError("NMPCConfig.control_horizon is unresolved: build the config with NMPCConfig(...)")
    return cfg.control_horizon


class _Workspace:
    """The three functions on preallocated buffers, wired together in memory (scratch of one design)."""

    def __init__(self, model: Subject, cfg: NMPCConfig, functions: FunctionCache) -> None:
        nu = _control_horizon(cfg)
        m = cfg.MUSCLES
        prepare, update = functions.get(cfg.horizon, nu, cfg.substeps, cfg.sv, cfg.codegen, m)
        nz, na = m * nu + 1, 2 * cfg.horizon
        opts: dict[str, Any] = {"error_on_fail": False}
        if cfg.qp_solver == "qpoases":
            opts.update(printLevel="none", sparse=False)
        elif cfg.qp_solver == "osqp":
            opts.update(
                osqp={"verbose": False, "eps_abs": 1e-7, "eps_rel": 1e-7, "max_iter": 4000},
                warm_start_primal=True,
                warm_start_dual=True,
            )
        elif cfg.qp_solver == "qrqp":
            opts.update(print_iter=False, print_header=False, print_info=False)
        qp = ca.conic("nmpc_qp", cfg.qp_solver, {"h": ca.Sparsity.dense(nz, nz), "a": ca.Sparsity.dense(na, nz)}, opts)
        pr, up, qb = Buffered(prepare), Buffered(update), Buffered(qp)
        # Inputs that depend only on the design: parameters, weights, frequency, bounds.
        pr.args[7][:, 0] = param_vector(prediction_model(model))
        pr.args[8][:, 0] = cfg.weights.vector()
        self.angle_sd = float(cfg.weights.angle_sd)
        self.angle_sd_index = 6 + MUSCLE_STATES[m] + 1
        pr.args[9][0, 0] = cfg.actuation.frequency
        pr.args[11][:, 0] = cfg.theta_bounds
        # Wire the three functions together in memory: QP data, solution and guess are never copied.
        for i in range(7):
            qb.bind(i, pr.res[i])  # H, g, A, lba, uba, lbx, ubx
        up.bind(0, qb.res[0])  # z
        up.bind(1, pr.res[9])  # G
        up.bind(2, pr.res[10])  # h
        up.bind(3, pr.args[3])  # S
        up.bind(4, pr.args[4])  # A
        up.bind(5, pr.res[7])  # x(k|k)
        up.bind(6, pr.res[8])  # P(k|k)
        for i in range(7, 11):
            up.bind(i, pr.args[i])  # p, w, f, Ts
        for i, j in zip(range(11, 16), (2, 3, 4, 5, 6), strict=True):
            up.bind(i, pr.res[j])  # Acon, lba, uba, lbx, ubx (for the checks)
        self.prepare, self.update, self.qp, self.qp_raw = pr, up, qb, qp


@dataclass(frozen=True, eq=False)
class NMPC:
    """The nonlinear MPC design (frozen); see the module docstring. Build it with :func:`design` or :func:`design_two`.

    Attributes
    ----------
    name : ``"nmpc-q"`` (the quadriceps) or ``"nmpc"`` (both muscles)
    model : the controller's model (the reduced model of this subject)
    config : the options (:class:`NMPCConfig` or :class:`TwoMuscleNMPCConfig`)
    functions : the pure cache of built CasADi functions (shared by default)
    cache : the pure cache holding this design's buffers (rebuilt identically if dropped)
    """

    name: str
    model: Subject
    config: NMPCConfig
    functions: FunctionCache = field(default=FUNCTIONS, repr=False, compare=False)
    cache: DesignCache = field(default_factory=DesignCache, repr=False, compare=False)

    def workspace(self) -> _Workspace:
        """The buffers of the generated functions (built on first use)."""
        return self.cache.get("workspace", lambda _: _Workspace(self.model, self.config, self.functions))

    # -- protocol -------------------------------------------------------------------------------
    def reset(self, obs: Observation) -> NMPCState:
        """EKF at rest at the measured angle (muscles relaxed, no disturbance); guess = that rest."""
        cfg = self.config
        m, nx = cfg.MUSCLES, MUSCLE_STATES[cfg.MUSCLES]
        sd = np.asarray(cfg.weights.ekf_sd)
        P0 = np.diag([100.0, 50.0] * m + [np.radians(1.0), 0.2, 2.0]) ** 2 + np.diag(sd**2)
        theta = float(obs.theta) if math.isfinite(obs.theta) else float(cfg.theta_bounds[1])
        x0 = np.zeros(nx + 1)
        x0[nx - 2] = theta
        S = np.tile(x0[:nx, None], (1, cfg.horizon + 1))
        nu = _control_horizon(cfg)
        nz, na = m * nu + 1, 2 * cfg.horizon
        return NMPCState(
            _frozen(x0),
            _frozen(P0),
            _frozen(S),
            _frozen(np.zeros(m * nu)),
            _frozen(np.zeros(m)),
            _frozen(np.zeros(nz)),
            _frozen(np.zeros(na)),
        )

    def step(self, state: NMPCState, obs: Observation) -> tuple[tuple[Stim, Stim], NMPCState, dict[str, float]]:
        """One real-time iteration: EKF correction, linearise and condense, QP, step and shift, EKF prediction."""
        t_start = time.perf_counter()
        cfg = self.config
        m = cfg.MUSCLES
        ith = MUSCLE_STATES[m] - 2
        has_ref = math.isfinite(obs.theta_ref)
        ws = self.workspace()
        pr, qp, up = ws.prepare, ws.qp, ws.update
        a = pr.args
        a[0][:, 0] = state.x
        a[1][:] = state.P
        measured = math.isfinite(obs.theta)
        theta_est = state.x[ith] if math.isfinite(state.x[ith]) else 0.0
        # a missing sample: no correction (the measurement's variance made huge for this sample only)
        a[2][0, 0] = obs.theta if measured else theta_est
        a[8][ws.angle_sd_index, 0] = ws.angle_sd if measured else _MISSING_SD
        a[3][:] = state.S
        a[4][:] = state.A.reshape(a[4].shape, order="F") if has_ref else 0.0  # no reference: the plan is "nothing"
        a[5][:, 0] = state.alpha
        a[6][0, 0] = obs.theta_ref if has_ref else theta_est
        a[10][0, 0] = obs.period
        pr.ev()
        status = STATUS_OK
        if has_ref:
            qp.args[8][:, 0] = state.lam_x
            qp.args[9][:, 0] = state.lam_a
            qp.ev()
            up.ev()
            viol, finite, theta_max = up.res[6][:, 0]
            if m == 2 and viol <= _QP_TOL and not getattr(cfg, "co_contraction", True):
                viol, finite, theta_max = _one_muscle(ws, _control_horizon(cfg), (viol, finite, theta_max))
        if not has_ref or not viol <= _QP_TOL:
            if has_ref:
                status = STATUS_QP_FAILED  # apply the shifted plan of the last sample
            qp.res[0][:] = 0.0
            qp.res[2][:] = 0.0
            qp.res[3][:] = 0.0
            up.ev()
            viol, finite, theta_max = up.res[6][:, 0]
        alpha_res, A_next, S_next, x_next, P_next, _, _ = up.res
        u = alpha_res[:, 0].copy()
        alpha = np.where(u > 0.0, np.minimum(u, 1.0), 0.0)
        if not np.all(np.isfinite(u)):
            alpha, status = np.zeros(m), STATUS_NON_FINITE
        if not (math.isfinite(finite) and theta_max < 10.0):
            # The guess left the physical range (a diverged prediction): restart it from the estimate.
            status = max(status, STATUS_RESTARTED)
            if not (np.all(np.isfinite(x_next)) and np.all(np.isfinite(P_next))):
                fresh = self.reset(obs)
                x_next, P_next = fresh.x[:, None], fresh.P
            S_next = np.tile(x_next[: MUSCLE_STATES[m], :1], (1, cfg.horizon + 1))
            A_next = np.tile(alpha, (_control_horizon(cfg), 1))
            qp.res[2][:] = 0.0
            qp.res[3][:] = 0.0
        new = NMPCState(
            _frozen(x_next[:, 0]),
            _frozen(P_next),
            _frozen(S_next),
            _frozen(np.asarray(A_next).reshape(-1, order="F")),
            _frozen(alpha),
            _frozen(qp.res[3][:, 0]),
            _frozen(qp.res[2][:, 0]),
        )
        u = np.where(np.isfinite(u), u, 0.0)
        if m == 1:
            a_q = float(alpha[0])
            cmd = signed_to_command(a_q, self.model, cfg.actuation)
            signed, request = a_q, float(u[0])
        else:
            on = np.where(alpha >= MIN_ALPHA, alpha, 0.0)  # what the command delivers
            cmd = pair_to_command(float(on[0]), float(on[1]), self.model, cfg.actuation)
            signed, request = float(on[0] - on[1]), float(u[0] - u[1])
        info = {
            "alpha": signed,
            "u": request,
            "saturated": 1.0 if float(alpha.max()) >= 1.0 - 1e-9 else 0.0,
            "solver_ok": 1.0 if status == STATUS_OK else 0.0,
            "solve_time_ms": (time.perf_counter() - t_start) * 1e3,
        }
        return cmd, new, info

    # -- batched protocol -----------------------------------------------------------------------
    def reset_batch(
        self, obs: ObservationBatch, state: tuple[NMPCState, ...] | None = None, where: np.ndarray | None = None
    ) -> tuple[NMPCState, ...]:
        """:meth:`reset` of N plants (a tuple of N :class:`NMPCState`); with ``state`` and ``where``, only the
        runs ``where`` (a tuple of per-plant states is not merged array-wise: ``base.reset_where``)."""
        return reset_each(self, obs, state, where)

    def step_batch(
        self, state: tuple[NMPCState, ...], obs: ObservationBatch
    ) -> tuple[np.ndarray, tuple[NMPCState, ...], dict[str, Any]]:
        """:meth:`step` of N plants: the real-time iterations in a loop over the shared buffers.

        A loop, not CasADi ``map``: measured faster here (``docs/control-mpc-pp.md``).
        """
        out = [self.step(state[i], obs.item(i)) for i in range(obs.n)]
        states = tuple(o[1] for o in out)
        info = stack_info([o[2] for o in out])
        if self.config.MUSCLES == 1:
            return signed_to_array(info["alpha"], self.model, self.config.actuation), states, info
        return stack_commands([o[0] for o in out]), states, info


def _one_muscle(ws: _Workspace, nu: int, checks: tuple[float, float, float]) -> tuple[float, float, float]:
    """With both first moves on: the cheaper of the two QPs with the hamstrings', then the quadriceps', first
    move at 0 (its increment's upper bound set to its lower one), applied through ``update``.

    Keeps the unconstrained plan when its first move stimulates one muscle only (below :data:`MIN_ALPHA`).
    """
    qp, up, ubx, lbx = ws.qp, ws.update, ws.prepare.res[6], ws.prepare.res[5]
    first = up.res[0][:, 0]
    if not (first[0] >= MIN_ALPHA and first[1] >= MIN_ALPHA):
        return checks
    best: tuple[float, np.ndarray, np.ndarray, np.ndarray] | None = None
    lam_x0, lam_a0 = qp.args[8].copy(), qp.args[9].copy()
    for off in (nu, 0):  # the hamstrings' first increment, then the quadriceps'
        keep = ubx[off, 0]
        ubx[off, 0] = lbx[off, 0]
        qp.args[8][:], qp.args[9][:] = lam_x0, lam_a0
        qp.ev()
        ubx[off, 0] = keep
        up.ev()
        if up.res[6][0, 0] <= _QP_TOL:
            cost = float(qp.res[1][0, 0])
            if best is None or cost < best[0]:
                best = (cost, qp.res[0].copy(), qp.res[2].copy(), qp.res[3].copy())
    if best is None:
        return (math.inf, *checks[1:])
    qp.res[0][:], qp.res[2][:], qp.res[3][:] = best[1], best[2], best[3]
    up.ev()
    viol, finite, theta_max = up.res[6][:, 0]
    return float(viol), float(finite), float(theta_max)


@takes_options(NMPCConfig)
def design(model: Subject, **options: Any) -> NMPC:
    """``nmpc-q``: the nonlinear MPC of the quadriceps on the controller's ``model``.

    ``options`` are the fields of :class:`NMPCConfig`.
    """
    cfg = config_from_options("nmpc-q", NMPCConfig, options)
    return NMPC("nmpc-q", model, replace(cfg, actuation=for_subject(cfg.actuation, model)))


@takes_options(TwoMuscleNMPCConfig)
def design_two(model: Subject, **options: Any) -> NMPC:
    """``nmpc``: the nonlinear MPC with both muscles on the controller's ``model``.

    ``options`` are the fields of :class:`TwoMuscleNMPCConfig`.
    """
    cfg = config_from_options("nmpc", TwoMuscleNMPCConfig, options)
    return NMPC("nmpc", model, replace(cfg, actuation=for_subject(cfg.actuation, model)))
