"""Fatigue-aware MPC: the linear MPC on a model that knows the (estimated) fitness, and that chooses
the stimulation frequency as well as the charge (``docs/fatigue.md``).

**Fitness estimate** (the fitness is not measured). The controller's model carries the subject's
``[fatigue]`` parameters (:mod:`fesknee.model.fatigue`). Every sample the estimate mu^ is (1) corrected
by the force loss the MPC's disturbance state sees: with the quadriceps stimulated (alpha > 0.05), the
input-disturbance torque d^ [N m, positive flexes] of a model at mu^ means a force deficit, and

    mu^' = mu^ + kappa Ts e,   e = -d^ / (r g(f) F0 f_l(theta) alpha),   d^' = d^ + r g F0 f_l alpha (mu^' - mu^)

moves it into the fitness (the predicted torque is unchanged); (2) predicted with the fatigue model
under the command applied (the plant's own exact update).

**Frequency and charge** (target calculation, every ``decide_every_s``). For each candidate frequency
f the recruitment that holds the reference on the model at mu^ with the disturbance d^ is alpha_s(f);
its steady cost is ``w_fatigue`` x (fatigue rate -dmu/dt at a = alpha_s g(f)) + ``w_charge`` x (charge
rate I PW(alpha_s) f [uC/s]). Frequencies whose alpha_s exceeds ``headroom`` x the largest recruitment at the
current and 500 us are not used; if none is left, the frequency with the most force. The choice moves
only for a gain of ``switch_margin`` (hysteresis). Lower frequencies fatigue less per unit force
(lambda(f)) but need more recruitment (g(f) smaller): the classic trade-off. The charge is delivered at
the clinical current limit and the shortest pulse width that recruits alpha_s (with the strength-duration
law a short pulse at a high current recruits with the least charge).

**Tracking**: :mod:`fesknee.control.mpc` designed at (mu^ rounded to ``fitness_step``, f), the
estimate (absolute: F, theta, omega, d) shared between designs.

>>> from fesknee.model.params import load_subject
>>> c = design(load_subject("paraplegic1"))
>>> c.current, c.config.frequencies
(100.0, (20.0, 25.0, 30.0, 35.0, 40.0, 50.0))
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from types import MappingProxyType, SimpleNamespace
from typing import Any, ClassVar

from ..model.fatigue import fatigue_activation, fitness_rate, fitness_step, force_frequency_gain
from ..model.knee import force_length_factors, knee_torques, param_vector, unpack
from ..model.params import Fatigue, Subject
from ..model.stimulation import OFF, Stim, charge_uC, pulse_width_for, recruitment
from .actuation import Actuation
from .base import Observation
from .config import check_nonnegative, check_positive, config_from_options, takes_options
from .design_cache import DesignCache
from .mpc import MPC, MPCConfig, MPCState
from .mpc import design as mpc_design

__all__ = ["FatigueMPC", "FatigueMPCConfig", "FatigueMPCState", "design", "MAX_PULSE_WIDTH_US"]

MAX_PULSE_WIDTH_US = 500.0
"""Longest pulse width the MPC plans with [us] (RehaStim2's; the envelope's limit)."""

MIN_CORRECTION_ALPHA = 0.05
"""Recruitment below which the disturbance says nothing about the fitness (no correction)."""


@dataclass(frozen=True)
class FatigueMPCConfig:
    """Options of the fatigue-aware MPC (defaults written here only).

    Attributes
    ----------
    frequencies : candidate stimulation frequencies [Hz]
    current : stimulation current [mA]; None: the model's quadriceps ``max_current``
    w_fatigue : weight of the fatigue rate -dmu/dt [s] (per 1/s)
    w_charge : weight of the charge rate [s/uC] (per uC/s)
    headroom : largest share of the reachable recruitment a frequency may need to hold the reference
    switch_margin : relative cost gain needed to change frequency
    fitness_gain : kappa, rate at which the disturbance moves into the fitness estimate [1/s]
    fitness_step : the MPC is designed at the estimate rounded to this step [1]
    decide_every_s : the frequency is chosen again this often [s] (and at every change of the reference)
    mpc : options of the underlying :class:`~fesknee.control.mpc.MPCConfig` (not its actuation)
    """

    frequencies: tuple[float, ...] = (20.0, 25.0, 30.0, 35.0, 40.0, 50.0)
    current: float | None = None
    w_fatigue: float = 1.0e3
    w_charge: float = 1.0e-4
    headroom: float = 0.85
    switch_margin: float = 0.05
    fitness_gain: float = 0.5
    fitness_step: float = 0.02
    decide_every_s: float = 0.25
    mpc: Any = field(default_factory=dict)

    def __post_init__(self) -> None:
        try:
            freqs = tuple(sorted(float(f) for f in self.frequencies))
        except (TypeError, ValueError):
            raise ValueError(f"frequencies must be numbers [Hz], got {self.frequencies!r}") from None
        if not freqs or any(not (math.isfinite(f) and 1.0 <= f <= 100.0) for f in freqs):
            raise ValueError(f"frequencies must be a non-empty list within [1, 100] Hz, got {self.frequencies!r}")
        object.__setattr__(self, "frequencies", freqs)
        if self.current is not None:
            object.__setattr__(self, "current", check_positive("current", self.current))
        for name in ("w_fatigue", "w_charge", "switch_margin", "fitness_gain", "decide_every_s"):
            object.__setattr__(self, name, check_nonnegative(name, getattr(self, name)))
        if not 0.0 < float(self.headroom) <= 1.0:
            raise ValueError(f"headroom must be in (0, 1], got {self.headroom!r}")
        if not 0.0 < float(self.fitness_step) <= 0.5:
            raise ValueError(f"fitness_step must be in (0, 0.5], got {self.fitness_step!r}")
        opts = dict(self.mpc)
        if "actuation" in opts:
            raise ValueError("mpc options: the actuation is the fatigue-aware MPC's own (current, frequency)")
        MPCConfig(**opts)  # refuses unknown or bad options now
        object.__setattr__(self, "mpc", MappingProxyType(opts))


@dataclass(frozen=True)
class FatigueMPCState:
    """The fatigue-aware MPC's state (immutable).

    Attributes
    ----------
    mpc : the underlying MPC's state (its estimate is shared by every design)
    key : (frequency [Hz], fitness bin) of the design the last step used (None: none yet)
    fitness : the fitness estimate mu^ [1]
    frequency : the frequency in use [Hz]
    decided : when the frequency was last chosen [s]
    """

    mpc: MPCState
    key: tuple[float, int] | None
    fitness: float
    frequency: float
    decided: float = -math.inf


@dataclass(frozen=True, eq=False)
class FatigueMPC:
    """A fatigue-aware MPC design (see the module docstring). Build it with :func:`design`."""

    name: ClassVar[str] = "fatigue-mpc"
    model: Subject
    config: FatigueMPCConfig
    current: float
    cache: DesignCache = field(default_factory=DesignCache, repr=False, compare=False)

    # ------------------------------------------------------------------ the model's pieces
    def mpc_for(self, frequency: float, fitness_bin: int) -> MPC:
        """The linear MPC designed on the model at fitness ``fitness_bin x fitness_step`` and ``frequency``."""
        return self.cache.get(("mpc", float(frequency), int(fitness_bin)), self._build)

    def _fatigue(self) -> Fatigue:
        """The model's ``[fatigue]`` table (:func:`design` refuses a model without one)."""
        if self.model.fatigue is None:
            raise ValueError(f"fatigue-mpc needs a model with a [fatigue] table; '{self.model.name}' has none")
        return self.model.fatigue

    def _build(self, key: tuple[str, float, int]) -> MPC:
        _, f, b = key
        mu = min(1.0, max(self._fatigue().min_fitness, b * self.config.fitness_step, 1e-3))
        m = self.model.replace(**{"quadriceps.fitness": mu})
        act = Actuation(mode="pulse_width", current=self.current, frequency=f)
        return mpc_design(m, actuation=act, **dict(self.config.mpc))

    def _holding(self, theta: float) -> tuple[float, float]:
        """(force the quadriceps must give to hold ``theta`` at rest without disturbance [N], f_l(theta))."""
        return self.cache.get(("hold", float(theta)), self._build_holding)

    def _build_holding(self, key: tuple[str, float]) -> tuple[float, float]:
        theta = key[1]
        P = self._params()
        r = self.model.geometry.pulley_radius
        return float(knee_torques(theta, 0.0, 0.0, 0.0, 0.0, P)) / r, float(force_length_factors(theta, P)[0])

    def _params(self) -> SimpleNamespace:
        """The model's parameters as :func:`~fesknee.model.knee.unpack` gives them (cached)."""
        return self.cache.get(("params",), lambda _: unpack(param_vector(self.model)))

    def alpha_max(self) -> float:
        """The largest recruitment at the current and :data:`MAX_PULSE_WIDTH_US`."""
        return recruitment(float(self.current), MAX_PULSE_WIDTH_US, self.model.quadriceps)

    def holding_alpha(self, theta: float, fitness: float, disturbance: float, frequency: float) -> float:
        """alpha_s: the recruitment holding ``theta`` on the model at ``fitness`` with ``disturbance`` [N m]."""
        force, fl = self._holding(theta)
        force += disturbance / self.model.geometry.pulley_radius
        q = self.model.quadriceps
        return force / (q.max_force * force_frequency_gain(q, frequency) * fl * max(fitness, 1e-6))

    def steady_cost(self, alpha: float, frequency: float, fitness: float) -> float:
        """w_fatigue (-dmu/dt) + w_charge (charge rate [uC/s]) of holding ``alpha`` at ``frequency``."""
        q, fat = self.model.quadriceps, self._fatigue()
        if alpha <= 0.0:
            return 0.0
        a = fatigue_activation(alpha, frequency, q)
        rate = -fitness_rate(fitness, a, frequency, fat)
        pw = pulse_width_for(min(alpha, 1.0), self.current, q)
        charge = float(charge_uC(self.current, pw)) * frequency if math.isfinite(pw) else math.inf
        return self.config.w_fatigue * rate + self.config.w_charge * charge

    def choose_frequency(self, theta_ref: float, fitness: float, disturbance: float, current_f: float) -> float:
        """The frequency of the target calculation (module docstring)."""
        limit = self.config.headroom * self.alpha_max()
        costs: dict[float, float] = {}
        for f in self.config.frequencies:
            a = self.holding_alpha(theta_ref, fitness, disturbance, f)
            costs[f] = self.steady_cost(a, f, fitness) if a <= limit else math.inf
        best = min(costs, key=lambda f: (costs[f], f))
        if not math.isfinite(costs[best]):  # nothing has headroom: the most force
            return max(self.config.frequencies)
        here = costs.get(current_f, math.inf)
        if math.isfinite(here) and costs[best] >= (1.0 - self.config.switch_margin) * here:
            return current_f
        return best

    # ------------------------------------------------------------------ protocol
    def reset(self, obs: Observation) -> FatigueMPCState:
        """Rested (mu^ = the model's fitness), the lowest frequency, the MPC's reset."""
        f0 = self.config.frequencies[0]
        mu0 = float(self.model.quadriceps.fitness)
        m = self.mpc_for(f0, self._bin(mu0))
        return FatigueMPCState(m.reset(obs), None, mu0, f0, -math.inf)

    def _bin(self, mu: float) -> int:
        return int(round(mu / self.config.fitness_step))

    def step(
        self, state: FatigueMPCState, obs: Observation
    ) -> tuple[tuple[Stim, Stim], FatigueMPCState, dict[str, float]]:
        """One sample: correct mu^ from the disturbance, choose the frequency, the MPC's step, predict mu^."""
        fat, q = self._fatigue(), self.model.quadriceps
        ref = float(obs.theta_ref)
        est = state.mpc.estimate
        mu, d = state.fitness, est[3]
        alpha_prev = state.mpc.alpha_prev
        r = self.model.geometry.pulley_radius
        if alpha_prev > MIN_CORRECTION_ALPHA and math.isfinite(obs.theta) and self.config.fitness_gain > 0:
            per_mu = r * force_frequency_gain(q, state.frequency) * q.max_force * alpha_prev
            per_mu *= float(force_length_factors(float(obs.theta), self._params())[0])
            e = -d / per_mu
            new_mu = min(1.0, max(fat.min_fitness, mu + self.config.fitness_gain * obs.period * e))
            d += per_mu * (new_mu - mu)
            mu = new_mu
        f, decided = state.frequency, state.decided
        due = not (obs.t - decided < self.config.decide_every_s - 1e-9) or ref != state.mpc.theta_ref
        if math.isfinite(ref) and due:
            f, decided = self.choose_frequency(ref, mu, d, state.frequency), obs.t
        key = (f, self._bin(mu))
        mpc = self.mpc_for(*key)
        ms = state.mpc
        inner = MPCState(
            (est[0], est[1], est[2], d),
            ms.alpha_prev,
            ms.theta_ref if key == state.key else None,
            ms.theta_op,
            ms.warm if key == state.key else None,
        )
        command, new_inner, info = mpc.step(inner, obs)
        alpha = new_inner.alpha_prev
        if not math.isfinite(ref):
            command = (OFF, OFF)
        mu_next, _ = fitness_step(mu, fatigue_activation(alpha, f, q), f, obs.period, fat)
        info = {**info, "fitness_estimate": mu}
        return command, FatigueMPCState(new_inner, key, mu_next, f, decided), info


@takes_options(FatigueMPCConfig)
def design(model: Subject, **options: Any) -> FatigueMPC:
    """Design the fatigue-aware MPC on the controller's ``model`` (it needs a ``[fatigue]`` table);
    ``options`` are the fields of :class:`FatigueMPCConfig`."""
    cfg = config_from_options("fatigue-mpc", FatigueMPCConfig, options)
    if model.fatigue is None:
        raise ValueError(
            f"fatigue-mpc needs a model with a [fatigue] table; subject '{model.name}' has none "
            "(the shipped healthy, paraplegic1 and paraplegic2 have one)"
        )
    current = float(cfg.current if cfg.current is not None else model.quadriceps.max_current)
    return FatigueMPC(model, cfg, current)
