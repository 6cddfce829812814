"""Nonlinear MPC on the reduced model: multiple shooting, Gauss-Newton SQP with real-time iterations.

Problem (every sample, Ts = ``period``, horizon N = ``horizon``)::

    min   Σ_{k=1..N} q_θ,k (θ_k - θ_d)² + q_ω ω_k² + r_Δ Σ_{j<Nu} (α_j - α_{j-1})² + ρ₁ ε + ρ₂ ε²
    s.t.  s_0 = x̂,  s_{k+1} = F(s_k, α_k, d̂)           (reduced model, Eq. 29, RK4 over Ts)
          0 <= α_j <= 1,  α_k = α_{Nu-1} for k >= Nu     (input, move blocking after Nu)
          θ_min - ε <= θ_k <= θ_max + ε,  ε >= 0          (soft output bounds, 0..90 deg)

with q_θ,N = ``terminal_factor`` q_θ, α_{-1} the recruitment applied last sample,
and d̂ the estimated input-disturbance torque (see below), held over the
horizon: at steady state Δα = 0 and θ = θ_d is reachable, so the tracking is
offset-free without a target calculation.

Solution (real-time iteration, Diehl et al. 2005). The shooting nodes s_k
and the controls α_j are the unknowns; each sample takes one Gauss-Newton SQP
step from the previous solution shifted by one sample: the dynamics are
linearised along the guess (CasADi automatic differentiation), the state
deviations are eliminated (condensing: a dense QP in the Nu control
increments and ε only), the QP is solved (``qp_solver``, default DAQP, a dual
active-set solver for small dense QPs) and the full step is taken on controls
and nodes.

State estimate. Only θ is measured. An extended Kalman filter on the same
discrete reduced model, augmented with an input-disturbance state d [N m]
entering as ``tau_ext`` and held constant (random walk), estimates
(K, F, θ, ω, d) in the current-estimator form: correct with θ_k, solve, then
predict with the applied α_k. Any model error (the plant is the full model,
pulsed, with its own relaxation) is attributed to d.

Speed. The three parts of a step -- EKF correction plus linearisation and
condensing (``prepare``), the QP, and the update, shift and EKF prediction
(``update``) -- are CasADi functions called through their buffer interface
(no argument conversion); ``prepare`` and ``update`` are generated C when a
compiler is available (:mod:`fesknee._codegen`; compiled once per machine and
horizon). Model parameters and weights are inputs of those functions, so one
compiled library serves every subject and tuning.

Weights (:class:`NMPCWeights`, not given by the chapter): q_θ = 20, q_ω = 1,
r_Δ = 60, terminal factor 10, chosen on ``mpc-steps`` (healthy, full-model
plant) from a small grid (q_ω in 0.5..5, r_Δ in 5..150): no overshoot,
settling in 0.9 s (90 -> 45 deg) and 0.55 s (45 -> 60 deg), RMSE 5.65 deg; a
smaller r_Δ or q_ω overshoots 2-11 deg, a larger one settles in 1.6-2.5 s.

Controller state. :class:`NMPCState` holds the EKF's estimate and covariance,
the shifted shooting nodes and controls (the warm start) and the QP's
multipliers; :meth:`NMPC.reset` builds it from the first measurement alone, so
two runs with the same observations give the same commands. The design object
holds only preallocated scratch buffers for the calls (overwritten at every
step, never read across steps): step one controller from one thread at a time.
Fallbacks: a failed QP applies the previous plan shifted by one sample
(``solver_status`` 1); a prediction that left the physical range restarts the
guess from the estimate (3); a non-finite recruitment sends nothing (2).

Examples
--------
>>> import numpy as np
>>> from fesknee.model.params import load_subject
>>> from fesknee.control.base import Observation
>>> c = design(load_subject("healthy"), codegen=False)   # the default, codegen=True, compiles once per machine
>>> obs = Observation(t=0.0, theta=np.radians(90), theta_ref=np.radians(45))
>>> st = c.reset(obs)
>>> cmd, st, info = c.step(st, obs)
>>> cmd[0].on, bool(0 < info["alpha"] <= 1), info["solver_ok"]
(True, True, 1.0)
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from .._codegen import fast_function
from ..model.knee import N_PARAMS, param_vector
from ..model.params import Subject
from ..model.reduced import DEFAULT_FREQUENCY, REDUCED_RHS
from ..model.stimulation import OFF, Stim, pulse_width_for
from .actuation import MIN_ALPHA, Actuation, alpha_to_stim
from .base import Observation

__all__ = ["NMPC", "NMPCState", "NMPCWeights", "design", "QP_SOLVERS", "SOLVER_STATUS"]

QP_SOLVERS = ("daqp", "qpoases", "qrqp", "osqp")
"""CasADi conic plugins accepted as ``qp_solver``. Measured on ``mpc-steps`` (``benchmarks/run.py``):
DAQP and qpOASES are equally fast (qpOASES keeps a hidden hot-start memory and prints a
banner), qrqp is about 4x slower, OSQP (first order) often stops at its iteration limit on
the condensed QP. DAQP is the default."""
NZ = 5
_QP_TOL = 1e-6
"""Largest bound violation [rad or -] of a QP solution taken as a success."""
SOLVER_STATUS = {
    0: "success",
    1: "qp_failed (shifted plan applied)",
    2: "non_finite (alpha = 0)",
    3: "guess_restarted (the prediction diverged; restarted from the estimate)",
}
"""Codes of ``info["solver_status"]`` (a number, so that it logs like every other value)."""
"""Estimated states: (K, F, θ, ω, d)."""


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
    angle_sd_deg : measurement noise of the angle [deg]
    """

    q_theta: float = 20.0
    q_omega: float = 1.0
    r_delta: float = 60.0
    terminal_factor: float = 10.0
    slack_linear: float = 1e3
    slack_quadratic: float = 1e5
    ekf_sd: tuple[float, float, float, float, float] = (20.0, 5.0, 1e-4, 0.02, 0.05)
    angle_sd_deg: float = 0.1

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
                self.angle_sd_deg,
            ],
            dtype=float,
        )


