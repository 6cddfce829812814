"""Pole placement: state feedback, observer and reference feedforward (the chapter's reference controller).

Model: the reduced model (Eq. 29) linearised at rest at an operating angle and
discretised (ZOH, Ts) on the states (F, θ, ω) -- K is dropped, see
:mod:`fesknee.control.estimator` -- with the input alpha (quadriceps only).

Control law, every sample::

    alpha = alpha_s - K (x̂ - x_s),   clipped to [0, 1]

* K places the eigenvalues of A - B K at z = exp(s Ts) for the requested
  continuous-time ``poles`` s (``control.place``).
* x̂ and d̂ come from an observer fed by the angle alone: the model with the
  disturbance-torque state of :mod:`fesknee.control.estimator`, its gain placed
  on the dual system at ``observer_poles`` (``control.place`` on (A', C')).
* (x_s, alpha_s) is the reference feedforward: the steady state of the linear
  model at θ = θ_d with the estimated disturbance, i.e. the equilibrium
  recruitment alpha_op of the operating angle plus the DC-gain-correct terms
  N_u (θ_d - θ_op) + N_d d̂ (N_u, N_d from the linear model's steady-state
  equations, Franklin-Powell's N̄). With the default re-linearisation the
  operating angle *is* θ_d, so alpha_s = alpha_eq(θ_d) + N_d d̂. The d̂ term
  makes the tracking offset-free under model mismatch, as for the MPC (same
  disturbance model), so that the comparison is about the transients.

Re-linearisation (default ``operating_deg=None``): like the MPC, the model is
linearised at the equilibrium of the current reference, clipped to the angles
the quadriceps can hold (the 90 deg rest reference uses the passive rest
angle), and K and the observer gain are placed again there -- the same poles at
every operating point. ``operating_deg=45`` gives one fixed linear design at
45 deg (the classic textbook controller).

``info``: ``alpha`` (applied), ``u`` (the unclipped request), ``saturated``
(u > 1: the request exceeds full recruitment), ``saturated_lower`` (u < 0: the
law asks for a flexing muscle), ``disturbance`` (d̂, N m), ``alpha_ff`` (alpha_s).

Poles (defaults, continuous time, 1/s):

* ``poles = (-4.5 + 4.6j, -4.5 - 4.6j, -20)``: the open-loop pendulum pair
  (about -0.23 ± 6.5j at 45 deg: F_v ≈ 0.08 N m s/rad gives ζ ≈ 0.035) is
  moved to the same natural frequency (6.5 rad/s) with damping ζ = 0.7 --
  feedback adds damping without asking the muscle to make the leg faster than
  its own pendulum, 2 % settling in about 4/(ζ ω_n) ≈ 0.9 s of the linear
  loop; the force pole (open loop -u_ch ≈ -17 1/s, the 17 1/s lag of the
  force behind alpha) is moved only a little, to -20, since speeding up the
  muscle's lag costs large alpha swings for little gain in settling.
* ``observer_poles = (-30, -35, -40, -12)``: the (F, θ, ω) estimation error
  about 5-8 times faster than the controlled pendulum, the disturbance a bit
  slower (-12 1/s, about 0.33 s to settle) so that the angle noise is not
  turned into large torque estimates.

Measured results, and how they compare with the chapter's claims about PP
(slowest, saturating): ``docs/control-mpc-pp.md``.

Examples
--------
>>> import numpy as np
>>> from fesknee.model.params import load_subject
>>> c = design(load_subject("healthy"))
>>> g = c.gains(np.radians(45))
>>> z = np.linalg.eigvals(g.lin.A - np.outer(g.lin.B, g.K))
>>> bool(np.allclose(np.sort_complex(z), np.sort_complex(np.exp(np.array(c.poles) * 0.01))))
True
"""

from __future__ import annotations

from dataclasses import dataclass, field

import control
import numpy as np

from ..model.params import Subject
from ..model.stimulation import OFF
from .actuation import MIN_ALPHA, Actuation, signed_to_command
from .base import Observation
from .estimator import (
    EstimatorState,
    LinearModel,
    correct,
    holdable_range,
    initial_estimate,
    linear_model,
    memoised,
    observer_gain,
    operating_angle,
    predict,
)

__all__ = ["PP", "PPGains", "design"]


@dataclass(frozen=True, eq=False)
class PPGains:
    """The design at one operating angle: linear model, state-feedback gain K, observer gain M, target map."""

    lin: LinearModel
    K: np.ndarray
    M: np.ndarray
    target: np.ndarray


@dataclass(frozen=True)
class PPState:
    """The observer's prediction x̂(k|k-1), d̂."""

    estimate: EstimatorState


