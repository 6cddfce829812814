"""Subject parameters (issue 2, item 6): the shipped files hold the chapter's Tables 1-4, every value has a
source, and each kind of bad file gives a ParameterError naming the file, the field and the allowed range."""

from __future__ import annotations

import copy
import math
import re
import tomllib

import numpy as np
import pydantic
import pytest
import tomli_w

from fesknee.model.params import (
    FATIGUE_NAMES,
    PARAM_NAMES,
    Geometry,
    Muscle,
    ParameterError,
    Passive,
    Segment,
    Subject,
    list_subjects,
    load_subject,
    save_subject,
    subject_path,
)

SUBJECTS = ("healthy", "paraplegic1", "paraplegic2")

# The chapter's tables, as printed (Table 1 is one subject's; the files use it for all three).
TABLE_1 = {"thigh_length": 0.3726, "pulley_radius": 0.0397, "quad_insertion": 0.0401, "ham_insertion": 0.0648}
TABLE_2 = {
    "healthy": (0.1682, 4.8852, 0.1946),
    "paraplegic1": (0.1536, 4.5830, 0.192),
    "paraplegic2": (0.2092, 5.6162, 0.2026),
}  # I [kg m^2], m [kg], l [m] (printed in cm)
TABLE_3 = {"healthy": (0.0838, 0.17), "paraplegic1": (0.0659, 0.1095), "paraplegic2": (0.0897, 0.0529)}
TABLE_4 = {"quadriceps": (1e4, 0.41, 0.08), "hamstrings": (1e4, 0.38, 0.10)}  # k_s, L_c0, L_s0


# ---------------------------------------------------------------- the shipped files


def test_shipped_subjects():
    assert list_subjects() == sorted([*SUBJECTS, *(f"{n}-v0" for n in SUBJECTS)])


@pytest.mark.parametrize("name", SUBJECTS)
def test_shipped_values_are_the_chapters_tables(subjects, name):
    s = subjects[name]
    for field, value in TABLE_1.items():
        assert getattr(s.geometry, field) == value
    assert (s.segment.inertia, s.segment.mass, s.segment.com_distance) == TABLE_2[name]
    assert (s.passive.viscosity, s.passive.stiffness) == TABLE_3[name]
    for part, (ks, lc0, ls0) in TABLE_4.items():
        m = getattr(s, part)
        assert (m.series_stiffness, m.contractile_length, m.series_length) == (ks, lc0, ls0)
    assert s.segment.gravity == pytest.approx(9.81, abs=0.01)


@pytest.mark.parametrize("name", SUBJECTS)
def test_every_parameter_has_a_source(subjects, name):
    s = subjects[name]
    data = tomllib.loads(subject_path(name).read_text())
    in_file = {
        f"{part}.{field}"
        for part, table in data.items()
        if isinstance(table, dict) and part != "sources"
        for field in table
    }
    assert in_file <= set(s.sources), sorted(in_file - set(s.sources))  # every value written has its source
    assert set(s.sources) <= set(PARAM_NAMES) | set(FATIGUE_NAMES)
    assert len(in_file) >= 37  # Tables 1-4 and every value the chapter lacks
    assert all(len(text.strip()) > 5 for text in s.sources.values())
    # what the chapter gives is attributed to its table; what it lacks says so
    for key in ("segment.mass", "passive.viscosity", "geometry.pulley_radius", "quadriceps.series_stiffness"):
        assert re.search(r"Table [1-4]", s.sources[key]), key
    for key in (
        "quadriceps.max_force",
        "hamstrings.max_stiffness",
        "quadriceps.contraction_rate",
        "quadriceps.threshold_charge",
        "passive.stop_stiffness",
        "segment.gravity",
    ):
        assert re.search(r"assumed|calibrated|not in the chapter", s.sources[key]), key


@pytest.mark.parametrize("cls", [Segment, Passive, Geometry, Muscle])
def test_every_field_documents_its_unit(cls):
    for name, info in cls.model_fields.items():
        assert re.search(r"\[[^\]]+\]$", info.description or ""), f"{cls.__name__}.{name}: {info.description!r}"
        assert info.json_schema_extra and info.json_schema_extra.get("unit"), name


