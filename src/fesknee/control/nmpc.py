"""Nonlinear MPC on the reduced model (Eq. 29): multiple shooting, Gauss-Newton SQP, real-time iterations.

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
``update`` (step, shift, EKF prediction) -- are CasADi functions called through their buffer
interface, generated C when a compiler is there (:mod:`fesknee._codegen`), kept in a pure
:class:`FunctionCache` (keyed by structure); their buffers are scratch in the design's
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

from .._codegen import fast_function
from ..model._math import rk4_expr
from ..model.knee import N_PARAMS, param_vector
from ..model.params import Subject
from ..model.reduced import REDUCED_RHS, SV_MODES
from ..model.stimulation import Stim
from .actuation import Actuation, for_subject, signed_to_array, signed_to_command
from .base import Observation, ObservationBatch
from .config import check_angle_bounds, check_int, check_nonnegative, config_from_options
from .design_cache import DesignCache

__all__ = [
    "NMPC",
    "NMPCConfig",
    "NMPCState",
    "NMPCWeights",
    "FunctionCache",
    "FUNCTIONS",
    "discrete_model",
    "prediction_model",
    "design",
    "QP_SOLVERS",
]

QP_SOLVERS = ("daqp", "qpoases", "qrqp", "osqp")
"""CasADi conic plugins accepted as ``qp_solver``. Measured on ``mpc-steps`` (``benchmarks/run.py``):
DAQP and qpOASES are equally fast (qpOASES keeps a hidden hot-start memory and prints a
banner), qrqp is about 4x slower, OSQP (first order) often stops at its iteration limit on
the condensed QP. DAQP is the default."""
NZ = 5
_QP_TOL = 1e-6
_MISSING_SD = 1e8
"""Angle noise sd [rad] standing for a missing sample in the EKF correction (gain ~ 1e-16)."""
"""Largest bound violation [rad or -] of a QP solution taken as a success."""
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
    ekf_sd: tuple[float, float, float, float, float] = (20.0, 5.0, 1e-4, 0.02, 0.05)
    angle_sd: float = math.radians(0.1)

    def vector(self) -> np.ndarray:
        """The weights as the numeric input of the generated functions."""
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


_NW = 12


def discrete_model(substeps: int, sv: str) -> ca.Function:
    """SX function (x(4), alpha, d, p, f, Ts) -> x after Ts: ``substeps`` RK4 steps of the reduced model.

    The RK4 formula is :func:`fesknee.model._math.rk4_expr` (the one in fesknee, re-exported by
    :mod:`fesknee.simulation.integrate`).
    """
    x = ca.SX.sym("x", 4)
    a, d, f, ts = ca.SX.sym("a"), ca.SX.sym("d"), ca.SX.sym("f"), ca.SX.sym("ts")
    p = ca.SX.sym("p", N_PARAMS)
    rhs = REDUCED_RHS[sv]
    u = ca.vertcat(a, d)
    return ca.Function("F", [x, a, d, p, f, ts], [rk4_expr(lambda xs: rhs(xs, u, p, f), x, ts, substeps)])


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


def _build(N: int, Nu: int, substeps: int, sv: str) -> tuple[ca.Function, ca.Function]:
    """The functions ``prepare`` and ``update`` of one real-time iteration (see module docstring).

    ``prepare`` is an MX function of three parts: the EKF correction (SX), the
    linearisation of the discrete model at the N shooting nodes (one SX function
    ``map``-ped over the nodes, so that generated code holds it once) and the
    condensing (SX); ``update`` is SX.
    """
    F = discrete_model(substeps, sv)
    p, w, f, ts = ca.SX.sym("p", N_PARAMS), ca.SX.sym("w", _NW), ca.SX.sym("f"), ca.SX.sym("ts")
    sd, r_sd = w[6:11], w[11]

    # EKF correction with the measured angle.
    xk, P, y = ca.SX.sym("xk", NZ), ca.SX.sym("P", NZ, NZ), ca.SX.sym("y")
    Sv = P[2, 2] + r_sd**2
    gain = P[:, 2] / Sv
    xc_e = xk + gain * (y - xk[2])
    Pc_e = P - gain @ gain.T * Sv
    ekf = ca.Function("ekf_correct", [xk, P, y, w], [xc_e, 0.5 * (Pc_e + Pc_e.T)])

    # Linearisation at one node, mapped over the horizon.
    sym_x, sym_a, sym_d = ca.SX.sym("sx", 4), ca.SX.sym("sa"), ca.SX.sym("sd")
    Fx = F(sym_x, sym_a, sym_d, p, f, ts)
    lin = ca.Function("lin", [sym_x, sym_a, sym_d, p, f, ts], [Fx, ca.jacobian(Fx, sym_x), ca.jacobian(Fx, sym_a)])
    lin_map = lin.map(N)

    # Condensing: Δs_k = G_k Δα + h_k from the node Jacobians. MX: matrix products stay products
    # (loops in generated code), not unrolled scalar code.
    X = ca.MX
    wc = X.sym("w", _NW)
    q_th, q_om, r_d, q_fac = (wc[i] for i in range(4))
    Fs, Ax, Bu = X.sym("Fs", 4, N), X.sym("Ax", 4, 4 * N), X.sym("Bu", 4, N)
    x0 = X.sym("x0", 4)
    a_prev, ref = X.sym("a_prev"), X.sym("ref")
    S, A = X.sym("S", 4, N + 1), X.sym("A", Nu)
    bounds = X.sym("bounds", 2)  # theta_min, theta_max [rad]
    G = [X.zeros(4, Nu)]
    hv = [x0 - S[:, 0]]
    for k in range(N):
        j = min(k, Nu - 1)
        Ak, Bk, Fk = Ax[:, 4 * k : 4 * k + 4], Bu[:, k], Fs[:, k]
        Gn = Ak @ G[-1]
        Gn[:, j] += Bk
        G.append(Gn)
        hv.append(Ak @ hv[-1] + Fk - S[:, k + 1])
    # Least-squares residuals r = J z + r0, z = (Δα, ε).
    rows_J, rows_r = [], []
    for k in range(1, N + 1):
        wt = ca.sqrt(q_th * (q_fac if k == N else 1.0))
        rows_J.append(wt * G[k][2, :])
        rows_r.append(wt * (S[2, k] + hv[k][2] - ref))
        rows_J.append(ca.sqrt(q_om) * G[k][3, :])
        rows_r.append(ca.sqrt(q_om) * (S[3, k] + hv[k][3]))
    eye = X.eye(Nu)
    for j in range(Nu):
        row = eye[j, :] - (eye[j - 1, :] if j > 0 else 0 * eye[0, :])
        rows_J.append(ca.sqrt(r_d) * row)
        rows_r.append(ca.sqrt(r_d) * (A[j] - (A[j - 1] if j > 0 else a_prev)))
    J, r0 = ca.densify(ca.vertcat(*rows_J)), ca.vertcat(*rows_r)
    Gth = ca.vertcat(*[G[k][2, :] for k in range(1, N + 1)])
    th_bar = ca.vertcat(*[S[2, k] + hv[k][2] for k in range(1, N + 1)])
    ones = X.ones(N, 1)
    Acon = ca.vertcat(ca.horzcat(Gth, ones), ca.horzcat(Gth, -ones))
    inf = ca.inf * ones
    lba = ca.vertcat(bounds[0] - th_bar, -inf)
    uba = ca.vertcat(inf, bounds[1] - th_bar)
    lbx = ca.vertcat(-A, 0)
    ubx = ca.vertcat(1 - A, ca.inf)
    Gall = ca.vertcat(*G)
    hall = ca.vertcat(*hv)
    condense = ca.Function(
        "condense", [Fs, Ax, Bu, x0, S, A, a_prev, ref, wc, bounds], [J, r0, Acon, lba, uba, lbx, ubx, Gall, hall]
    )

    mx = {
        n: ca.MX.sym(n, *shape)
        for n, shape in [
            ("xk", (NZ, 1)),
            ("P", (NZ, NZ)),
            ("y", (1, 1)),
            ("S", (4, N + 1)),
            ("A", (Nu, 1)),
            ("a_prev", (1, 1)),
            ("ref", (1, 1)),
            ("p", (N_PARAMS, 1)),
            ("w", (_NW, 1)),
            ("f", (1, 1)),
            ("ts", (1, 1)),
            ("bounds", (2, 1)),
        ]
    }
    xc_m, Pc_m = ekf(mx["xk"], mx["P"], mx["y"], mx["w"])
    a_nodes = ca.transpose(mx["A"][[min(k, Nu - 1) for k in range(N)]])
    Fs_m, Ax_m, Bu_m = lin_map(mx["S"][:, :N], a_nodes, xc_m[4], mx["p"], mx["f"], mx["ts"])
    qp_data = condense(Fs_m, Ax_m, Bu_m, xc_m[:4], mx["S"], mx["A"], mx["a_prev"], mx["ref"], mx["w"], mx["bounds"])
    # Gauss-Newton Hessian and gradient of ½|J z + r0|², by dense products (a loop in generated code).
    Jm, r0m = qp_data[0], qp_data[1]
    H_m = ca.blockcat([[ca.mtimes(Jm.T, Jm), ca.MX.zeros(Nu, 1)], [ca.MX.zeros(1, Nu), mx["w"][5]]])
    g_m = ca.vertcat(ca.mtimes(Jm.T, r0m), mx["w"][4])
    qp_out = [H_m, g_m, *qp_data[2:]]
    names = ["xk", "P", "y", "S", "A", "a_prev", "ref", "p", "w", "f", "ts", "bounds"]
    prepare = ca.Function(
        f"nmpc_prepare_{N}_{Nu}_{substeps}_{sv}",
        [mx[n] for n in names],
        [*qp_out[:7], xc_m, Pc_m, *qp_out[7:]],
        names,
        ["H", "g", "Acon", "lba", "uba", "lbx", "ubx", "xc", "Pc", "G", "h"],
    )

    # Update: full step, shift by one sample, EKF prediction with the applied alpha.
    S_u, A_u = ca.SX.sym("S", 4, N + 1), ca.SX.sym("A", Nu)
    z = ca.SX.sym("z", Nu + 1)
    xc_, Pc_ = ca.SX.sym("xc", NZ), ca.SX.sym("Pc", NZ, NZ)
    Gs, hs = ca.SX.sym("G", 4 * (N + 1), Nu), ca.SX.sym("h", 4 * (N + 1))
    dz = z[:Nu]
    A_new = ca.fmin(ca.fmax(A_u + dz, 0), 1)
    S_new = ca.reshape(ca.vec(S_u) + Gs @ dz + hs, 4, N + 1)
    alpha0 = A_new[0]
    d_ = xc_[4]
    S_shift = ca.horzcat(S_new[:, 1:], F(S_new[:, N], A_new[Nu - 1], d_, p, f, ts))
    A_shift = ca.vertcat(A_new[1:], A_new[Nu - 1]) if Nu > 1 else A_new
    xa = ca.SX.sym("xa", NZ)
    fa = ca.vertcat(F(xa[:4], alpha0, xa[4], p, f, ts), xa[4])
    Phi = ca.jacobian(fa, xa)
    x_next = ca.substitute(fa, xa, xc_)
    Phi_c = ca.substitute(Phi, xa, xc_)
    Q = ca.diag(sd**2)
    P_next = Phi_c @ Pc_ @ Phi_c.T + Q
    P_next = 0.5 * (P_next + P_next.T)
    # Checks, computed here rather than in Python: the QP solution's worst bound violation (NaN if
    # it is not finite) and a number that is finite only if the new guess and estimate are, with
    # the largest |θ| of the new guess.
    Acon_, lba_, uba_ = ca.SX.sym("Acon", 2 * N, Nu + 1), ca.SX.sym("lba", 2 * N), ca.SX.sym("uba", 2 * N)
    lbx_, ubx_ = ca.SX.sym("lbx", Nu + 1), ca.SX.sym("ubx", Nu + 1)
    Az = Acon_ @ z
    viol = ca.mmax(ca.vertcat(ca.fmax(ca.fmax(lba_ - Az, Az - uba_), 0), ca.fmax(ca.fmax(lbx_ - z, z - ubx_), 0)))
    viol = viol + 0 * ca.sum1(z)  # NaN in z propagates (fmax drops NaN)
    finite = ca.sum1(ca.vec(S_shift)) + ca.sum1(x_next) + ca.sum1(ca.vec(P_next)) + ca.sum1(A_shift)
    update = ca.Function(
        f"nmpc_update_{N}_{Nu}_{substeps}_{sv}",
        [z, Gs, hs, S_u, A_u, xc_, Pc_, p, w, f, ts, Acon_, lba_, uba_, lbx_, ubx_],
        [
            alpha0,
            A_shift,
            S_shift,
            x_next,
            P_next,
            S_new[2, :],
            ca.vertcat(viol, finite, ca.mmax(ca.fabs(S_shift[2, :]))),
        ],
        ["z", "G", "h", "S", "A", "xc", "Pc", "p", "w", "f", "ts", "Acon", "lba", "uba", "lbx", "ubx"],
        ["alpha", "A_next", "S_next", "x_next", "P_next", "theta_pred", "checks"],
    )
    return prepare, update


class FunctionCache:
    """The built ``prepare`` and ``update`` functions per problem structure: a pure cache.

    Keyed by (N, Nu, substeps, sv, codegen); what it holds depends only on the
    key (CasADi functions are immutable: parameters, weights and period are their
    inputs), so one instance can serve every design. Building takes about 0.2 s;
    compiled code is also kept on disk by :mod:`fesknee._codegen`.
    """

    def __init__(self) -> None:
        self._entries: dict[tuple[int, int, int, str, bool], tuple[ca.Function, ca.Function]] = {}

    def get(self, N: int, Nu: int, substeps: int, sv: str, codegen: bool) -> tuple[ca.Function, ca.Function]:
        """``(prepare, update)``, dense, compiled if asked and possible."""
        key = (N, Nu, substeps, sv, codegen)
        if key not in self._entries:
            prepare, update = _build(N, Nu, substeps, sv)
            # Compiled: the MX form (the node linearisation generated once, in a loop: small C, quick to
            # compile). Virtual machine: the SX form (everything inlined), several times faster to interpret.
            flat = prepare.expand()
            prepare = fast_function(prepare, fallback=flat) if codegen else flat
            if codegen:
                update = fast_function(update)
            self._entries[key] = (_densify(prepare), _densify(update))
        return self._entries[key]


FUNCTIONS = FunctionCache()
"""The default :class:`FunctionCache` of every :class:`NMPC` (pass your own as ``NMPC.functions``)."""


class _Buffered:
    """A CasADi function evaluated through its buffer interface on preallocated numpy arrays."""

    def __init__(self, f: ca.Function) -> None:
        self.f = f
        self.buf, self.ev = f.buffer()
        self.args = [np.zeros(f.sparsity_in(i).shape, order="F") for i in range(f.n_in())]
        self.res = [np.zeros(f.sparsity_out(i).shape, order="F") for i in range(f.n_out())]
        for i, a in enumerate(self.args):
            if not f.sparsity_in(i).is_dense():
                raise ValueError(f"{f.name()}: input {i} is not dense")
            # CasADi's stub has the C++ signature (buffer, size); its Python wrapper takes the buffer alone
            self.buf.set_arg(i, memoryview(a.reshape(-1, order="F")))  # type: ignore[call-arg, arg-type]
        for i, r in enumerate(self.res):
            self.buf.set_res(i, memoryview(r.reshape(-1, order="F")))  # type: ignore[call-arg, arg-type]

    def bind(self, i: int, array: np.ndarray) -> None:
        """Read input ``i`` straight from ``array`` (another function's output or input): no copy."""
        if array.shape != self.args[i].shape:
            raise ValueError(f"{self.f.name()}: input {i} has shape {self.args[i].shape}, got {array.shape}")
        self.args[i] = array
        # (CasADi's stub: see __init__)
        self.buf.set_arg(i, memoryview(array.reshape(-1, order="F")))  # type: ignore[call-arg, arg-type]


def _densify(f: ca.Function) -> ca.Function:
    """Wrap ``f`` so that every input and output is dense (needed by the buffer interface)."""
    ins = [ca.MX.sym(f.name_in(i), f.sparsity_in(i).shape) for i in range(f.n_in())]
    outs = f.call(ins)
    return ca.Function(f.name() + "_dense", ins, [ca.densify(o) for o in outs], f.name_in(), f.name_out())


@dataclass(frozen=True, eq=False)
class NMPCState:
    """Everything the controller carries from one sample to the next (immutable arrays).

    Attributes
    ----------
    x : EKF prediction x̂(k|k-1) = (K, F, θ, ω, d) [N/m, N, rad, rad/s, N m]
    P : its covariance (5, 5)
    S : shooting nodes of the warm start (4, N + 1)
    A : controls of the warm start (Nu,)
    alpha : recruitment applied at the previous sample
    lam_x, lam_a : QP multipliers of the previous solve (warm start of active-set solvers)
    """

    x: np.ndarray
    P: np.ndarray
    S: np.ndarray
    A: np.ndarray
    alpha: float
    lam_x: np.ndarray
    lam_a: np.ndarray


def _frozen(a: npt.ArrayLike) -> np.ndarray:
    out: np.ndarray = np.array(a, dtype=float)
    out.flags.writeable = False
    return out


@dataclass(frozen=True)
class NMPCConfig:
    """Options of the nonlinear MPC (the defaults are written here only). Angles [rad].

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
        if not isinstance(self.weights, NMPCWeights):
            raise ValueError(f"weights must be an NMPCWeights, got {self.weights!r}")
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


def _control_horizon(cfg: NMPCConfig) -> int:
    """Nu of ``cfg`` (``NMPCConfig.__post_init__`` has resolved None to min(10, N))."""
    if cfg.control_horizon is None:
        raise ValueError("NMPCConfig.control_horizon is unresolved: build the config with NMPCConfig(...)")
    return cfg.control_horizon


class _Workspace:
    """The three functions on preallocated buffers, wired together in memory (scratch of one design)."""

    def __init__(self, model: Subject, cfg: NMPCConfig, functions: FunctionCache) -> None:
        nu = _control_horizon(cfg)
        prepare, update = functions.get(cfg.horizon, nu, cfg.substeps, cfg.sv, cfg.codegen)
        nz, na = nu + 1, 2 * cfg.horizon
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
        pr, up, qb = _Buffered(prepare), _Buffered(update), _Buffered(qp)
        # Inputs that depend only on the design: parameters, weights, frequency, bounds.
        pr.args[7][:, 0] = param_vector(prediction_model(model))
        pr.args[8][:, 0] = cfg.weights.vector()
        self.angle_sd = float(cfg.weights.angle_sd)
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
    """The nonlinear MPC design (frozen); see the module docstring. Build it with :func:`design`.

    Attributes
    ----------
    model : the controller's model (the reduced model of this subject)
    config : the options
    functions : the pure cache of built CasADi functions (shared by default)
    cache : the pure cache holding this design's buffers (rebuilt identically if dropped)
    """

    name: ClassVar[str] = "nmpc"
    model: Subject
    config: NMPCConfig
    functions: FunctionCache = field(default=FUNCTIONS, repr=False, compare=False)
    cache: DesignCache = field(default_factory=DesignCache, repr=False, compare=False)

    def workspace(self) -> _Workspace:
        """The buffers of the generated functions (built on first use)."""
        return self.cache.get("workspace", lambda _: _Workspace(self.model, self.config, self.functions))

    # -- protocol -------------------------------------------------------------------------------
    def reset(self, obs: Observation) -> NMPCState:
        """EKF at rest at the measured angle (muscle relaxed, no disturbance); guess = that rest."""
        cfg = self.config
        sd = np.asarray(cfg.weights.ekf_sd)
        P0 = np.diag([100.0, 50.0, np.radians(1.0), 0.2, 2.0]) ** 2 + np.diag(sd**2)
        theta = float(obs.theta) if math.isfinite(obs.theta) else float(cfg.theta_bounds[1])
        x0 = np.array([0.0, 0.0, theta, 0.0, 0.0])
        S = np.tile(x0[:4, None], (1, cfg.horizon + 1))
        nu = _control_horizon(cfg)
        nz, na = nu + 1, 2 * cfg.horizon
        return NMPCState(
            _frozen(x0),
            _frozen(P0),
            _frozen(S),
            _frozen(np.zeros(nu)),
            0.0,
            _frozen(np.zeros(nz)),
            _frozen(np.zeros(na)),
        )

    def step(self, state: NMPCState, obs: Observation) -> tuple[tuple[Stim, Stim], NMPCState, dict[str, float]]:
        """One real-time iteration: EKF correction, linearise and condense, QP, step and shift, EKF prediction."""
        t_start = time.perf_counter()
        has_ref = math.isfinite(obs.theta_ref)
        ws = self.workspace()
        pr, qp, up = ws.prepare, ws.qp, ws.update
        a = pr.args
        a[0][:, 0] = state.x
        a[1][:] = state.P
        measured = math.isfinite(obs.theta)
        # a missing sample: no correction (the measurement's variance made huge for this sample only)
        a[2][0, 0] = obs.theta if measured else (state.x[2] if math.isfinite(state.x[2]) else 0.0)
        a[8][11, 0] = ws.angle_sd if measured else _MISSING_SD
        a[3][:] = state.S
        a[4][:, 0] = state.A if has_ref else 0.0  # no reference: the plan is "nothing", no QP
        a[5][0, 0] = state.alpha
        a[6][0, 0] = obs.theta_ref if has_ref else (state.x[2] if math.isfinite(state.x[2]) else 0.0)
        a[10][0, 0] = obs.period
        pr.ev()
        status = STATUS_OK
        if has_ref:
            qp.args[8][:, 0] = state.lam_x
            qp.args[9][:, 0] = state.lam_a
            qp.ev()
            up.ev()
            viol, finite, theta_max = up.res[6][:, 0]
        if not has_ref or not viol <= _QP_TOL:
            if has_ref:
                status = STATUS_QP_FAILED  # apply the shifted plan of the last sample
            qp.res[0][:] = 0.0
            qp.res[2][:] = 0.0
            qp.res[3][:] = 0.0
            up.ev()
            viol, finite, theta_max = up.res[6][:, 0]
        alpha_res, A_next, S_next, x_next, P_next, _, _ = up.res
        u = float(alpha_res[0, 0])
        alpha = 0.0 if not u > 0.0 else 1.0 if u > 1.0 else u
        if not math.isfinite(u):
            alpha, status = 0.0, STATUS_NON_FINITE
        if not (math.isfinite(finite) and theta_max < 10.0):
            # The guess left the physical range (a diverged prediction): restart it from the estimate.
            status = max(status, STATUS_RESTARTED)
            if not (np.all(np.isfinite(x_next)) and np.all(np.isfinite(P_next))):
                fresh = self.reset(obs)
                x_next, P_next = fresh.x[:, None], fresh.P
            S_next = np.tile(x_next[:4, :1], (1, self.config.horizon + 1))
            A_next = np.full((_control_horizon(self.config), 1), alpha)
            qp.res[2][:] = 0.0
            qp.res[3][:] = 0.0
        new = NMPCState(
            _frozen(x_next[:, 0]),
            _frozen(P_next),
            _frozen(S_next),
            _frozen(A_next[:, 0]),
            alpha,
            _frozen(qp.res[3][:, 0]),
            _frozen(qp.res[2][:, 0]),
        )
        cmd = signed_to_command(alpha, self.model, self.config.actuation)
        info = {
            "alpha": alpha,
            "u": u if math.isfinite(u) else 0.0,
            "saturated": 1.0 if alpha >= 1.0 - 1e-9 else 0.0,
            "solver_ok": 1.0 if status == STATUS_OK else 0.0,
            "solve_time_ms": (time.perf_counter() - t_start) * 1e3,
        }
        return cmd, new, info

    # -- batched protocol -----------------------------------------------------------------------
    def reset_batch(self, obs: ObservationBatch) -> tuple[NMPCState, ...]:
        """:meth:`reset` of N plants: a tuple of N :class:`NMPCState`."""
        return tuple(self.reset(obs.item(i)) for i in range(obs.n))

    def step_batch(
        self, state: tuple[NMPCState, ...], obs: ObservationBatch
    ) -> tuple[np.ndarray, tuple[NMPCState, ...], dict[str, np.ndarray]]:
        """:meth:`step` of N plants: the real-time iterations in a loop over the shared buffers.

        A loop, not CasADi ``map``: measured faster here (``docs/control-mpc-pp.md``).
        """
        n = obs.n
        alpha, u, sat, ok, ms = (np.zeros(n) for _ in range(5))
        states = []
        for i in range(n):
            _, st, info = self.step(state[i], obs.item(i))
            states.append(st)
            alpha[i], u[i], sat[i], ok[i], ms[i] = (
                info["alpha"],
                info["u"],
                info["saturated"],
                info["solver_ok"],
                info["solve_time_ms"],
            )
        cmds = signed_to_array(alpha, self.model, self.config.actuation)
        return cmds, tuple(states), {"alpha": alpha, "u": u, "saturated": sat, "solver_ok": ok, "solve_time_ms": ms}


def design(model: Subject, **options: Any) -> NMPC:
    """A nonlinear MPC of the quadriceps on the controller's ``model``.

    ``options`` are the fields of :class:`NMPCConfig`.
    """
    cfg = config_from_options("nmpc", NMPCConfig, options)
    return NMPC(model, replace(cfg, actuation=for_subject(cfg.actuation, model)))
