"""Integration of the full model over segments of constant input.

Two integrators share the same right-hand side (:data:`fesknee.model.knee.FULL_RHS`):

- ``"rk4"``: classical Runge-Kutta, each segment cut into equal steps of at most
  ``max_step`` (fast);
- ``"reference"``: scipy's adaptive DOP853 at rtol 1e-10 (slow, for validation).

The caller splits time at every pulse and window edge, so no integrator ever
steps over a change of u_ch (python-control issue #1152).

Speed. A whole schedule of RK4 steps -- for one plant or for many, each step
with its own input and length -- is integrated by **one call** of
:func:`run_schedule`: a C loop around the CasADi-generated RK4 step, compiled
once per machine (:mod:`fesknee._codegen`). Without a C compiler (or with
``FESKNEE_CODEGEN=0``) the same loop runs in Python over the CasADi virtual
machine through its buffer interface (no argument conversion per call).
Both give the same numbers to rounding.

Examples
--------
>>> import numpy as np
>>> from fesknee.model.params import load_subject
>>> p = load_subject("healthy").vector()
>>> x0 = [0, 0, 0, 0, np.pi / 4, 0]
>>> x1 = integrate_segment(x0, [-5, 0, -5, 0, 0], p, 0.1)
>>> x2 = integrate_segment(x0, [-5, 0, -5, 0, 0], p, 0.1, method="reference")
>>> bool(np.degrees(abs(x1[4] - x2[4])) < 1e-6)
True
"""

from __future__ import annotations

import ctypes
import math
import threading
from typing import Any

import casadi as ca
import numpy as np
from scipy.integrate import solve_ivp

from .._codegen import compile_library
from ..model._math import rk4_expr
from ..model.knee import FULL_RHS, N_PARAMS

__all__ = [
    "rk4_expr",
    "MAX_STEP",
    "FULL_RK4",
    "RK4_STEP",
    "CLAMPED_RK4_STEP",
    "integrate_segment",
    "run_schedule",
    "run_one",
    "n_steps",
    "backend",
]

MAX_STEP = 2e-3
"""Default largest RK4 step [s]."""
_SUB = 4
NX, NU = 6, 5


def _rk4_function(rhs: ca.Function, nx: int, nu: int, np_: int, sub: int, name: str = "rk4") -> ca.Function:
    x = ca.SX.sym("x", nx)
    u = ca.SX.sym("u", nu)
    p = ca.SX.sym("p", np_)
    h = ca.SX.sym("h")
    return ca.Function(name, [x, u, p, h], [rk4_expr(lambda xs: rhs(xs, u, p), x, h, sub)])


FULL_RK4 = _rk4_function(FULL_RHS, NX, NU, N_PARAMS, _SUB)
"""CasADi function (x, u, p, h) -> x after four RK4 steps of h/4 on the full model."""
RK4_STEP = _rk4_function(FULL_RHS, NX, NU, N_PARAMS, 1, "fesknee_rk4_step")
"""CasADi function (x, u, p, h) -> x after one RK4 step of length h on the full model."""


def _clamped_step() -> ca.Function:
    z = ca.SX.sym("z", 5)  # K_q, K_h, F_q, F_h, theta
    v = ca.SX.sym("v", 5)  # u_q, alpha_q, u_h, alpha_h, omega (imposed)
    p = ca.SX.sym("p", N_PARAMS)
    h = ca.SX.sym("h")

    def rhs(zs: ca.SX) -> ca.SX:
        xdot = FULL_RHS(ca.vertcat(zs[0:4], zs[4], v[4]), ca.vertcat(v[0:4], 0.0), p)
        return ca.vertcat(xdot[0:4], v[4])

    return ca.Function("fesknee_clamped_rk4_step", [z, v, p, h], [rk4_expr(rhs, z, h)])


CLAMPED_RK4_STEP = _clamped_step()
"""CasADi function (z, v, p, h) -> z after one RK4 step of the full model with the knee driven by a
dynamometer: z = (K_q, K_h, F_q, F_h, theta), v = (u_q, alpha_q, u_h, alpha_h, omega); theta moves at
the imposed omega (0: isometric clamp), the muscles follow the full model's rows of Eq. 10."""

