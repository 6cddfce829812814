"""``hosm``: super-twisting sliding mode on a relative-degree-1 variable, with a Levant observer.

s = (θ̇_d - θ̇) + λ (θ_d - θ) (Eq. 15) has relative degree 2 with respect to the recruitment
(alpha -> force lag -> s̈), so the super-twisting algorithm (STA, Levant 1993) acts on
σ = ṡ + λ_σ s, of relative degree 1::

    σ̇ = w,   w = -k1 |σ|^½ sign σ + ξ,   ξ̇ = -k2 sign σ

ṡ needs θ̈: a second-order Levant differentiator of the measured angle, with the controller's
model as known input, estimates θ̇, θ̈ and the matched disturbance d = θ̈ - model (its third
state, the integral action). The STA's w is turned into a jerk, a muscle torque rate and, by
inverting the force lag of the model (Eq. 29's force equation at the stimulation frequency),
a recruitment. k1, k2 and the observer's L come from Levant's sufficient conditions with bounds
computed from the declared ``uncertainty`` (:func:`design_gains`). Near zero, sign() becomes
linear inside boundary layers sized by the 10 ms sampling. One muscle at a time: the antagonist
is selected only once the agonist is released, its model force is below ``co_contraction_fraction``
F0 and it was selected ``dwell_releases`` release times ago, and only for a request above
``switch_alpha`` (hysteresis).
Derivation, gain conditions and measurements: ``docs/control-hosm.md``.

Examples
--------
>>> from fesknee.model.params import load_subject
>>> c = design(load_subject("healthy"))
>>> round(c.gains.lam, 3), round(c.gains.force_lag_rate, 3)      # λ = λ_σ = a third of the lag rate
(5.727, 17.181)
>>> c.gains.k2 > c.gains.C / c.gains.gamma_min
True
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from types import SimpleNamespace
from typing import Any

import numpy as np
import numpy.typing as npt
from scipy.linalg import expm

from ..model.geometry import hamstrings_moment_arm, quadriceps_moment_arm
from ..model.knee import effective_recruitments, knee_torques, param_vector, unpack
from ..model.params import Muscle, Subject
from ..model.stimulation import activation, activation_integral, drive_rates, fused_input
from ._batch import signed_commands, single
from .actuation import MIN_ALPHA, Actuation
from .base import Command, Observation, ObservationBatch, array_to_commands
from .config import check_range, config_from_options, takes_options
from .feedforward import holding_request

__all__ = [
    "HOSMConfig",
    "HOSMGains",
    "HOSMState",
    "SuperTwistingHOSM",
    "design",
    "design_gains",
    "motion_bounds",
    "sta_gains",
]

OBSERVER_GAINS = (2.0, 2.12, 1.1)
"""Levant's second-order differentiator, non-recursive form (λ2, λ1, λ0) = (2, 1.5 √2, 1.1)."""

OBSERVER_LAYER = 8.0
"""The observer's boundary layer is at least ε_o = OBSERVER_LAYER L Ts^3 (the differentiator's sampled
accuracy is of order L Ts^3): inside it the injections are linear, sampled poles 0, 0.70 ± 0.22j."""

NOISE_LAYER = 5.0
"""... and at least NOISE_LAYER times the declared sensor noise: an innovation that small is noise."""

FORCE_LAG_SEPARATION = 3.0
"""Default λ = λ_σ = the slowest muscle's force-lag rate divided by this (time-scale separation) ..."""

LAM_MAX = 6.0
"""... but at most this [1/s]: at the 10 ms sampling, λ = 7-8.5 made light plants overshoot by 1-49° or
alternate the muscles at the 90° hold (``docs/control-hosm.md``). Faster sampling: set ``lam``."""

_H = 1e-6  # step of the central differences of the model's torques [rad, rad/s]
_ARM_MIN = 1e-3  # smallest hamstrings moment arm the inversion divides by [m]
_OMEGA_MAX = 30.0  # bound of the observer's rate estimate [rad/s] (keeps the state finite on a bad sample)


