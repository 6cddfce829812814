"""Private helpers of the batched steps: a scalar observation as a batch of one, holding requests of N."""

from __future__ import annotations

import numpy as np

from ..model.params import Subject
from .base import Observation, ObservationBatch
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


def holding_requests(refs, model: Subject, frequency: float, last_refs=None, last_values=None) -> np.ndarray:
    """:func:`~fesknee.control.feedforward.holding_request` of every reference in ``refs`` (NaN: NaN).

    Each distinct reference is computed once; where ``refs[i]`` equals ``last_refs[i]`` the value
    ``last_values[i]`` is reused (the controller's state carries it from the previous sample).
    """
    refs = np.asarray(refs, dtype=float)
    out = np.full(refs.shape, np.nan)
    todo = np.isfinite(refs)
    if last_refs is not None:
        same = todo & (refs == np.asarray(last_refs, dtype=float))
        out[same] = np.asarray(last_values, dtype=float)[same]
        todo &= ~same
    for r in np.unique(refs[todo]):
        out[todo & (refs == r)] = holding_request(float(r), model, frequency)
    return out