_WRAPPER = r"""
int fesknee_plant_steps(int n, int s, casadi_real* x, const casadi_real* p, int p_stride,
                        const casadi_real* h, const casadi_real* uch, const int* src, int sched_stride,
                        const casadi_real* alphas, const casadi_real* tau) {
  const casadi_real* arg[%(sz_arg)d + 1];
  casadi_real* res[%(sz_res)d + 1];
  casadi_int iw[%(sz_iw)d + 1];
  casadi_real w[%(sz_w)d + 1];
  casadi_real xn[%(nx)d], u[%(nu)d], hh;
  int i, j, k, off;
  for (i = 0; i < n; ++i) {
    off = i * sched_stride * s;
    for (j = 0; j < s; ++j) {
      hh = h[off + j];
      if (!(hh > 0)) continue;
      u[0] = uch[2 * (off + j)];
      u[1] = alphas[6 * i + src[2 * (off + j)]];
      u[2] = uch[2 * (off + j) + 1];
      u[3] = alphas[6 * i + 3 + src[2 * (off + j) + 1]];
      u[4] = tau[i];
      arg[0] = x + i * %(nx)d;
      arg[1] = u;
      arg[2] = p + i * p_stride;
      arg[3] = &hh;
      res[0] = xn;
      if (fesknee_rk4_step(arg, res, iw, w, 0)) return 1;
      for (k = 0; k < %(nx)d; ++k) x[i * %(nx)d + k] = xn[k];
    }
  }
  return 0;
}
"""

_BACKEND: dict[str, Any] = {}


def _load() -> dict[str, Any]:
    if _BACKEND:
        return _BACKEND
    f = RK4_STEP
    lib = compile_library(
        [f],
        "plant_steps",
        _WRAPPER % dict(sz_arg=f.sz_arg(), sz_res=f.sz_res(), sz_iw=f.sz_iw(), sz_w=f.sz_w(), nx=NX, nu=NU),
    )
    if lib is not None:
        fn = lib.fesknee_plant_steps
        fn.argtypes = [
            ctypes.c_int,
            ctypes.c_int,
            ctypes.c_void_p,
            ctypes.c_void_p,
            ctypes.c_int,
            ctypes.c_void_p,
            ctypes.c_void_p,
            ctypes.c_void_p,
            ctypes.c_int,
            ctypes.c_void_p,
            ctypes.c_void_p,
        ]
        fn.restype = ctypes.c_int
        _BACKEND.update(kind="compiled", fn=fn)
    else:
        buf, ev = RK4_STEP.buffer()
        xin, uin, pin, hin, xout = np.zeros(NX), np.zeros(NU), np.zeros(N_PARAMS), np.zeros(1), np.zeros(NX)
        for i, a in enumerate((xin, uin, pin, hin)):
            # CasADi's stub has the C++ signature (buffer, size); its Python wrapper takes the buffer alone
            buf.set_arg(i, memoryview(a))  # type: ignore[call-arg, arg-type]
        buf.set_res(0, memoryview(xout))  # type: ignore[call-arg, arg-type]
        _BACKEND.update(kind="casadi-vm", buf=buf, ev=ev, io=(xin, uin, pin, hin, xout))
    return _BACKEND


def backend() -> str:
    """``"compiled"`` (generated C) or ``"casadi-vm"`` (no compiler): what :func:`run_schedule` uses."""
    return str(_load()["kind"])


def _addr(a: np.ndarray) -> int:
    return int(a.__array_interface__["data"][0])


class _Scratch(threading.local):
    """Per-thread buffers with known addresses, for the one-plant path (no ctypes conversion per call)."""

    def __init__(self) -> None:
        self.x, self.a, self.tau, self.p = np.zeros(NX), np.zeros(6), np.zeros(1), np.zeros(N_PARAMS)
        self.addr = tuple(_addr(v) for v in (self.x, self.a, self.tau, self.p))
        self.p_key: np.ndarray | None = None


_SCRATCH = _Scratch()


def run_schedule(
    x: np.ndarray,
    p: np.ndarray,
    h: np.ndarray,
    u_ch: np.ndarray,
    source: np.ndarray,
    alphas: np.ndarray,
    tau: np.ndarray,
    shared_schedule: bool = False,
    shared_params: bool = False,
) -> np.ndarray:
    """Integrate ``n`` plants over schedules of ``s`` RK4 steps, in place.

    Parameters
    ----------
    x : (n, 6) C-contiguous float array, the states; overwritten with the final states
    p : (n, N_PARAMS) parameter vectors, or (N_PARAMS,) with ``shared_params``
    h : (n, s) step lengths [s], or (s,) with ``shared_schedule``; steps with h <= 0 are skipped
    u_ch : (n, s, 2) chemical inputs (quadriceps, hamstrings) on each step, or (s, 2)
    source : (n, s, 2) int32 index (0, 1, 2) into each channel's three alphas, or (s, 2)
    alphas : (n, 6) per plant (0, previous, new) recruitment of the quadriceps, then the hamstrings
    tau : (n,) external torque [N m] held over the schedule

    Returns
    -------
    x, for convenience.
    """
    be = _load()
    n = x.shape[0]
    s = h.shape[-1]
    if be["kind"] == "compiled":
        arrs = [np.ascontiguousarray(a, dtype=float) for a in (p, h, u_ch, alphas, tau)]
        src = np.ascontiguousarray(source, dtype=np.intc)
        if not x.flags.c_contiguous or x.dtype != np.float64:
            raise ValueError("x must be a C-contiguous float64 array")
        if be["fn"](
            n,
            s,
            _addr(x),
            _addr(arrs[0]),
            0 if shared_params else N_PARAMS,
            _addr(arrs[1]),
            _addr(arrs[2]),
            _addr(src),
            0 if shared_schedule else 1,
            _addr(arrs[3]),
            _addr(arrs[4]),
        ):
            raise RuntimeError("the generated RK4 step failed")
        return x
    xin, uin, pin, hin, xout = be["io"]
    ev = be["ev"]
    h2, uch2, src2 = (np.broadcast_to(a, (n, *a.shape)) if shared_schedule else a for a in (h, u_ch, source))
    for i in range(n):
        xin[:] = x[i]
        pin[:] = p if shared_params else p[i]
        for j in range(s):
            if not h2[i, j] > 0:
                continue
            sq, sh = src2[i, j]
            uin[:] = (uch2[i, j, 0], alphas[i, sq], uch2[i, j, 1], alphas[i, 3 + sh], tau[i])
            hin[0] = h2[i, j]
            ev()
            xin[:] = xout
        x[i] = xin
    return x


