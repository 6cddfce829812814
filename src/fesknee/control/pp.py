"""Pole placement on the linearised reduced model: ``pp`` and the chapter's classical ``pp-classic``.

Model: the reduced model (Eq. 29) linearised at rest (Eq. 30) at an operating
angle, discretised at the observation's period, on (F, θ, ω); input α
(quadriceps). Law, every sample, with x̂ from an observer fed by the angle::

    α = α_s - K (x̂ - x_s),  clipped to [0, 1];  eig(A - B K) = exp(poles · Ts)  (control.place)

(x_s, α_s) is the linear model's steady state at θ = θ_d -- the static pre-gain
(Franklin-Powell N̄): α_s - K x_s = α_op + N̄ (θ_d - θ_op) - K x_op, N̄ = N_u + K N_x.
The observer gain is placed on the dual at ``observer_poles``.

- ``pp``: observer with the disturbance torque d of :mod:`fesknee.control.estimator`
  (α_s then includes d̂: offset-free), re-linearised at every reference.
- ``pp-classic``: one fixed design at 45 deg, observer without a disturbance
  state, no re-linearisation: the chapter's classical reference.

Poles (both, continuous time, 1/s): controller -4.5 ± 4.6j and -20 (the
shank's pendulum pair -0.23 ± 6.5j at 45 deg kept at its natural frequency
with ζ = 0.7; the force lag -17 moved a little); observer -30, -35, -40
(F, θ, ω) and, for ``pp``, -12 (d). Why, and the measured results:
``docs/control-mpc-pp.md``.

>>> import numpy as np
>>> from fesknee.model.params import load_subject
>>> c = design(load_subject("healthy"))
>>> g = c.gains(np.radians(45), 0.01)
>>> z = np.linalg.eigvals(g.lin.A - np.outer(g.lin.B, g.K))
>>> bool(np.allclose(np.sort_complex(z), np.sort_complex(np.exp(np.array(c.config.poles) * 0.01))))
True
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any

import control
import numpy as np

from ..model.params import Subject
from ..model.reduced import SV_MODES
from ..model.stimulation import OFF, Stim
from .actuation import MIN_ALPHA, Actuation, for_subject, signed_to_array, signed_to_command
from .base import DEFAULT_PERIOD_S, Observation, ObservationBatch
from .config import config_from_options, takes_options
from .design_cache import DesignCache
from .estimator import LinearModel, holdable_range, linear_model, observer_gain

__all__ = [
    "check_poles",
    "PP",
    "PPConfig",
    "PPClassicConfig",
    "PPGains",
    "PPState",
    "PPBatchState",
    "design",
    "design_classic",
]


def check_poles(name: str, values: Any, n: int | None) -> tuple[complex | float, ...]:
    """``values`` as a tuple of ``n`` finite, stable poles [1/s] in conjugate pairs, else ValueError naming ``name``."""
    try:
        arr = np.atleast_1d(np.asarray(values, dtype=complex))
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a sequence of numbers [1/s], got {values!r}") from None
    out = tuple(complex(p) if p.imag != 0 else float(p.real) for p in arr)
    if n is not None and len(out) != n:
        raise ValueError(f"{name} needs {n} values, got {len(out)}")
    for p in out:
        if not (np.isfinite(p) and np.real(p) < 0):
            raise ValueError(f"{name} must be finite and stable (real part < 0) [1/s], got {p}")
    if sum(np.iscomplex(p) for p in out) and not np.allclose(np.sort_complex(arr), np.sort_complex(arr.conj())):
        raise ValueError(f"{name}: complex poles must come in conjugate pairs, got {out}")
    return out


@dataclass(frozen=True)
class PPConfig:
    """Options of ``pp`` (the defaults are written here only). Angles [rad], poles [1/s].

    Attributes
    ----------
    poles : closed-loop poles of (F, θ, ω), continuous time; z = exp(s Ts)
    observer_poles : estimation-error poles of (F, θ, ω, d), or of (F, θ, ω) without ``disturbance``
    operating : fixed linearisation angle [rad]; None re-linearises at each reference
    disturbance : estimate a disturbance torque (offset-free tracking)
    sv : reduced model form, one of :data:`fesknee.model.reduced.SV_MODES`
    actuation : how α becomes stimulation; its frequency is the one the reduced model averages over;
        the fixed current None (default): the subject's full-recruitment current at 500 us
        (:func:`~fesknee.control.actuation.for_subject`, set at design)
    """

    poles: tuple[complex | float, ...] = (-4.5 + 4.6j, -4.5 - 4.6j, -20.0)
    observer_poles: tuple[complex | float, ...] = (-30.0, -35.0, -40.0, -12.0)
    operating: float | None = None
    disturbance: bool = True
    sv: str = "resolved"
    actuation: Actuation = Actuation(mode="pulse_width", current=None)

    def __post_init__(self) -> None:
        object.__setattr__(self, "disturbance", bool(self.disturbance))
        object.__setattr__(self, "poles", check_poles("poles", self.poles, 3))
        object.__setattr__(
            self, "observer_poles", check_poles("observer_poles", self.observer_poles, 4 if self.disturbance else 3)
        )
        if self.operating is not None:
            op = float(self.operating)
            if not (math.isfinite(op) and abs(op) <= 2 * math.pi):
                raise ValueError(f"operating must be an angle in rad (|.| <= 2 pi) or None, got {self.operating!r}")
            object.__setattr__(self, "operating", op)
        if self.sv not in SV_MODES:
            raise ValueError(f"sv must be one of {SV_MODES}, got {self.sv!r}")
        if not isinstance(self.actuation, Actuation):
            raise ValueError(f"actuation must be an Actuation, got {self.actuation!r}")


@dataclass(frozen=True)
class PPClassicConfig(PPConfig):
    """Options of ``pp-classic``: :class:`PPConfig` with one fixed design at 45 deg and no disturbance state."""

    observer_poles: tuple[complex | float, ...] = (-30.0, -35.0, -40.0)
    operating: float | None = math.radians(45.0)
    disturbance: bool = False

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.operating is None:
            raise ValueError("pp-classic is one fixed design: operating must be an angle [rad], not None")


@dataclass(frozen=True, eq=False)
class PPGains:
    """The design at one (operating angle, period): pure data.

    Attributes
    ----------
    lin : the linear model
    K : state-feedback gain (3,)
    M : observer gain (4,) of the current-estimator form (zero disturbance entry without it)
    Nbar : the static pre-gain N̄ = N_u + K N_x (α per rad of reference, about the operating point)
    law : α request = law @ (F̂, θ̂, ω̂, d̂, θ_d, 1), i.e. α_s - K (x̂ - x_s)
    feedforward : α_s = feedforward @ (F̂, θ̂, ω̂, d̂, θ_d, 1)
    Pm : next prediction x̂(k+1|k) = Pm @ (F̂, θ̂, ω̂, d̂, α, 1)
    """

    lin: LinearModel
    K: np.ndarray
    M: np.ndarray
    Nbar: float
    law: np.ndarray
    feedforward: np.ndarray
    Pm: np.ndarray


@dataclass(frozen=True)
class PPState:
    """The observer's prediction x̂(k|k-1) = (F, θ, ω, d) and the operating angle in use [rad]."""

    estimate: tuple[float, float, float, float]
    theta_op: float


