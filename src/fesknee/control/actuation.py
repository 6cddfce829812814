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
>>> q.current, q.pulse_width, h.on
(60.0, 300.0, False)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..model.params import Subject
from ..model.stimulation import OFF, Stim, current_for, pulse_width_for

MIN_ALPHA = 1e-3
"""Requests below this recruitment switch the channel off."""


@dataclass(frozen=True)
class Actuation:
    """How alpha becomes stimulation: fixed pulse width [us] or fixed current [mA], frequency [Hz]."""

    mode: str = "current"
    pulse_width: float = 300.0
    current: float = 60.0
    frequency: float = 40.0


def alpha_to_stim(alpha: float, muscle, act: Actuation) -> Stim:
    """Stimulation recruiting ``alpha`` of ``muscle`` (off below :data:`MIN_ALPHA`)."""
    alpha = float(np.clip(alpha, 0.0, 1.0))
    if alpha < MIN_ALPHA:
        return OFF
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


def signed_to_array(v, model: Subject, act: Actuation = Actuation()) -> np.ndarray:
    """:func:`signed_to_command` for N requests at once: an (N, 2, 3) array (mA, us, Hz).

    Row i equals ``signed_to_command(v[i], model, act)``; NaN requests give both channels off.
    """
    v = np.atleast_1d(np.asarray(v, dtype=float))
    out = np.zeros((v.shape[0], 2, 3))
    for c, (muscle, sign) in enumerate(((model.quadriceps, 1.0), (model.hamstrings, -1.0))):
        a = np.where(np.isfinite(v), np.clip(sign * v, 0.0, 1.0), 0.0)
        on = a >= MIN_ALPHA
        if not on.any():
            continue
        if act.mode == "current":
            level = current_for(np.where(on, a, 0.0), act.pulse_width, muscle)
            out[on, c] = np.stack([level[on], np.full(on.sum(), act.pulse_width), np.full(on.sum(), act.frequency)], 1)
        elif act.mode == "pulse_width":
            level = pulse_width_for(np.where(on, a, 0.0), act.current, muscle)
            out[on, c] = np.stack([np.full(on.sum(), act.current), level[on], np.full(on.sum(), act.frequency)], 1)
        else:
            raise ValueError(f"unknown actuation mode '{act.mode}': use 'current' or 'pulse_width'")
    return out
