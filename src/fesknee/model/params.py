"""Subject parameters: frozen, validated, unit-documented, loaded from TOML.

A subject file has one table per part of the model (``segment``, ``passive``,
``geometry``, ``quadriceps``, ``hamstrings``) and a ``sources`` table that says
where each value comes from (``"segment.mass" = "Table 2"``). Units are in each
field's description; ``fesknee subjects NAME`` prints them, ``fesknee subjects NAME --toml`` writes a
copy to edit, and ``docs/files.md`` lists every field.

Beyond each field's range, a subject must be physically consistent -- the inertia about
the knee at least half that of its mass at the centre of mass (I >= 0.5 m l^2, see
:data:`INERTIA_FLOOR`), a passive rest angle between the joint stops -- and integrable
by the simulator's fixed-step RK4 (:mod:`fesknee.model.consistency`). A refusal names
the field and its allowed range for that subject.

A bare name (``healthy``) is always a shipped subject; a user's file is given as a path
(it contains ``/`` or ends in ``.toml``); files are read only if regular and small.

Examples
--------
>>> from fesknee.model.params import load_subject
>>> s = load_subject("healthy")
>>> s.segment.mass
4.8852
>>> round(s.quadriceps.rest_ratio, 3)   # a = L0 / L_c0 (Eq. 8), Table 4
1.195
"""

from __future__ import annotations

import os
import tomllib
from collections.abc import Callable, Iterable
from importlib import resources
from importlib.resources.abc import Traversable
from pathlib import Path
from typing import Any, NoReturn, TypeVar

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator
from pydantic_core import InitErrorDetails, PydanticCustomError, PydanticUndefined

from ..files import InputFileError, loads_toml, read_input_file

__all__ = [
    "Segment",
    "Passive",
    "Geometry",
    "Muscle",
    "Fatigue",
    "Subject",
    "ParameterError",
    "load_subject",
    "list_subjects",
    "subject_path",
    "PARAM_NAMES",
    "FATIGUE_NAMES",
    "INERTIA_FLOOR",
    "resolve_data_file",
    "register_physics_check",
    "refuse",
]

INERTIA_FLOOR = 0.5
"""Smallest accepted I / (m l^2). A rigid shank and foot has I = m (l^2 + k^2) >= m l^2 about the knee.
The chapter's own values sit below that bound: Table 2 gives I = 0.91 m l^2 for each of its subjects (I,
m and l come from separate regressions), and its Fig. 14 mismatch cases go down to 0.62 m l^2; a
+-25 % sweep of m, l and I, to 0.35. fesknee refuses an inertia under half the bound -- a unit slip or a
typo, not a shank -- and accepts the chapter's studies (the +-25 % sweep loses 3.5 % of its draws)."""


_M = TypeVar("_M", bound=BaseModel)


class ParameterError(ValueError):
    """A parameter or scenario file is invalid; the message names file, field and range."""


def _f(
    description: str,
    unit: str,
    *,
    default: Any = PydanticUndefined,
    gt: float | None = None,
    ge: float | None = None,
    lt: float | None = None,
    le: float | None = None,
) -> Any:
    """A numeric field: finite, strictly a number (no booleans or strings), with its unit and range."""
    return Field(
        default,
        description=f"{description} [{unit}]",
        json_schema_extra={"unit": unit},
        strict=True,
        allow_inf_nan=False,
        gt=gt,
        ge=ge,
        lt=lt,
        le=le,
    )


