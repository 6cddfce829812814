"""Muscle fatigue: a fitness state mu per muscle scaling the force it can give (``docs/fatigue.md``).

Riener-type fitness (Riener & Veltink 1998; frequency factor of Riener, Quintern & Schmidt 1996)::

    dmu/dt = (mu_min - mu) a lambda(f) / T_fat + (1 - mu)(1 - a) / T_rec,   lambda(f) = 1 - beta + beta (f/f_ref)^2

with the activation a = alpha g(f) of the delivered train: its recruitment times the fused
force-frequency gain g (:func:`~fesknee.model.stimulation.fused_input`). The force model receives
alpha f_l f_v mu (:func:`fesknee.model.knee.effective_recruitments`: the muscle's ``fitness``).
Optional Ding et al. (2003)-type fatigue of the force model: the relaxation rate u_r is divided by
1 + kappa (1 - mu)/(1 - mu_min) (:func:`relaxation_factor`).

**Exact update per held interval.** The loop holds each command for a period Ts, so a and f are
constant over it and the equation is linear in mu: mu(t + T) = mu_inf + (mu - mu_inf) e^(-r T), with
r = a lambda/T_fat + (1 - a)/T_rec and mu_inf its fixed point (:func:`fitness_step`). This is the
exact solution, not a discretisation: it is unconditionally stable and every update is a convex
combination of mu and mu_inf in [mu_min, 1], so hours of simulation accumulate no drift. T_fat and
T_rec (seconds to minutes) are far slower than Ts (10 ms) and than the force dynamics, so the force
model sees the interval's mean fitness (:func:`fitness_step`'s second value) as a constant. The one
approximation: a follows the command at once, without the force's ~0.1 s rise and relaxation.

:data:`DING2003` and :func:`ding2003_force` are the published Ding 2003 force-fatigue model (cocofest's
``ding2003_with_fatigue`` parameters), used only as a calibration source (``fesknee.studies.fatigue``).

Examples
--------
>>> from fesknee.model.params import load_subject
>>> fat = load_subject("healthy").fatigue
>>> mu, mean = fitness_step(1.0, 1.0, 33.0, 29.0, fat)    # 29 s at a = 1, 33 Hz
>>> round(mu, 3), bool(mu < mean < 1.0)
(0.458, True)
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from .params import PARAM_NAMES, Fatigue, Muscle
from .stimulation import fused_input

__all__ = [
    "FITNESS_INDEX",
    "frequency_factor",
    "force_frequency_gain",
    "fatigue_activation",
    "fitness_rates",
    "fitness_rate",
    "fitness_step",
    "relaxation_factor",
    "RELAXATION_QUANTUM",
    "fitness_curve",
    "Ding2003",
    "DING2003",
    "ding2003_force",
]

FITNESS_INDEX = (PARAM_NAMES.index("quadriceps.fitness"), PARAM_NAMES.index("hamstrings.fitness"))
"""Where the two muscles' fitness sit in the parameter vector (:meth:`~fesknee.model.params.Subject.vector`)."""


def frequency_factor(frequency_hz: float, fat: Fatigue) -> float:
    """lambda(f) = 1 - beta + beta (f/f_ref)^2: how much faster than at f_ref a train at ``f`` fatigues."""
    x = frequency_hz / fat.reference_frequency
    return 1.0 - fat.frequency_weight + fat.frequency_weight * x * x


@lru_cache(maxsize=4096)
def _gain(timing: tuple, frequency_hz: float) -> float:
    window, rate_c, rate_r, decay, sat = timing
    m = _TimingMuscle(window, rate_c, rate_r, decay, sat)
    return float(fused_input(m, frequency_hz)[1])


@dataclass(frozen=True)
class _TimingMuscle:
    contraction_window: float
    contraction_rate: float
    relaxation_rate: float
    activation_decay: float
    activation_saturation: float


