"""The generated functions of the NMPC's real-time iteration (CasADi), their cache and buffers.

``discrete_model`` is the prediction (RK4 of the reduced model, one or two muscles); ``_build``
writes the two functions of one real-time iteration -- ``prepare`` (EKF correction, linearisation
at the shooting nodes, condensing) and ``update`` (step, shift, EKF prediction) -- for
:mod:`fesknee.control.nmpc`; :class:`FunctionCache` keeps them by problem structure, compiled when a
compiler is there (:mod:`fesknee._codegen`); :class:`Buffered` calls one on preallocated arrays.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from .._codegen import fast_function
from ..model._math import rk4_expr
from ..model.knee import N_PARAMS
from ..model.reduced import REDUCED_RHS, REDUCED_TWO_RHS

__all__ = ["discrete_model", "n_weights", "FunctionCache", "FUNCTIONS", "Buffered", "MUSCLE_STATES"]


def discrete_model(substeps: int, sv: str, muscles: int = 1) -> ca.Function:
    """SX function (x, alpha, d, p, f, Ts) -> x after Ts: ``substeps`` RK4 steps of the reduced model.

    ``muscles`` 1: the reduced model (x of 4, alpha scalar); 2: the two-muscle one (x of 6, alpha of 2,
    :func:`~fesknee.model.reduced.reduced_two_rhs_expr`). The RK4 formula is
    :func:`fesknee.model._math.rk4_expr` (the one in fesknee, re-exported by
    :mod:`fesknee.simulation.integrate`).
    """
    nx = MUSCLE_STATES[muscles]
    x = ca.SX.sym("x", nx)
    a = ca.SX.sym("a", muscles)
    d, f, ts = ca.SX.sym("d"), ca.SX.sym("f"), ca.SX.sym("ts")
    p = ca.SX.sym("p", N_PARAMS)
    rhs = REDUCED_RHS[sv] if muscles == 1 else REDUCED_TWO_RHS[sv]
    u = ca.vertcat(a, d)
    return ca.Function("F", [x, a, d, p, f, ts], [rk4_expr(lambda xs: rhs(xs, u, p, f), x, ts, substeps)])


MUSCLE_STATES = {1: 4, 2: 6}
"""States of the prediction model by number of muscles: (K, F, θ, ω), or (K_q, F_q, K_h, F_h, θ, ω)."""


def n_weights(muscles: int) -> int:
    """Length of the weights vector of the generated functions (:meth:`NMPCWeights.vector`)."""
    return 7 + MUSCLE_STATES[muscles] + 1 + (muscles - 1)


def _build(N: int, Nu: int, substeps: int, sv: str, muscles: int = 1) -> tuple[ca.Function, ca.Function]:
    """The functions ``prepare`` and ``update`` of one real-time iteration (see module docstring).

    ``prepare`` is an MX function of three parts: the EKF correction (SX), the
    linearisation of the discrete model at the N shooting nodes (one SX function
    ``map``-ped over the nodes, so that generated code holds it once) and the
    condensing (SX); ``update`` is SX. With two muscles the increments are (Δα_q (Nu), Δα_h (Nu)) and
    the co-contraction cost c Σ_k α_q,k α_h,k enters by its exact gradient and the Hessian of its
    convex part (c/4)(α_q + α_h)² (a generalised Gauss-Newton step: the QP stays convex).
    """
    m, nx = muscles, MUSCLE_STATES[muscles]
    nz_x, ith, iom = nx + 1, nx - 2, nx - 1  # EKF states, indices of θ and ω
    nw = n_weights(m)
    F = discrete_model(substeps, sv, m)
    p, w, f, ts = ca.SX.sym("p", N_PARAMS), ca.SX.sym("w", nw), ca.SX.sym("f"), ca.SX.sym("ts")
    sd, r_sd = w[6 : 6 + nz_x], w[6 + nz_x]

    # EKF correction with the measured angle.
    xk, P, y = ca.SX.sym("xk", nz_x), ca.SX.sym("P", nz_x, nz_x), ca.SX.sym("y")
    Sv = P[ith, ith] + r_sd**2
    gain = P[:, ith] / Sv
    xc_e = xk + gain * (y - xk[ith])
    Pc_e = P - gain @ gain.T * Sv
    ekf = ca.Function("ekf_correct", [xk, P, y, w], [xc_e, 0.5 * (Pc_e + Pc_e.T)])

    # Linearisation at one node, mapped over the horizon.
    sym_x, sym_a, sym_d = ca.SX.sym("sx", nx), ca.SX.sym("sa", m), ca.SX.sym("sd")
    Fx = F(sym_x, sym_a, sym_d, p, f, ts)
    lin = ca.Function("lin", [sym_x, sym_a, sym_d, p, f, ts], [Fx, ca.jacobian(Fx, sym_x), ca.jacobian(Fx, sym_a)])
    lin_map = lin.map(N)

    # Condensing: Δs_k = G_k Δα + h_k from the node Jacobians. MX: matrix products stay products
    # (loops in generated code), not unrolled scalar code.
    X = ca.MX
    nu = m * Nu
    wc = X.sym("w", nw)
    q_th, q_om, r_d, q_fac = (wc[i] for i in range(4))
    Fs, Ax, Bu = X.sym("Fs", nx, N), X.sym("Ax", nx, nx * N), X.sym("Bu", nx, m * N)
    x0 = X.sym("x0", nx)
    a_prev, ref = X.sym("a_prev", m), X.sym("ref")
    S, A = X.sym("S", nx, N + 1), X.sym("A", Nu, m)
    bounds = X.sym("bounds", 2)  # theta_min, theta_max [rad]
    G = [X.zeros(nx, nu)]
    hv = [x0 - S[:, 0]]
    for k in range(N):
        j = min(k, Nu - 1)
        Ak, Bk, Fk = Ax[:, nx * k : nx * k + nx], Bu[:, m * k : m * k + m], Fs[:, k]
        Gn = Ak @ G[-1]
        for c in range(m):
            Gn[:, c * Nu + j] += Bk[:, c]
        G.append(Gn)
        hv.append(Ak @ hv[-1] + Fk - S[:, k + 1])
    # Least-squares residuals r = J z + r0, z = (Δα, ε).
    rows_J, rows_r = [], []
    for k in range(1, N + 1):
        wt = ca.sqrt(q_th * (q_fac if k == N else 1.0))
        rows_J.append(wt * G[k][ith, :])
        rows_r.append(wt * (S[ith, k] + hv[k][ith] - ref))
        rows_J.append(ca.sqrt(q_om) * G[k][iom, :])
        rows_r.append(ca.sqrt(q_om) * (S[iom, k] + hv[k][iom]))
    eye = X.eye(nu)
    for c in range(m):
        for j in range(Nu):
            i = c * Nu + j
            row = eye[i, :] - (eye[i - 1, :] if j > 0 else 0 * eye[0, :])
            rows_J.append(ca.sqrt(r_d) * row)
            rows_r.append(ca.sqrt(r_d) * (A[j, c] - (A[j - 1, c] if j > 0 else a_prev[c])))
    J, r0 = ca.densify(ca.vertcat(*rows_J)), ca.vertcat(*rows_r)
    Gth = ca.vertcat(*[G[k][ith, :] for k in range(1, N + 1)])
    th_bar = ca.vertcat(*[S[ith, k] + hv[k][ith] for k in range(1, N + 1)])
    ones = X.ones(N, 1)
    Acon = ca.vertcat(ca.horzcat(Gth, ones), ca.horzcat(Gth, -ones))
    inf = ca.inf * ones
    lba = ca.vertcat(bounds[0] - th_bar, -inf)
    uba = ca.vertcat(inf, bounds[1] - th_bar)
    lbx = ca.vertcat(-ca.vec(A), 0)
    ubx = ca.vertcat(1 - ca.vec(A), ca.inf)
    Gall = ca.vertcat(*G)
    hall = ca.vertcat(*hv)
    condense = ca.Function(
        "condense", [Fs, Ax, Bu, x0, S, A, a_prev, ref, wc, bounds], [J, r0, Acon, lba, uba, lbx, ubx, Gall, hall]
    )

    mx = {
        n: ca.MX.sym(n, *shape)
        for n, shape in [
            ("xk", (nz_x, 1)),
            ("P", (nz_x, nz_x)),
            ("y", (1, 1)),
            ("S", (nx, N + 1)),
            ("A", (Nu, m)),
            ("a_prev", (m, 1)),
            ("ref", (1, 1)),
            ("p", (N_PARAMS, 1)),
            ("w", (nw, 1)),
            ("f", (1, 1)),
            ("ts", (1, 1)),
            ("bounds", (2, 1)),
        ]
    }
    xc_m, Pc_m = ekf(mx["xk"], mx["P"], mx["y"], mx["w"])
    a_nodes = ca.transpose(mx["A"][[min(k, Nu - 1) for k in range(N)], :])
    Fs_m, Ax_m, Bu_m = lin_map(mx["S"][:, :N], a_nodes, xc_m[nx], mx["p"], mx["f"], mx["ts"])
    qp_data = condense(Fs_m, Ax_m, Bu_m, xc_m[:nx], mx["S"], mx["A"], mx["a_prev"], mx["ref"], mx["w"], mx["bounds"])
    # Gauss-Newton Hessian and gradient of ½|J z + r0|², by dense products (a loop in generated code).
    Jm, r0m = qp_data[0], qp_data[1]
    JJ, Jr = ca.mtimes(Jm.T, Jm), ca.mtimes(Jm.T, r0m)
    if m == 2:  # co-contraction c Σ_k α_q,k α_h,k, the last move held N - Nu + 1 times
        c_cc = mx["w"][nw - 1]
        held = ca.DM.ones(Nu)
        held[Nu - 1] = N - Nu + 1
        Aq, Ah = mx["A"][:, 0], mx["A"][:, 1]
        Jr = Jr + c_cc * ca.vertcat(held * Ah, held * Aq)
        half = ca.diag(held) * 0.5
        JJ = JJ + c_cc * ca.blockcat([[half, half], [half, half]])
    H_m = ca.blockcat([[JJ, ca.MX.zeros(nu, 1)], [ca.MX.zeros(1, nu), mx["w"][5]]])
    g_m = ca.vertcat(Jr, mx["w"][4])
    qp_out = [H_m, g_m, *qp_data[2:]]
    names = ["xk", "P", "y", "S", "A", "a_prev", "ref", "p", "w", "f", "ts", "bounds"]
    tag = f"{N}_{Nu}_{substeps}_{sv}" + ("" if m == 1 else "_two")
    prepare = ca.Function(
        f"nmpc_prepare_{tag}",
        [mx[n] for n in names],
        [*qp_out[:7], xc_m, Pc_m, *qp_out[7:]],
        names,
        ["H", "g", "Acon", "lba", "uba", "lbx", "ubx", "xc", "Pc", "G", "h"],
    )

    # Update: full step, shift by one sample, EKF prediction with the applied alpha.
    S_u, A_u = ca.SX.sym("S", nx, N + 1), ca.SX.sym("A", Nu, m)
    z = ca.SX.sym("z", nu + 1)
    xc_, Pc_ = ca.SX.sym("xc", nz_x), ca.SX.sym("Pc", nz_x, nz_x)
    Gs, hs = ca.SX.sym("G", nx * (N + 1), nu), ca.SX.sym("h", nx * (N + 1))
    dz = z[:nu]
    A_new = ca.fmin(ca.fmax(A_u + ca.reshape(dz, Nu, m), 0), 1)
    S_new = ca.reshape(ca.vec(S_u) + Gs @ dz + hs, nx, N + 1)
    alpha0 = ca.transpose(A_new[0, :])
    d_ = xc_[nx]
    S_shift = ca.horzcat(S_new[:, 1:], F(S_new[:, N], ca.transpose(A_new[Nu - 1, :]), d_, p, f, ts))
    A_shift = ca.vertcat(A_new[1:, :], A_new[Nu - 1, :]) if Nu > 1 else A_new
    xa = ca.SX.sym("xa", nz_x)
    fa = ca.vertcat(F(xa[:nx], alpha0, xa[nx], p, f, ts), xa[nx])
    Phi = ca.jacobian(fa, xa)
    x_next = ca.substitute(fa, xa, xc_)
    Phi_c = ca.substitute(Phi, xa, xc_)
    Q = ca.diag(sd**2)
    P_next = Phi_c @ Pc_ @ Phi_c.T + Q
    P_next = 0.5 * (P_next + P_next.T)
    # Checks, computed here rather than in Python: the QP solution's worst bound violation (NaN if
    # it is not finite) and a number that is finite only if the new guess and estimate are, with
    # the largest |θ| of the new guess.
    Acon_, lba_, uba_ = ca.SX.sym("Acon", 2 * N, nu + 1), ca.SX.sym("lba", 2 * N), ca.SX.sym("uba", 2 * N)
    lbx_, ubx_ = ca.SX.sym("lbx", nu + 1), ca.SX.sym("ubx", nu + 1)
    Az = Acon_ @ z
    viol = ca.mmax(ca.vertcat(ca.fmax(ca.fmax(lba_ - Az, Az - uba_), 0), ca.fmax(ca.fmax(lbx_ - z, z - ubx_), 0)))
    viol = viol + 0 * ca.sum1(z)  # NaN in z propagates (fmax drops NaN)
    finite = ca.sum1(ca.vec(S_shift)) + ca.sum1(x_next) + ca.sum1(ca.vec(P_next)) + ca.sum1(ca.vec(A_shift))
    update = ca.Function(
        f"nmpc_update_{tag}",
        [z, Gs, hs, S_u, A_u, xc_, Pc_, p, w, f, ts, Acon_, lba_, uba_, lbx_, ubx_],
        [
            alpha0,
            A_shift,
            S_shift,
            x_next,
            P_next,
            S_new[ith, :],
            ca.vertcat(viol, finite, ca.mmax(ca.fabs(S_shift[ith, :]))),
        ],
        ["z", "G", "h", "S", "A", "xc", "Pc", "p", "w", "f", "ts", "Acon", "lba", "uba", "lbx", "ubx"],
        ["alpha", "A_next", "S_next", "x_next", "P_next", "theta_pred", "checks"],
    )
    return prepare, update


class FunctionCache:
    """The built ``prepare`` and ``update`` functions per problem structure: a pure cache.

    Keyed by (N, Nu, substeps, sv, codegen, muscles); what it holds depends only on the
    key (CasADi functions are immutable: parameters, weights and period are their
    inputs), so one instance can serve every design. Building takes about 0.2 s;
    compiled code is also kept on disk by :mod:`fesknee._codegen`.
    """

    def __init__(self) -> None:
        self._entries: dict[tuple[int, int, int, str, bool, int], tuple[ca.Function, ca.Function]] = {}

    def get(
        self, N: int, Nu: int, substeps: int, sv: str, codegen: bool, muscles: int = 1
    ) -> tuple[ca.Function, ca.Function]:
        """``(prepare, update)``, dense, compiled if asked and possible."""
        key = (N, Nu, substeps, sv, codegen, muscles)
        if key not in self._entries:
            prepare, update = _build(N, Nu, substeps, sv, muscles)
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


class Buffered:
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