@dataclass(frozen=True, eq=False)
class PPBatchState:
    """N :class:`PPState` as read-only arrays: estimate (N, 4), theta_op (N,)."""

    estimate: np.ndarray
    theta_op: np.ndarray


@dataclass(frozen=True, eq=False)
class PP:
    """A pole-placement design (see the module docstring). Build it with :func:`design` or :func:`design_classic`.

    Attributes
    ----------
    name : ``"pp-q"`` or ``"pp-classic"``
    model : the controller's model of the subject
    config : the options
    holdable : angles [rad] the quadriceps alone can hold; operating angles are clipped to it
    cache : the pure cache of per-(angle, period) gains
    """

    name: str
    model: Subject
    config: PPConfig
    holdable: tuple[float, float]
    cache: DesignCache = field(default_factory=DesignCache, repr=False, compare=False)

    def gains(self, theta_op: float, period: float) -> PPGains:
        """The memoised design at the operating angle ``theta_op`` [rad] and ``period`` [s]."""
        return self.cache.get((float(theta_op), float(period)), self._build)

    def _build(self, key: tuple[float, float]) -> PPGains:
        theta_op, period = key
        cfg = self.config
        lin = linear_model(self.model, theta_op, period, cfg.actuation.frequency, cfg.sv)
        z = np.exp(np.asarray(cfg.poles, dtype=complex) * period)
        K = np.asarray(control.place(lin.A, lin.B[:, None], z)).ravel()
        M = observer_gain(lin, cfg.observer_poles, cfg.disturbance)
        Mt = np.zeros((4, 4))
        Mt[:3, :3], Mt[:3, 3], Mt[3, :3] = lin.A - np.eye(3), lin.B, lin.C
        T = np.linalg.inv(Mt)
        Nx, Nu = T[:3, 3], float(T[3, 3])  # steady state per rad of reference
        dx_d, da_d = -T[:3, :3] @ lin.E, float(-T[3, :3] @ lin.E)  # ... per N m of disturbance
        ff = np.zeros(6)  # α_s over p = (F, θ, ω, d, θ_d, 1)
        ff[3], ff[4], ff[5] = da_d, Nu, lin.alpha_op - Nu * theta_op
        xs = np.zeros((3, 6))  # x_s over p
        xs[:, 3], xs[:, 4], xs[:, 5] = dx_d, Nx, lin.x_op - Nx * theta_op
        law = ff.copy()
        law[:3] -= K
        law += K @ xs
        Pm = np.zeros((3, 6))
        Pm[:, :3], Pm[:, 3], Pm[:, 4] = lin.A, lin.E, lin.B
        Pm[:, 5] = lin.x_op - lin.A @ lin.x_op - lin.B * lin.alpha_op
        return PPGains(lin, _ro(K), _ro(M), Nu + float(K @ Nx), _ro(law), _ro(ff), _ro(Pm))

    def operating_point(self, theta_ref: float) -> float:
        """The linearisation angle [rad] for ``theta_ref`` [rad]: fixed, or the reference clipped to the holdable range.

        No reference (NaN) gives the passive rest angle.
        """
        th = theta_ref if self.config.operating is None else self.config.operating
        lo, hi = self.holdable
        return hi if not math.isfinite(th) else lo if th < lo else hi if th > hi else th

    def reset(self, obs: Observation) -> PPState:
        """At rest at the measured angle, no disturbance."""
        theta = float(obs.theta) if math.isfinite(obs.theta) else self.holdable[1]
        return PPState((0.0, theta, 0.0, 0.0), self.operating_point(obs.theta_ref))

    def step(self, state: PPState, obs: Observation) -> tuple[tuple[Stim, Stim], PPState, dict[str, float]]:
        """One sample: correct the estimate, feedback + pre-gain, predict."""
        ref = float(obs.theta_ref)
        has_ref = math.isfinite(ref)
        theta_op = self.operating_point(ref) if has_ref else state.theta_op
        g = self.gains(theta_op, obs.period)
        x0, x1, x2, d = state.estimate
        innov = obs.theta - x1 if math.isfinite(obs.theta) else 0.0
        M0, M1, M2, M3 = g.M.tolist()
        p = np.array([x0 + M0 * innov, x1 + M1 * innov, x2 + M2 * innov, d + M3 * innov, ref if has_ref else 0.0, 1.0])
        v = float(g.law @ p) if has_ref else 0.0
        alpha = 0.0 if not v > 0.0 else 1.0 if v > 1.0 else v
        applied = alpha if alpha >= MIN_ALPHA else 0.0
        command = signed_to_command(applied, self.model, self.config.actuation) if has_ref else (OFF, OFF)
        q = p.copy()
        q[4] = applied
        x = (g.Pm @ q).tolist()
        new = PPState((x[0], x[1], x[2], float(p[3])), theta_op)
        info = {
            "alpha": applied,
            "u": v,
            "saturated": 1.0 if v > 1.0 else 0.0,
            "saturated_lower": 1.0 if has_ref and v < 0.0 else 0.0,
            "solver_ok": 1.0,
            "solve_time_ms": 0.0,
            "disturbance_Nm": float(p[3]),
            "feedforward": float(g.feedforward @ p) if has_ref else 0.0,
        }
        return command, new, info

    def reset_batch(self, obs: ObservationBatch) -> PPBatchState:
        """:meth:`reset` of N plants."""
        theta = np.asarray(obs.theta, dtype=float)
        est = np.zeros((theta.shape[0], 4))
        est[:, 1] = np.where(np.isfinite(theta), theta, self.holdable[1])
        ops = np.array([self.operating_point(float(r)) for r in np.asarray(obs.theta_ref, dtype=float)])
        return PPBatchState(_ro(est), _ro(ops))

    def step_batch(
        self, state: PPBatchState, obs: ObservationBatch
    ) -> tuple[np.ndarray, PPBatchState, dict[str, np.ndarray]]:
        """:meth:`step` of N plants, vectorised (one group per operating angle); N = 1 takes the scalar step."""
        if obs.n == 1:
            (q, h), one, one_info = self.step(
                PPState(tuple(state.estimate[0].tolist()), float(state.theta_op[0])), obs.item(0)
            )
            cmds = np.array([[[q.current, q.pulse_width, q.frequency], [h.current, h.pulse_width, h.frequency]]])
            new = PPBatchState(_ro(np.array([one.estimate])), _ro(np.array([one.theta_op])))
            return cmds, new, {k: np.array([v]) for k, v in one_info.items()}
        ref = np.asarray(obs.theta_ref, dtype=float)
        theta = np.asarray(obs.theta, dtype=float)
        n = ref.shape[0]
        has_ref = np.isfinite(ref)
        if self.config.operating is None:
            lo, hi = self.holdable
            theta_op = np.where(has_ref, np.clip(np.where(has_ref, ref, hi), lo, hi), state.theta_op)
        else:
            theta_op = np.where(has_ref, self.operating_point(0.0), state.theta_op)
        innov = np.where(np.isfinite(theta), theta - state.estimate[:, 1], 0.0)
        P = np.empty((n, 6))
        v, ff, est = np.zeros(n), np.zeros(n), np.empty((n, 4))
        for op in np.unique(theta_op):
            idx = np.flatnonzero(theta_op == op)
            g = self.gains(float(op), obs.period)
            P[idx, :4] = state.estimate[idx] + innov[idx, None] * g.M
            P[idx, 4] = np.where(has_ref[idx], ref[idx], 0.0)
            P[idx, 5] = 1.0
            v[idx] = np.where(has_ref[idx], P[idx] @ g.law, 0.0)
            ff[idx] = np.where(has_ref[idx], P[idx] @ g.feedforward, 0.0)
            alpha = np.where(v[idx] > 0.0, np.minimum(v[idx], 1.0), 0.0)
            Q = P[idx].copy()
            Q[:, 4] = np.where(alpha >= MIN_ALPHA, alpha, 0.0)
            est[idx, :3] = Q @ g.Pm.T
            est[idx, 3] = P[idx, 3]
        alpha = np.where(v > 0.0, np.minimum(v, 1.0), 0.0)
        applied = np.where(alpha >= MIN_ALPHA, alpha, 0.0)
        info = {
            "alpha": applied,
            "u": v,
            "saturated": (v > 1.0).astype(float),
            "saturated_lower": (has_ref & (v < 0.0)).astype(float),
            "solver_ok": np.ones(n),
            "solve_time_ms": np.zeros(n),
            "disturbance_Nm": P[:, 3].copy(),
            "feedforward": ff,
        }
        return signed_to_array(applied, self.model, self.config.actuation), PPBatchState(_ro(est), _ro(theta_op)), info


