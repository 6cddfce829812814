"""The OpenSim subject file: a TOML whose ``[opensim]`` table names a model and how it is stimulated.

The file is a plant, not a controller's model: ``--subject FILE`` of ``simulate``, ``compare``,
``robustness``, ``physiology``, ``synth`` and ``identify opensim``. Its fields (``docs/opensim.md``)::

    name = "leg6dof9musc-seated"
    [opensim]
    model = "leg6dof9musc.osim"          # relative to this file
    knee = "knee_angle_r"                # the coordinate fesknee's knee angle follows
    flexion_sign = -1                    # fesknee's flexion = flexion_sign * (knee - extension_deg)
    extension_deg = 0.0
    quadriceps = ["rect_fem_r", "vas_int_r"]
    hamstrings = ["bifemlh_r", "bifemsh_r"]
    stimulation = "healthy"              # whose recruitment and force-frequency map the stimulation
    [opensim.locked_deg]                 # rotational coordinates held fixed [deg]
    hip_flexion_r = 90.0
    [opensim.locked_m]                   # translational coordinates held fixed [m]
    pelvis_ty = 1.0

This module only parses and validates the fields; what needs the model itself (the names exist, the
knee is free, every other coordinate is locked) is checked when the plant is built
(:mod:`fesknee.simulation.opensim.plant`), with the same kind of message: file, field, what is allowed.
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path
from typing import Any, Literal

from pydantic import Field, ValidationError, field_validator, model_validator

from ...files import InputFileError, read_input_file
from ...model.params import ParameterError, Subject, _f, _Frozen, load_subject, subject_path, validation_message

__all__ = [
    "Scale",
    "OpenSimTable",
    "OpenSimSubject",
    "SCALE_KEYS",
    "is_opensim_file",
    "load_opensim_subject",
]


class Scale(_Frozen):
    """Factors on the OpenSim model's own parameters (1: the model's values); robustness draws them."""

    shank_mass: float = _f(
        "mass and inertia of every body the knee carries (shank, patella, foot), times", "1", gt=0.2, le=5, default=1.0
    )
    quadriceps_max_isometric_force: float = _f(
        "quadriceps group's max isometric force, times", "1", gt=0.1, le=10, default=1.0
    )
    hamstrings_max_isometric_force: float = _f(
        "hamstrings group's max isometric force, times", "1", gt=0.1, le=10, default=1.0
    )
    quadriceps_optimal_fiber_length: float = _f(
        "quadriceps group's optimal fibre length, times", "1", gt=0.5, le=2, default=1.0
    )
    hamstrings_optimal_fiber_length: float = _f(
        "hamstrings group's optimal fibre length, times", "1", gt=0.5, le=2, default=1.0
    )
    quadriceps_tendon_slack_length: float = _f(
        "quadriceps group's tendon slack length, times", "1", gt=0.5, le=2, default=1.0
    )
    hamstrings_tendon_slack_length: float = _f(
        "hamstrings group's tendon slack length, times", "1", gt=0.5, le=2, default=1.0
    )


SCALE_KEYS = tuple(Scale.model_fields)
"""The OpenSim model's parameters a robustness sweep can draw (``[opensim.scale]``)."""


class OpenSimTable(_Frozen):
    """The ``[opensim]`` table."""

    model: str = Field(description="the .osim file, relative to the subject file (or absolute)")
    knee: str = Field(description="the model's knee coordinate (rotational, not locked)")
    flexion_sign: Literal[-1, 1] = Field(
        description="+1 or -1: fesknee's flexion angle = flexion_sign * (knee coordinate - extension_deg)"
    )
    extension_deg: float = _f(
        "knee coordinate's value at fesknee's full extension (theta = 0)", "deg", ge=-180, le=180, default=0.0
    )
    quadriceps: list[str] = Field(min_length=1, description="muscles stimulated as the quadriceps channel")
    hamstrings: list[str] = Field(min_length=1, description="muscles stimulated as the hamstrings channel")
    locked_deg: dict[str, float] = Field(default_factory=dict, description="rotational coordinate -> fixed value [deg]")
    locked_m: dict[str, float] = Field(default_factory=dict, description="translational coordinate -> fixed value [m]")
    stimulation: str = Field(
        default="healthy",
        description="fesknee subject (shipped name, or a TOML path relative to this file) whose muscles' "
        "recruitment (current, pulse width -> alpha) and force-frequency gain map each channel's stimulation "
        "to its muscles' excitation",
    )
    accuracy: float = _f(
        "OpenSim integrator's accuracy (Runge-Kutta-Merson, error-controlled)", "1", ge=1e-9, le=1e-3, default=1e-6
    )
    scale: Scale = Field(default_factory=Scale, description="factors on the model's own parameters")

    @field_validator("quadriceps", "hamstrings")
    @classmethod
    def _distinct(cls, names: list[str]) -> list[str]:
        if len(set(names)) != len(names):
            raise ValueError(f"a muscle is named twice: {names}")
        return names

    @field_validator("locked_deg", "locked_m")
    @classmethod
    def _finite(cls, values: dict[str, float]) -> dict[str, float]:
        for k, v in values.items():
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"coordinate '{k}': the value must be a finite number, got {v!r}")
        return {k: float(v) for k, v in values.items()}

    @model_validator(mode="after")
    def _groups_apart(self) -> OpenSimTable:
        both = sorted(set(self.quadriceps) & set(self.hamstrings))
        if both:
            raise ValueError(f"muscle(s) {both} in both quadriceps and hamstrings: each muscle is on one channel")
        twice = sorted(set(self.locked_deg) & set(self.locked_m))
        if twice:
            raise ValueError(f"coordinate(s) {twice} in both locked_deg and locked_m")
        if self.knee in self.locked_deg or self.knee in self.locked_m:
            raise ValueError(f"the knee coordinate '{self.knee}' is locked: the plant's knee must move")
        return self