@dataclass(frozen=True)
class HOSMConfig:
    """Design options of ``hosm``, with their defaults.

    Attributes
    ----------
    lam : λ of Eq. 15 [1/s]; None: the slowest muscle's force-lag rate / :data:`FORCE_LAG_SEPARATION`,
        at most :data:`LAM_MAX`
    lam_sigma : λ_σ of σ = ṡ + λ_σ s [1/s]; None: λ (on σ = 0 the error has the double pole -λ)
    uncertainty : declared relative bound on the plant's m, com, I, F_v and K_e around the model
    design_step_deg : the largest reference step the motion bounds are computed for [deg]
    sensor_noise_deg : declared bound of the angle sensor's noise [deg] (it widens the observer's layer)
    sample_gain : k1 Ts / sqrt(ε), the STA's proportional gain per sample inside its boundary layer ε
    switch_alpha : recruitment the antagonist must be asked for before it is selected
    co_contraction_fraction : the agonist's model force must be below this x F0 before the switch
    dwell_releases : a selected muscle stays selected for at least this many of its release times (the
        time the model's force needs to fall to 5 % once the stimulation stops), so that the muscles never
        alternate faster than the force lag
    actuation : how alpha becomes stimulation (the current at a fixed pulse width, as in the chapter)
    """

    lam: float | None = None
    lam_sigma: float | None = None
    uncertainty: float = 0.25
    design_step_deg: float = 45.0
    sensor_noise_deg: float = 0.05
    sample_gain: float = 0.5
    switch_alpha: float = 0.005
    co_contraction_fraction: float = 0.02
    dwell_releases: float = 2.0
    actuation: Actuation = Actuation(mode="current", pulse_width=300.0)

    def __post_init__(self) -> None:
        for name in ("lam", "lam_sigma"):
            if getattr(self, name) is not None:
                check_range(name, getattr(self, name), 0.0, 100.0, open_lo=True)
        check_range("uncertainty", self.uncertainty, 0.0, 0.9)
        check_range("design_step_deg", self.design_step_deg, 0.0, 180.0, open_lo=True)
        check_range("sensor_noise_deg", self.sensor_noise_deg, 0.0, 10.0)
        check_range("sample_gain", self.sample_gain, 0.0, 1.0, open_lo=True)
        check_range("switch_alpha", self.switch_alpha, 0.0, 1.0)
        check_range("co_contraction_fraction", self.co_contraction_fraction, 0.0, 1.0)
        check_range("dwell_releases", self.dwell_releases, 0.0, 100.0)
        if not isinstance(self.actuation, Actuation):
            raise ValueError(f"option actuation must be an Actuation, got {self.actuation!r}")


@dataclass(frozen=True)
class HOSMGains:
    """What :func:`design_gains` computes from the model and the config.

    Attributes
    ----------
    lam, lam_sigma : λ and λ_σ in use [1/s]
    force_lag_rate : the slowest muscle's force-lag rate at the stimulation frequency [1/s]
    L : bound on |d'|, the observer's constant [rad/s^3]
    C : bound on |φ'|, the STA's perturbation rate [rad/s^4]
    gamma_min, gamma_max : bounds of the STA's control gain γ (the model's over the plant's inertia)
    k1 [rad^½/s^2], k2 [rad/s^4] : the STA's gains
    jerk_limit : largest jerk the STA may ask for, the design motion's plus L [rad/s^3]
    disturbance_limit : bound of the disturbance estimate, twice both muscles' largest torque over I [rad/s^2]
    noise_layer : the observer's layer set by the sensor noise, NOISE_LAYER x noise [rad]
    release_time : (quadriceps, hamstrings) time for the model's tetanic force to fall to 5 % once the
        stimulation stops (:func:`release_time`) [s]
    """

    lam: float
    lam_sigma: float
    force_lag_rate: float
    L: float
    C: float
    gamma_min: float
    gamma_max: float
    k1: float
    k2: float
    jerk_limit: float
    disturbance_limit: float
    noise_layer: float
    release_time: tuple[float, float]


