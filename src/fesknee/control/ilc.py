"""Iterative learning control for repeated movements: a P-type ILC with a Q-filter beside PD feedback.

A *trial* starts where the reference starts moving towards extension (theta_ref decreasing after a sample
where it was not: a step down or the start of a move), and at the first
sample when the knee starts more than 2 deg flexed past its reference; it lasts until the next start
(one less than 1 s after it belongs to the same trial), at most ``trial_s``. During trial k the signed
recruitment request (> 0 quadriceps) is

    v_k(j) = v_PD(j) + u_k(j),     u_{k+1}(j) = Q[ u_k(j) + gamma e_k(j + delta) ],   e = theta - theta_d

with j the sample within the trial, v_PD the PD law with gravity feedforward of :mod:`fesknee.control.pid`
(its integrator off by default: the repeated error is the ILC's to learn), gamma the learning gain,
delta a lead of ``lead_s`` covering the muscle's force lag, and Q a zero-phase low-pass Butterworth
filter (scipy's ``filtfilt``) that keeps the learning away from the frequencies where the lag makes
it unstable (Seel et al. 2016; Mueller et al. 2020: P-type and norm-optimal ILC with Q-filters for
FES). The learned u is clipped to [-1, 1] (the recruitment a request can ask for) before it is used
again, and the command goes through the safety chain like any other. Time comes from ``obs.t``.

Examples
--------
>>> from fesknee.model.params import load_subject
>>> c = design(load_subject("healthy"))
>>> c.config.gain, c.config.lead_s, c.config.q_cutoff_hz
(0.5, 0.1, 2.0)
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np
from scipy.signal import butter, filtfilt

from ..model.params import Subject
from ..model.stimulation import Stim
from .actuation import Actuation, signed_to_command
from .base import Observation
from .config import check_int, check_nonnegative, check_positive, config_from_options, takes_options
from .design_cache import DesignCache
from .pid import PID, PIDState
from .pid import design as pid_design

__all__ = ["ILC", "ILCConfig", "ILCState", "design", "START_BAND_RAD", "MIN_TRIAL_S"]

START_BAND_RAD = math.radians(2.0)
"""A run starting this far flexed past its first reference starts a trial at once [rad]."""

MIN_TRIAL_S = 1.0
"""Shortest trial [s]: a start less than this after the current trial's is part of it (the same rule as
:func:`fesknee.simulation.metrics.trial_starts`, which scores the trials)."""


@dataclass(frozen=True)
class ILCConfig:
    """Options of the ILC (defaults written here only). Gains in recruitment per rad.

    Attributes
    ----------
    trial_s : longest trial that is learned [s]
    gain : gamma, learning gain [1/rad]
    lead_s : delta, lead of the error in the update [s]
    q_cutoff_hz, q_order : the Q-filter (zero-phase Butterworth low-pass)
    kp, ki, kd : the feedback's gains (:mod:`fesknee.control.pid`; ki = 0: PD)
    actuation : how the request becomes stimulation
    """

    trial_s: float = 6.0
    gain: float = 0.5
    lead_s: float = 0.1
    q_cutoff_hz: float = 2.0
    q_order: int = 2
    kp: float = 0.1
    ki: float = 0.0
    kd: float = 0.05
    actuation: Actuation = Actuation()

    def __post_init__(self) -> None:
        for name in ("trial_s", "q_cutoff_hz"):
            object.__setattr__(self, name, check_positive(name, getattr(self, name)))
        for name in ("gain", "lead_s", "kp", "ki", "kd"):
            object.__setattr__(self, name, check_nonnegative(name, getattr(self, name)))
        check_int("q_order", self.q_order, 1, 8)
        if not isinstance(self.actuation, Actuation):
            raise ValueError(f"actuation must be an Actuation, got {self.actuation!r}")


@dataclass(frozen=True, eq=False)
class ILCState:
    """The ILC's state (immutable; the arrays are read-only and replaced, never written).

    Attributes
    ----------
    feedback : the PD feedback's state
    start : time the current trial started [s] (NaN: no trial yet)
    trial : trials started so far
    learned : u_k, the feedforward of the current trial, one value per sample
    errors : e_k recorded so far in the current trial [rad] (NaN: not reached)
    last_ref : the previous sample's reference [rad]
    dropping : whether the reference was moving towards extension at the previous sample
    """

    feedback: PIDState
    start: float
    trial: int
    learned: np.ndarray
    errors: np.ndarray
    last_ref: float
    dropping: bool = False


@dataclass(frozen=True, eq=False)
class ILC:
    """A designed ILC (frozen); see the module docstring. Build it with :func:`design`."""

    name: ClassVar[str] = "ilc"
    model: Subject
    config: ILCConfig
    feedback: PID
    cache: DesignCache = field(default_factory=DesignCache, repr=False, compare=False)

    def _n(self, period: float) -> int:
        return max(1, int(round(self.config.trial_s / period)))

    def reset(self, obs: Observation) -> ILCState:
        """No trial yet, nothing learned."""
        n = self._n(obs.period)
        zeros, nans = np.zeros(n), np.full(n, np.nan)
        zeros.flags.writeable = nans.flags.writeable = False
        return ILCState(self.feedback.reset(obs), math.nan, 0, zeros, nans, math.nan)

    def _q(self, period: float) -> tuple[np.ndarray, np.ndarray]:
        """(b, a) of the Q-filter at this sampling period (cached: a pure function of the period)."""
        return self.cache.get(float(period), self._build_q)

    def _build_q(self, period: float) -> tuple[np.ndarray, np.ndarray]:
        b, a = butter(self.config.q_order, min(0.99, self.config.q_cutoff_hz * 2.0 * period))
        return np.asarray(b, dtype=float), np.asarray(a, dtype=float)

    def learn(self, learned: np.ndarray, errors: np.ndarray, period: float) -> np.ndarray:
        """u_{k+1} = Q[u_k + gamma e_k(j + delta)], clipped to [-1, 1]; samples the trial did not reach keep u_k."""
        lead = int(round(self.config.lead_s / period))
        e = np.asarray(errors, dtype=float)
        reached = np.isfinite(e)
        shifted = np.zeros_like(e)
        ok = np.zeros_like(reached)
        if lead < len(e):
            shifted[: len(e) - lead] = np.where(reached[lead:], e[lead:], 0.0)
            ok[: len(e) - lead] = reached[lead:]
        if not ok.any():
            return learned
        # for the filter only, the led error is held past the samples the trial reached (no artificial
        # edge for the zero-phase filter to smear back); those samples then keep u_k
        idx = np.where(ok, np.arange(len(e)), 0)
        np.maximum.accumulate(idx, out=idx)
        held = np.where(ok, shifted, shifted[idx])
        held[: np.argmax(ok)] = shifted[np.argmax(ok)]
        raw = learned + self.config.gain * held
        b, a = self._q(period)
        filtered = filtfilt(b, a, raw) if len(raw) > 3 * max(len(a), len(b)) else raw
        out = np.clip(np.where(ok, filtered, learned), -1.0, 1.0)
        out.flags.writeable = False
        return out

    def step(self, state: ILCState, obs: Observation) -> tuple[tuple[Stim, Stim], ILCState, dict[str, float]]:
        """One sample: detect a trial start (learning from the one that ended), PD + learned feedforward."""
        ref, t = float(obs.theta_ref), float(obs.t)
        n = self._n(obs.period)
        learned, errors, start, trial = state.learned, state.errors, state.start, state.trial
        dropping = math.isfinite(state.last_ref) and ref < state.last_ref - 1e-9
        if math.isfinite(ref):
            towards_extension = dropping and not state.dropping
            first = trial == 0 and not math.isfinite(start) and obs.theta - ref > START_BAND_RAD
            young = math.isfinite(start) and t - start < MIN_TRIAL_S - 1e-9  # the same trial
            if (towards_extension or first) and not young:
                if math.isfinite(start):
                    learned = self.learn(learned, errors, obs.period)
                errors = np.full(n, np.nan)
                errors.flags.writeable = False
                start, trial = t, trial + 1
        j = int(round((t - start) / obs.period)) if math.isfinite(start) else -1
        active = 0 <= j < n
        if math.isfinite(start) and not active and np.isfinite(errors).any():  # the trial outlived trial_s
            learned, errors = self.learn(learned, errors, obs.period), np.full(n, np.nan)
            errors.flags.writeable = False
            start = math.nan
        ff = float(learned[j]) if active else 0.0
        _, fb_state, fb = self.feedback.step(state.feedback, obs)
        v = fb["u"] + ff if math.isfinite(ref) else math.nan
        v_sat = float(np.clip(v, -1.0, 1.0)) if math.isfinite(v) else 0.0
        if active and math.isfinite(obs.theta) and math.isfinite(ref):
            errors = errors.copy()
            errors[j] = obs.theta - ref
            errors.flags.writeable = False
        command = signed_to_command(v_sat, self.model, self.config.actuation)
        new = ILCState(fb_state, start, trial, learned, errors, ref, dropping)
        info = {
            "u": float(v) if math.isfinite(v) else 0.0,
            "alpha": v_sat,
            "saturated": float(math.isfinite(v) and abs(v) >= 1.0),
            "solver_ok": 1.0,
            "solve_time_ms": 0.0,
            "feedforward": float(fb.get("feedforward", 0.0)) + ff,
        }
        return command, new, info


@takes_options(ILCConfig)
def design(model: Subject, **options: Any) -> ILC:
    """Design the ILC on the controller's ``model``; ``options`` are the fields of :class:`ILCConfig`.

    >>> from fesknee.model.params import load_subject
    >>> design(load_subject("healthy"), gain=0.3).config.gain
    0.3
    """
    cfg = config_from_options("ilc", ILCConfig, options)
    fb = pid_design(model, kp=cfg.kp, ki=cfg.ki, kd=cfg.kd, actuation=cfg.actuation)
    return ILC(model, cfg, fb)