_NW = 12


def _discrete_model(substeps: int, sv: str):
    """SX function (x(4), alpha, d, p, f, Ts) -> x after Ts by ``substeps`` RK4 steps of the reduced model."""
    x = ca.SX.sym("x", 4)
    a, d, f, ts = ca.SX.sym("a"), ca.SX.sym("d"), ca.SX.sym("f"), ca.SX.sym("ts")
    p = ca.SX.sym("p", N_PARAMS)
    rhs = REDUCED_RHS[sv]
    u = ca.vertcat(a, d)
    h = ts / substeps
    xs = x
    for _ in range(substeps):
        k1 = rhs(xs, u, p, f)
        k2 = rhs(xs + h / 2 * k1, u, p, f)
        k3 = rhs(xs + h / 2 * k2, u, p, f)
        k4 = rhs(xs + h * k3, u, p, f)
        xs = xs + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return ca.Function("F", [x, a, d, p, f, ts], [xs])


def _build(N: int, Nu: int, substeps: int, sv: str):
    """The functions ``prepare`` and ``update`` of one real-time iteration (see module docstring).

    ``prepare`` is an MX function of three parts: the EKF correction (SX), the
    linearisation of the discrete model at the N shooting nodes (one SX function
    ``map``-ped over the nodes, so that generated code holds it once) and the
    condensing (SX); ``update`` is SX.
    """
    F = _discrete_model(substeps, sv)
    p, w, f, ts = ca.SX.sym("p", N_PARAMS), ca.SX.sym("w", _NW), ca.SX.sym("f"), ca.SX.sym("ts")
    sd, r_sd = w[6:11], w[11] * (np.pi / 180)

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
    qp_data = [H_m, g_m, *qp_data[2:]]
    names = ["xk", "P", "y", "S", "A", "a_prev", "ref", "p", "w", "f", "ts", "bounds"]
    prepare = ca.Function(
        f"nmpc_prepare_{N}_{Nu}_{substeps}_{sv}",
        [mx[n] for n in names],
        [*qp_data[:7], xc_m, Pc_m, *qp_data[7:]],
        names,
        ["H", "g", "Acon", "lba", "uba", "lbx", "ubx", "xc", "Pc", "G", "h"],
    )

    # Update: full step, shift by one sample, EKF prediction with the applied alpha.
    S, A = ca.SX.sym("S", 4, N + 1), ca.SX.sym("A", Nu)
    z = ca.SX.sym("z", Nu + 1)
    xc_, Pc_ = ca.SX.sym("xc", NZ), ca.SX.sym("Pc", NZ, NZ)
    Gs, hs = ca.SX.sym("G", 4 * (N + 1), Nu), ca.SX.sym("h", 4 * (N + 1))
    dz = z[:Nu]
    A_new = ca.fmin(ca.fmax(A + dz, 0), 1)
    S_new = ca.reshape(ca.vec(S) + Gs @ dz + hs, 4, N + 1)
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
        [z, Gs, hs, S, A, xc_, Pc_, p, w, f, ts, Acon_, lba_, uba_, lbx_, ubx_],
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


