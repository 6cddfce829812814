"""Second-order sliding mode with prescribed convergence law (Eq. 15-25).

Sliding variable (Eq. 15) s = (θ̇_d - θ̇) + λ (θ_d - θ); y1 = s, y2 = ṡ, both by
differencing the measured angle (the chapter allows it). The control variable
u follows Eq. 21-22::

    u̇ = -u                               if |u| > 1
    u̇ = -V_M sign(y2 - g(y1)),  g(y1) = -λ1 |y1|^ρ sign(y1)   otherwise

integrated at the sampling period. Eq. 25: u > 0 stimulates the quadriceps,
u < 0 the hamstrings, never both.

Two variants:

- ``hosm-chapter`` (:func:`design_chapter`): the chapter's values λ = 10,
  λ1 = 20, ρ = 0.7, V_M = 1, current = |u| / u_nom · I_max with u_nom = 1 and
  I_max = 200 mA, at a fixed pulse width of 300 µs. On our model |u| below
  the recruitment threshold (20 mA at 300 µs, |u| < 0.1) recruits nothing, and
  the muscle's force lag adds to the relative degree the chapter counts.
- ``hosm`` (:func:`design`): changes, each for a reason --
  (1) |u| is mapped onto the *active* current range, threshold to saturation,
  so that alpha = |u| (no dead zone; u_nom = 1 means full recruitment);
  (2) the switching acts on u itself (``law="direct"``), Levant's prescribed
  convergence law for relative degree 2: s has relative degree 2 with respect
  to alpha (alpha -> dF/dt -> s̈), so Eq. 21's u̇ form, which is the
  relative-degree-1 version, adds an integrator and with the force lag gives
  limit cycles (measured: ``hosm-chapter`` and ``law="integral"``);
  (3) u switches around an equivalent control, the static recruitment that
  holds θ_d on the controller's model
  (:func:`~fesknee.control.feedforward.holding_request`), so the switching
  only has to cover the model's error and the transients, not gravity;
  (4) the switching amplitude grows with the distance to the surface,
  V = V_M + k |s| with V_M = 0.05 and k = 0.1 s/rad (a state-dependent gain,
  allowed by Eq. 23, which asks V large enough for the current |φ|): small
  near s = 0, so little chattering, large enough far from it to brake the
  falling shank -- with a constant V = 0.1 the return from 130° to 90°
  overshot by 6.8°;
  (5) λ = 3 (the chapter's λ = 10 asks for a 0.1 s time constant, faster than
  the muscle's ≈ 60 ms force lag lets the knee follow) and λ1 = 20;
  (6) optional (``v_int > 0``, off by default): Eq. 21's own integrating law
  kept as a slow term beside the direct switching,
  u_int' = -V_I sign(y2 - g(y1)), reset at each new set point; it learns the
  equivalent control the model got wrong. Off, a ±25 % error in m·l leaves a
  1-6° steady-state error (32.5 % of 1,000 Monte-Carlo plants within 1°); with
  V_I = 0.2 /s the mismatched plants settle but s keeps wandering during the
  holds (|s| within 10 % of its peak only after ≈3 s), so the chapter's
  nominal claims are met by the default (see ``docs/control-hosm.md``).
  Everything else is as in the chapter. Chosen on the healthy subject from a
  grid over V_M in {0.03, 0.05, 0.1}, k in {0, 0.1, 0.2, 0.4}, λ in {2, 3, 5},
  λ1 in {5, 20} for the smallest overshoot among those that settle every
  step of ``hosm-steps`` within 1.5 s (see ``docs/control-hosm.md``).

Examples
--------
>>> from fesknee.model.params import load_subject
>>> c = design(load_subject("healthy"))
>>> c.lam, c.lam1, c.rho, c.v_max, c.gain_slope, c.v_int, c.law
(3.0, 20.0, 0.7, 0.05, 0.1, 0.0, 'direct')
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..model.params import Subject
from ..model.stimulation import OFF, Stim
from .actuation import Actuation, signed_to_command
from .base import Observation
from .feedforward import holding_request


@dataclass(frozen=True)
class HOSMState:
    """u, previous measured angle [rad], previous s (NaN before the first difference)."""

    u: float
    last_theta: float
    last_s: float
    u_int: float = 0.0
    last_ref: float = float("nan")


@dataclass(frozen=True)
class HOSM:
    """A designed HOSM controller (frozen); see the module docstring for the law."""

    name: str
    model: Subject
    lam: float
    lam1: float
    rho: float
    v_max: float
    mapping: str  # "active-range" (alpha = |u|) or "chapter" (I = |u|/u_nom I_max)
    law: str  # "integral" (Eq. 21, u̇ switches) or "direct" (u switches)
    gain_slope: float  # direct law: amplitude V_M + gain_slope |s|
    v_int: float  # direct law: rate of the integral term (Eq. 21's u̇ law) [1/s]
    feedforward: bool
    u_nom: float
    i_max: float
    actuation: Actuation

    def reset(self, obs: Observation) -> HOSMState:
        return HOSMState(0.0, obs.theta, float("nan"))

    def g(self, y1: float) -> float:
        """Eq. 22: the prescribed convergence law g(y1) = -λ1 |y1|^ρ sign(y1)."""
        return -self.lam1 * abs(y1) ** self.rho * np.sign(y1)

    def step(self, state: HOSMState, obs: Observation):
        ts = obs.period
        omega = (obs.theta - state.last_theta) / ts
        s = (obs.theta_ref_rate - omega) + self.lam * (obs.theta_ref - obs.theta)
        y2 = 0.0 if np.isnan(state.last_s) else (s - state.last_s) / ts
        amplitude = self.v_max + (self.gain_slope * abs(s) if self.law == "direct" else 0.0)
        switch = -amplitude * np.sign(y2 - self.g(s))
        u_int = state.u_int if obs.theta_ref == state.last_ref else 0.0  # a new set point, a new offset
        if self.law == "integral":
            u = state.u
            u_next = u + ts * (-u if abs(u) > 1 else switch)
        else:
            u = u_next = switch + u_int
            u_int = float(np.clip(u_int - ts * self.v_int * np.sign(y2 - self.g(s)), -1.0, 1.0))
        v = u + (holding_request(obs.theta_ref, self.model, self.actuation.frequency) if self.feedforward else 0.0)
        cmd = self.command(v)
        saturated = float(abs(v) >= 1.0)
        return (
            cmd,
            HOSMState(float(u_next), obs.theta, float(s), u_int, obs.theta_ref),
            {
                "s": float(s),
                "u": float(v),
                "alpha": float(np.clip(v, -1, 1)),
                "saturated": saturated,
                "solver_ok": 1.0,
                "solve_time_ms": 0.0,
            },
        )

    def command(self, u: float) -> tuple[Stim, Stim]:
        """Eq. 25: the muscle by the sign of u, the current from |u|."""
        if self.mapping == "active-range":
            return signed_to_command(float(np.clip(u, -1, 1)), self.model, self.actuation)
        current = abs(u) / self.u_nom * self.i_max
        stim = Stim(current, self.actuation.pulse_width, self.actuation.frequency) if current > 0 else OFF
        return (stim, OFF) if u > 0 else (OFF, stim)


def design(
    model: Subject,
    lam: float = 3.0,
    lam1: float = 20.0,
    rho: float = 0.7,
    v_max: float = 0.05,
    law: str = "direct",
    feedforward: bool = True,
    gain_slope: float = 0.1,
    v_int: float = 0.0,
    actuation: Actuation = Actuation(mode="current", pulse_width=300.0),
) -> HOSM:
    """The working variant ``hosm`` (changes from the chapter in the module docstring)."""
    _check(lam, lam1, rho, v_max)
    if law not in ("integral", "direct"):
        raise ValueError(f"law must be 'integral' or 'direct', got {law!r}")
    if gain_slope < 0:
        raise ValueError(f"gain_slope must be >= 0, got {gain_slope}")
    if v_int < 0:
        raise ValueError(f"v_int must be >= 0, got {v_int}")
    return HOSM(
        "hosm", model, lam, lam1, rho, v_max, "active-range", law, gain_slope, v_int, feedforward, 1.0, 0.0, actuation
    )


def design_chapter(
    model: Subject,
    lam: float = 10.0,
    lam1: float = 20.0,
    rho: float = 0.7,
    v_max: float = 1.0,
    u_nom: float = 1.0,
    i_max: float = 200.0,
    actuation: Actuation = Actuation(mode="current", pulse_width=300.0),
) -> HOSM:
    """The chapter's exact form and values, ``hosm-chapter``."""
    _check(lam, lam1, rho, v_max)
    return HOSM(
        "hosm-chapter", model, lam, lam1, rho, v_max, "chapter", "integral", 0.0, 0.0, False, u_nom, i_max, actuation
    )


def _check(lam, lam1, rho, v_max):
    if not (lam > 0 and lam1 > 0 and v_max > 0):
        raise ValueError("lam, lam1 and v_max must be > 0")
    if not 0.5 < rho <= 1:
        raise ValueError(f"rho must be in (0.5, 1] (Eq. 22), got {rho}")