def _ro(a: np.ndarray) -> np.ndarray:
    a = np.ascontiguousarray(a, dtype=float)
    a.flags.writeable = False
    return a


def _make(name: str, cls: type[PPConfig], model: Subject, options: dict[str, Any]) -> PP:
    cfg = config_from_options(name, cls, options)
    cfg = replace(cfg, actuation=for_subject(cfg.actuation, model))
    c = PP(name, model, cfg, holdable_range(model, cfg.actuation.frequency))
    c.gains(c.operating_point(math.radians(45.0)), DEFAULT_PERIOD_S)  # fail early on a bad pole set
    return c


@takes_options(PPConfig)
def design(model: Subject, **options: Any) -> PP:
    """``pp-q`` on the controller's ``model``; ``options`` are the fields of :class:`PPConfig`."""
    return _make("pp-q", PPConfig, model, options)


@takes_options(PPClassicConfig)
def design_classic(model: Subject, **options: Any) -> PP:
    """``pp-classic`` on the controller's ``model``; ``options`` are the fields of :class:`PPClassicConfig`.

    >>> import numpy as np
    >>> from fesknee.model.params import load_subject
    >>> c = design_classic(load_subject("healthy"))
    >>> c.name, round(float(np.degrees(c.config.operating)), 1), c.config.disturbance
    ('pp-classic', 45.0, False)
    """
    return _make("pp-classic", PPClassicConfig, model, options)