@dataclass(frozen=True, eq=False)
class PP:
    """A pole-placement design (see the module docstring). Build it with :func:`design`."""

    name: str
    model: Subject
    poles: tuple
    observer_poles: tuple
    operating: float | None
    period: float
    frequency: float
    sv: str
    disturbance: bool
    actuation: Actuation
    holdable: tuple[float, float]
    _cache: dict = field(default_factory=dict, repr=False, compare=False)

    def gains(self, theta_op: float) -> PPGains:
        """The memoised design at the operating angle ``theta_op`` [rad]."""
        return memoised(self._cache, float(theta_op), self._build)

    def _build(self, key: float) -> PPGains:
        lin = linear_model(self.model, key, self.period, self.frequency, self.sv)
        z = np.exp(np.asarray(self.poles, dtype=complex) * self.period)
        K = np.asarray(control.place(lin.A, lin.B[:, None], z)).ravel()
        M = observer_gain(lin, self.observer_poles, self.disturbance)
        Mt = np.zeros((4, 4))
        Mt[:3, :3], Mt[:3, 3], Mt[3, :3] = lin.A - np.eye(3), lin.B, lin.C
        return PPGains(lin, K, M, np.linalg.inv(Mt))

    def operating_point(self, theta_ref: float) -> float:
        """The linearisation angle [rad] used for the reference ``theta_ref`` [rad]."""
        return operating_angle(theta_ref if self.operating is None else self.operating, self.holdable)

    def reset(self, obs: Observation) -> PPState:
        """At rest at the measured angle, no disturbance."""
        return PPState(initial_estimate(self.gains(self.operating_point(obs.theta_ref)).lin, obs.theta))

    def step(self, state: PPState, obs: Observation):
        """One sample: correct the estimate, feedback + feedforward, predict."""
        if not np.isfinite(obs.theta_ref):  # no reference: stimulate nothing
            g = self.gains(self.operating_point(state.estimate.x[1]))
            x, d, _ = correct(g.lin, g.M, state.estimate, obs.theta)
            return (
                (OFF, OFF),
                PPState(predict(g.lin, x, d, 0.0)),
                {
                    "alpha": 0.0,
                    "u": 0.0,
                    "saturated": 0.0,
                    "saturated_lower": 0.0,
                    "solver_ok": 1.0,
                    "solve_time_ms": 0.0,
                    "disturbance_Nm": d,
                    "feedforward": 0.0,
                },
            )
        g = self.gains(self.operating_point(obs.theta_ref))
        lin = g.lin
        x, d, _ = correct(lin, g.M, state.estimate, obs.theta)
        sol = g.target @ np.array([*(-lin.E * d), obs.theta_ref - lin.theta_op])
        x_s, alpha_s = lin.x_op + sol[:3], lin.alpha_op + sol[3]
        v = float(alpha_s - g.K @ (x - x_s))
        alpha = float(np.clip(v, 0.0, 1.0)) if np.isfinite(v) else 0.0
        applied = alpha if alpha >= MIN_ALPHA else 0.0
        command = signed_to_command(applied, self.model, self.actuation)
        new = PPState(predict(lin, x, d, applied))
        info = {
            "alpha": applied,
            "u": v,
            "saturated": float(v > 1.0),
            "saturated_lower": float(v < 0.0),
            "solver_ok": 1.0,
            "solve_time_ms": 0.0,
            "disturbance_Nm": d,
            "feedforward": float(alpha_s),
        }
        return command, new, info


def design(
    model: Subject,
    poles=(-4.5 + 4.6j, -4.5 - 4.6j, -20.0),
    observer_poles=(-30.0, -35.0, -40.0, -12.0),
    operating_deg: float | None = None,
    period: float = 0.01,
    frequency: float = 40.0,
    sv: str = "resolved",
    disturbance: bool = True,
    actuation: Actuation = Actuation(mode="pulse_width", current=60.0),
) -> PP:
    """Design the pole-placement controller on the controller's ``model`` (see the module docstring).

    Parameters
    ----------
    model : the controller's model of the subject
    poles : closed-loop poles of (F, θ, ω), continuous time [1/s]; z = exp(s Ts)
    observer_poles : estimation-error poles of (F, θ, ω, d) [1/s] (three without ``disturbance``)
    operating_deg : fixed linearisation angle [deg]; None re-linearises at each reference
    period : sampling period Ts [s]
    frequency : stimulation frequency the reduced model averages over [Hz]
    sv : reduced model form, see :mod:`fesknee.model.reduced`
    disturbance : estimate a disturbance torque (offset-free tracking)
    actuation : how alpha becomes stimulation (default: pulse width at 60 mA, as the MPC)
    """
    poles = tuple(complex(p) if np.iscomplex(p) else float(np.real(p)) for p in np.atleast_1d(poles))
    observer_poles = tuple(complex(p) if np.iscomplex(p) else float(np.real(p)) for p in np.atleast_1d(observer_poles))
    if len(poles) != 3:
        raise ValueError(f"poles needs 3 values (F, theta, omega), got {len(poles)}")
    for p in poles + observer_poles:
        if not np.real(p) < 0:
            raise ValueError(f"poles must be stable (real part < 0), got {p}")
    if not period > 0:
        raise ValueError(f"period must be > 0 s, got {period}")
    operating = None if operating_deg is None else float(np.radians(operating_deg))
    c = PP(
        "pp",
        model,
        poles,
        observer_poles,
        operating,
        float(period),
        float(frequency),
        sv,
        bool(disturbance),
        actuation,
        holdable_range(model, frequency),
    )
    c.gains(c.operating_point(np.radians(45.0)))  # fail early on a bad pole set
    return c
