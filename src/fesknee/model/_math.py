"""One expression, two back-ends: numpy for arrays, CasADi for symbols; the one RK4 formula."""

from __future__ import annotations

from collections.abc import Callable
from types import ModuleType
from typing import Any, TypeAlias

import casadi as ca
import numpy as np

Expr: TypeAlias = Any
"""A float, a NumPy array or a CasADi ``SX``/``MX`` expression: the model's functions are written once
and evaluate on all three (numbers for the plant, symbols for the controllers' models and Jacobians),
so their arguments and results are typed by this alias rather than by a union no operator accepts."""


def ops(*values: Expr) -> ModuleType:
    """The math module that fits ``values``: :mod:`casadi` if any is symbolic, else :mod:`numpy`."""
    return ca if any(isinstance(v, (ca.SX, ca.MX)) for v in values) else np


def sign(v: Expr) -> Expr:
    """sign(v) with sign(0) = 0 for numpy arrays and CasADi symbols alike."""
    return ops(v).sign(v)


def rk4_expr(f: Callable[[Expr], Expr], x: Expr, h: Expr, substeps: int = 1) -> Expr:
    """The classical Runge-Kutta step: ``x`` advanced by ``h`` in ``substeps`` equal steps of dx/dt = f(x).

    ``f`` maps a state to its rate (numbers, numpy arrays or CasADi expressions alike): the one RK4
    formula of fesknee, used by the plant's integrator, the NMPC's prediction model and the pendulum fit.

    >>> float(rk4_expr(lambda x: -x, 1.0, 0.1))    # exp(-0.1) = 0.904837418...
    0.9048375
    """
    dt = h / substeps
    for _ in range(substeps):
        k1 = f(x)
        k2 = f(x + dt / 2 * k1)
        k3 = f(x + dt / 2 * k2)
        k4 = f(x + dt * k3)
        x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x