_CACHE: dict = {}


def _functions(N: int, Nu: int, substeps: int, sv: str, codegen: bool):
    """``prepare`` and ``update`` (dense, compiled if asked and possible), built once per structure."""
    key = (N, Nu, substeps, sv, codegen)
    if key not in _CACHE:
        prepare, update = _build(N, Nu, substeps, sv)
        # Compiled: the MX form (the node linearisation generated once, in a loop: small C, quick to
        # compile). Virtual machine: the SX form (everything inlined), several times faster to interpret.
        flat = prepare.expand()
        prepare = fast_function(prepare, fallback=flat) if codegen else flat
        if codegen:
            update = fast_function(update)
        _CACHE[key] = (_densify(prepare), _densify(update))
    return _CACHE[key]


class _Buffered:
    """A CasADi function evaluated through its buffer interface on preallocated numpy arrays."""

    def __init__(self, f: ca.Function):
        self.f = f
        self.buf, self.ev = f.buffer()
        self.args = [np.zeros(f.sparsity_in(i).shape, order="F") for i in range(f.n_in())]
        self.res = [np.zeros(f.sparsity_out(i).shape, order="F") for i in range(f.n_out())]
        for i, a in enumerate(self.args):
            if not f.sparsity_in(i).is_dense():
                raise ValueError(f"{f.name()}: input {i} is not dense")
            self.buf.set_arg(i, memoryview(a.reshape(-1, order="F")))
        for i, r in enumerate(self.res):
            self.buf.set_res(i, memoryview(r.reshape(-1, order="F")))

    def bind(self, i: int, array: np.ndarray):
        """Read input ``i`` straight from ``array`` (another function's output or input): no copy."""
        if array.shape != self.args[i].shape:
            raise ValueError(f"{self.f.name()}: input {i} has shape {self.args[i].shape}, got {array.shape}")
        self.args[i] = array
        self.buf.set_arg(i, memoryview(array.reshape(-1, order="F")))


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


def _frozen(a) -> np.ndarray:
    a = np.array(a, dtype=float)
    a.flags.writeable = False
    return a