def sta_gains(C: float, gamma_min: float, gamma_max: float, margin: float = 2.0) -> tuple[float, float]:
    """(k1, k2) meeting Levant's sufficient conditions for σ̇ = φ + γ w, |φ'| <= C, γ in [Γm, ΓM].

    k2 = margin C / Γm and k1^2 = 4 C ΓM (Γm k2 + C) / (Γm^3 (Γm k2 - C)) (Levant 1993; with
    Γm = ΓM = 1 it is the differentiator's condition of Levant 1998).

    >>> k1, k2 = sta_gains(1.0, 1.0, 1.0)
    >>> k2, round(k1**2, 9)            # 4 C (k2 + C) / (k2 - C) = 12
    (2.0, 12.0)
    """
    if not (C > 0 and 0 < gamma_min <= gamma_max and margin > 1):
        raise ValueError(f"need C > 0, 0 < gamma_min <= gamma_max, margin > 1; got {C}, {gamma_min}, {gamma_max}")
    k2 = margin * C / gamma_min
    k1 = math.sqrt(4 * C * gamma_max * (gamma_min * k2 + C) / (gamma_min**3 * (gamma_min * k2 - C)))
    return k1, k2


def motion_bounds(lam: float, lam_sigma: float, step: float) -> tuple[float, float, float]:
    """sup |θ̇|, |θ̈|, |θ⃛| on σ = 0 after a step of ``step`` [rad] from rest (error poles -λ, -λ_σ)."""
    A = np.array([[0.0, 1.0], [-lam * lam_sigma, -(lam + lam_sigma)]])
    t = np.linspace(0.0, 12.0 / min(lam, lam_sigma), 1201)
    x = np.stack([expm(A * ti) @ np.array([step, 0.0]) for ti in t])  # (e, e') along the motion
    out, An = [], np.eye(2)
    for _ in range(3):
        An = An @ A
        out.append(float(np.max(np.abs(x @ An[0]))))  # e^(n) = [1 0] A^n (e, e')
    return out[0], out[1], out[2]


def design_gains(model: Subject, config: HOSMConfig) -> HOSMGains:
    """λ, λ_σ, the observer's L and the STA's C, Γm, ΓM, k1, k2 (derivation in ``docs/control-hosm.md``).

    With Δ = ``uncertainty`` on m, com, I, F_v, K_e and ω, a, j the sup of |θ̇|, |θ̈|, |θ⃛| on σ = 0
    after a step of ``design_step_deg`` (:func:`motion_bounds`)::

        L = Δ j + [((1+Δ)^2 - 1) m g l ω + Δ (F_v a + K_e ω)] / I
        C = Δ/(1-Δ) ((λ+λ_σ) j + λ λ_σ a) + [((1+Δ)^2 - 1) m g l (ω^2 + a) + Δ (F_v j + K_e a)] / ((1-Δ) I)
        Γm, ΓM = 1/(1+Δ), 1/(1-Δ)
    """
    f = config.actuation.frequency
    rate = min(fused_input(m, f)[0] for m in (model.quadriceps, model.hamstrings))
    lam = config.lam if config.lam is not None else min(rate / FORCE_LAG_SEPARATION, LAM_MAX)
    lam_s = config.lam_sigma if config.lam_sigma is not None else lam
    D = config.uncertainty
    w, a, j = motion_bounds(lam, lam_s, math.radians(config.design_step_deg))
    seg, pas = model.segment, model.passive
    mgl, inertia = seg.mass * seg.gravity * seg.com_distance, seg.inertia
    eg = (1 + D) ** 2 - 1
    L = D * j + (eg * mgl * w + D * (pas.viscosity * a + pas.stiffness * w)) / inertia
    C = D / (1 - D) * ((lam + lam_s) * j + lam * lam_s * a) + (
        eg * mgl * (w**2 + a) + D * (pas.viscosity * j + pas.stiffness * a)
    ) / ((1 - D) * inertia)
    # without declared uncertainty the bounds vanish: keep a floor so that the gains stay positive
    L, C = max(L, 1e-3 * j), max(C, 1e-3 * j * lam)
    gmin, gmax = 1 / (1 + D), 1 / (1 - D)
    k1, k2 = sta_gains(C, gmin, gmax)
    arm_h = float(np.max(hamstrings_moment_arm(np.linspace(0.0, np.pi, 181), model.geometry)))
    peak = model.geometry.pulley_radius * model.quadriceps.max_force + arm_h * model.hamstrings.max_force
    d_max = 2.0 * peak / inertia
    noise = NOISE_LAYER * math.radians(config.sensor_noise_deg)
    release = (release_time(model.quadriceps, f), release_time(model.hamstrings, f))
    return HOSMGains(
        float(lam),
        float(lam_s),
        float(rate),
        float(L),
        float(C),
        gmin,
        gmax,
        k1,
        k2,
        float(j + L),
        d_max,
        noise,
        release,
    )


