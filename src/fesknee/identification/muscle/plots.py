"""The figure of a muscle fit: measured against re-simulated torque (or angle), the stimulation below."""

from __future__ import annotations

import numpy as np

from .io import CHANNELS

__all__ = ["plot_muscle_fit"]


def plot_muscle_fit(rec, fit, path, title: str = "") -> None:
    """Measured and re-simulated output, their difference, and the stimulated channel's current and pulse width.

    ``rec`` is the :class:`~.io.MuscleRecording`, ``fit`` its :class:`~.fit.MuscleFit`; writes a
    PNG to ``path`` (a file name or a binary file object). A figure object of its own (no pyplot).
    """
    from ..._figure import subplots

    fig, (ax, axe, axs) = subplots(3, 1, figsize=(10, 7), sharex=True, gridspec_kw={"height_ratios": [3, 1, 1.2]})
    t = rec.time
    what = "knee torque, extension + [N m]" if fit.protocol == "isometric" else "knee flexion angle [deg]"
    ax.plot(t, fit.measured, ".", ms=1.5, color="0.45", label="measured")
    ax.plot(t, fit.simulated, "-", lw=1.0, color="C3", label=f"re-simulated: RMSE {fit.rmse:.3g} {fit.unit}")
    ax.set_ylabel(what)
    vals = ", ".join(f"{k} {v:.4g} (sd {fit.sd_percent[k]:.2g} %)" for k, v in fit.values.items())
    ax.set_title((title + "\n" if title else "") + f"{fit.muscle}, {fit.protocol}: " + vals, fontsize=7.5, wrap=True)
    ax.legend(fontsize=8, loc="upper right")
    axe.plot(t, fit.simulated - fit.measured, lw=0.5, color="C0")
    axe.axhline(0, color="k", lw=0.5)
    axe.set_ylabel(f"sim - meas [{fit.unit}]")
    c = CHANNELS.index(fit.muscle)
    on = np.all(rec.stim[:, c] > 0, axis=1)
    axs.step(t, np.where(on, rec.stim[:, c, 0], 0.0), where="post", lw=0.8, color="C2", label="current [mA]")
    axs.set_ylabel("current [mA]")
    ax2 = axs.twinx()
    ax2.step(t, np.where(on, rec.stim[:, c, 1], 0.0), where="post", lw=0.8, color="C4", label="pulse width [us]")
    ax2.set_ylabel("pulse width [us]")
    axs.set_xlabel("time [s]")
    fig.tight_layout()
    fig.savefig(path, dpi=110, format="png")