@dataclass(frozen=True, eq=False)
class NMPC:
    """The nonlinear MPC design (frozen); see the module docstring."""

    name: str
    model: Subject
    horizon: int
    control_horizon: int
    period: float
    theta_bounds_deg: tuple[float, float]
    weights: NMPCWeights
    qp_solver: str
    substeps: int
    sv: str
    actuation: Actuation
    codegen: bool
    _fns: dict = field(init=False, repr=False, compare=False, default_factory=dict)

    def __post_init__(self):
        prepare, update = _functions(self.horizon, self.control_horizon, self.substeps, self.sv, self.codegen)
        nz, na = self.control_horizon + 1, 2 * self.horizon
        opts = {"error_on_fail": False}
        if self.qp_solver == "qpoases":
            opts.update(printLevel="none", sparse=False)
        elif self.qp_solver == "osqp":
            opts.update(
                osqp={"verbose": False, "eps_abs": 1e-7, "eps_rel": 1e-7, "max_iter": 4000},
                warm_start_primal=True,
                warm_start_dual=True,
            )
        elif self.qp_solver == "qrqp":
            opts.update(print_iter=False, print_header=False, print_info=False)
        qp = ca.conic("nmpc_qp", self.qp_solver, {"h": ca.Sparsity.dense(nz, nz), "a": ca.Sparsity.dense(na, nz)}, opts)
        pr, up, qb = _Buffered(prepare), _Buffered(update), _Buffered(qp)
        # Constant inputs, set once: parameters, weights, frequency, period, bounds.
        pr.args[7][:, 0] = param_vector(self.model)
        pr.args[8][:, 0] = self.weights.vector()
        pr.args[9][0, 0] = self.actuation.frequency
        pr.args[10][0, 0] = self.period
        pr.args[11][:, 0] = np.radians(np.asarray(self.theta_bounds_deg, float))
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
        for i, j in zip(range(11, 16), (2, 3, 4, 5, 6)):
            up.bind(i, pr.res[j])  # Acon, lba, uba, lbx, ubx (for the checks)
        self._fns.update(prepare=pr, update=up, qp=qb, qp_raw=qp)

    def _stim(self, alpha: float) -> Stim:
        """:func:`~fesknee.control.actuation.alpha_to_stim`, scalar fast path for the pulse-width mode."""
        act, m = self.actuation, self.model.quadriceps
        if act.mode != "pulse_width":
            return alpha_to_stim(alpha, m, act)
        if alpha < MIN_ALPHA:
            return OFF
        return Stim(act.current, pulse_width_for(min(float(alpha), 1.0), act.current, m), act.frequency)

    # -- protocol -------------------------------------------------------------------------------
    def reset(self, obs: Observation) -> NMPCState:
        """EKF at rest at the measured angle (muscle relaxed, no disturbance); guess = that rest."""
        sd = np.asarray(self.weights.ekf_sd)
        P0 = np.diag([100.0, 50.0, np.radians(1.0), 0.2, 2.0]) ** 2 + np.diag(sd**2)
        x0 = np.array([0.0, 0.0, float(obs.theta), 0.0, 0.0])
        S = np.tile(x0[:4, None], (1, self.horizon + 1))
        nz, na = self.control_horizon + 1, 2 * self.horizon
        return NMPCState(
            _frozen(x0),
            _frozen(P0),
            _frozen(S),
            _frozen(np.zeros(self.control_horizon)),
            0.0,
            _frozen(np.zeros(nz)),
            _frozen(np.zeros(na)),
        )

    def step(self, state: NMPCState, obs: Observation):
        t_start = time.perf_counter()
        fns = self._fns
        pr, qp, up = fns["prepare"], fns["qp"], fns["update"]
        a = pr.args
        a[0][:, 0] = state.x
        a[1][:] = state.P
        a[2][0, 0] = obs.theta
        a[3][:] = state.S
        a[4][:, 0] = state.A
        a[5][0, 0] = state.alpha
        a[6][0, 0] = obs.theta_ref
        pr.ev()
        qp.args[8][:, 0] = state.lam_x
        qp.args[9][:, 0] = state.lam_a
        qp.ev()
        up.ev()
        status = 0
        viol, finite, theta_max = up.res[6][:, 0]
        if not viol <= _QP_TOL:
            status = 1  # QP failed: apply the shifted plan of the last sample
            qp.res[0][:] = 0.0
            qp.res[2][:] = 0.0
            qp.res[3][:] = 0.0
            up.ev()
            viol, finite, theta_max = up.res[6][:, 0]
        alpha, A_next, S_next, x_next, P_next, _, _ = up.res
        alpha = float(alpha[0, 0])
        alpha = 0.0 if alpha < 0.0 else 1.0 if alpha > 1.0 else alpha
        if not math.isfinite(alpha):
            alpha, status = 0.0, 2
        if not (math.isfinite(finite) and theta_max < 10.0):
            # The guess left the physical range (a diverged prediction): restart it from the estimate.
            status = max(status, 3)
            if not (np.all(np.isfinite(x_next)) and np.all(np.isfinite(P_next))):
                x_next, P_next = self.reset(obs).x[:, None], self.reset(obs).P
            S_next = np.tile(x_next[:4, :1], (1, self.horizon + 1))
            A_next = np.full((self.control_horizon, 1), alpha)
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
        cmd = (self._stim(alpha), OFF)
        info = {
            "alpha": alpha,
            "u": alpha,
            "saturated": float(alpha >= 1.0 - 1e-9),
            "solver_ok": float(status == 0),
            "solve_time_ms": (time.perf_counter() - t_start) * 1e3,
        }
        return cmd, new, info


