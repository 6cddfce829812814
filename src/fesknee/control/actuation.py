"""From a controller's signed recruitment request to stimulation (shared by all controllers).

A signed request ``v`` in [-1, 1]: ``v > 0`` recruits the quadriceps (extension),
``v < 0`` the hamstrings (flexion), ``|v|`` the recruitment alpha (Eq. 25's
choice of muscle by the sign of u). Alpha becomes a current at fixed pulse width
(``mode="current"``, the HOSM study) or a pulse width at fixed current
(``mode="pulse_width"``, the MPC study) by the inverse recruitment.

The fixed current of the pulse-width mode may be left to the subject (``current=None``, the default
of ``mpc``, ``pp``, ``pp-classic`` and ``nmpc``): :func:`for_subject` sets it to
:func:`full_recruitment_current`, the current at which the device's longest pulse width
(:data:`MAX_PULSE_WIDTH_US`) recruits both muscles fully, rounded up to a whole mA, within the
subject's clinical limit (``max_current``), so that the whole alpha range [0, 1] the controllers
plan with is deliverable (with Weiss's strength-duration law a fixed current recruits at most
``max_recruitment``: 60 mA reaches alpha 0.75 at 500 us on the calibrated quadriceps).

Examples
--------
>>> from fesknee.model.params import load_subject
>>> s = load_subject("healthy")
>>> q, h = signed_to_command(0.5, s)
>>> round(q.current, 1), q.pulse_width, h.on
(60.0, 300.0, False)
>>> act = for_subject(Actuation(mode="pulse_width", current=None), s)
>>> act.current, round(signed_to_command(1.0, s, act)[0].pulse_width, 1)
(85.0, 496.5)
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, replace

import numpy as np

from ..model.params import Muscle, Subject
from ..model.stimulation import DEFAULT_FREQUENCY_HZ, OFF, Stim, current_for, max_recruitment, pulse_width_for

__all__ = [
    "MIN_ALPHA",
    "FULL_ALPHA",
    "MODES",
    "MAX_PULSE_WIDTH_US",
    "Actuation",
    "full_recruitment_current",
    "for_subject",
    "alpha_to_stim",
    "signed_to_command",
    "pair_to_command",
    "signed_to_array",
]

MAX_PULSE_WIDTH_US = 500.0
"""The stimulator's longest pulse width [us]: RehaStim2's, as in the safety envelope's
``fesknee.safety.envelope.DeviceLimits`` (a test keeps the two equal; control cannot import safety)."""

MIN_ALPHA = 1e-3
"""Requests below this recruitment switch the channel off."""

FULL_ALPHA = 1.0 - 1e-6
"""Requests above this recruitment are full recruitment (alpha = 1).