def test_subject_is_frozen(healthy):
    with pytest.raises(pydantic.ValidationError):
        healthy.segment.mass = 1.0
    with pytest.raises(pydantic.ValidationError):
        healthy.name = "other"


def test_vector_follows_param_names(healthy):
    v = healthy.vector()
    assert v.shape == (len(PARAM_NAMES),)
    for i, name in enumerate(PARAM_NAMES):
        assert v[i] == healthy.get(name)


def test_replace_and_scaling(healthy):
    assert healthy.replace(m=6.0).segment.mass == 6.0
    assert healthy.with_scaled({"I": 1.2}).segment.inertia == pytest.approx(1.2 * 0.1682)
    assert healthy.segment.mass == 4.8852  # the original is untouched
    with pytest.raises(ParameterError, match="unknown parameter 'segment.mas'"):
        healthy.replace(**{"segment.mas": 1.0})
    with pytest.raises(ValueError):  # validated again (a pydantic ValidationError, not a ParameterError)
        healthy.replace(m=-1.0)


def test_save_and_load_round_trip(healthy, tmp_path):
    path = save_subject(healthy.replace(m=5.0), tmp_path / "heavier.toml")
    again = load_subject(path)
    assert again.segment.mass == 5.0
    np.testing.assert_array_equal(again.replace(m=healthy.segment.mass).vector(), healthy.vector())


def test_derived_muscle_constants(healthy):
    q = healthy.quadriceps
    assert q.rest_length == pytest.approx(0.49)
    assert q.rest_ratio == pytest.approx(0.49 / 0.41)  # a = L0 / L_c0 (Eq. 8)
    assert q.compliance_ratio == pytest.approx(1 / (0.41 * 1e4))  # q = 1 / (L_c0 k_s)


# ---------------------------------------------------------------- bad files


def _set(part, field, value):
    def mutate(d):
        (d[part] if part else d)[field] = value

    return mutate


def _del(part, field=None):
    def mutate(d):
        if field is None:
            del d[part]
        else:
            del d[part][field]

    return mutate


# (id, mutation of the healthy file's dict, substrings the message must contain)
BAD_FILES = [
    ("missing-field", _del("segment", "mass"), ["'segment.mass'", "missing field", "0 < value <= 50 kg"]),
    ("missing-table", _del("hamstrings"), ["'hamstrings'", "missing field"]),
    ("unknown-field", _set("segment", "mas", 4.9), ["'segment.mas'", "unknown field"]),
    ("unknown-table", _set(None, "extra", {"a": 1}), ["'extra'", "unknown field"]),
    ("wrong-type-string", _set("segment", "mass", "heavy"), ["'segment.mass'", "valid number"]),
    ("wrong-type-table", _set(None, "geometry", 3), ["'geometry'", "valid dictionary"]),
    ("wrong-type-name", _set(None, "name", 3), ["'name'", "valid string"]),
    ("negative-mass", _set("segment", "mass", -4.8852), ["'segment.mass'", "greater than 0", "0 < value <= 50 kg"]),
    ("zero-inertia", _set("segment", "inertia", 0.0), ["'segment.inertia'", "0 < value <= 5 kg m^2"]),
    ("nan-mass", _set("segment", "mass", math.nan), ["'segment.mass'", "0 < value <= 50 kg"]),
    ("inf-force", _set("quadriceps", "max_force", math.inf), ["'quadriceps.max_force'", "<= 10000.0 N"]),
    ("force-too-large", _set("quadriceps", "max_force", 2e4), ["'quadriceps.max_force'", "0 < value <= 10000.0 N"]),
    ("negative-viscosity", _set("passive", "viscosity", -0.1), ["'passive.viscosity'", "0 <= value <= 10 N m s/rad"]),
    (
        "stop-out-of-range",
        _set("passive", "flexion_stop_deg", 60.0),
        ["'passive.flexion_stop_deg'", "90 <= value <= 180 deg"],
    ),
    (
        "insertion-not-beyond-pulley",
        _set("geometry", "quad_insertion", 0.0397),
        ["'geometry'", "quad_insertion", "pulley_radius", "0.0397"],
    ),
    (
        "saturation-below-threshold",
        _set("hamstrings", "saturation_charge", 1.0),
        ["'hamstrings'", "saturation_charge", "threshold_charge"],
    ),
    ("eq6-denominator", _set("quadriceps", "series_stiffness", 2000.0), ["'quadriceps'", "series_stiffness", "< 1"]),
    ("bad-sources-field", lambda d: d["sources"].update({"segment.weight": "x"}), ["sources key 'segment.weight'"]),
    ("bad-sources-table", lambda d: d["sources"].update({"muscle": "x"}), ["sources key 'muscle'"]),
]


