"""The chapter's second-order sliding mode with a prescribed convergence law (Eq. 15-25), two variants.

Sliding variable (Eq. 15) s = (θ̇_d - θ̇) + λ (θ_d - θ); y1 = s, y2 = ṡ, both by differencing the
measured angle. Eq. 21-22::

    u̇ = -u                              if |u| > 1
    u̇ = -V_M sign(y2 - g(y1)),   g(y1) = -λ1 |y1|^ρ sign(y1)      otherwise

Eq. 25: u > 0 stimulates the quadriceps, u < 0 the hamstrings, never both.

- ``hosm-chapter`` (:func:`design_chapter`, :class:`ChapterConfig`): Eq. 21 exactly, λ = 10,
  λ1 = 20, ρ = 0.7, V_M = 1, current |u| / u_nom · I_max (u_nom = 1, I_max = 200 mA) at 300 µs.
- ``hosm-pcl`` (:func:`design_pcl`, :class:`PCLConfig`): the prescribed convergence law acting on
  u itself (``law="direct"``, Levant's form for relative degree 2), |u| mapped onto the active
  recruitment range, switching around the static holding request of the model, amplitude
  V_M + k |s|, λ = 3; optionally (``v_int``) Eq. 21's integrating law as a slow term.

Both have a batched step (numpy over N plants); the scalar step is the batched one with N = 1.
The new default ``hosm`` is :mod:`fesknee.control.hosm`. Measurements and the reasons for each
change: ``docs/control-hosm.md``.

Examples
--------
>>> from fesknee.model.params import load_subject
>>> c = design_pcl(load_subject("healthy"))
>>> c.config.lam, c.config.lam1, c.config.rho, c.config.v_max, c.config.gain_slope, c.config.law
(3.0, 20.0, 0.7, 0.05, 0.1, 'direct')
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from ..model.params import Subject
from ..model.stimulation import recruitment
from ._batch import holding_requests, signed_commands, single
from .actuation import Actuation
from .base import Command, Observation, ObservationBatch, array_to_commands
from .config import check_range, config_from_options, takes_options
from .design_cache import DesignCache

FloatArray = npt.NDArray[np.float64]

__all__ = ["PCLConfig", "ChapterConfig", "PrescribedConvergenceHOSM", "PCLState", "design_pcl", "design_chapter"]


def _check_law(cfg: PCLConfig | ChapterConfig) -> None:
    check_range("lam", cfg.lam, 0.0, 1e3, open_lo=True)
    check_range("lam1", cfg.lam1, 0.0, 1e3, open_lo=True)
    check_range("v_max", cfg.v_max, 0.0, 1e3, open_lo=True)
    check_range("rho", cfg.rho, 0.5, 1.0, open_lo=True)  # Eq. 22
    if not isinstance(cfg.actuation, Actuation):
        raise ValueError(f"option actuation must be an Actuation, got {cfg.actuation!r}")


@dataclass(frozen=True)
class PCLConfig:
    """Options of ``hosm-pcl`` (the defaults chosen in ``docs/control-hosm.md``).

    Attributes
    ----------
    lam, lam1, rho : λ of Eq. 15 [1/s], λ1 and ρ of Eq. 22
    v_max : V_M, the switching amplitude near s = 0 [1]
    law : ``"direct"`` (u switches) or ``"integral"`` (Eq. 21, u̇ switches)
    feedforward : switch around the model's static holding request
    gain_slope : k of the amplitude V_M + k |s| (direct law) [s/rad]
    v_int : rate of the optional slow integral term, Eq. 21's law beside the direct one [1/s]
    actuation : how alpha becomes stimulation
    """

    lam: float = 3.0
    lam1: float = 20.0
    rho: float = 0.7
    v_max: float = 0.05
    law: str = "direct"
    feedforward: bool = True
    gain_slope: float = 0.1
    v_int: float = 0.0
    actuation: Actuation = Actuation(mode="current", pulse_width=300.0)
    mapping: str = field(default="active-range", init=False)
    u_nom: float = field(default=1.0, init=False)
    i_max: float = field(default=0.0, init=False)

    def __post_init__(self) -> None:
        _check_law(self)
        if self.law not in ("integral", "direct"):
            raise ValueError(f"option law must be 'integral' or 'direct', got {self.law!r}")
        check_range("gain_slope", self.gain_slope, 0.0, 1e3)
        check_range("v_int", self.v_int, 0.0, 1e3)


@dataclass(frozen=True)
class ChapterConfig:
    """Options of ``hosm-chapter``: the chapter's values (Eq. 21-25).

    Attributes
    ----------
    lam, lam1, rho, v_max : λ, λ1, ρ, V_M of Eq. 15-22
    u_nom, i_max : current = |u| / u_nom · I_max [mA] (Eq. 25)
    actuation : the pulse width [us] and frequency [Hz] (the current comes from u)
    """

    lam: float = 10.0
    lam1: float = 20.0
    rho: float = 0.7
    v_max: float = 1.0
    u_nom: float = 1.0
    i_max: float = 200.0
    actuation: Actuation = Actuation(mode="current", pulse_width=300.0)
    mapping: str = field(default="chapter", init=False)
    law: str = field(default="integral", init=False)
    feedforward: bool = field(default=False, init=False)
    gain_slope: float = field(default=0.0, init=False)
    v_int: float = field(default=0.0, init=False)

    def __post_init__(self) -> None:
        _check_law(self)
        check_range("u_nom", self.u_nom, 0.0, 1e3, open_lo=True)
        check_range("i_max", self.i_max, 0.0, 1e3, open_lo=True)


@dataclass(frozen=True)
class PCLState:
    """The state of N controllers, arrays of shape (N,) (N = 1 for the scalar step).

    Attributes
    ----------
    u : Eq. 21's u (integral law) [1]
    last_theta : previous measured angle [rad]
    last_s : previous s [rad/s] (NaN before the first difference)
    u_int : the optional slow integral term [1]
    last_ref : the previous reference [rad] (NaN at reset)
    holding : the model's holding request for ``last_ref`` [1]
    """

    u: np.ndarray
    last_theta: np.ndarray
    last_s: np.ndarray
    u_int: np.ndarray
    last_ref: np.ndarray
    holding: np.ndarray


@dataclass(frozen=True, eq=False)
class PrescribedConvergenceHOSM:
    """A designed ``hosm-pcl`` or ``hosm-chapter`` controller (frozen); see the module docstring."""

    name: str
    model: Subject
    config: PCLConfig | ChapterConfig
    cache: DesignCache = field(default_factory=DesignCache, repr=False, compare=False)
    """The pure cache of the feedforward's holding requests, by reference angle."""

    def g(self, y1: FloatArray) -> FloatArray:
        """Eq. 22: the prescribed convergence law g(y1) = -λ1 |y1|^ρ sign(y1)."""
        return -self.config.lam1 * np.abs(y1) ** self.config.rho * np.sign(y1)

    def reset(self, obs: Observation) -> PCLState:
        """State before the first sample."""
        return self.reset_batch(single(obs))

    def step(self, state: PCLState, obs: Observation) -> tuple[Command, PCLState, dict[str, float]]:
        """One sample: :meth:`step_batch` with N = 1."""
        cmds, state, info = self.step_batch(state, single(obs))
        return array_to_commands(cmds)[0], state, {k: float(v[0]) for k, v in info.items()}

    def reset_batch(self, obs: ObservationBatch) -> PCLState:
        """State of N controllers before the first sample."""
        th = np.asarray(obs.theta, dtype=float)
        z, nan = np.zeros_like(th), np.full_like(th, np.nan)
        return PCLState(z, th.copy(), nan, z, nan, nan)

    def step_batch(self, state: PCLState, obs: ObservationBatch) -> tuple[FloatArray, PCLState, dict[str, FloatArray]]:
        """One sample of N controllers: commands (N, 2, 3), next state, info of (N,) arrays."""
        cfg = self.config
        ts = float(obs.period)
        th = np.asarray(obs.theta, dtype=float)
        ref = np.asarray(obs.theta_ref, dtype=float)
        omega = (th - state.last_theta) / ts
        s = (np.asarray(obs.theta_ref_rate, dtype=float) - omega) + cfg.lam * (ref - th)
        y2 = np.where(np.isnan(state.last_s), 0.0, (s - state.last_s) / ts)
        sign = np.sign(y2 - self.g(s))
        amplitude = cfg.v_max + (cfg.gain_slope * np.abs(s) if cfg.law == "direct" else 0.0)
        switch = -amplitude * sign
        u_int = np.where(ref == state.last_ref, state.u_int, 0.0)  # a new set point, a new offset
        if cfg.law == "integral":
            u = state.u
            u_next = u + ts * np.where(np.abs(u) > 1, -u, switch)
        else:
            u = u_next = switch + u_int
            u_int = np.clip(u_int - ts * cfg.v_int * sign, -1.0, 1.0)
        holding = state.holding
        if cfg.feedforward:
            holding = holding_requests(
                ref, self.model, cfg.actuation.frequency, state.last_ref, state.holding, self.cache
            )
            v = u + holding
        else:
            v = u
        cmds, alpha = self._commands(v)
        info = {
            "s": s,
            "u": v,
            "alpha": alpha,
            "saturated": (np.abs(v) >= 1.0).astype(float),
            "solver_ok": np.ones_like(th),
            "solve_time_ms": np.zeros_like(th),
        }
        return cmds, PCLState(u_next, th.copy(), s, u_int, ref.copy(), holding), info

    def _commands(self, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Eq. 25: the muscle by the sign of v, the current from |v|; and the signed recruitment applied."""
        cfg, m = self.config, self.model
        if cfg.mapping == "active-range":
            a = np.clip(v, -1.0, 1.0)
            return signed_commands(a, m, cfg.actuation), a
        current = np.abs(v) / cfg.u_nom * cfg.i_max
        on = current > 0
        out = np.zeros((len(v), 2, 3))
        pw, f = cfg.actuation.pulse_width, cfg.actuation.frequency
        alpha = np.zeros(len(v))
        for c, (muscle, chosen) in enumerate(((m.quadriceps, on & (v > 0)), (m.hamstrings, on & ~(v > 0)))):
            out[chosen, c] = np.stack([current[chosen], np.full(chosen.sum(), pw), np.full(chosen.sum(), f)], 1)
            sign = 1.0 if c == 0 else -1.0
            alpha = np.where(chosen, sign * recruitment(np.where(chosen, current, 0.0), pw, muscle), alpha)
        return out, alpha


@takes_options(PCLConfig)
def design_pcl(model: Subject, **options: Any) -> PrescribedConvergenceHOSM:
    """``hosm-pcl`` on the controller's ``model``; ``options`` are the fields of :class:`PCLConfig`."""
    return PrescribedConvergenceHOSM("hosm-pcl", model, config_from_options("hosm-pcl", PCLConfig, options))


@takes_options(ChapterConfig)
def design_chapter(model: Subject, **options: Any) -> PrescribedConvergenceHOSM:
    """``hosm-chapter``, the chapter's exact form and values; ``options`` are the fields of :class:`ChapterConfig`."""
    cfg = config_from_options("hosm-chapter", ChapterConfig, options)
    return PrescribedConvergenceHOSM("hosm-chapter", model, cfg)