def release_time(muscle: Muscle, frequency: float, fraction: float = 0.05) -> float:
    """Time [s] for the muscle's fused tetanic force to fall below ``fraction`` of itself after the last pulse.

    The force follows the averaged drive of the model (:func:`~fesknee.model.stimulation.drive_rates` of
    the activation after the pulse, :func:`~fesknee.model.stimulation.activation`), recruitment held at 1.

    >>> from fesknee.model.params import load_subject
    >>> round(release_time(load_subject("healthy-v0").quadriceps, 40.0), 2)   # 3 / relaxation_rate
    0.62
    """
    _, gain = fused_input(muscle, frequency)
    dt, s, f = 1e-4, 0.0, gain
    while f > fraction * gain and s < 10.0:
        up, un = drive_rates(float(activation(s + dt / 2, muscle)), muscle)
        f, s = f + dt * (up * (1.0 - f) - un * f), s + dt
    return float(s)


@dataclass(frozen=True)
class HOSMState:
    """The state of N controllers (arrays of shape (N,); N = 1 for the scalar step).

    Attributes
    ----------
    z0, z1, z2 : the observer's θ [rad], θ̇ [rad/s] and disturbance d [rad/s^2], predicted for this sample
    f_q, f_h : the model's muscle forces [N]
    xi : the STA's integral ξ [rad/s^3]
    side : +1 quadriceps selected, -1 hamstrings
    alpha : the signed recruitment applied at the previous sample
    selected_at : time the selected muscle was selected [s] (-inf: at reset)
    last_pulse : (N, 2) time of each muscle's last pulse [s] (-inf: none), as the plant sends them
    pulse_alpha : (N, 2) the recruitment of that pulse [1]
    """

    z0: np.ndarray
    z1: np.ndarray
    z2: np.ndarray
    f_q: np.ndarray
    f_h: np.ndarray
    xi: np.ndarray
    side: np.ndarray
    alpha: np.ndarray
    selected_at: np.ndarray
    last_pulse: np.ndarray
    pulse_alpha: np.ndarray


