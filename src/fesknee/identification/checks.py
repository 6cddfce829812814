"""Did a fit identify something? The checks every identification passes before a result is written.

A fit is refused -- :class:`IdentificationError`, exit code 2 in the CLI, nothing written -- when

- the data do not move: a pendulum swing under :data:`MIN_SWING_DEG`, muscle lengths or forces
  that do not change with the angle;
- the residual is large relative to the motion: the normalised RMS error
  ``NRMSE = RMSE / sd(measured)`` (1 for a model no better than the mean) is above
  :data:`REFUSE_NRMSE`;
- a standard deviation is not finite or above :data:`MAX_SD_PERCENT` (the value is not told apart
  from zero), or the optimiser did not converge;
- a value falls outside the subject schema's range (:mod:`fesknee.model.params`; the message names
  the field and the range).

A fit whose NRMSE is above :data:`WARN_NRMSE` is kept with a warning. The thresholds and the
measurements behind them are in ``docs/identification.md``.

Examples
--------
>>> import numpy as np
>>> round(nrmse(0.3, 45 + 40 * np.cos(np.linspace(0, 20, 500))), 4)
0.0105
>>> sd_problems({"F_v": 4.1, "K_e": float("inf")})
['sd of K_e is not finite (the data do not determine it)']
"""

from __future__ import annotations

import math

import numpy as np

__all__ = [
    "IdentificationError",
    "MIN_SWING_DEG",
    "WARN_NRMSE",
    "REFUSE_NRMSE",
    "MAX_SD_PERCENT",
    "nrmse",
    "sd_problems",
    "schema_problems",
    "refuse",
]

MIN_SWING_DEG = 10.0
"""Smallest swing after release that is a pendulum test [deg] (tests swing by tens of degrees)."""

WARN_NRMSE = 0.10
"""Above this NRMSE (R² < 0.99) a fit is kept with a warning that it describes the data only roughly."""

REFUSE_NRMSE = 0.50
"""Above this NRMSE (R² < 0.75) a fit is refused: the model does not describe the recording."""

MAX_SD_PERCENT = 100.0
"""Largest standard deviation of an identified value [% of the value]: beyond it, not told from zero."""


class IdentificationError(ValueError):
    """A fit did not identify anything usable; the message names the file and says why."""


def nrmse(rmse: float, measured) -> float:
    """``rmse`` relative to the standard deviation of ``measured`` (inf for data that do not move)."""
    sd = float(np.std(np.asarray(measured, dtype=float)))
    if not math.isfinite(rmse):
        return float("inf")
    return rmse / sd if sd > 0 else float("inf")


def sd_problems(sd: dict[str, float], limit: float = MAX_SD_PERCENT) -> list[str]:
    """What is wrong with standard deviations in percent, by parameter name (empty when nothing)."""
    out = []
    for name, v in sd.items():
        if v is None or not math.isfinite(v):
            out.append(f"sd of {name} is not finite (the data do not determine it)")
        elif v > limit:
            out.append(f"sd of {name} is {v:.3g} % (more than {limit:g} %: not told apart from zero)")
    return out


def schema_problems(base, values: dict[str, float]) -> list[str]:
    """Why ``base.replace(**values)`` is not a valid subject (empty when it is): field and range named."""
    from ..model.params import ParameterError

    try:
        base.replace(**values)
    except ParameterError as exc:
        prefix = f"subject '{base.name}': "
        return [
            "outside the subject schema: " + line.removeprefix(prefix) for line in str(exc).splitlines() if line.strip()
        ]
    return []


def refuse(source: str, what: str, problems: list[str], hint: str = "") -> None:
    """Raise :class:`IdentificationError` ``"<source>: <what> not identified: <problems>[; hint]"``."""
    text = f"{source}: {what} not identified: " + "; ".join(problems)
    raise IdentificationError(text + (f"; {hint}" if hint else ""))