class OpenSimSubject(_Frozen):
    """An OpenSim plant's file, its paths resolved (``model_path``, ``stimulation_path``)."""

    name: str = Field(description="short name, used in outputs")
    description: str = Field(default="", description="free text")
    opensim: OpenSimTable
    sources: dict[str, str] = Field(default_factory=dict, description="'field' -> source or reason")
    file: str = Field(default="", description="the TOML it was read from (set when loading)")

    @property
    def model_path(self) -> Path:
        """The .osim file (relative paths resolve against the subject file's folder)."""
        p = Path(self.opensim.model)
        return p if p.is_absolute() or not self.file else Path(self.file).parent / p

    @property
    def stimulation_path(self) -> Path:
        """The fesknee subject whose muscles map stimulation to excitation."""
        text = self.opensim.stimulation
        p = subject_path(text)
        if not p.is_absolute() and self.file and ("/" in text or text.lower().endswith(".toml")):
            p = Path(self.file).parent / p
        return p

    @property
    def fatigues(self) -> bool:
        """Always False: the OpenSim muscles have no fitness state (fatigue is refused, not approximated)."""
        return False

    def where(self) -> str:
        """The file, for messages (or the name when built in memory)."""
        return self.file or f"subject '{self.name}'"

    def with_scaled(self, factors: dict[str, float]) -> OpenSimSubject:
        """A copy with ``[opensim.scale]`` factors multiplied (keys of :data:`SCALE_KEYS`); others refused."""
        unknown = sorted(set(factors) - set(SCALE_KEYS))
        if unknown:
            raise ParameterError(
                f"{self.where()}: an OpenSim plant has no parameter {', '.join(unknown)}: "
                f"its draws are {', '.join(SCALE_KEYS)}"
            )
        scale = self.opensim.scale.model_dump()
        for k, v in factors.items():
            scale[k] = scale[k] * float(v)
        data = self.model_dump()
        data["opensim"]["scale"] = scale
        try:
            return OpenSimSubject.model_validate(data)
        except ValidationError as exc:
            raise ParameterError(validation_message(self.where(), OpenSimSubject, exc)) from None

    def stimulation_subject(self) -> Subject:
        """The fesknee :class:`~fesknee.model.params.Subject` of ``opensim.stimulation`` (its muscles' interface)."""
        try:
            return load_subject(self.stimulation_path)
        except ParameterError as exc:
            raise ParameterError(f"{self.where()}: field 'opensim.stimulation': {exc}") from None


def _read_toml(path: Path) -> dict[str, Any]:
    try:
        return tomllib.loads(read_input_file(path, what="subject").decode("utf-8"))
    except InputFileError as exc:
        raise ParameterError(str(exc)) from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ParameterError(f"{path}: not valid TOML: {exc}") from None


def is_opensim_file(path: str | Path) -> bool:
    """Whether ``path`` is a TOML file with an ``[opensim]`` table (False for anything unreadable)."""
    p = Path(path)
    if not p.name.lower().endswith(".toml") or not p.is_file():
        return False
    try:
        return isinstance(_read_toml(p).get("opensim"), dict)
    except ParameterError:
        return False


def load_opensim_subject(path: str | Path) -> OpenSimSubject:
    """Read and validate an OpenSim subject file (the fields only: the model is checked by the plant)."""
    path = Path(path)
    data = _read_toml(path)
    if "file" in data:
        raise ParameterError(f"{path}: field 'file': unknown field")
    data["file"] = str(path)
    try:
        return OpenSimSubject.model_validate(data)
    except ValidationError as exc:
        raise ParameterError(validation_message(path, OpenSimSubject, exc)) from None
