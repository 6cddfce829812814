"""The physiology card (issue 12.1-12.2): what it measures is what the model does, every shipped subject is
inside its literature bands, and the command refuses bad input with exit 2 and writes nothing.

Expected values are recomputed here from the subject files and the chapter's geometry (Eq. 1, 2, 4),
not read back from the card.
"""

from __future__ import annotations

import json
import math
import tomllib
from importlib import resources

import numpy as np
import pytest
from typer.testing import CliRunner

from fesknee.cli.app import app
from fesknee.model.params import ParameterError, load_subject, subject_path
from fesknee.model.stimulation import Stim
from fesknee.simulation.plant import simulate_clamped
from fesknee.studies.physiology import (
    CARD_KEYS,
    PROTOCOL,
    Measurement,
    card_rows,
    load_bands,
    measure,
    physiology_card,
    physiology_report,
    write_card,
)

SUBJECTS = ("healthy", "paraplegic1", "paraplegic2")


@pytest.fixture(scope="module")
def cards():
    return {n: measure(load_subject(n)) for n in (*SUBJECTS, "healthy-v0")}


def file_values(name, part):
    return tomllib.loads(subject_path(name).read_text())[part]


def geometry(name):
    return tomllib.loads(subject_path(name).read_text())["geometry"]


def quad_length(theta, g):
    """Eq. 1, written out."""
    L0, r, Liq = g["thigh_length"], g["pulley_radius"], g["quad_insertion"]
    return math.sqrt(L0**2 - r**2) + r * theta + math.sqrt(Liq**2 - r**2)


def ham_moment_arm(theta, g):
    """Eq. 4 with Eq. 2, written out."""
    L0, Lii = g["thigh_length"], g["ham_insertion"]
    return L0 * Lii * math.sin(theta) / math.sqrt(L0**2 + Lii**2 + 2 * L0 * Lii * math.cos(theta))


# ---------------------------------------------------------------- issue 12.2: every property inside its band


@pytest.mark.parametrize("name", SUBJECTS)
def test_every_property_of_the_shipped_subjects_is_inside_its_band(cards, name):
    rows = card_rows(cards[name])
    assert len(rows) == 16 and {r.key for r in rows} == set(load_bands().bands)
    out = [(r.label, r.value, (r.low, r.high)) for r in rows if not r.inside]
    assert not out, out
    assert rows[0].population == ("able_bodied" if name == "healthy" else "sci")


def test_the_v0_muscle_is_outside_the_bands_the_issue_lists(cards):
    """The same table catches fesknee 0.1's muscle: twitch at the window's end, no force-velocity, H:Q 1.3."""
    out = {r.key for r in card_rows(cards["healthy-v0"]) if not r.inside}
    assert {
        "twitch_time_to_peak_ms",
        "twitch_half_relaxation_ms",
        "peak_torque_angle_q_deg",
        "torque_ratio_q_0_to_peak",
        "torque_velocity_q.172",
        "hq_ratio",
    } <= out


# ---------------------------------------------------------------- the card measures the model


def test_v0_twitch_peaks_at_the_end_of_the_box_and_relaxes_at_u_r(cards):
    q = file_values("healthy-v0", "quadriceps")
    c = cards["healthy-v0"].card
    assert c["twitch_time_to_peak_ms"] == pytest.approx(1e3 * q["contraction_window"], abs=0.5)
    # after the window F decays at -u_r (slowed a little by the series spring): half-life ln 2 / u_r
    assert c["twitch_half_relaxation_ms"] == pytest.approx(1e3 * math.log(2) / q["relaxation_rate"], rel=0.05)


def test_v0_fuses_at_one_over_the_window_and_gives_r_F0(cards):
    q, g = file_values("healthy-v0", "quadriceps"), geometry("healthy-v0")
    c = cards["healthy-v0"].card
    assert 1.0 / q["contraction_window"] == 50.0
    for f in ("50", "60", "80", "100"):
        assert c["force_frequency"][f] == pytest.approx(1.0, abs=1e-6)
    # fused, fully recruited, at the rest length (force-length 1): r F0 (Eq. 5's quadriceps torque)
    assert c["max_torque_q_Nm"] == pytest.approx(g["pulley_radius"] * q["max_force"], rel=1e-3)