class _Frozen(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid", strict=False)


class Segment(_Frozen):
    """Shank-and-foot segment (Table 2)."""

    inertia: float = _f("I, moment of inertia of shank and foot about the knee", "kg m^2", gt=0, le=5)
    mass: float = _f("m, mass of shank and foot", "kg", gt=0, le=50)
    com_distance: float = _f("com, distance knee to centre of mass (the chapter's l = beta L_1)", "m", gt=0, le=1)
    gravity: float = _f("g, gravitational acceleration", "m/s^2", gt=0, le=20)
    thigh_inclination_deg: float = _f(
        "alpha, thigh below the horizontal (hip above knee); gravity's torque is "
        "m g l cos(theta + alpha); 0 = the chapter's horizontal thigh",
        "deg",
        ge=-45,
        le=45,
        default=0.0,
    )


class Passive(_Frozen):
    """Passive joint terms of Eq. 5/11 (Table 3)."""

    viscosity: float = _f("F_v, joint viscosity", "N m s/rad", ge=0, le=10)
    stiffness: float = _f("K_e, joint elasticity about full extension", "N m/rad", ge=0, le=100)
    extension_stop_deg: float = _f(
        "knee angle where the hyperextension stop engages (not in the chapter)", "deg", ge=-30, le=30
    )
    flexion_stop_deg: float = _f("knee angle where the flexion stop engages (not in the chapter)", "deg", ge=90, le=180)
    stop_stiffness: float = _f("k_stop, quadratic stiffness of both joint stops", "N m/rad^2", ge=0, le=1e6)
    stop_damping: float = _f(
        "c_stop, damping of the stops per rad of penetration (Hunt-Crossley)", "N m s/rad^2", ge=0, le=1e5, default=0.0
    )
    rest_angle_deg: float = _f(
        "theta_r, angle K_e acts about: -K_e (theta - theta_r); 0 = the chapter's Eq. 11",
        "deg",
        ge=-30,
        le=180,
        default=0.0,
    )
    baseline_torque: float = _f(
        "tau_0, constant passive torque (positive flexes); 0 in the chapter", "N m", ge=-50, le=50, default=0.0
    )

    @model_validator(mode="after")
    def _stops_ordered(self) -> Passive:
        if self.flexion_stop_deg <= self.extension_stop_deg:
            raise ValueError("flexion_stop_deg must be greater than extension_stop_deg")
        return self


class Geometry(_Frozen):
    """Knee geometry of Eq. 1-4 (Table 1)."""

    thigh_length: float = _f("L_0, thigh length (hip to knee)", "m", gt=0.1, le=1)
    pulley_radius: float = _f("r, quadriceps moment arm (pulley radius)", "m", gt=0, le=0.2)
    quad_insertion: float = _f("L_iq, quadriceps insertion distance; must exceed r", "m", gt=0, le=0.3)
    ham_insertion: float = _f("L_ii, hamstrings insertion distance below the knee", "m", gt=0, le=0.3)

    @model_validator(mode="after")
    def _insertion_beyond_pulley(self) -> Geometry:
        if self.quad_insertion <= self.pulley_radius:
            raise ValueError(
                f"quad_insertion ({self.quad_insertion}) must be greater than pulley_radius "
                f"({self.pulley_radius}): Eq. 1 takes sqrt(L_iq^2 - r^2)"
            )
        if self.thigh_length <= self.ham_insertion:
            raise ValueError(
                f"thigh_length ({self.thigh_length}) must be greater than ham_insertion ({self.ham_insertion}): "
                "Eq. 2's hamstrings length L_0 + L_ii cos(theta) must stay positive up to 180 deg"
            )
        return self


class Muscle(_Frozen):
    """One muscle group: Eq. 6-8 (Table 4), Eq. 12, the pulse-train input and recruitment.

    The fields after ``max_current`` refine what the chapter leaves open (``docs/model.md``
    section 6); each has a neutral default that gives fesknee 0.1's muscle exactly (the ``*-v0``
    subjects): box chemical input, recruitment linear in charge, force-length centred at 90 deg, no
    force-velocity term, full fitness.
    """

    series_stiffness: float = _f("k_s, stiffness of the series element E_s", "N/m", gt=0, le=1e7)
    contractile_length: float = _f("L_c0, rest length of the contractile element E_c", "m", gt=0, le=1)
    series_length: float = _f("L_s0, rest length of the series element E_s", "m", gt=0, le=1)
    max_stiffness: float = _f("k0, maximal stiffness of the contractile element", "N/m", gt=0, le=1e6)
    max_force: float = _f("F0, maximal isometric force of the contractile element", "N", gt=0, le=1e4)
    force_length_width: float = _f("b_l, width of the force-length Gaussian (Eq. 12)", "1", gt=0, le=5)
    contraction_rate: float = _f(
        "u_c, rate of u_ch while the pulse's activation is full (u+ = u_c x after a pulse)", "1/s", gt=0, le=1000
    )
    relaxation_rate: float = _f(
        "u_r, rate of relaxation once the activation has gone (u- = u_r (1 - x)); u_ch = -u_r at rest",
        "1/s",
        gt=0,
        le=1000,
    )
    contraction_window: float = _f(
        "T_w, plateau of full activation (x = 1) after each pulse; with activation_decay 0 the 20 ms box of v0",
        "s",
        gt=0,
        le=0.2,
    )
    threshold_charge: float = _f(
        "Q_thr, charge per pulse I*PW where recruitment starts (at PW -> 0 when inverse_chronaxie > 0)",
        "uC",
        ge=0,
        le=200,
    )
    saturation_charge: float = _f(
        "Q_sat, charge per pulse I*PW at full recruitment (at PW -> 0 when inverse_chronaxie > 0)", "uC", gt=0, le=500
    )
    max_current: float = _f("clinical current limit for this subject and muscle", "mA", gt=0, le=200)
    activation_decay: float = _f(
        "tau_d, decay time of the activation after the plateau, x = e^(-s/tau_d)(1+K)/(K+e^(-s/tau_d)); "
        "0 = activation ends with the plateau (the box of v0)",
        "s",
        ge=0,
        le=1,
        default=0.0,
    )
    activation_saturation: float = _f(
        "K, saturation of the activation decay (Ding 2003's K_m: small K holds x near 1, then drops)",
        "1",
        gt=0,
        le=100,
        default=1.0,
    )
    inverse_chronaxie: float = _f(
        "1/T_ch, Weiss's strength-duration law: the charge that recruits grows as Q (1 + PW/T_ch); "
        "0 = charge alone recruits (v0)",
        "1/ms",
        ge=0,
        le=100,
        default=0.0,
    )
    recruitment_smoothness: float = _f(
        "lambda, shape between threshold and saturation: alpha = (1-lambda) x + lambda (3x^2 - 2x^3); "
        "0 = linear (v0), 1 = smooth sigmoid",
        "1",
        ge=0,
        le=1,
        default=0.0,
    )
    optimal_angle_deg: float = _f(
        "theta_opt, knee angle of the optimal length of the force-length curve (Eq. 12: l_bar = L / L(theta_opt)); "
        "90 = the rest length (v0)",
        "deg",
        ge=-10,
        le=150,
        default=90.0,
    )
    force_velocity_slope: float = _f(
        "c_v, Hill force-velocity term, f_v = 1 + c_v de/dt near isometric (de/dt the muscle's strain rate); "
        "v_max = (1 + K_v)/c_v; 0 = none (v0)",
        "s",
        ge=0,
        le=10,
        default=0.0,
    )
    force_velocity_curvature: float = _f(
        "K_v, curvature of Hill's shortening branch f_v = (1 - v/v_max)/(1 + K_v v/v_max) (Hill's F0/a)",
        "1",
        gt=0,
        le=20,
        default=4.0,
    )
    eccentric_force_ratio: float = _f(
        "N_v, force-velocity asymptote when lengthening (f_v -> N_v)", "1", gt=1, le=2, default=1.5
    )
    fitness: float = _f(
        "mu, fitness: fraction of the force the muscle can give now (1 rested; fatigue lowers it)",
        "1",
        gt=0,
        le=1,
        default=1.0,
    )

    @model_validator(mode="after")
    def _charges_ordered(self) -> Muscle:
        if self.saturation_charge <= self.threshold_charge:
            raise ValueError(
                f"saturation_charge ({self.saturation_charge}) must be greater than "
                f"threshold_charge ({self.threshold_charge})"
            )
        if self.max_force * self.compliance_ratio >= 1.0:
            raise ValueError("max_force / (series_stiffness * contractile_length) must be < 1 (Eq. 6 denominator)")
        return self

    @property
    def rest_length(self) -> float:
        """L0 = L_c0 + L_s0 of Table 4 [m] (Eq. 8's muscle rest length)."""
        return self.contractile_length + self.series_length

    @property
    def rest_ratio(self) -> float:
        """a = L0 / L_c0 (Eq. 8) [1]."""
        return self.rest_length / self.contractile_length

    @property
    def compliance_ratio(self) -> float:
        """q = 1 / (L_c0 k_s) (Eq. 8) [1/N]."""
        return 1.0 / (self.contractile_length * self.series_stiffness)


class Fatigue(_Frozen):
    """Muscle fatigue: a fitness state mu per muscle scaling the available force (``docs/fatigue.md``).

    Riener-type (Riener & Veltink 1998; frequency factor of Riener, Quintern & Schmidt 1996), with the
    activation a = alpha g(f) of the delivered train (recruitment times the fused force-frequency gain)::

        dmu/dt = (mu_min - mu) a lambda(f) / T_fat + (1 - mu)(1 - a) / T_rec,
        lambda(f) = 1 - beta + beta (f / f_ref)^2

    The same parameters act on both muscle groups (each has its own state). ``relaxation_slowing``
    adds Ding et al. (2003)-type fatigue of the force model: the relaxation rate u_r is divided by
    1 + kappa (1 - mu)/(1 - mu_min), so a fatigued muscle relaxes more slowly (0: off).
    The table is optional; a subject without it, or with ``enabled = false`` (the shipped files), has
    the constant fitness of its muscles, as in the chapter's studies.
    """

    enabled: bool = Field(
        default=False,
        strict=True,
        description="simulate the fitness state in every run of this subject (a scenario may switch it on or off)",
    )
    min_fitness: float = _f("mu_min, fitness reached under sustained full activation", "1", ge=0, lt=1)
    fatigue_time: float = _f("T_fat, fatigue time constant at full activation and f = f_ref", "s", gt=0, le=1e4)
    recovery_time: float = _f("T_rec, recovery time constant at rest", "s", gt=0, le=1e5)
    frequency_weight: float = _f(
        "beta, frequency dependence of the fatigue rate, lambda(f) = 1 - beta + beta (f/f_ref)^2", "1", ge=0, le=1
    )
    reference_frequency: float = _f(
        "f_ref, stimulation frequency at which lambda = 1 (T_fat is given there)", "Hz", gt=0, le=200, default=33.0
    )
    relaxation_slowing: float = _f(
        "kappa, Ding-type slower relaxation: u_r / (1 + kappa (1 - mu)/(1 - mu_min)); 0 = off",
        "1",
        ge=0,
        le=20,
        default=0.0,
    )


class Subject(_Frozen):
    """All parameters of one subject; see ``docs/model.md`` for the equations."""

    name: str = Field(description="short name, used on the command line")
    description: str = Field(default="", description="free text")
    segment: Segment
    passive: Passive
    geometry: Geometry
    quadriceps: Muscle
    hamstrings: Muscle
    fatigue: Fatigue | None = Field(default=None, description="muscle fatigue (optional; docs/fatigue.md)")
    sources: dict[str, str] = Field(default_factory=dict, description="'table.field' -> source or reason")

    @model_validator(mode="after")
    def _sources_name_fields(self) -> Subject:
        for key in self.sources:
            part, _, field = key.partition(".")
            if part == "fatigue":
                if field not in Fatigue.model_fields:
                    raise ValueError(f"sources key '{key}' names no parameter of [fatigue]")
                continue
            sub = getattr(self, part, None) if part in _PARTS else None
            if sub is None or field not in type(sub).model_fields:
                raise ValueError(f"sources key '{key}' names no parameter (use 'table.field')")
        return self

    @property
    def fatigues(self) -> bool:
        """True when the plant simulates the fitness state (a ``[fatigue]`` table with ``enabled = true``)."""
        return self.fatigue is not None and self.fatigue.enabled

    def with_fatigue(self, on: bool | None) -> Subject:
        """A copy with fatigue switched on or off (``None``: unchanged).

        Switching it on needs a ``[fatigue]`` table: a subject without one is refused.

        >>> s = load_subject("paraplegic1")
        >>> s.fatigues, s.with_fatigue(True).fatigues
        (False, True)
        """
        if on is None or bool(on) == self.fatigues:
            return self
        if self.fatigue is None:
            if not on:
                return self
            raise ParameterError(
                f"subject '{self.name}' has no [fatigue] table: fatigue cannot be simulated "
                "(add one, e.g. from the shipped healthy or paraplegic1 files; docs/fatigue.md)"
            )
        return self.model_copy(update={"fatigue": self.fatigue.model_copy(update={"enabled": bool(on)})})

    @model_validator(mode="after")
    def _physically_consistent(self) -> Subject:
        seg = self.segment
        floor = INERTIA_FLOOR * seg.mass * seg.com_distance**2
        if seg.inertia < floor:
            refuse(
                ("segment", "inertia"),
                seg.inertia,
                f"{seg.inertia:g} kg m^2 is less than the inertia of the mass at the centre of mass "
                f"(m l^2 = {seg.mass:g} x {seg.com_distance:g}^2 = {seg.mass * seg.com_distance**2:.4g} kg m^2): "
                f"no rigid shank has that (allowed for this mass and com_distance: "
                f"{floor:.4g} <= inertia <= 5 kg m^2, i.e. at least {INERTIA_FLOOR:g} m l^2)",
            )
        for check in _PHYSICS_CHECKS:  # fesknee.model.consistency: rest angle, integrability
            check(self)
        return self

    def vector(self) -> np.ndarray:
        """Parameters as one flat vector, in the order of :data:`PARAM_NAMES`."""
        return np.array([getattr(getattr(self, p), f) for p, f in _split(PARAM_NAMES)], dtype=float)

    def replace(self, **changes: float) -> Subject:
        """A copy with some parameters changed, keyed ``'table.field'`` or a short alias.

        >>> s = load_subject("healthy")
        >>> s.replace(**{"segment.mass": 6.0}).segment.mass
        6.0
        """
        data = self.model_dump()
        for key, value in changes.items():
            if key.startswith("fatigue.") and key.partition(".")[2] in Fatigue.model_fields:
                if data.get("fatigue") is None:
                    raise ParameterError(f"subject '{self.name}' has no [fatigue] table: cannot set '{key}'")
                field = key.partition(".")[2]
                numeric = isinstance(value, (int, np.integer, np.floating)) and not isinstance(value, bool)
                data["fatigue"][field] = float(value) if numeric and field != "enabled" else value
                continue
            part, field = _resolve(key)
            data[part][field] = float(value) if isinstance(value, (int, np.integer, np.floating)) else value
        try:
            return Subject.model_validate(data)
        except ValidationError as exc:
            raise ParameterError(validation_message(f"subject '{self.name}'", Subject, exc)) from None

    def with_scaled(self, factors: dict[str, float]) -> Subject:
        """A copy with parameters multiplied by factors (``{'mass': 1.2}``)."""
        return self.replace(**{k: self.get(k) * v for k, v in factors.items()})

    def get(self, key: str) -> float:
        """One parameter by ``'table.field'`` or alias (``m``, ``com``, ``I``, ``F_v``, ``K_e``)."""
        if key in FATIGUE_NAMES:
            if self.fatigue is None:
                raise ParameterError(f"subject '{self.name}' has no [fatigue] table: no '{key}'")
            fatigue_value: float = getattr(self.fatigue, key.partition(".")[2])  # a number or ``enabled``
            return fatigue_value
        part, field = _resolve(key)
        value: float = getattr(getattr(self, part), field)  # every field of the parameter vector is a float
        return value


_PARTS = ("segment", "passive", "geometry", "quadriceps", "hamstrings")
_PART_MODELS: tuple[type[_Frozen], ...] = (Segment, Passive, Geometry, Muscle, Muscle)

PARAM_NAMES: tuple[str, ...] = tuple(
    f"{part}.{field}" for part, cls in zip(_PARTS, _PART_MODELS, strict=True) for field in cls.model_fields
)
"""Names of the flat parameter vector, ``'table.field'``."""

FATIGUE_NAMES: tuple[str, ...] = tuple(f"fatigue.{field}" for field in Fatigue.model_fields)
"""Names of the ``[fatigue]`` fields, ``'fatigue.field'`` (not in the parameter vector: the fitness
state they drive enters it through each muscle's ``fitness``)."""

ALIASES = {
    "I": "segment.inertia",
    "m": "segment.mass",
    "com": "segment.com_distance",
    "F_v": "passive.viscosity",
    "K_e": "passive.stiffness",
    "F0_q": "quadriceps.max_force",
    "F0_h": "hamstrings.max_force",
}


_MODELS: dict[str, type[BaseModel]] = dict(zip(_PARTS, (Segment, Passive, Geometry, Muscle, Muscle), strict=True))


def _split(names: Iterable[str]) -> list[list[str]]:
    return [n.split(".") for n in names]


def _resolve(key: str) -> tuple[str, str]:
    full = ALIASES.get(key, key)
    if full not in PARAM_NAMES:
        raise ParameterError(
            f"unknown parameter '{key}'; use one of {sorted(ALIASES)} or 'table.field' from {list(PARAM_NAMES)}"
        )
    part, field = full.split(".")
    return part, field


_CUSTOM_ERRORS = ("inconsistent_subject",)


def refuse(loc: tuple[str | int, ...], value: Any, message: str) -> NoReturn:
    """Raise a validation error located at ``loc`` (so the message names the field, ``message`` says why
    and gives the allowed range; the schema's static range is not appended)."""
    raise ValidationError.from_exception_data(
        "Subject",
        [InitErrorDetails(type=PydanticCustomError("inconsistent_subject", message), loc=loc, input=value)],
    )


_PHYSICS_CHECKS: list[Callable[[Subject], None]] = []


def register_physics_check(check: Callable[[Subject], None]) -> None:
    """Add ``check(subject)`` to what validates every :class:`Subject`; it raises a located error
    (:func:`refuse`) when the subject is not physics. :mod:`fesknee.model.consistency` registers the
    checks that need the model itself (this module sits below the model and cannot import it)."""
    if check not in _PHYSICS_CHECKS:
        _PHYSICS_CHECKS.append(check)


def _allowed(model: type[BaseModel], loc: tuple[str | int, ...]) -> str:
    """Human-readable allowed range of the field at ``loc``."""
    cls: Any = model
    field = None
    for part in loc:
        if not isinstance(part, str) or cls is None or part not in getattr(cls, "model_fields", {}):
            return ""
        field = cls.model_fields[part]
        ann = field.annotation
        cls = ann if isinstance(ann, type) and issubclass(ann, BaseModel) else None
    if field is None:
        return ""
    lo = hi = None
    lo_op = hi_op = ""
    for m in field.metadata:
        for name, op in (("gt", "<"), ("ge", "<=")):
            if getattr(m, name, None) is not None:
                lo, lo_op = getattr(m, name), op
        for name, op in (("lt", "<"), ("le", "<=")):
            if getattr(m, name, None) is not None:
                hi, hi_op = getattr(m, name), op
    unit = (field.json_schema_extra or {}).get("unit", "") if isinstance(field.json_schema_extra, dict) else ""
    if lo is None and hi is None:
        return ""
    text = f"{lo} {lo_op} value" if lo is not None else "value"
    if hi is not None:
        text += f" {hi_op} {hi}"
    return f"allowed: {text} {unit}".rstrip()


def validation_message(path: str | Path, model: type[BaseModel], err: ValidationError) -> str:
    """Turn a pydantic error into lines naming file, field and allowed range."""
    lines = []
    for e in err.errors():
        loc = tuple(e["loc"])
        field = ".".join(str(p) for p in loc) or "(top level)"
        kind = e["type"]
        if kind == "missing":
            msg = "missing field"
        elif kind == "extra_forbidden":
            msg = "unknown field"
        else:
            msg = e["msg"]
        allowed = _allowed(model, loc) if kind not in _CUSTOM_ERRORS else ""
        lines.append(f"{path}: field '{field}': {msg}" + (f" ({allowed})" if allowed else ""))
    return "\n".join(lines)


def load_toml_model(path: str | Path, model: type[_M]) -> _M:
    """Load and validate a TOML file against ``model``; raise :class:`ParameterError`."""
    path = Path(path)
    what = "subject" if model is Subject else "scenario" if model.__name__ == "Scenario" else "parameter"
    try:
        data = loads_toml(read_input_file(path, what=what).decode("utf-8"), source=str(path), what=what)
    except InputFileError as exc:
        raise ParameterError(str(exc)) from None
    except UnicodeDecodeError as exc:
        raise ParameterError(f"{path}: not valid TOML: {exc}") from None
    if model is Subject and isinstance(data.get("opensim"), dict):
        raise ParameterError(
            f"{path}: an OpenSim plant (an [opensim] table), not a fesknee subject: it can be the plant "
            "(--subject of simulate, compare, robustness, physiology, synth), not a controller's model "
            "(give --model-subject the subject 'fesknee identify opensim' fits to it)"
        )
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        raise ParameterError(validation_message(path, model, exc)) from None


def _subjects_dir() -> Traversable:
    return resources.files("fesknee") / "data" / "subjects"


def list_subjects() -> list[str]:
    """Names of the shipped subject files.

    >>> list_subjects()
    ['healthy', 'healthy-v0', 'paraplegic1', 'paraplegic1-v0', 'paraplegic2', 'paraplegic2-v0']
    """
    return sorted(p.name[:-5] for p in _subjects_dir().iterdir() if p.name.endswith(".toml"))


def resolve_data_file(name_or_file: str | Path, shipped: list[str], folder: Traversable, what: str) -> Path:
    """The file a ``--subject``/``--scenario`` argument names.

    A :class:`~pathlib.Path`, or text containing ``/`` or ending in ``.toml``, is a user's file.
    Other text is the name of a shipped file -- whatever exists in the working directory -- and
    an unknown name is refused, saying when a file of that name exists (give it as a path).
    """
    if isinstance(name_or_file, Path):
        return name_or_file
    text = str(name_or_file)
    if "/" in text or os.sep in text or text.lower().endswith(".toml"):
        p = Path(text)
        if not p.exists() and p.name.lower().endswith(".toml") and p.name[:-5] in shipped and "/" not in text:
            raise ParameterError(f"{text}: no such file (the shipped {what} is named '{p.name[:-5]}', without .toml)")
        return p
    if text in shipped:
        return Path(str(folder / f"{text}.toml"))
    hint = ""
    if os.path.lexists(text):
        hint = f"; '{text}' in the working directory is not read by its bare name: give it as a path, ./{text}"
    raise ParameterError(
        f"unknown {what} '{text}': use one of {', '.join(shipped)}, or a file given as a path "
        f"(containing '/' or ending in .toml){hint}"
    )


def subject_path(name_or_file: str | Path) -> Path:
    """Path of a shipped subject by name, or of a user's file given as a path (see :func:`resolve_data_file`).

    >>> subject_path("healthy").name
    'healthy.toml'
    >>> str(subject_path("./healthy"))
    'healthy'
    """
    return resolve_data_file(name_or_file, list_subjects(), _subjects_dir(), "subject")


def load_subject(name_or_file: str | Path) -> Subject:
    """Load a shipped subject (``'healthy'``, ``'paraplegic1'``, ``'paraplegic2'``) or a TOML file."""
    return load_toml_model(subject_path(name_or_file), Subject)


def subject_to_toml(subject: Subject) -> str:
    """The TOML text of ``subject`` (the format :func:`load_subject` reads)."""
    import tomli_w

    return tomli_w.dumps(subject.model_dump())


def save_subject(subject: Subject, path: str | Path) -> Path:
    """Write ``subject`` as TOML to ``path`` (validated again by reading it back)."""
    path = Path(path)
    text = subject_to_toml(subject)
    Subject.model_validate(tomllib.loads(text))
    path.write_text(text)
    return path


# --------------------------------------------------------------------------- files a user writes


def _field_types(annotation: Any) -> tuple[str, type[BaseModel] | None]:
    """(kind, nested model) of a field's annotation: 'table' or 'array of tables' with their model, else
    a plain kind ('number', 'text', 'one of ...', 'map')."""
    import typing

    origin, args = typing.get_origin(annotation), typing.get_args(annotation)
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return "table", annotation
    if origin is tuple and args and isinstance(args[0], type) and issubclass(args[0], BaseModel):
        return "array of tables", args[0]
    if origin is dict:
        return "table of name = value", None
    if origin is typing.Literal:
        return "one of " + ", ".join(f'"{a}"' for a in args), None
    if origin is typing.Annotated:
        return _field_types(args[0])
    if args:  # a union: describe its non-None members
        kinds = [_field_types(a) for a in args if a is not type(None)]
        models = [m for _, m in kinds if m is not None]
        return " or ".join(k for k, _ in kinds), (models[0] if models else None)
    if annotation in (float, int):
        return "number" if annotation is float else "integer", None
    if annotation is str:
        return "text", None
    return getattr(annotation, "__name__", str(annotation)), None


def schema_rows(model: type[BaseModel]) -> list[dict[str, Any]]:
    """One row per field of ``model``: ``field``, ``type``, ``meaning``, ``unit``, ``allowed`` (range) and
    ``default`` (``"required"`` without one), read from the schema itself (descriptions, bounds).

    >>> row = schema_rows(Segment)[0]
    >>> row["field"], row["unit"], row["allowed"], row["default"]
    ('inertia', 'kg m^2', '0 < value <= 5', 'required')
    """
    from pydantic_core import PydanticUndefined

    rows = []
    for name, info in model.model_fields.items():
        extra = info.json_schema_extra if isinstance(info.json_schema_extra, dict) else {}
        unit = str(extra.get("unit", ""))
        kind, nested = _field_types(info.annotation)
        allowed = str(extra.get("allowed", "")) or _allowed(model, (name,)).replace("allowed: ", "")
        allowed = allowed.removesuffix(f" {unit}") if unit else allowed
        if not allowed and kind.startswith("one of"):
            allowed, kind = kind.removeprefix("one of "), "text"
        if info.default is not PydanticUndefined:
            default = info.default
        elif info.default_factory is not None:  # (the schema's factories take no validated data)
            default = info.get_default(call_default_factory=True)
        else:
            default = "required"
        meaning = (info.description or "").rsplit(" [", 1)[0] if unit else (info.description or "")
        rows.append(
            {
                "field": name,
                "type": kind,
                "meaning": meaning,
                "unit": unit,
                "allowed": allowed,
                "default": default,
                "model": nested,
            }
        )
    return rows


def annotated_toml(obj: BaseModel, header: tuple[str, ...] = ()) -> str:
    """``obj`` as TOML that reads back as ``obj``, every value followed by a comment with its meaning, unit
    and allowed range (``fesknee subjects NAME --toml``). Tables of scalars and name = value maps only
    (subjects); ``None`` values are left out (their default applies)."""
    import tomli_w

    def value(v: Any) -> str:
        return tomli_w.dumps({"x": v}).split("=", 1)[1].strip()

    def scalars(o: BaseModel) -> list[str]:
        lines = []
        for row in schema_rows(type(o)):
            v = getattr(o, row["field"])
            if v is None or isinstance(v, (BaseModel, dict)):
                continue
            note = "; ".join(
                x
                for x in (
                    row["meaning"] + (f" [{row['unit']}]" if row["unit"] else ""),
                    f"allowed {row['allowed']}" if row["allowed"] else "",
                )
                if x
            )
            lines.append(f"{row['field']} = {value(v)}" + (f"  # {note}" if note else ""))
        return lines

    out = [f"# {h}" if h else "#" for h in header]
    out += scalars(obj)
    for name in type(obj).model_fields:
        v = getattr(obj, name)
        if isinstance(v, BaseModel):
            out += ["", f"[{name}]", *scalars(v)]
        elif isinstance(v, dict) and v:
            out += ["", tomli_w.dumps({name: v}).rstrip()]
    text = "\n".join(out) + "\n"
    if type(obj).model_validate(tomllib.loads(text)) != obj:  # pragma: no cover - a writer bug
        raise RuntimeError("the annotated TOML does not read back as the object it was written from")
    return text
