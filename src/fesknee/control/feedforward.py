"""The static request that holds an angle: the reduced model's equilibrium, both muscles.

>>> import numpy as np
>>> from fesknee.model.params import load_subject
>>> round(holding_request(np.radians(45), load_subject("healthy")), 3)
0.184
>>> holding_request(np.radians(130), load_subject("healthy")) < 0     # hamstrings hold flexion
True
"""

from __future__ import annotations

from ..model.geometry import hamstrings_moment_arm
from ..model.knee import force_length_factors, knee_torques, param_vector, unpack
from ..model.params import Subject
from ..model.reduced import reduced_equilibrium
from ..model.stimulation import DEFAULT_FREQUENCY_HZ, fused_input


def holding_request(theta: float, model: Subject, frequency: float = DEFAULT_FREQUENCY_HZ) -> float:
    """Signed recruitment (> 0 quadriceps, < 0 hamstrings) holding ``theta`` [rad] at rest, in [-1, 1]."""
    _, alpha = reduced_equilibrium(theta, model, frequency)
    if alpha >= 0:
        return float(min(alpha, 1.0))
    P = unpack(param_vector(model))
    torque = -knee_torques(theta, 0.0, 0.0, 0.0, 0.0, P)  # flexing torque the hamstrings must give
    _, gain = fused_input(model.hamstrings, frequency)
    f_h = torque / hamstrings_moment_arm(theta, model.geometry)
    a_h = f_h / (model.hamstrings.max_force * gain * force_length_factors(theta, P)[1])
    return float(-min(max(a_h, 0.0), 1.0))