def test_v0_hq_ratio_is_the_hamstrings_moment_arm_times_F0h_over_r_F0q(cards):
    q, h = file_values("healthy-v0", "quadriceps"), file_values("healthy-v0", "hamstrings")
    g = geometry("healthy-v0")
    L0h = math.sqrt(g["thigh_length"] ** 2 + g["ham_insertion"] ** 2)  # Eq. 2 at 90 deg

    def ham_torque(deg):
        th = math.radians(deg)
        Lh = math.sqrt(
            g["thigh_length"] ** 2 + g["ham_insertion"] ** 2 + 2 * g["thigh_length"] * g["ham_insertion"] * math.cos(th)
        )
        fl = math.exp(-((((Lh / L0h) - 1) / h["force_length_width"]) ** 2))
        return ham_moment_arm(th, g) * h["max_force"] * fl

    best = max(ham_torque(a) for a in np.arange(0, 130.01, 0.1))
    assert cards["healthy-v0"].card["hq_ratio"] == pytest.approx(best / (g["pulley_radius"] * q["max_force"]), rel=2e-3)


@pytest.mark.parametrize("name", SUBJECTS)
def test_torque_angle_peaks_at_the_optimal_angle_and_halves_at_extension(cards, name):
    q, g = file_values(name, "quadriceps"), geometry(name)
    card, extra = cards[name].card, cards[name].extra
    assert card["peak_torque_angle_q_deg"] == pytest.approx(q["optimal_angle_deg"], abs=0.3)
    opt = math.radians(q["optimal_angle_deg"])
    expected = math.exp(-((((quad_length(0.0, g) / quad_length(opt, g)) - 1) / q["force_length_width"]) ** 2))
    # the pulsed mean force is not exactly proportional to alpha f_l (the series spring's q F in Eq. 6): 2.5 %
    assert extra["torque_ratio_q_0_to_peak"] == pytest.approx(expected, rel=0.025)
    assert set(card["torque_angle_q"]) == {f"{a:g}" for a in PROTOCOL.angles_deg}


@pytest.mark.parametrize("name", SUBJECTS)
def test_torque_velocity_follows_hills_law_of_the_muscle_strain_rate(cards, name):
    q, g = file_values(name, "quadriceps"), geometry(name)
    L0q = quad_length(math.pi / 2, g)
    tv = cards[name].card["torque_velocity_q"]
    assert tv["0"] == 1.0
    vals = [tv[f"{v:g}"] for v in PROTOCOL.velocities_deg_s]
    assert all(b < a for a, b in zip(vals, vals[1:], strict=False))  # slower shortening, more force
    for v in (90.0, 172.0, 300.0):
        x = g["pulley_radius"] * math.radians(v) / L0q * q["force_velocity_slope"] / (1 + q["force_velocity_curvature"])
        hill = (1 - x) / (1 + q["force_velocity_curvature"] * x)
        assert tv[f"{v:g}"] <= hill + 0.005
        if v <= 180.0:  # the Bestel-Sorine element takes off a little more (its own strain-rate terms)
            assert tv[f"{v:g}"] > hill - 0.04
        # (faster, the force is still building when the knee reaches the measured angle: 75 deg of approach)


@pytest.mark.parametrize("name", ["healthy", "healthy-v0"])
def test_recruitment_points_are_weiss_law_at_300_us(cards, name):
    q = file_values(name, "quadriceps")
    grow = 1 + 300.0 * q["inverse_chronaxie"] / 1000  # threshold and saturation charges at 300 us

    def current_at(x):
        return (q["threshold_charge"] + x * (q["saturation_charge"] - q["threshold_charge"])) * grow * 1000 / 300.0

    lam = q["recruitment_smoothness"]
    xs = np.linspace(0, 1, 100001)
    shape = (1 - lam) * xs + lam * (3 * xs**2 - 2 * xs**3)
    x_of = {a: xs[np.argmin(np.abs(shape - a))] for a in (0.01, 0.5, 0.95)}
    e = cards[name].extra
    # 5 mA grid, interpolated; the plateau is within 1 % of proportional to alpha (the series spring)
    assert e["recruitment_half_mA"] == pytest.approx(current_at(x_of[0.5]), abs=1.0)
    assert e["recruitment_threshold_mA"] == pytest.approx(current_at(x_of[0.01]), abs=1.5)
    assert e["recruitment_saturation_mA"] == pytest.approx(current_at(x_of[0.95]), abs=1.5)


