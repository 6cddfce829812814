"""Matplotlib figures of simulation results (computing and plotting stay apart).

Every figure plots the knee **flexion** angle upwards (0 deg = full extension) and says so on the axis;
the title names the controller; the stimulation panels show what the controller modulated -- the
current, the pulse width, or both (:func:`modulation`), never a flat panel; a panel with nothing in it
is left out; fault and external-torque windows are shaded (:func:`windows_of`).

Examples
--------
>>> import numpy as np
>>> from fesknee.simulation.result import SimulationResult
>>> n = 5
>>> stim = np.zeros((n, 2, 3)); stim[:, 0] = [60.0, 0.0, 40.0]; stim[:, 0, 1] = [0, 100, 200, 300, 400]
>>> r = SimulationResult(np.arange(n) * 0.01, np.zeros((n, 6)), stim, np.zeros((n, 2)), np.zeros(n), np.zeros(n))
>>> modulation(r)
{'current': [], 'pulse_width': [0]}
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from matplotlib.figure import Figure

from ..model.state import F_H, F_Q

__all__ = ["Window", "windows_of", "modulation", "angle_label", "plot_trajectory", "plot_comparison"]

ANGLE_LABEL = "knee flexion θ [deg]\n(0 = full extension, up = flexion)"
"""The angle axis's label: the convention, on the axis."""

_CHANNELS = ("q", "h")
_MODULATED_FRACTION = 0.05
"""A stimulation parameter is *modulated* when more than this fraction of the samples with the channel on
differ from its most frequent value (a slew-limited start alone does not make a flat current modulated)."""


def angle_label() -> str:
    """The label of every knee-angle axis (:data:`ANGLE_LABEL`)."""
    return ANGLE_LABEL


@dataclass(frozen=True)
class Window:
    """A shaded time window: ``start`` and ``stop`` [s], its legend ``label`` and ``kind``
    (``"fault"`` or ``"torque"``)."""

    start: float
    stop: float
    label: str
    kind: str = "fault"


def windows_of(result, faults=()) -> list[Window]:
    """The windows to shade: each injected fault (``Fault`` objects, from its start for its duration or
    to the end) and each stretch where the external torque ``result.tau_ext`` is not zero."""
    t = np.asarray(result.time)
    end = float(t[-1]) if len(t) else 0.0
    out = []
    for f in faults:
        stop = end if f.duration is None else min(end, f.start + f.duration)
        out.append(Window(float(f.start), float(stop), f"fault: {f.kind}", "fault"))
    tau = np.asarray(result.tau_ext, dtype=float)
    on = np.abs(tau) > 0
    if on.any():
        edges = np.flatnonzero(np.diff(np.concatenate(([0], on.astype(int), [0]))))
        for a, b in zip(edges[::2], edges[1::2], strict=True):
            stop = float(t[b]) if b < len(t) else end
            out.append(Window(float(t[a]), stop, f"external torque {tau[a]:+g} N m", "torque"))
    return out


def _mode(values: np.ndarray) -> float:
    vals, counts = np.unique(np.round(values, 9), return_counts=True)
    return float(vals[np.argmax(counts)])


def modulation(result) -> dict[str, list[int]]:
    """Which channels (0 quadriceps, 1 hamstrings) had their ``current`` or their ``pulse_width`` modulated:
    varying, while on, in more than 5 % of the samples (see :data:`_MODULATED_FRACTION`)."""
    out: dict[str, list[int]] = {"current": [], "pulse_width": []}
    for c in (0, 1):
        s = result.stim[:, c, :]
        on = (s[:, 0] > 0) & (s[:, 1] > 0) & (s[:, 2] > 0)
        if not on.any():
            continue
        for key, k in (("current", 0), ("pulse_width", 1)):
            v = s[on, k]
            if np.mean(np.abs(v - _mode(v)) > 1e-9) > _MODULATED_FRACTION:
                out[key].append(c)
    return out


def _used(result) -> list[int]:
    s = result.stim
    return [c for c in (0, 1) if np.any((s[:, c, 0] > 0) & (s[:, c, 1] > 0))]


def _shade(ax, windows, labelled: set) -> None:
    colours = {"fault": ("tab:red", 0.13), "torque": ("tab:orange", 0.18)}
    for w in windows:
        colour, alpha = colours.get(w.kind, ("grey", 0.15))
        label = w.label if w.label not in labelled else None
        labelled.add(w.label)
        ax.axvspan(w.start, max(w.stop, w.start + 1e-3), color=colour, alpha=alpha, lw=0, label=label)


def _stim_panels(result) -> list[tuple[str, list[tuple[str, np.ndarray]]]]:
    """(y label, [(legend, values)]) of the stimulation panels of one result: current and/or pulse width."""
    mod = modulation(result)
    used = _used(result)
    panels = []
    s = result.stim
    pw_only = [c for c in mod["pulse_width"] if c not in mod["current"]]
    current_channels = [c for c in used if c not in pw_only]
    if current_channels:
        lines = []
        for c in current_channels:
            on = (s[:, c, 0] > 0) & (s[:, c, 1] > 0)
            note = "" if c in mod["pulse_width"] else f" (PW {_mode(s[on, c, 1]):g} µs)"
            lines.append((f"I_{_CHANNELS[c]}{note}", s[:, c, 0]))
        panels.append(("current [mA]", lines))
    if mod["pulse_width"]:
        lines = []
        for c in mod["pulse_width"]:
            on = (s[:, c, 0] > 0) & (s[:, c, 1] > 0)
            note = "" if c in mod["current"] else f" (at {_mode(s[on, c, 0]):g} mA)"
            lines.append((f"PW_{_CHANNELS[c]}{note}", s[:, c, 1]))
        panels.append(("pulse width [µs]", lines))
    return panels


