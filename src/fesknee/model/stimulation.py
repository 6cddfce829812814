"""From what a stimulator sends (current, pulse width, frequency) to the muscle's inputs (alpha, u_ch).

**Recruitment** (written once: the plant, the batch simulator, the controllers' inverse and the
card all call :func:`recruitment`). The charge per pulse Q = I PW recruits through Weiss's
strength-duration law -- a fibre of threshold charge Q_j at vanishing pulse width needs
Q_j (1 + PW/T_ch) -- so the recruiting strength is S = Q / (1 + PW/T_ch). Between the threshold
and the saturation strengths, x = (S - Q_thr)/(Q_sat - Q_thr) in [0, 1] and

    alpha = (1 - lambda) x + lambda (3 x^2 - 2 x^3)

(lambda = 0: the piecewise-linear curve with threshold and saturation, e.g. Riener & Fuhr 1998,
fesknee 0.1; lambda = 1: a smooth sigmoid, zero slope at both ends). 1/T_ch = 0 is recruitment
by charge alone. :func:`pulse_width_for` (MPC, fixed current) and :func:`current_for` (HOSM,
fixed pulse width) invert it on its active range.

**Chemical input.** After each pulse the activation x(s) (s the time since the pulse) is 1 during
the plateau T_w, then decays as x = e^(-s/tau_d)(1 + K)/(K + e^(-s/tau_d)) (Ding et al. 2003's
saturating calcium-troponin term); a new pulse starts it again. The muscle is driven by
u+ = u_c x (contraction towards alpha F0) and u- = u_r (1 - x) (relaxation) at once; Eq. 6 takes
one signed u_ch at a time, so the plant alternates them inside each step (``docs/model.md`` 6).
With tau_d = 0 this is fesknee 0.1's box: u_ch = +u_c for T_w after a pulse, -u_r otherwise.

Examples
--------
>>> from fesknee.model.params import load_subject
>>> q = load_subject("healthy-v0").quadriceps
>>> recruitment(50.0, 300.0, q)          # 50 mA, 300 us -> 15 uC
0.375
>>> round(float(pulse_width_for(0.375, 50.0, q)), 6)
300.0
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Final, overload

import casadi as ca
import numpy as np
import numpy.typing as npt

from ._math import Expr, ops

if TYPE_CHECKING:
    from .params import Muscle

__all__ = [
    "activation_tail",
    "DEFAULT_FREQUENCY_HZ",
    "Stim",
    "OFF",
    "charge_uC",
    "recruitment",
    "RecruitmentCurve",
    "pulse_width_for",
    "current_for",
    "max_recruitment",
    "activation",
    "activation_integral",
    "drive_rates",
    "fused_input",
]

DEFAULT_FREQUENCY_HZ: Final = 40.0
"""The stimulation frequency [Hz] unless a run says otherwise: what the controllers are designed for
and the reduced model averages over (a run's own is its description's, :mod:`fesknee.simulation.run`)."""


@dataclass(frozen=True)
class Stim:
    """Stimulation of one channel: current [mA], pulse width [us], frequency [Hz]. Zeros mean off."""

    current: float = 0.0
    pulse_width: float = 0.0
    frequency: float = 0.0

    @property
    def on(self) -> bool:
        """True when the channel sends pulses."""
        return self.current > 0 and self.pulse_width > 0 and self.frequency > 0


OFF = Stim()


def charge_uC(current_mA: npt.ArrayLike, pulse_width_us: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """Charge per pulse [uC] = I [mA] * PW [us] / 1000 (the envelope's charge limit uses it too)."""
    charge: npt.NDArray[np.float64] = (
        np.asarray(current_mA, dtype=float) * np.asarray(pulse_width_us, dtype=float) * 1e-3
    )
    return charge


# ---------------------------------------------------------------- recruitment


@dataclass(frozen=True)
class RecruitmentCurve:
    """The recruitment parameters of many muscles as arrays (any common shape), for batches.

    ``RecruitmentCurve.of([[q1, h1], [q2, h2]])`` has fields of shape (2, 2); pass it to
    :func:`recruitment` in place of a muscle, with currents and pulse widths of that shape. Its fields
    may also be CasADi symbols (``RecruitmentCurve(thr, sat, k, lam)``): :func:`recruitment` is then
    a CasADi expression.
    """

    threshold_charge: Expr
    saturation_charge: Expr
    inverse_chronaxie: Expr
    recruitment_smoothness: Expr

    @classmethod
    def of(cls, muscles: Sequence[Any]) -> RecruitmentCurve:
        """Stack the recruitment parameters of a (nested) sequence of muscles."""

        def field(obj: Any, name: str) -> float | list[Any]:
            if isinstance(obj, (list, tuple)):
                return [field(o, name) for o in obj]
            return float(getattr(obj, name))

        return cls(*(np.array(field(list(muscles), n), dtype=float) for n in _CURVE_FIELDS))


_CURVE_FIELDS = ("threshold_charge", "saturation_charge", "inverse_chronaxie", "recruitment_smoothness")


def _scalar_recruitment(i: float, pw: float, m: Muscle) -> float:
    s = i * pw * 1e-3
    k = m.inverse_chronaxie
    if k:
        s = s / (1.0 + k * pw * 1e-3)
    x = (s - m.threshold_charge) / (m.saturation_charge - m.threshold_charge)
    if not x > 0.0:  # also NaN
        return 0.0 if x == x else math.nan
    if x >= 1.0:
        return 1.0
    lam = m.recruitment_smoothness
    return x - lam * x * (1.0 - x) * (1.0 - 2.0 * x) if lam else x


@overload
def recruitment(current_mA: float, pulse_width_us: float, muscle: Muscle) -> float: ...
@overload
def recruitment(current_mA: Expr, pulse_width_us: Expr, muscle: Muscle | RecruitmentCurve) -> Expr: ...
def recruitment(current_mA: Expr, pulse_width_us: Expr, muscle: Muscle | RecruitmentCurve) -> Expr:
    """alpha(I, PW) in [0, 1]: 0 up to the threshold, 1 from the saturation on (module docstring).

    ``muscle`` is a :class:`~fesknee.model.params.Muscle` or a :class:`RecruitmentCurve`; floats give a
    float (fast path, for the per-sample loop), arrays an array (broadcast with the curve's fields).
    A current or pulse width <= 0 recruits nothing; NaN gives NaN. A :class:`RecruitmentCurve` whose
    fields are CasADi symbols gives the same curve as a CasADi expression (muscle identification
    differentiates it with respect to the curve's parameters).

    >>> from fesknee.model.params import load_subject
    >>> q = load_subject("healthy").quadriceps
    >>> recruitment(10.0, 300.0, q), recruitment(200.0, 500.0, q)
    (0.0, 1.0)
    >>> import numpy as np
    >>> a = recruitment(np.array([30.0, 60.0, 90.0]), 300.0, q)
    >>> bool(np.all(np.diff(a) > 0))
    True
    """
    if (
        type(current_mA) in (float, int)
        and type(pulse_width_us) in (float, int)
        and not isinstance(muscle, RecruitmentCurve)
    ):
        return _scalar_recruitment(float(current_mA), float(pulse_width_us), muscle)
    symbolic = ops(current_mA, pulse_width_us, *(getattr(muscle, f) for f in _CURVE_FIELDS)) is ca
    if symbolic:
        i, pw = current_mA, pulse_width_us
    else:
        i, pw = np.asarray(current_mA, dtype=float), np.asarray(pulse_width_us, dtype=float)
    s = i * pw * 1e-3 / (1.0 + muscle.inverse_chronaxie * pw * 1e-3)
    x = (s - muscle.threshold_charge) / (muscle.saturation_charge - muscle.threshold_charge)
    x = ca.fmin(ca.fmax(x, 0.0), 1.0) if symbolic else np.clip(x, 0.0, 1.0)
    a = x - muscle.recruitment_smoothness * x * (1.0 - x) * (1.0 - 2.0 * x)
    return a if symbolic or np.ndim(a) != 0 else float(a)


_NEWTON_STEPS = 40
"""Iterations of the inverse's safeguarded Newton method (quadratic: machine precision long before)."""


def _x_for_float(alpha: float, lam: float) -> float:
    """:func:`_x_for` for two floats."""
    if lam < 1e-9:
        return alpha
    x, lo, hi = alpha, 0.0, 1.0
    for _ in range(_NEWTON_STEPS):
        f = x - lam * x * (1.0 - x) * (1.0 - 2.0 * x) - alpha
        if f > 0.0:
            hi = x
        else:
            lo = x
        df = 1.0 - lam * (1.0 - 6.0 * x * (1.0 - x))
        nxt = x - f / df if df > 0.0 else -1.0
        x = nxt if lo <= nxt <= hi else 0.5 * (lo + hi)
    return x


def _x_for(alpha: float | npt.ArrayLike, lam: float | npt.ArrayLike) -> float | npt.NDArray[np.float64]:
    """Invert alpha = x - lam x (1 - x)(1 - 2x) on [0, 1] (a monotone cubic).

    Safeguarded Newton (bisection when a step leaves the bracket), a fixed number of steps and only
    + - * /: floats and arrays give the same bits, so a batch of plants and one plant agree exactly.
    """
    if type(alpha) is float and type(lam) is float:
        return _x_for_float(alpha, lam)
    a, lm = np.broadcast_arrays(np.asarray(alpha, dtype=float), np.asarray(lam, dtype=float))
    x, lo, hi = a.copy(), np.zeros_like(a), np.ones_like(a)
    for _ in range(_NEWTON_STEPS):
        f = x - lm * x * (1.0 - x) * (1.0 - 2.0 * x) - a
        hi = np.where(f > 0.0, x, hi)
        lo = np.where(f > 0.0, lo, x)
        df = 1.0 - lm * (1.0 - 6.0 * x * (1.0 - x))
        with np.errstate(divide="ignore", invalid="ignore"):
            nxt = np.where(df > 0.0, x - f / np.where(df > 0.0, df, 1.0), -1.0)
        x = np.where((lo <= nxt) & (nxt <= hi), nxt, 0.5 * (lo + hi))
    return np.where(lm < 1e-9, a, x)


def _strength_for(alpha: float | npt.ArrayLike, muscle: Muscle) -> float | npt.NDArray[np.float64]:
    """The recruiting strength S [uC] that recruits ``alpha`` (alpha checked to be in [0, 1])."""
    if type(alpha) is float:
        if not 0.0 <= alpha <= 1.0:
            raise ValueError(f"alpha must be in [0, 1], got {alpha}")
    else:
        alpha = np.asarray(alpha, dtype=float)
        if np.any((alpha < 0) | (alpha > 1)) or not np.all(np.isfinite(alpha)):
            raise ValueError(f"alpha must be in [0, 1], got {alpha}")
    x = _x_for(alpha, float(muscle.recruitment_smoothness))
    return muscle.threshold_charge + x * (muscle.saturation_charge - muscle.threshold_charge)


@overload
def pulse_width_for(alpha: float, current_mA: float, muscle: Muscle) -> float: ...
@overload
def pulse_width_for(alpha: npt.ArrayLike, current_mA: float, muscle: Muscle) -> float | npt.NDArray[np.float64]: ...
def pulse_width_for(alpha: float | npt.ArrayLike, current_mA: float, muscle: Muscle) -> float | npt.NDArray[np.float64]:
    """Inverse recruitment at fixed current: the pulse width [us] that recruits ``alpha``.

    alpha = 0 maps to the threshold pulse width (no fibres recruited yet). With a strength-duration
    term a current at or below the rheobase of the fibres in question recruits them at no pulse
    width: the answer is then +inf (see :func:`max_recruitment`).

    >>> from fesknee.model.params import load_subject
    >>> q = load_subject("healthy").quadriceps
    >>> pw = pulse_width_for(0.5, 80.0, q)
    >>> round(recruitment(80.0, pw, q), 9)
    0.5
    """
    if not current_mA > 0:
        raise ValueError(f"current must be > 0 mA, got {current_mA}")
    s = _strength_for(alpha if type(alpha) is not int else float(alpha), muscle)
    den = current_mA - muscle.inverse_chronaxie * s
    if type(s) is float:
        return 1e3 * s / den if den > 0 else math.inf
    with np.errstate(divide="ignore"):
        pw = np.where(den > 0, 1e3 * s / np.where(den > 0, den, 1.0), np.inf)
    return float(pw) if np.ndim(pw) == 0 else pw


@overload
def current_for(alpha: float, pulse_width_us: float, muscle: Muscle) -> float: ...
@overload
def current_for(alpha: npt.ArrayLike, pulse_width_us: float, muscle: Muscle) -> float | npt.NDArray[np.float64]: ...
def current_for(alpha: float | npt.ArrayLike, pulse_width_us: float, muscle: Muscle) -> float | npt.NDArray[np.float64]:
    """Inverse recruitment at fixed pulse width: the current [mA] that recruits ``alpha``.

    >>> from fesknee.model.params import load_subject
    >>> q = load_subject("healthy").quadriceps
    >>> round(recruitment(current_for(0.25, 300.0, q), 300.0, q), 9)
    0.25
    """
    if not pulse_width_us > 0:
        raise ValueError(f"pulse width must be > 0 us, got {pulse_width_us}")
    s = _strength_for(alpha if type(alpha) is not int else float(alpha), muscle)
    k = muscle.inverse_chronaxie
    return s * 1e3 * (1.0 + k * pulse_width_us * 1e-3) / pulse_width_us if k else s * 1e3 / pulse_width_us


def max_recruitment(current_mA: float, muscle: Muscle, max_pulse_width_us: float = math.inf) -> float:
    """The largest alpha that ``current_mA`` recruits with pulse widths up to ``max_pulse_width_us``.

    Without a strength-duration term (1/T_ch = 0) any current saturates with a long enough pulse; with
    one, the strength I PW / (1 + PW/T_ch) tends to I T_ch as PW grows.
    """
    if math.isfinite(max_pulse_width_us):
        return recruitment(float(current_mA), float(max_pulse_width_us), muscle)
    k = muscle.inverse_chronaxie
    if not k > 0:
        return 1.0 if current_mA > 0 else 0.0
    s = current_mA / k  # [uC]: mA * ms
    x = min(1.0, max(0.0, (s - muscle.threshold_charge) / (muscle.saturation_charge - muscle.threshold_charge)))
    lam = muscle.recruitment_smoothness
    return x - lam * x * (1.0 - x) * (1.0 - 2.0 * x)


# ---------------------------------------------------------------- chemical input


def _tail_integral(s: Expr, muscle: Any) -> Expr:
    """Integral of the activation after the plateau, over [T_w, s] (0 for s <= T_w or tau_d = 0)."""
    tw, td, k = muscle.contraction_window, muscle.activation_decay, muscle.activation_saturation
    m = ops(s, td, tw, k)
    r = m.fmax(s - tw, 0.0)
    if isinstance(td, (ca.SX, ca.MX)):
        tail = td * (1.0 + k) * ca.log((1.0 + k) / (k + ca.exp(-r / ca.fmax(td, 1e-12))))
        return ca.if_else(td > 0, tail, 0.0)
    if not td > 0:
        return 0.0 * r
    return td * (1.0 + k) * m.log((1.0 + k) / (k + m.exp(-r / td)))


def activation_tail(s: float, window: float, decay: float, saturation: float) -> float:
    """The tail of :func:`activation_integral` for one time ``s`` [s] after a pulse, in floats: the integral
    of the activation over [T_w, s] (0 before T_w; ``decay`` > 0). The same formula as the expression
    form above, written for the plant's pulse-aligned steps, which call it on every step."""
    r = s - window
    if r <= 0.0:
        return 0.0
    return decay * (1.0 + saturation) * math.log((1.0 + saturation) / (saturation + math.exp(-r / decay)))


def activation_integral(s: Expr, muscle: Any) -> Expr:
    """Integral of the activation x over [0, s] after a pulse [s] (numbers, arrays or CasADi).

    x = 1 on the plateau s < T_w, then e^(-r/tau_d)(1 + K)/(K + e^(-r/tau_d)) with r = s - T_w,
    whose integral is tau_d (1 + K) ln((1 + K)/(K + e^(-r/tau_d))). tau_d = 0 ends x with the plateau.

    >>> from fesknee.model.params import load_subject
    >>> q = load_subject("healthy-v0").quadriceps          # the 20 ms box
    >>> float(activation_integral(0.05, q))
    0.02
    """
    return ops(s, muscle.contraction_window).fmin(s, muscle.contraction_window) + _tail_integral(s, muscle)


def activation(s: npt.ArrayLike, muscle: Muscle) -> npt.NDArray[np.float64]:
    """The activation x(s) in [0, 1] at time s [s] after a pulse (derivative of :func:`activation_integral`)."""
    tw, td, k = muscle.contraction_window, muscle.activation_decay, muscle.activation_saturation
    s = np.asarray(s, dtype=float)
    if not td > 0:
        return np.where(s < tw, 1.0, 0.0)
    e = np.exp(-np.fmax(s - tw, 0.0) / td)
    return np.where(s < tw, 1.0, e * (1.0 + k) / (k + e))


def drive_rates(x_mean: Expr, muscle: Any) -> tuple[Expr, Expr]:
    """(u+, u-) [1/s]: contraction and relaxation rates for a mean activation ``x_mean`` in [0, 1]."""
    return muscle.contraction_rate * x_mean, muscle.relaxation_rate * (1.0 - x_mean)


def fused_input(muscle: Any, frequency_hz: Expr) -> tuple[Expr, Expr]:
    """Pulse-period average of the muscle's drive at ``frequency_hz``: (u_ch, gain).

    Over one period of a regular train the mean activation X = f * activation_integral(1/f) gives
    the averaged force equation dF/dt = <u+> alpha F0 - (<u+> + <u->) F, i.e. u_eff (gain alpha F0 - F)
    with u_eff = u_c X + u_r (1 - X) and gain = u_c X / u_eff. The reduced model (Eq. 29) uses this
    constant u_ch ("fibre fusion"). For the box (tau_d = 0) X = min(1, T_w f), fesknee 0.1's duty.

    >>> from fesknee.model.params import load_subject
    >>> u, g = fused_input(load_subject("healthy-v0").quadriceps, 40.0)
    >>> round(u, 2), round(g, 3)
    (17.0, 0.941)
    """
    if not isinstance(frequency_hz, (ca.SX, ca.MX)) and not frequency_hz > 0:
        raise ValueError(f"frequency must be > 0 Hz, got {frequency_hz}")
    m = ops(frequency_hz, muscle.contraction_window, muscle.activation_decay)
    x = m.fmin(1.0, muscle.contraction_window * frequency_hz) + frequency_hz * _tail_integral(
        1.0 / frequency_hz, muscle
    )
    u_pos, u_neg = drive_rates(x, muscle)
    u_eff = u_pos + u_neg
    gain = u_pos / u_eff
    return (float(u_eff), float(gain)) if m is np else (u_eff, gain)
