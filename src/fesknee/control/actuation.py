"""From a controller's signed recruitment request to stimulation (shared by all controllers).

A signed request ``v`` in [-1, 1]: ``v > 0`` recruits the quadriceps (extension),
``v < 0`` the hamstrings (flexion), ``|v|`` the recruitment alpha (Eq. 25's
choice of muscle by the sign of u). Alpha becomes a current at fixed pulse width
(``mode="current"``, the HOSM study) or a pulse width at fixed current
(``mode="pulse_width"``, the MPC study) by the inverse recruitment.

Examples
--------
>>> from fesknee.model.params import load_subject
>>> q, h = signed_to_command(0.5, load_subject("healthy"))
>>> round(q.current, 1), q.pulse_width, h.on
(60.0, 300.0, False)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..model.params import Subject
from ..model.stimulation import OFF, Stim, current_for, pulse_width_for

__all__ = ["MIN_ALPHA", "MODES", "Actuation", "alpha_to_stim", "signed_to_command", "signed_to_array"]

MIN_ALPHA = 1e-3
"""Requests below this recruitment switch the channel off."""

MODES = ("current", "pulse_width")
"""How alpha is delivered: by the current at a fixed pulse width, or by the pulse width at a fixed current."""


@dataclass(frozen=True)
class Actuation:
    """How alpha becomes stimulation: fixed pulse width [us] or fixed current [mA], frequency [Hz]."""

    mode: str = "current"
    pulse_width: float = 300.0
    current: float = 60.0
    frequency: float = 40.0

    def __post_init__(self):
        if self.mode not in MODES:
            raise ValueError(f"unknown actuation mode '{self.mode}': use 'current' or 'pulse_width'")
        for name in ("pulse_width", "current", "frequency"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and np.isfinite(v) and v > 0):
                raise ValueError(f"actuation {name} must be a finite number > 0, got {v!r}")


def alpha_to_stim(alpha: float, muscle, act: Actuation) -> Stim:
    """Stimulation recruiting ``alpha`` of ``muscle`` (off below :data:`MIN_ALPHA`)."""
    alpha = float(alpha)
    if not alpha >= MIN_ALPHA:  # below the threshold, or NaN
        return OFF
    alpha = min(alpha, 1.0)
    if act.mode == "current":
        return Stim(float(current_for(alpha, act.pulse_width, muscle)), act.pulse_width, act.frequency)
    if act.mode == "pulse_width":
        return Stim(act.current, float(pulse_width_for(alpha, act.current, muscle)), act.frequency)
    raise ValueError(f"unknown actuation mode '{act.mode}': use 'current' or 'pulse_width'")


def signed_to_command(v: float, model: Subject, act: Actuation = Actuation()) -> tuple[Stim, Stim]:
    """(quadriceps, hamstrings) for the signed request ``v`` (NaN gives both off)."""
    if not np.isfinite(v):
        return OFF, OFF
    if v >= 0:
        return alpha_to_stim(v, model.quadriceps, act), OFF
    return OFF, alpha_to_stim(-v, model.hamstrings, act)


def signed_to_array(v: np.ndarray, model: Subject, act: Actuation = Actuation()) -> np.ndarray:
    """Commands (N, 2, 3) = (quadriceps, hamstrings) x (mA, us, Hz) for N signed requests ``v``.

    Row i holds the numbers of ``signed_to_command(v[i], model, act)`` (NaN gives both off).
    """
    v = np.asarray(v, dtype=float)
    out = np.zeros((v.shape[0], 2, 3))
    for ch, muscle, a in ((0, model.quadriceps, v), (1, model.hamstrings, -v)):
        a = np.where(np.isfinite(a), np.clip(a, 0.0, 1.0), 0.0)
        on = a >= MIN_ALPHA
        if not on.any():
            continue
        a_on = a[on]
        if act.mode == "current":
            out[on, ch, 0] = current_for(a_on, act.pulse_width, muscle)
            out[on, ch, 1] = act.pulse_width
        else:
            out[on, ch, 0] = act.current
            out[on, ch, 1] = pulse_width_for(a_on, act.current, muscle)
        out[on, ch, 2] = act.frequency
    return out
