"""Simulation of the reduced model (Eq. 29) under a recruitment profile alpha(t).

The reduced model is smooth (no pulse train), so scipy's adaptive RK45 is used
directly, its step capped at the sampling period.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from scipy.integrate import solve_ivp

from ..control.base import DEFAULT_PERIOD_S
from ..model.knee import param_vector
from ..model.params import Subject
from ..model.reduced import REDUCED_RHS
from ..model.stimulation import DEFAULT_FREQUENCY_HZ


def simulate_reduced(
    subject: Subject,
    alpha: Callable[[float], float],
    duration: float,
    theta0_deg: float = 90.0,
    period: float = DEFAULT_PERIOD_S,
    frequency: float = DEFAULT_FREQUENCY_HZ,
    sv: str = "resolved",
) -> tuple[np.ndarray, np.ndarray]:
    """(time [s], states (n, 4)) of the reduced model from rest at ``theta0_deg``.

    ``alpha`` is sampled every ``period`` and held (zero-order hold).
    """
    p = param_vector(subject)
    n = int(round(duration / period))
    times = np.arange(n + 1) * period
    xs = np.empty((n + 1, 4))
    xs[0] = [0.0, 0.0, np.radians(theta0_deg), 0.0]
    for k in range(n):
        u = [alpha(times[k]), 0.0]
        sol = solve_ivp(
            lambda t, y, u=u: np.asarray(REDUCED_RHS[sv](y, u, p, frequency)).ravel(),
            (times[k], times[k + 1]),
            xs[k],
            rtol=1e-8,
            atol=1e-8,
        )
        xs[k + 1] = sol.y[:, -1]
    return times, xs