def run_one(
    x: np.ndarray,
    p: np.ndarray,
    sched_ptrs: tuple[int, int, int],
    s: int,
    alphas: np.ndarray,
    tau: float,
    sched_arrays: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
) -> np.ndarray:
    """One plant over one cached schedule: the fast path of :func:`~fesknee.simulation.plant.advance`.

    ``sched_ptrs`` are the addresses of the schedule's (h, u_ch, source) arrays
    (kept alive by the caller), ``sched_arrays`` the arrays themselves (for the
    virtual-machine fallback). Returns the new state (a new array).
    """
    be = _load()
    sc = _SCRATCH
    sc.x[:] = x
    sc.a[:] = alphas
    sc.tau[0] = tau
    if p is not sc.p_key:
        sc.p[:] = p
        sc.p_key = p
    if be["kind"] == "compiled":
        ax, aa, at, ap = sc.addr
        if be["fn"](1, s, ax, ap, 0, sched_ptrs[0], sched_ptrs[1], sched_ptrs[2], 0, aa, at):
            raise RuntimeError("the generated RK4 step failed")
        return sc.x.copy()
    if sched_arrays is None:
        raise ValueError("run_one: without the compiled backend the schedule's arrays are needed (sched_arrays)")
    h, u_ch, source = sched_arrays
    out = sc.x.copy().reshape(1, NX)
    new: np.ndarray = run_schedule(out, sc.p, h, u_ch, source, sc.a.reshape(1, 6), sc.tau, True, True)[0]
    return new


def n_steps(h: float, max_step: float) -> int:
    """Number of equal RK4 steps of at most ``max_step`` covering a segment of length ``h``."""
    return max(1, math.ceil(h / max_step - 1e-9))


def integrate_segment(
    x: Any,
    u: Any,
    p: Any,
    h: float,
    method: str = "rk4",
    max_step: float = MAX_STEP,
    rk4: ca.Function = FULL_RK4,
    rhs: ca.Function = FULL_RHS,
) -> np.ndarray:
    """State after ``h`` seconds at constant input ``u`` (``p`` the parameter vector).

    ``method="rk4"`` takes ``ceil(h / max_step)`` equal RK4 steps (with the default
    ``rk4``/``rhs``, in one call of :func:`run_schedule`); ``"reference"`` is DOP853
    at rtol = atol = 1e-10.
    """
    if h <= 0:
        return np.asarray(x, float)
    if method == "rk4":
        if rk4 is FULL_RK4 and rhs is FULL_RHS:
            n = n_steps(h, max_step)
            u = np.asarray(u, float)
            xs = np.array(x, dtype=float).reshape(1, NX)
            alphas = np.array([[0.0, 0.0, u[1], 0.0, 0.0, u[3]]])
            end: np.ndarray = run_schedule(
                xs,
                np.asarray(p, float),
                np.full(n, h / n),
                np.tile([u[0], u[2]], (n, 1)),
                np.full((n, 2), 2, dtype=np.intc),
                alphas,
                u[4:5],
                True,
                True,
            )[0]
            return end
        n = max(1, math.ceil(h / (_SUB * max_step) - 1e-9))
        xd = ca.DM(x)
        for _ in range(n):
            xd = rk4(xd, u, p, h / n)
        return np.asarray(xd).ravel()
    if method == "reference":
        sol = solve_ivp(
            lambda t, y: np.asarray(rhs(y, u, p)).ravel(),
            (0.0, h),
            np.asarray(x, float),
            method="DOP853",
            rtol=1e-10,
            atol=1e-10,
        )
        last: np.ndarray = sol.y[:, -1]
        return last
    raise ValueError(f"unknown integration method '{method}': use 'rk4' or 'reference'")
