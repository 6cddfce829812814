"""Private helpers of the batched steps: a scalar observation as a batch of one, holding requests of N,
commands of N signed requests (one plant: the scalar inverse recruitment, N: numpy)."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from ..model.params import Subject
from .actuation import Actuation, signed_to_array, signed_to_command
from .base import Observation, ObservationBatch
from .design_cache import DesignCache
from .feedforward import holding_request


def single(obs: Observation) -> ObservationBatch:
    """``obs`` as a batch of one plant (the scalar step is the batched step with N = 1).

    A :class:`~fesknee.control.base.Measurement` keeps its time stamp (None, a dropout, becomes NaN).
    """
    stamp = getattr(obs, "sample_time", 0.0)
    return ObservationBatch(
        obs.t,
        np.array([obs.theta], dtype=float),
        np.array([obs.theta_ref], dtype=float),
        np.array([obs.theta_ref_rate], dtype=float),
        obs.period,
        None if not hasattr(obs, "sample_time") else np.array([np.nan if stamp is None else stamp], dtype=float),
    )


def holding_requests(
    refs: npt.ArrayLike,
    model: Subject,
    frequency: float,
    last_refs: npt.ArrayLike | None = None,
    last_values: npt.ArrayLike | None = None,
    cache: DesignCache | None = None,
) -> np.ndarray:
    """:func:`~fesknee.control.feedforward.holding_request` of every reference in ``refs`` (NaN: NaN).

    Where ``refs[i]`` equals ``last_refs[i]`` the value ``last_values[i]`` is reused (the controller's
    state carries it from the previous sample); each other distinct reference is computed once, or
    taken from ``cache`` (the design's pure cache, keyed on the reference and the frequency), so a
    design pays for an angle once, whatever the run or the plant.
    """
    ref_arr = np.asarray(refs, dtype=float)
    out = np.full(ref_arr.shape, np.nan)
    todo = np.isfinite(ref_arr)
    if last_refs is not None:
        same = todo & (ref_arr == np.asarray(last_refs, dtype=float))
        out[same] = np.asarray(last_values, dtype=float)[same]
        todo &= ~same
    if not todo.any():
        return out
    for r in np.unique(ref_arr[todo]):
        if cache is None:
            value = holding_request(float(r), model, frequency)
        else:
            value = cache.get(("holding", float(r), float(frequency)), lambda k: holding_request(k[1], model, k[2]))
        out[todo & (ref_arr == r)] = value
    return out


def signed_commands(v: np.ndarray, model: Subject, act: Actuation) -> np.ndarray:
    """:func:`~fesknee.control.actuation.signed_to_array`; for one plant through the scalar
    :func:`~fesknee.control.actuation.signed_to_command` (the same numbers: the inverse recruitment
    gives the same bits on floats and arrays), which spares the scalar step numpy's per-call cost
    of the vectorised inverse (40 Newton steps on arrays of one element)."""
    v = np.asarray(v, dtype=float)
    if v.shape != (1,):
        return signed_to_array(v, model, act)
    q, h = signed_to_command(float(v[0]), model, act)
    return np.array([[[q.current, q.pulse_width, q.frequency], [h.current, h.pulse_width, h.frequency]]])
