"""The supervisor's decision table, each rule written once on arrays of N runs.

:class:`~fesknee.safety.supervisor.Supervisor` applies it to one run (N = 1) in ``step``, and
:mod:`fesknee.safety.supervisor_batch` to N runs in lockstep: who steps the controller at a sample
(:func:`calls`), and whether what the controller returned is a fault (:func:`controller_faults`).
The fallback that follows a fault (hold, ramp, latch, recovery, soft start) is
:meth:`Supervisor._step`, which the batched form runs for every run that is not quiet
(``docs/safety.md``).

Examples
--------
>>> import numpy as np
>>> calls(3, ok=np.array([True, True, False]), fresh=np.array([True, True, True]), good=np.array([2, 0, 5]),
...       latched=np.zeros(3, bool), in_fault=np.array([True, True, True]), controller_fault=np.zeros(3, bool))
(array([3, 1, 0]), array([ True, False, False]))
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt

__all__ = ["SOLVER_KEYS", "calls", "controller_faults"]

SOLVER_KEYS = ("solver_ok", "u", "alpha")

_REASONS = np.array(["", "controller:overrun", "controller:solver_failure", "controller:non_finite"])


def calls(
    recovery_periods: int,
    ok: npt.ArrayLike,
    fresh: npt.ArrayLike,
    good: npt.ArrayLike,
    latched: npt.ArrayLike,
    in_fault: npt.ArrayLike,
    controller_fault: npt.ArrayLike,
) -> tuple[np.ndarray, np.ndarray]:
    """(plausible samples in a row, whether the controller steps) of N runs at this sample.

    A usable sample counts when it is new (``fresh``); an unusable one restarts the count. The controller
    steps on a usable sample unless the fallback is latched; during a fallback, after a controller fault
    at once, after a sensor fault only from ``recovery_periods`` plausible samples in a row.
    """
    ok = np.asarray(ok, dtype=bool)
    good = np.asarray(good)
    good = np.where(ok, np.where(fresh, good + 1, good), 0)
    call = ok & ~np.asarray(latched, dtype=bool)
    call &= ~np.asarray(in_fault, dtype=bool) | (good >= recovery_periods) | np.asarray(controller_fault, dtype=bool)
    return good, call


def controller_faults(commands: np.ndarray, info: dict[str, Any], elapsed: float, deadline: float) -> np.ndarray:
    """The fault reason of each of N controller results (``""``: none), the first that applies:
    a non-finite or negative command (a malformed one arrives as NaN) ``controller:non_finite``; a failed
    solve -- ``info["solver_ok"]`` present and other than 1, or a non-finite ``u`` / ``alpha`` --
    ``controller:solver_failure``; a step longer than ``deadline`` ``controller:overrun``.

    ``commands`` is (N, 2, 3) [mA, us, Hz], ``info``'s values (N,) arrays, ``elapsed`` each run's time [s].
    """
    cmds = np.asarray(commands, dtype=float)
    n = cmds.shape[0]
    with np.errstate(invalid="ignore"):
        bad_command = ~(np.all(np.isfinite(cmds), axis=(1, 2)) & np.all(cmds >= 0, axis=(1, 2)))
        solver = np.zeros(n, dtype=bool)
        if "solver_ok" in info:
            solver |= ~(np.asarray(info["solver_ok"], dtype=float) == 1.0)
        for k in ("u", "alpha"):
            if k in info:
                solver |= ~np.isfinite(np.asarray(info[k], dtype=float))
    code = np.where(bad_command, 3, np.where(solver, 2, 1 if elapsed > deadline else 0))
    return _REASONS[code]