def design(
    model: Subject,
    horizon: int = 30,
    period: float = 0.01,
    control_horizon: int | None = None,
    theta_bounds_deg: tuple[float, float] = (0.0, 90.0),
    weights: NMPCWeights = NMPCWeights(),
    qp_solver: str = "daqp",
    substeps: int = 2,
    sv: str = "resolved",
    actuation: Actuation = Actuation(mode="pulse_width", current=60.0),
    codegen: bool = True,
) -> NMPC:
    """A nonlinear MPC of the quadriceps on the controller's ``model``.

    Parameters
    ----------
    model : the controller's internal model (reduced model of this subject)
    horizon : prediction horizon N [samples]
    period : sampling period Ts [s]
    control_horizon : Nu, free recruitments (held after Nu samples), 1 <= Nu <= N; default N (no
        move blocking: the problem do-mpc solves). Nu = 10 is about 20 % faster and tracks
        ``mpc-steps`` 0.1 deg (RMSE) worse.
    theta_bounds_deg : soft bounds of the knee angle [deg]
    weights : cost weights, soft-bound penalties and EKF noise levels
    qp_solver : CasADi conic plugin for the condensed QP, one of :data:`QP_SOLVERS`
    substeps : RK4 steps per sample in the prediction model
    sv : reduced-model form (``"resolved"`` or ``"chapter"``)
    actuation : how alpha becomes stimulation (default: pulse width at 60 mA)
    codegen : compile the generated functions to C when a compiler is available
    """
    if not isinstance(horizon, (int, np.integer)) or horizon < 1:
        raise ValueError(f"horizon must be a positive integer, got {horizon!r}")
    if control_horizon is None:
        control_horizon = horizon
    if not isinstance(control_horizon, (int, np.integer)) or not 1 <= control_horizon <= horizon:
        raise ValueError(f"control_horizon must be an integer in [1, horizon={horizon}], got {control_horizon!r}")
    if not period > 0:
        raise ValueError(f"period must be > 0 s, got {period}")
    lo, hi = theta_bounds_deg
    if not lo < hi:
        raise ValueError(f"theta_bounds_deg must be (low, high) with low < high, got {theta_bounds_deg}")
    if qp_solver not in QP_SOLVERS:
        raise ValueError(f"qp_solver must be one of {QP_SOLVERS}, got {qp_solver!r}")
    if not isinstance(substeps, (int, np.integer)) or substeps < 1:
        raise ValueError(f"substeps must be a positive integer, got {substeps!r}")
    if actuation.frequency != DEFAULT_FREQUENCY and actuation.frequency <= 0:
        raise ValueError(f"actuation frequency must be > 0 Hz, got {actuation.frequency}")
    return NMPC(
        "nmpc",
        model,
        int(horizon),
        int(control_horizon),
        float(period),
        (float(lo), float(hi)),
        weights,
        qp_solver,
        int(substeps),
        sv,
        actuation,
        bool(codegen),
    )
