"""Synthetic pendulum-test trials: Vicon-style markers with noise and gaps.

A seated subject in a lab frame with ``x`` forward, ``y`` to the left and ``z`` up
(millimetres, as Vicon writes them). The knee marker sits at ``KNEE_POSITION_MM``;
the hip marker is behind it (and above it when the thigh is inclined by
``alpha`` below the horizontal); the shank swings in the sagittal ``x-z`` plane.

The trial: the shank hangs at rest, the operator lifts it to ``theta0`` in
``lift`` seconds (a smooth cosine profile), holds it ``hold`` seconds with a
small tremor, and lets go; then the shank swings for ``duration`` seconds as the
**full 6-state model** computes it (:func:`fesknee.simulation.open_loop.simulate_open_loop`,
no stimulation, joint stops included) with the passive terms of one of the structures of
:mod:`fesknee.model.passive` -- not the pendulum equation the identification fits.

Examples
--------
>>> from fesknee.model.params import load_subject
>>> trial = synth_pendulum(load_subject("healthy"), duration=4.0, seed=1)
>>> trial.labels, trial.rate, trial.units
(('HIP', 'KNEE', 'ANKLE'), 50.0, 'mm')
>>> round(trial.truth["release_time"], 2)
2.0
"""

from __future__ import annotations

import numpy as np

from ...model.passive import passive_equilibrium
from ...model.passive import structure as get_structure
from ...model.state import THETA
from ...simulation.open_loop import simulate_open_loop
from .io import MarkerTrial

__all__ = ["synth_pendulum", "KNEE_POSITION_MM", "shank_marker_length"]

KNEE_POSITION_MM = np.array([450.0, -180.0, 520.0])
"""Knee marker position in the lab [mm]: seat height ~0.5 m, right leg."""

SHANK_COM_RATIO = 0.4459
"""de Leva (1996), male shank: centre of mass at 44.59 % of the knee-to-ankle length."""


def shank_marker_length(subject) -> float:
    """Knee-to-ankle marker distance [m] implied by the subject's centre of mass (de Leva's ratio).

    >>> from fesknee.model.params import load_subject
    >>> round(shank_marker_length(load_subject("healthy")), 3)
    0.436
    """
    return subject.segment.com_distance / SHANK_COM_RATIO


def synth_pendulum(
    subject,
    theta0_deg: float = 45.0,
    noise_mm: float = 1.0,
    rate: float = 50.0,
    duration: float = 20.0,
    seed: int = 0,
    gaps: int = 0,
    gap_frames: int = 3,
    structure: str = "chapter",
    passive: tuple[float, ...] | None = None,
    inclination_deg: float = 0.0,
    lift: float = 1.0,
    hold: float = 1.0,
    tremor_deg: float = 0.2,
    labels=("HIP", "KNEE", "ANKLE"),
) -> MarkerTrial:
    """A synthetic pendulum test of ``subject`` as a marker trial.

    Parameters
    ----------
    subject : :class:`~fesknee.model.params.Subject` (its segment and passive terms)
    theta0_deg : release angle [deg]
    noise_mm : standard deviation of the white noise on each marker coordinate [mm]
    rate : sampling rate [Hz]
    duration : swing recorded after release [s]
    seed : random seed (noise, tremor, gaps)
    gaps : number of gaps (frames where one marker is lost, NaN)
    gap_frames : length of each gap [frames]
    structure, passive : passive structure and its parameters; by default the
        chapter's Eq. 11 with the subject's ``F_v`` and ``K_e``
    inclination_deg : thigh inclination below the horizontal [deg] (hip above knee)
    lift, hold : durations of the lift from rest and of the hold before release [s]
    tremor_deg : amplitude of the operator's tremor during the hold [deg]
    labels : marker labels for hip, knee and ankle

    Returns
    -------
    MarkerTrial, with the ground truth in ``truth``: ``theta_deg``, ``structure``, ``params``,
    ``inclination_deg``, ``release_time`` and ``subject`` (the plant that swung: the subject with
    the structure's passive terms and the inclination)
    """
    st = get_structure(structure)
    if passive is None:
        if structure != "chapter":
            raise ValueError(f"structure '{structure}' needs its parameters (passive=...)")
        passive = (subject.passive.viscosity, subject.passive.stiffness)
    if not rate > 0 or not duration > 0:
        raise ValueError("rate and duration must be > 0")
    plant = subject.replace(**st.subject_values(passive), **{"segment.thigh_inclination_deg": float(inclination_deg)})
    rng = np.random.default_rng(seed)
    alpha = np.radians(inclination_deg)
    th0 = np.radians(theta0_deg)
    dt = 1.0 / rate
    rest = passive_equilibrium(plant)
    n_pre = int(round((lift + hold) / dt))
    t_pre = np.arange(n_pre) * dt
    # lift from rest with a cosine profile, then hold with a small smooth tremor
    s = np.clip(t_pre / lift, 0, 1) if lift > 0 else np.ones(n_pre)
    pre = rest + (th0 - rest) * 0.5 * (1 - np.cos(np.pi * s))
    hold_mask = t_pre >= lift
    if tremor_deg > 0 and np.any(hold_mask):
        ph = rng.uniform(0, 2 * np.pi, 2)
        th_h = t_pre[hold_mask] - lift
        trem = np.radians(tremor_deg) * (np.sin(2 * np.pi * 0.7 * th_h + ph[0]) * np.sin(np.pi * th_h / hold) ** 2)
        pre[hold_mask] += trem
    n_post = int(round(duration / dt)) + 1
    post = simulate_open_loop(plant, duration=(n_post - 1) * dt, theta0_deg=theta0_deg, period=dt).states[:, THETA]
    theta = np.concatenate([pre, post])
    time = np.arange(len(theta)) * dt
    release = n_pre * dt

    L_th = subject.geometry.thigh_length * 1000.0
    L_sh = shank_marker_length(subject) * 1000.0
    knee = np.tile(KNEE_POSITION_MM, (len(theta), 1))
    hip = knee + L_th * np.array([-np.cos(alpha), 0.0, np.sin(alpha)])
    phi = -alpha - theta
    ankle = knee + L_sh * np.column_stack([np.cos(phi), np.zeros_like(phi), np.sin(phi)])
    points = {
        lab: p + rng.normal(0.0, noise_mm, p.shape) if noise_mm > 0 else p.copy()
        for lab, p in zip(labels, (hip, knee, ankle), strict=True)
    }
    for _ in range(gaps):
        lab = labels[int(rng.integers(0, 3))]
        start = int(rng.integers(n_pre + int(rate), len(theta) - gap_frames - 1))
        points[lab][start : start + gap_frames] = np.nan
    truth = {
        "theta_deg": np.degrees(theta),
        "structure": structure,
        "params": dict(zip(st.params, map(float, passive), strict=True)),
        "inclination_deg": float(inclination_deg),
        "release_time": float(release),
        "subject": plant,
    }
    return MarkerTrial(time=time, points=points, units="mm", rate=float(rate), truth=truth)
