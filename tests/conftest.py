"""Shared fixtures: the shipped subjects, and a Hypothesis profile that suits CasADi calls."""

from __future__ import annotations

import pytest
from hypothesis import HealthCheck, settings

from fesknee.model.params import Subject, list_subjects, load_subject, subject_path

SUBJECTS = ("healthy", "paraplegic1", "paraplegic2")

# CasADi functions are fast but the first call of each is not; no per-example deadline.
settings.register_profile("fesknee", deadline=None, max_examples=60, suppress_health_check=[HealthCheck.too_slow])
settings.load_profile("fesknee")


@pytest.fixture(scope="session")
def subjects() -> dict[str, Subject]:
    """The three shipped subjects, loaded once (the ``*-v0`` variants keep fesknee 0.1's muscle)."""
    assert set(SUBJECTS) <= set(list_subjects())
    return {name: load_subject(name) for name in SUBJECTS}


@pytest.fixture(scope="session")
def healthy(subjects) -> Subject:
    """The chapter's healthy subject (Tables 1-4)."""
    return subjects["healthy"]


@pytest.fixture(scope="session")
def healthy_toml() -> str:
    """The text of the shipped ``healthy.toml`` (to derive bad files from)."""
    return subject_path("healthy").read_text()


class BatchedSupervisor:
    """A supervisor stepped through its batched form with N = 1 (``reset_batch`` / ``step_batch``), seen
    through the scalar protocol, so that one safety test checks both forms (one sample a period: the
    batched form takes no chunk)."""

    def __init__(self, supervisor):
        self.supervisor = supervisor

    @staticmethod
    def _batch(obs):
        import math

        import numpy as np

        from fesknee.control.base import Measurement, ObservationBatch

        def number(v):  # what an array of samples can hold: a number, else NaN
            return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else math.nan

        sample_time = None
        if isinstance(obs, Measurement):
            assert not obs.earlier, "the batched supervisor takes one sample a period"
            sample_time = np.array([math.nan if obs.sample_time is None else number(obs.sample_time)])
        one = lambda v: np.array([number(v)])  # noqa: E731
        return ObservationBatch(
            obs.t, one(obs.theta), one(obs.theta_ref), one(obs.theta_ref_rate), obs.period, sample_time
        )

    def reset(self, obs):
        return self.supervisor.reset_batch(self._batch(obs))

    def step(self, state, obs):
        from fesknee.model.stimulation import Stim

        cmds, state, values = self.supervisor.step_batch(state, self._batch(obs))
        command = tuple(Stim(*map(float, row)) for row in cmds[0])
        info = {k: float(v[0]) for k, v in values.items() if k != "events"}
        info["events"] = tuple(values["events"][0])
        return command, state, info


@pytest.fixture(scope="module", params=["scalar", "batched"])
def supervisor_form(request):
    """Build a :class:`~fesknee.safety.supervisor.Supervisor` stepped in its scalar form, or in its batched
    form with N = 1 (:class:`BatchedSupervisor`)."""
    from fesknee.safety.supervisor import Supervisor

    def make(*args, **kwargs):
        sup = Supervisor(*args, **kwargs)
        return sup if request.param == "scalar" else BatchedSupervisor(sup)

    return make