@pytest.mark.parametrize("mutate,expected", [b[1:] for b in BAD_FILES], ids=[b[0] for b in BAD_FILES])
def test_bad_file_gives_a_parameter_error_naming_file_field_and_range(healthy_toml, tmp_path, mutate, expected):
    data = copy.deepcopy(tomllib.loads(healthy_toml))
    mutate(data)
    path = tmp_path / "bad_subject.toml"
    path.write_text(tomli_w.dumps(data))
    with pytest.raises(ParameterError) as info:
        load_subject(path)
    msg = str(info.value)
    assert msg.startswith(f"{path}: "), msg
    for part in expected:
        assert part in msg, f"{part!r} not in {msg!r}"
    assert "Traceback" not in msg and "pydantic.dev" not in msg  # no library noise for the user
    assert info.value.__cause__ is None and info.value.__suppress_context__


def test_several_errors_are_all_reported_one_per_line(healthy_toml, tmp_path):
    data = tomllib.loads(healthy_toml)
    data["segment"]["mass"] = -1.0
    del data["passive"]["viscosity"]
    data["geometry"]["thigh"] = 0.4
    path = tmp_path / "three.toml"
    path.write_text(tomli_w.dumps(data))
    with pytest.raises(ParameterError) as info:
        load_subject(path)
    lines = str(info.value).splitlines()
    assert len(lines) == 3 and all(line.startswith(f"{path}: field '") for line in lines)
    assert {"'segment.mass'", "'passive.viscosity'", "'geometry.thigh'"} == {
        re.search(r"'[^']+'", line).group(0) for line in lines
    }


@pytest.mark.parametrize("text", ["this is = = not toml", "[segment\nmass = 1", "mass = 4.8852\nmass = 5.0"])
def test_not_toml(tmp_path, text):
    path = tmp_path / "garbage.toml"
    path.write_text(text)
    with pytest.raises(ParameterError, match=rf"^{re.escape(str(path))}: not valid TOML"):
        load_subject(path)


def test_not_utf8(tmp_path):
    path = tmp_path / "binary.toml"
    path.write_bytes(b"\xff\xfe\x00name = 1")
    with pytest.raises(ParameterError, match="not valid TOML"):
        load_subject(path)


def test_missing_file_and_unknown_name(tmp_path):
    with pytest.raises(ParameterError, match=r"nowhere\.toml: no such file"):
        load_subject(tmp_path / "nowhere.toml")
    with pytest.raises(ParameterError, match="unknown subject 'nobody': use one of healthy, healthy-v0, paraplegic1"):
        load_subject("nobody")


def test_a_valid_edited_file_loads(healthy_toml, tmp_path):
    path = tmp_path / "mine.toml"
    path.write_text(healthy_toml.replace("mass = 4.8852", "mass = 5.5"))
    assert load_subject(path).segment.mass == 5.5
    assert subject_path(path) == path


@pytest.mark.parametrize("value", [True, "4.9"], ids=["bool", "quoted-number"])
def test_wrong_toml_type_for_a_number_is_rejected(healthy_toml, tmp_path, value):
    data = tomllib.loads(healthy_toml)
    data["segment"]["mass"] = value
    path = tmp_path / "typed.toml"
    path.write_text(tomli_w.dumps(data))
    with pytest.raises(ParameterError, match="'segment.mass'"):
        load_subject(path)


def test_subject_model_validation_directly(healthy):
    data = healthy.model_dump()
    data["segment"]["mass"] = 0.0
    with pytest.raises(pydantic.ValidationError):
        Subject.model_validate(data)