def force_frequency_gain(muscle: Muscle, frequency_hz: float) -> float:
    """g(f): the fused force of a train at ``frequency_hz`` per unit recruitment (cached), in (0, 1)."""
    return _gain(
        (
            muscle.contraction_window,
            muscle.contraction_rate,
            muscle.relaxation_rate,
            muscle.activation_decay,
            muscle.activation_saturation,
        ),
        float(frequency_hz),
    )


def fatigue_activation(alpha: float, frequency_hz: float, muscle: Muscle) -> float:
    """a = alpha g(f) in [0, 1]: the activation that fatigues (0 when the channel is off)."""
    if not (alpha > 0.0 and frequency_hz > 0.0):
        return 0.0
    return min(1.0, float(alpha)) * force_frequency_gain(muscle, frequency_hz)


def fitness_rates(a: float, frequency_hz: float, fat: Fatigue) -> tuple[float, float]:
    """(r [1/s], mu_inf): dmu/dt = r (mu_inf - mu) for a held activation ``a`` at ``frequency_hz``."""
    lam = frequency_factor(frequency_hz, fat) if a > 0.0 else 0.0
    k_fat = a * lam / fat.fatigue_time
    k_rec = (1.0 - a) / fat.recovery_time
    r = k_fat + k_rec
    return r, (fat.min_fitness * k_fat + k_rec) / r


def fitness_rate(mu: float, a: float, frequency_hz: float, fat: Fatigue) -> float:
    """dmu/dt [1/s] at fitness ``mu`` under activation ``a`` at ``frequency_hz`` (negative: fatiguing)."""
    r, mu_inf = fitness_rates(a, frequency_hz, fat)
    return r * (mu_inf - mu)


def fitness_step(mu: float, a: float, frequency_hz: float, duration: float, fat: Fatigue) -> tuple[float, float]:
    """(mu at the end, mean mu over the interval) after ``duration`` [s] of held activation ``a``.

    The exact solution of the linear fitness equation (module docstring); floats only, with ``math``
    (the same bits for one plant and for a batch, which calls it per plant and muscle).
    """
    if not duration > 0.0:
        return mu, mu
    r, mu_inf = fitness_rates(a, frequency_hz, fat)
    x = r * duration
    if x < 1e-300:
        return mu, mu
    decay = math.exp(-x)
    end = mu_inf + (mu - mu_inf) * decay
    mean = mu_inf + (mu - mu_inf) * (-math.expm1(-x) / x)
    return end, mean


RELAXATION_QUANTUM = 1.0 / 256.0
"""Step of the relaxation factor (a power of two: exact in binary). The pulse schedule depends on the
relaxation rate and is cached per value; a quantised factor keeps the cache small."""


def relaxation_factor(mu: float, fat: Fatigue) -> float:
    """Ding-type slowing: the factor on u_r, 1 / (1 + kappa (1 - mu)/(1 - mu_min)), quantised; 1 when off."""
    kappa = fat.relaxation_slowing
    if not kappa > 0.0:
        return 1.0
    span = max(1.0 - fat.min_fitness, 1e-9)
    loss = min(1.0, max(0.0, (1.0 - mu) / span))
    f = 1.0 / (1.0 + kappa * loss)
    return max(RELAXATION_QUANTUM, round(f / RELAXATION_QUANTUM) * RELAXATION_QUANTUM)


def fitness_curve(
    on, duration: float, alpha: float, frequency_hz: float, muscle: Muscle, fat: Fatigue, dt: float = 0.01
) -> tuple[np.ndarray, np.ndarray]:
    """(time [s], mu) of one muscle under a protocol: ``on(t)`` (bool) says when the train at
    ``frequency_hz`` with recruitment ``alpha`` is on, for ``duration`` s in held steps of ``dt`` s.

    The plant's own update (:func:`fitness_step`): the fatigue model alone, without the knee.

    >>> from fesknee.model.params import load_subject
    >>> s = load_subject("healthy")
    >>> t, mu = fitness_curve(lambda t: True, 120.0, 1.0, 33.0, s.quadriceps, s.fatigue)
    >>> round(float(mu[-1]), 2)
    0.2
    """
    n = int(round(duration / dt))
    out = np.empty(n + 1)
    mu = out[0] = muscle.fitness
    for k in range(n):
        a = fatigue_activation(alpha, frequency_hz, muscle) if on(k * dt) else 0.0
        mu, _ = fitness_step(mu, a, frequency_hz, dt, fat)
        out[k + 1] = mu
    return np.arange(n + 1) * dt, out