@pytest.mark.parametrize("name", SUBJECTS)
def test_force_frequency_rises_with_frequency_and_the_tetanus_is_slower_than_the_twitch(cards, name):
    c = cards[name].card
    ff = [c["force_frequency"][f"{f:g}"] for f in PROTOCOL.frequencies_hz]
    assert all(b > a for a, b in zip(ff, ff[1:], strict=False)) and ff[-1] == 1.0
    assert c["tetanic_rise_ms"] > c["twitch_time_to_peak_ms"]


@pytest.mark.slow  # four card measurements, 30 s of CPU; the default profile checks the card's values
def test_the_card_follows_the_parameters_it_measures():
    """Change one parameter, the property it governs moves the right way (the card is not a constant)."""
    s = load_subject("healthy")
    base = measure(s)
    faster = measure(s.replace(**{"quadriceps.activation_decay": 0.5 * s.quadriceps.activation_decay}))
    assert faster.card["twitch_half_relaxation_ms"] < 0.8 * base.card["twitch_half_relaxation_ms"]
    shifted = measure(s.replace(**{"quadriceps.optimal_angle_deg": 70.0}))
    assert shifted.card["peak_torque_angle_q_deg"] == pytest.approx(70.0, abs=0.3)
    weak = measure(s.replace(**{"hamstrings.max_force": 170.0}))
    assert weak.card["hq_ratio"] == pytest.approx(0.5 * base.card["hq_ratio"], rel=0.01)


def test_clamped_response_is_the_full_models_muscles_at_a_fixed_knee():
    """simulate_clamped against an independent DOP853 integration of Eq. 10's muscle rows, theta held."""
    from scipy.integrate import solve_ivp

    from fesknee.model.knee import full_rhs
    from fesknee.simulation.plant import muscle_timing, step_schedule

    s = load_subject("healthy")
    th = np.radians(70.0)
    r = simulate_clamped(s, (Stim(80.0, 300.0, 30.0), Stim()), 0.3, th)
    assert np.all(r.theta == th) and r.force[:, 1].max() == 0.0
    alpha, timing, x = r.alpha[0], (muscle_timing(s.quadriceps),) * 2, np.zeros(4)
    steps = []
    for k in range(300):  # the same 1 ms intervals (the activation is sampled per step of each interval)
        last = -np.inf if k == 0 else -((k * 1e-3) % (1 / 30.0))
        sch = step_schedule(1e-3, (last, -np.inf), (1 / 30.0, None), timing, 2e-3)
        steps += list(zip(sch.h, sch.u_ch, sch.source, strict=True))
    for h, (u_q, u_h), (src_q, _) in steps:
        u = [u_q, alpha if src_q else 0.0, u_h, 0.0, 0.0]
        sol = solve_ivp(
            lambda t, z, u=u: full_rhs(0, [*z, th, 0.0], u, s)[:4], (0, h), x, method="DOP853", rtol=1e-10, atol=1e-8
        )
        x = sol.y[:, -1]
    assert r.force[-1, 0] == pytest.approx(x[2], rel=1e-6)
    assert r.torque[-1, 0] == pytest.approx(s.geometry.pulley_radius * x[2], rel=1e-6)
    moving = simulate_clamped(s, (Stim(80.0, 300.0, 30.0), Stim()), 0.3, th, omega=-1.0, move_start=0.1)
    np.testing.assert_allclose(moving.theta, th - np.fmax(moving.time - 0.1, 0.0), atol=1e-12)


# ---------------------------------------------------------------- outputs


def test_physiology_json_has_exactly_the_issues_keys(tmp_path):
    out = tmp_path / "card"
    r = CliRunner().invoke(app, ["physiology", "healthy", "--out", str(out)])
    assert r.exit_code == 0, r.output
    card = json.loads((out / "physiology.json").read_text())
    assert tuple(card) == CARD_KEYS
    assert all(math.isfinite(v) for k, v in card.items() if not isinstance(v, dict))
    assert {f"{f:g}" for f in PROTOCOL.frequencies_hz} == set(card["force_frequency"])
    table = (out / "physiology_table.csv").read_text().splitlines()
    assert len(table) == 17 and all(",in," in line for line in table[1:])
    assert {p.name for p in out.glob("*.png")} == {
        "fatigue.png",
        "twitch_tetanus.png",
        "force_frequency.png",
        "torque_angle.png",
        "torque_velocity.png",
        "recruitment.png",
    }
    assert "16 of 16 properties inside their band" in r.output