def _finish(fig, axes, title: str, caption: str, path, windows) -> Figure:
    labelled: set = set()
    for ax in axes:
        _shade(ax, windows, labelled)
        ax.grid(alpha=0.3)
        handles, _ = ax.get_legend_handles_labels()
        if handles:
            ax.legend(loc="best", fontsize=7)
    axes[-1].set_xlabel("time [s]")
    fig.suptitle(title, fontsize=11)
    if caption:
        fig.text(0.01, 0.005, caption, fontsize=7.5, ha="left", va="bottom", wrap=True)
    fig.tight_layout(rect=(0, 0.045 if caption else 0, 1, 1))
    if path is not None:
        fig.savefig(path, dpi=110)
    return fig


def plot_trajectory(result, title: str = "", others: dict | None = None, path=None, *, windows=(), caption: str = ""):
    """Angle (with reference), forces and the stimulation the controller modulated, against time.

    Parameters
    ----------
    result : the run (:class:`~fesknee.simulation.result.SimulationResult`)
    title : the figure's title (name the controller in it)
    others : further results overlaid on the angle and the quadriceps force (e.g. the reduced model)
    path : save as PNG here
    windows : :class:`Window` objects to shade (:func:`windows_of`)
    caption : one line under the figure (the start angle, the safety chain)
    """
    others = others or {}
    forces = np.any(np.abs(result.states[:, F_Q : F_H + 1]) > 1e-9) or any(
        np.any(np.abs(o.states[:, F_Q]) > 1e-9) for o in others.values()
    )
    stim_panels = _stim_panels(result)
    n = 1 + int(bool(forces)) + len(stim_panels) + int(not forces and not stim_panels)
    fig = Figure(figsize=(8, 1.2 + 2.3 * n))  # no pyplot: no backend switch, nothing left open
    axes = list(np.atleast_1d(fig.subplots(n, 1, sharex=True)))
    ax = axes[0]
    ax.plot(result.time, result.theta_deg, label="θ", color="C0")
    if np.any(np.isfinite(result.theta_ref)):
        ax.plot(result.time, np.degrees(result.theta_ref), "--", color="k", lw=1, label="θ_d")
    for i, (name, other) in enumerate(others.items()):
        ax.plot(other.time, other.theta_deg, ":", color=f"C{i + 3}", label=f"θ ({name})")
    ax.set_ylabel(ANGLE_LABEL)
    k = 1
    if forces:
        ax = axes[k]
        k += 1
        ax.plot(result.time, result.force_q, label="F_q", color="C1")
        if np.any(np.abs(result.force_h) > 1e-9):
            ax.plot(result.time, result.force_h, label="F_h", color="C2")
        for i, (name, other) in enumerate(others.items()):
            ax.plot(other.time, other.force_q, ":", color=f"C{i + 3}", label=f"F_q ({name})")
        ax.set_ylabel("muscle force [N]")
    for label, lines in stim_panels:
        ax = axes[k]
        k += 1
        for legend, values in lines:  # quadriceps C1, hamstrings C2, as the forces
            colour = "C2" if legend.split(" ")[0].endswith("_h") else "C1"
            ax.step(result.time, values, where="post", label=legend, color=colour)
        ax.set_ylabel(label)
    if not forces and not stim_panels:  # a passive run: its angular velocity instead of empty panels
        ax = axes[k]
        ax.plot(result.time, result.omega_deg_s, color="C0", label="ω")
        ax.axhline(0.0, color="grey", lw=0.6)
        ax.set_ylabel("knee angular velocity ω [deg/s]\n(no stimulation, no muscle force)")
    return _finish(fig, axes, title, caption, path, windows)


def plot_comparison(results: dict, title: str = "", path=None, *, windows=(), caption: str = ""):
    """Several controllers on one scenario, one figure: the angle (with the reference), the delivered
    recruitment alpha_q - alpha_h, and the charge per pulse I x PW of each muscle [µC] -- one quantity
    whether a controller modulates the current (HOSM, PID) or the pulse width (MPC, PP, NMPC).

    ``results`` maps a controller's name to its :class:`~fesknee.simulation.result.SimulationResult`.
    """
    charge = {c: any(np.any(r.stim[:, c, 0] * r.stim[:, c, 1] > 0) for r in results.values()) for c in (0, 1)}
    shown = [c for c in (0, 1) if charge[c]]
    fig = Figure(figsize=(8, 1.2 + 2.3 * (2 + len(shown))))
    axes = list(fig.subplots(2 + len(shown), 1, sharex=True))
    first = next(iter(results.values()))
    names = ("quadriceps", "hamstrings")
    for i, (name, r) in enumerate(results.items()):
        axes[0].plot(r.time, r.theta_deg, color=f"C{i}", lw=1.2, label=name)
        axes[1].plot(r.time, r.alpha[:, 0] - r.alpha[:, 1], color=f"C{i}", lw=1.1, label=name)
        for ax, c in zip(axes[2:], shown, strict=True):
            ax.step(r.time, r.stim[:, c, 0] * r.stim[:, c, 1] / 1000.0, where="post", color=f"C{i}", lw=1.0, label=name)
    if np.any(np.isfinite(first.theta_ref)):
        axes[0].plot(first.time, np.degrees(first.theta_ref), "k--", lw=1, label="θ_d")
    axes[0].set_ylabel(ANGLE_LABEL)
    axes[1].set_ylabel("recruitment α_q − α_h [1]\n(> 0 quadriceps, < 0 hamstrings)")
    for ax, c in zip(axes[2:], shown, strict=True):
        ax.set_ylabel(f"{names[c]} charge\nper pulse I·PW [µC]")
    return _finish(fig, axes, title, caption, path, windows)
