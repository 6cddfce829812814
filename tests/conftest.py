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