# ---------------------------------------------------------------- the calibration source: Ding 2003


@dataclass(frozen=True)
class Ding2003:
    """Ding et al. (2003) force-fatigue model, cocofest's ``ding2003_with_fatigue`` values (SI units).

    Force: dCN/dt = (sum_i R_i e^(-(t - t_i)/tau_c) - CN)/tau_c, R_i = 1 + (R0 - 1) e^(-(t_i - t_{i-1})/tau_c),
    R0 = K_m + 1.04; dF/dt = A CN/(K_m + CN) - F/(tau_1 + tau_2 CN/(K_m + CN)). Fatigue: dA/dt =
    -(A - A_rest)/tau_fat + alpha_A F, and the same form for tau_1 (alpha_tau1) and K_m (alpha_Km).
    """

    tau_c: float = 0.020
    a_rest: float = 3009.0
    tau1_rest: float = 0.050957
    tau2: float = 0.060
    km_rest: float = 0.103
    r0_km: float = 1.04
    alpha_a: float = -4.0e-1
    alpha_tau1: float = 2.1e-5
    alpha_km: float = 1.9e-5
    tau_fat: float = 127.0


DING2003 = Ding2003()
"""The published parameter set (Ding et al. 2003, J Electromyogr Kinesiol 13:575; cocofest)."""


def _ding_rhs(t, y, p: Ding2003):
    s, cn, f, a, tau1, km = y
    r = cn / (km + cn)
    return [
        -s / p.tau_c,
        (s - cn) / p.tau_c,
        a * r - f / (tau1 + p.tau2 * r),
        -(a - p.a_rest) / p.tau_fat + p.alpha_a * f,
        -(tau1 - p.tau1_rest) / p.tau_fat + p.alpha_tau1 * f,
        -(km - p.km_rest) / p.tau_fat + p.alpha_km * f,
    ]


def ding2003_force(pulses, duration: float, params: Ding2003 = DING2003, sample: float = 0.002):
    """(time [s], force [N], (A, tau_1, K_m) at each sample) of Ding 2003 under pulses at ``pulses`` [s].

    The pulse sum is carried as a state S (dS/dt = -S/tau_c, S += R_i at a pulse), so each interval
    between pulses is smooth and integrated by scipy's LSODA (rtol 1e-8) from pulse to pulse.
    """
    from scipy.integrate import solve_ivp

    p = params
    y = np.array([0.0, 0.0, 0.0, p.a_rest, p.tau1_rest, p.km_rest])
    pulses = [float(t) for t in pulses if 0.0 <= t < duration]
    edges = [*pulses, float(duration)]
    ts, fs, fat = [np.array([0.0])], [np.array([0.0])], [y[3:, None].copy()]
    last = None
    for k, tp in enumerate(pulses):
        r0 = y[5] + p.r0_km
        y[0] += 1.0 if last is None else 1.0 + (r0 - 1.0) * math.exp(-(tp - last) / p.tau_c)
        last = tp
        t1 = edges[k + 1]
        if t1 <= tp:
            continue
        grid = np.arange(math.floor(tp / sample) + 1, math.ceil(t1 / sample)) * sample
        grid = np.append(grid[(grid > tp) & (grid < t1)], t1)
        sol = solve_ivp(_ding_rhs, (tp, t1), y, method="LSODA", t_eval=grid, rtol=1e-8, atol=1e-10, args=(p,))
        if not sol.success:
            raise RuntimeError(f"Ding 2003 integration failed after the pulse at {tp:g} s: {sol.message}")
        y = sol.y[:, -1].copy()
        ts.append(sol.t)
        fs.append(sol.y[2])
        fat.append(sol.y[3:])
    return np.concatenate(ts), np.concatenate(fs), np.concatenate(fat, axis=1).T