def test_physiology_card_function_gives_the_same_dictionary(cards):
    card = physiology_card(load_subject("healthy"))
    assert tuple(card) == CARD_KEYS
    assert card == {k: cards["healthy"].card[k] for k in CARD_KEYS}  # deterministic


def test_report_function_returns_figures_and_rows():
    figs, rows = physiology_report(load_subject("paraplegic2"), population="able_bodied")
    assert len(figs) == 6 and all(hasattr(f, "savefig") for f in figs.values())
    assert "fatigue" in figs  # the fatigue curve: paraplegic2 has a [fatigue] table (docs/fatigue.md)
    assert len(rows) == 16 and {r.population for r in rows} == {"able_bodied"}
    # SCI muscle judged against able-bodied bands: its faster twitch is out of band
    assert not next(r for r in rows if r.key == "twitch_time_to_peak_ms").inside


def test_a_non_finite_card_is_refused_and_nothing_written(cards, tmp_path):
    m = cards["healthy"]
    bad = Measurement(m.subject, {**m.card, "hq_ratio": math.nan}, m.extra, m.curves)
    with pytest.raises(ValueError, match="hq_ratio"):
        write_card(bad, card_rows(m), tmp_path)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(
    "args,message",
    [
        (["physiology", "nobody"], "unknown subject"),
        (["physiology", "healthy", "--population", "martian"], "population"),
    ],
)
def test_bad_input_exits_2_and_writes_nothing(tmp_path, args, message):
    out = tmp_path / "card"
    r = CliRunner().invoke(app, [*args, "--out", str(out)])
    assert r.exit_code == 2 and isinstance(r.exception, SystemExit)
    assert message in r.output and not out.exists()


def test_out_naming_a_file_exits_2_before_measuring(tmp_path):
    f = tmp_path / "card"
    f.write_text("mine")
    r = CliRunner().invoke(app, ["physiology", "healthy", "--out", str(f)])
    assert r.exit_code == 2 and isinstance(r.exception, SystemExit) and "card" in r.output
    assert f.read_text() == "mine"


def test_bands_file_is_validated(tmp_path):
    import tomli_w

    shipped = resources.files("fesknee") / "data" / "physiology_bands.toml"
    data = tomllib.loads(shipped.read_text())
    data["bands"]["hq_ratio"]["sci"] = [0.7, 0.45]
    path = tmp_path / "bands.toml"
    path.write_text(tomli_w.dumps(data))
    with pytest.raises(ParameterError, match=r"bands\.toml.*hq_ratio.*low < high"):
        load_bands(path)
    with pytest.raises(ParameterError, match=r"bands\.toml.*hq_ratio.*low < high"):
        load_bands(str(path))  # a path as text, as the docstring's "path" allows (was an AttributeError)
    bands = load_bands()
    assert all(b.source for b in bands.bands.values())
    assert bands.population_of(load_subject("paraplegic1")) == "sci"


@pytest.mark.slow
def test_calibrate_timing_moves_the_timing_into_its_bands():
    """A few Nelder-Mead steps from fesknee 0.1's box already improve the smallest margin (pytest -m slow)."""
    from fesknee.studies.physiology import calibrate_timing

    v0 = load_subject("healthy-v0")
    bands = load_bands()
    start = (0.02, 0.01, 1.0, 20.0, 5.0)
    keys = ("twitch_time_to_peak_ms", "twitch_half_relaxation_ms", "tetanic_rise_ms")

    def worst(vals):
        return min(min(vals[k] - lo, hi - vals[k]) / (hi - lo) for k in keys for lo, hi in [bands.bands[k].able_bodied])

    _, before = calibrate_timing(v0, "able_bodied", start=start, max_evaluations=1)
    best, after = calibrate_timing(v0, "able_bodied", start=start, max_evaluations=40)
    assert worst(after) > worst(before)
    assert set(best) == {
        "contraction_window",
        "activation_decay",
        "activation_saturation",
        "contraction_rate",
        "relaxation_rate",
    }