@dataclass(frozen=True, eq=False)
class SuperTwistingHOSM:
    """The ``hosm`` controller (frozen); build it with :func:`design`. The law is in the module docstring."""

    name: str
    model: Subject
    config: HOSMConfig
    gains: HOSMGains
    _params: SimpleNamespace = field(init=False, repr=False, compare=False)
    """The model's parameters, unpacked once (data of the design, not state)."""
    _lags: tuple[tuple[float, float], ...] = field(init=False, repr=False, compare=False)
    """(u_ch, gain) of the fused input of each muscle at the stimulation frequency."""
    _range: tuple[float, ...] = field(init=False, repr=False, compare=False)
    """Angles the observer's angle is clipped to: the stops widened by 20 deg [rad]."""

    def __post_init__(self) -> None:
        # constants of the model, computed once (data of the design, not state)
        m, f = self.model, self.config.actuation.frequency
        object.__setattr__(self, "_params", unpack(param_vector(m)))
        object.__setattr__(self, "_lags", tuple(fused_input(mu, f) for mu in (m.quadriceps, m.hamstrings)))
        stops = (m.passive.extension_stop_deg - 20, m.passive.flexion_stop_deg + 20)
        object.__setattr__(self, "_range", tuple(math.radians(d) for d in stops))

    def reset(self, obs: Observation) -> HOSMState:
        """State before the first sample: the observer at the measured angle and at rest, muscles relaxed."""
        return self.reset_batch(single(obs))

    def step(self, state: HOSMState, obs: Observation) -> tuple[Command, HOSMState, dict[str, float]]:
        """One sample: :meth:`step_batch` with N = 1."""
        cmds, state, info = self.step_batch(state, single(obs))
        return array_to_commands(cmds)[0], state, {k: float(v[0]) for k, v in info.items()}

    def reset_batch(self, obs: ObservationBatch) -> HOSMState:
        """State of N controllers before the first sample."""
        th = np.asarray(obs.theta, dtype=float)
        zero = np.zeros_like(th)
        refs = np.asarray(obs.theta_ref, dtype=float)
        sides = {r: _holding_side(r, self.model, self.config.actuation.frequency) for r in np.unique(refs)}
        side = np.array([sides.get(r, 1.0) for r in refs], dtype=float)
        never = np.full((len(th), 2), -np.inf)
        # z0 NaN: no sample yet
        return HOSMState(
            th.copy(), zero, zero, zero, zero, zero, side, zero, zero - np.inf, never, np.zeros_like(never)
        )

    def step_batch(
        self, state: HOSMState, obs: ObservationBatch
    ) -> tuple[npt.NDArray[np.float64], HOSMState, dict[str, npt.NDArray[np.float64]]]:
        """One sample of N controllers: commands (N, 2, 3), next state, info of (N,) arrays."""
        cfg, g, m = self.config, self.gains, self.model
        ts = float(obs.period)
        th = np.asarray(obs.theta, dtype=float)
        measured = np.isfinite(th)
        if obs.sample_time is not None:
            measured &= np.isfinite(np.asarray(obs.sample_time, dtype=float))
        ref = np.asarray(obs.theta_ref, dtype=float)
        active = measured & np.isfinite(ref)
        lo, hi = self._range
        z0_prior = np.where(np.isfinite(state.z0), state.z0, th)  # reset without a sample: start at the first one
        th = np.clip(np.where(measured, th, z0_prior), lo, hi)  # no sample: the prediction; beyond the stops: there
        th = np.where(np.isfinite(th), th, 0.5 * math.pi)  # nothing yet (reset without a sample): at rest
        ref = np.where(active, ref, th)
        rr = np.where(active, np.asarray(obs.theta_ref_rate, dtype=float), 0.0)

        # observer: Levant's second-order differentiator with the model as known input, linear in its layer
        l2, l1, l0 = OBSERVER_GAINS
        e0 = np.where(measured, z0_prior - th, 0.0)
        ae = np.maximum(np.abs(e0), max(OBSERVER_LAYER * g.L * ts**3, g.noise_layer))
        z1 = np.clip(state.z1 - ts * l1 * g.L ** (2 / 3) * e0 / ae ** (2 / 3), -_OMEGA_MAX, _OMEGA_MAX)
        z2 = np.clip(state.z2 - ts * l0 * g.L * e0 / ae, -g.disturbance_limit, g.disturbance_limit)

        # the model at the measured angle and the estimated rate; central differences, one call each
        inertia, n = m.segment.inertia, len(th)
        ths = np.concatenate([th, th + _H, th - _H, th, th])
        ws = np.concatenate([z1, z1, z1, z1 + _H, z1 - _H])
        zero5 = np.zeros(5 * n)
        tp = knee_torques(ths, ws, zero5, zero5, zero5, self._params).reshape(5, n)
        tau_p, dtp_dth, dtp_dw = tp[0], (tp[1] - tp[2]) / (2 * _H), (tp[3] - tp[4]) / (2 * _H)
        arms = hamstrings_moment_arm(ths[: 3 * n], m.geometry).reshape(3, n)
        r = quadriceps_moment_arm(th, m.geometry)
        oh = np.maximum(arms[0], _ARM_MIN)  # OH -> 0 at full extension
        doh = (arms[1] - arms[2]) / (2 * _H)
        acc = (-r * state.f_q + oh * state.f_h + tau_p) / inertia + z2

        # sliding variables and the STA, linear inside its boundary layer ε
        s = (rr - z1) + g.lam * (ref - th)
        sigma = -acc + g.lam * (rr - z1) + g.lam_sigma * s
        eps = (g.k1 * ts / cfg.sample_gain) ** 2
        inside = np.abs(sigma) <= eps
        sign = np.where(inside, sigma / eps, np.sign(sigma))
        root = np.where(inside, sigma / math.sqrt(eps), np.sqrt(np.abs(sigma)) * np.sign(sigma))
        w = -g.k1 * root + state.xi

        # w -> jerk -> muscle torque rate -> force rate of either muscle -> recruitment (discrete inverse lag)
        jerk = -w - (g.lam + g.lam_sigma) * acc + g.lam * g.lam_sigma * (rr - z1)
        jerk = np.clip(jerk, -g.jerk_limit, g.jerk_limit)
        torque_rate = inertia * jerk - (dtp_dth * z1 + dtp_dw * acc)
        (uq, gq), (uh, gh) = self._lags
        flq, flh = effective_recruitments(th, z1, 1.0, 1.0, self._params)  # f_l f_v fitness of each muscle
        fq_max = np.maximum(gq * m.quadriceps.max_force * flq, 1e-9 * m.quadriceps.max_force)
        fh_max = np.maximum(gh * m.hamstrings.max_force * flh, 1e-9 * m.hamstrings.max_force)
        forces = np.stack([state.f_q, state.f_h], axis=1)
        off_ss, off_rate = self._released(state, np.stack([flq, flh], axis=1), float(obs.t), ts)
        off_slope = (off_ss - forces) * (1.0 - np.exp(-off_rate * ts)) / ts  # mean rate if not stimulated
        dfq = -(torque_rate - oh * off_slope[:, 1] - doh * z1 * state.f_h) / r  # hamstrings not stimulated
        dfh = (torque_rate + r * off_slope[:, 0] - doh * z1 * state.f_h) / oh  # quadriceps not stimulated
        aq = (state.f_q + dfq * ts / (1 - math.exp(-uq * ts))) / fq_max
        ah = (state.f_h + dfh * ts / (1 - math.exp(-uh * ts))) / fh_max

        # one muscle at a time: the antagonist once the agonist is released and relaxed (hysteresis)
        cc, released = cfg.co_contraction_fraction, state.alpha == 0.0
        relaxed = np.where(
            state.side > 0, state.f_q < cc * m.quadriceps.max_force, state.f_h < cc * m.hamstrings.max_force
        )
        dwell = cfg.dwell_releases * np.where(state.side > 0, *g.release_time)
        free = released & relaxed & (obs.t - state.selected_at >= dwell - 1e-9) & active  # no sample: no switch
        to_h = (state.side > 0) & free & (ah > cfg.switch_alpha)
        to_q = (state.side < 0) & free & (aq > cfg.switch_alpha)
        side = np.where(to_h, -1.0, np.where(to_q, 1.0, state.side))
        selected_at = np.where(to_h | to_q, obs.t, state.selected_at)
        request = np.where(active, np.where(side > 0, aq, ah), 0.0)
        a = np.clip(np.nan_to_num(request), 0.0, 1.0)
        a = np.where(a >= MIN_ALPHA, a, 0.0)
        v = side * a

        # anti-windup: ξ holds while the selected muscle is saturated and ξ would ask more of it, or released
        # and ξ would ask less while its force still decays (once relaxed, ξ pushes towards the antagonist)
        more = np.where(side > 0, sign, -sign) < 0
        less = np.where(side > 0, sign, -sign) > 0
        decaying = ~np.where(to_h | to_q, True, free)
        hold = ((request >= 1.0) & more) | ((request <= 0.0) & less & decaying) | ~active
        xi = np.clip(np.where(hold, state.xi, state.xi - ts * g.k2 * sign), -g.jerk_limit, g.jerk_limit)

        # the model's muscles over the sample (exact solution of each lag, angle held), the pulses sent
        on = np.stack([(side > 0) & (a > 0), (side < 0) & (a > 0)], axis=1)
        a2 = np.where(on, a[:, None], 0.0)
        target = np.where(on, np.stack([fq_max, fh_max], axis=1) * a2, off_ss)
        k = np.where(on, np.array([uq, uh]), off_rate)
        new_forces = target + (forces - target) * np.exp(-k * ts)
        f_q, f_h = new_forces[:, 0], new_forces[:, 1]
        slope = k * (target - forces)
        applied = -r * slope[:, 0] + oh * slope[:, 1] + doh * z1 * state.f_h
        period = 1.0 / cfg.actuation.frequency
        rel = state.last_pulse - obs.t
        first = np.where(np.isinf(rel), 0.0, np.maximum(0.0, rel + period))  # the plant's trains (plant.py)
        n_pulses = np.maximum(0.0, np.ceil((ts - first) / period - 1e-9))
        sent = on & (n_pulses >= 1)
        last_pulse = np.where(sent, obs.t + first + (n_pulses - 1) * period, state.last_pulse)
        pulse_alpha = np.where(sent, a2, state.pulse_alpha)
        j_model = (applied + dtp_dth * z1 + dtp_dw * acc) / inertia
        z0 = z0_prior - ts * l2 * g.L ** (1 / 3) * e0 / ae ** (1 / 3)
        z0n = z0 + ts * z1 + ts**2 / 2 * acc + ts**3 / 6 * j_model
        z1n = np.clip(z1 + ts * acc + ts**2 / 2 * j_model, -_OMEGA_MAX, _OMEGA_MAX)
        started = np.isfinite(z0n) & np.isfinite(z1n)  # False until a first sample arrived after a reset
        z0n, z1n, z2 = np.where(started, z0n, np.nan), np.where(started, z1n, 0.0), np.where(started, z2, 0.0)

        info = {
            "s": s,
            "u": side * np.nan_to_num(request),
            "alpha": v,
            "saturated": (request >= 1.0).astype(float),
            "solver_ok": np.ones_like(th),
            "solve_time_ms": np.zeros_like(th),
            "disturbance_Nm": inertia * z2,
        }
        new = HOSMState(z0n, z1n, z2, f_q, f_h, xi, side, v, selected_at, last_pulse, pulse_alpha)
        return signed_commands(v, m, cfg.actuation), new, info

    def _released(self, state: HOSMState, fl: np.ndarray, t: float, ts: float) -> tuple[np.ndarray, np.ndarray]:
        """(force target [N], rate [1/s]), (N, 2), of each muscle over [t, t + ts] if it is not stimulated.

        The mean activation after its last pulse (:func:`~fesknee.model.stimulation.activation_integral`)
        gives the model's averaged drive u+ (towards the pulse's alpha F0) and u- (relaxation).
        """
        age = np.minimum(t - state.last_pulse, 1e6)  # time since the last pulse (never: long ago)
        target, rate = np.zeros_like(age), np.zeros_like(age)
        for c, mu in enumerate((self.model.quadriceps, self.model.hamstrings)):
            x = (activation_integral(age[:, c] + ts, mu) - activation_integral(age[:, c], mu)) / ts
            up, un = drive_rates(np.clip(x, 0.0, 1.0), mu)
            rate[:, c] = up + un
            target[:, c] = up * state.pulse_alpha[:, c] * mu.max_force * fl[:, c] / np.maximum(up + un, 1e-12)
        return target, rate


def _holding_side(theta_ref: float, model: Subject, frequency: float) -> float:
    """+1 (quadriceps) or -1 (hamstrings): the muscle that holds ``theta_ref`` at rest on the model."""
    if not np.isfinite(theta_ref):
        return 1.0
    return -1.0 if holding_request(float(theta_ref), model, frequency) < 0 else 1.0


@takes_options(HOSMConfig)
def design(model: Subject, **options: Any) -> SuperTwistingHOSM:
    """``hosm`` on the controller's ``model``; ``options`` are the fields of :class:`HOSMConfig`."""
    config = config_from_options("hosm", HOSMConfig, options)
    return SuperTwistingHOSM("hosm", model, config, design_gains(model, config))