The calibrated recruitment is flat at saturation, so its inverse has a square-root singularity at
alpha = 1: one rounding of alpha (1e-16) moves the pulse width by 1e-5 us at 85 mA, and a batched
and a single run of the same controller would part by more than rounding. Above this the pulse
width (or current) is the full-recruitment one; the jump at the edge is 1e-6 in alpha (0.6 us of
pulse width on the calibrated quadriceps at 85 mA, below the stimulator's 1 us resolution)."""

MODES = ("current", "pulse_width")
"""How alpha is delivered: by the current at a fixed pulse width, or by the pulse width at a fixed current."""


@dataclass(frozen=True)
class Actuation:
    """How alpha becomes stimulation: fixed pulse width [us] or fixed current [mA], frequency [Hz].

    ``current=None`` (pulse-width mode): the subject's :func:`full_recruitment_current`, set by
    :func:`for_subject` when a controller is designed.

    Attributes
    ----------
    mode : ``current`` (alpha by the current at a fixed pulse width) or ``pulse_width`` (by the pulse width
        at a fixed current), one of :data:`MODES`
    pulse_width : the fixed pulse width of the current mode [us]
    current : the fixed current of the pulse-width mode [mA]; None: the subject's full-recruitment current
    frequency : the stimulation frequency [Hz]; the reduced model of a model-based controller averages over it
    """

    mode: str = "current"
    pulse_width: float = 300.0
    current: float | None = 60.0
    frequency: float = DEFAULT_FREQUENCY_HZ

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ValueError(f"unknown actuation mode '{self.mode}': use 'current' or 'pulse_width'")
        for name in ("pulse_width", "current", "frequency"):
            v = getattr(self, name)
            if v is None and name == "current":
                continue
            if not (isinstance(v, (int, float)) and np.isfinite(v) and v > 0):
                raise ValueError(f"actuation {name} must be a finite number > 0, got {v!r}")


def full_recruitment_current(model: Subject, max_pulse_width: float = MAX_PULSE_WIDTH_US) -> float:
    """The current [mA] at which ``max_pulse_width`` recruits both of ``model``'s muscles fully.

    Rounded up to a whole mA (a stimulator's resolution), and at most the smaller clinical limit
    ``max_current`` of the two muscles; when that limit is lower, the largest reachable alpha is
    below 1 (:func:`for_subject` warns).

    >>> from fesknee.model.params import load_subject
    >>> full_recruitment_current(load_subject("healthy")), full_recruitment_current(load_subject("healthy-v0"))
    (85.0, 60.0)
    """
    need = max(float(current_for(1.0, max_pulse_width, m)) for m in (model.quadriceps, model.hamstrings))
    limit = min(model.quadriceps.max_current, model.hamstrings.max_current)
    return float(min(math.ceil(need - 1e-9), limit))


def for_subject(act: Actuation, model: Subject, max_pulse_width: float = MAX_PULSE_WIDTH_US) -> Actuation:
    """``act`` with its current set from ``model`` when it is None (:func:`full_recruitment_current`).

    A current that cannot recruit fully at ``max_pulse_width`` (given, or capped by the clinical
    limit) is kept, with a ``UserWarning`` naming the largest alpha it reaches.
    """
    if act.mode != "pulse_width":
        return act
    current = act.current
    if current is None:
        current = full_recruitment_current(model, max_pulse_width)
        act = replace(act, current=current)
    reach = min(max_recruitment(current, m, max_pulse_width) for m in (model.quadriceps, model.hamstrings))
    if reach < 1.0 - 1e-9:
        warnings.warn(
            f"at {current:g} mA the longest pulse width ({max_pulse_width:g} us) recruits at most alpha = "
            f"{reach:.3g} of {model.name}'s muscles: requests above it are delivered as {reach:.3g}",
            UserWarning,
            stacklevel=3,
        )
    return act


def alpha_to_stim(alpha: float, muscle: Muscle, act: Actuation) -> Stim:
    """Stimulation recruiting ``alpha`` of ``muscle`` (off below :data:`MIN_ALPHA`)."""
    alpha = float(alpha)
    if not alpha >= MIN_ALPHA:  # below the threshold, or NaN
        return OFF
    alpha = 1.0 if alpha >= FULL_ALPHA else alpha
    if act.mode == "current":
        return Stim(float(current_for(alpha, act.pulse_width, muscle)), act.pulse_width, act.frequency)
    if act.mode == "pulse_width":
        if act.current is None:
            raise ValueError("the actuation's current is not set: design the controller (or call for_subject)")
        return Stim(act.current, float(pulse_width_for(alpha, act.current, muscle)), act.frequency)
    raise ValueError(f"unknown actuation mode '{act.mode}': use 'current' or 'pulse_width'")


def signed_to_command(v: float, model: Subject, act: Actuation = Actuation()) -> tuple[Stim, Stim]:
    """(quadriceps, hamstrings) for the signed request ``v`` (NaN gives both off)."""
    if not np.isfinite(v):
        return OFF, OFF
    if v >= 0:
        return alpha_to_stim(v, model.quadriceps, act), OFF
    return OFF, alpha_to_stim(-v, model.hamstrings, act)


def pair_to_command(alpha_q: float, alpha_h: float, model: Subject, act: Actuation = Actuation()) -> tuple[Stim, Stim]:
    """(quadriceps, hamstrings) recruiting ``alpha_q`` and ``alpha_h`` (a controller with one input per muscle).

    Each channel as :func:`alpha_to_stim` (off below :data:`MIN_ALPHA` or NaN); both may be on: the
    controller decides whether it co-contracts, and the envelope whether that is allowed.
    """
    return alpha_to_stim(alpha_q, model.quadriceps, act), alpha_to_stim(alpha_h, model.hamstrings, act)


def signed_to_array(v: np.ndarray, model: Subject, act: Actuation = Actuation()) -> np.ndarray:
    """Commands (N, 2, 3) = (quadriceps, hamstrings) x (mA, us, Hz) for N signed requests ``v``.

    Row i holds the numbers of ``signed_to_command(v[i], model, act)`` (NaN gives both off).
    """
    v = np.asarray(v, dtype=float)
    out = np.zeros((v.shape[0], 2, 3))
    for ch, muscle, a in ((0, model.quadriceps, v), (1, model.hamstrings, -v)):
        a = np.where(np.isfinite(a), np.where(a >= FULL_ALPHA, 1.0, np.maximum(a, 0.0)), 0.0)
        on = a >= MIN_ALPHA
        if not on.any():
            continue
        a_on = a[on]
        if act.mode == "current":
            out[on, ch, 0] = current_for(a_on, act.pulse_width, muscle)
            out[on, ch, 1] = act.pulse_width
        else:
            if act.current is None:
                raise ValueError("the actuation's current is not set: design the controller (or call for_subject)")
            out[on, ch, 0] = act.current
            out[on, ch, 1] = pulse_width_for(a_on, act.current, muscle)
        out[on, ch, 2] = act.frequency
    return out
