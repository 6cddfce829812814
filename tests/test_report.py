"""The report: every study present, self-contained, opened in headless Chromium without console errors;
each claim's verdict with its reason and doc section; the chain each study ran on; the robustness,
physiology and pole-placement parts."""

from __future__ import annotations

import functools
import html
import json
import re
import shutil
import subprocess
import tempfile
import unicodedata
from pathlib import Path

import pytest

import fesknee.simulation.simulate as simulate_module
from fesknee.control.registry import make_controller
from fesknee.model.params import load_subject
from fesknee.studies.report import base, page
from fesknee.studies.report.base import DOCS
from fesknee.studies.report.build import MARKER, STEPS, build_report
from fesknee.studies.report.page import REPOSITORY

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    # no name resolution at all: a headless Chromium otherwise asks DNS for its update and account hosts
    "--host-resolver-rules=MAP * ~NOTFOUND , EXCLUDE 127.0.0.1",
    "--disable-domain-reliability",
    "--no-pings",
    "--disable-component-update",
    "--disable-sync",
]
EXPECTED_FIGURES = {
    "pendulum",
    "fig4-pendulum-id",
    "fig4-geometry",
    "fig8",
    "fig9",
    "fig11",
    "fig12",
    "fig13",
    "fig14",
    "fig15",
    "fig16",
}
"""The plotly figures of the chapter's studies."""

CLOSED_LOOP_SECTIONS = ("hosm", "mpc", "fig14", "fig15", "fig16", "sweeps")


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    """The report without the two parts that re-run or add long studies (tested on their own below), with
    every chain the loop was asked for recorded (as the loop applies it, defaults included)."""
    out = tmp_path_factory.mktemp("r") / "report"
    chains = []
    real = simulate_module.chain_of  # every run, a study's or a sweep's, is chained here once

    @functools.wraps(real)
    def spy(desc):
        chains.append(desc.safety)
        return real(desc)

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(simulate_module, "chain_of", spy)
        index = build_report(
            out,
            load_subject("healthy"),
            sweep_n=2,
            progress=False,
            workers=1,
            only=[s for s in STEPS if s not in ("calibration", "fatigue")],
        )
    return out, index, chains


def _section(page: str, key: str) -> str:
    m = re.search(rf"<section id='{key}'>(.*?)</section>", page, re.S)
    assert m, f"no section {key}"
    return m.group(1)


def _tables(fragment: str) -> list[tuple[str, list[str], list[list[str]]]]:
    """(caption, header, rows) of each <table> in an HTML fragment, cells as text."""
    out = []
    for t in re.findall(r"<table[^>]*>(.*?)</table>", fragment, re.S):
        cap = re.search(r"<caption>(.*?)</caption>", t, re.S)
        rows = re.findall(r"<tr[^>]*>(.*?)</tr>", t, re.S)
        cells = [
            [html.unescape(re.sub(r"<[^>]+>", "", c)) for c in re.findall(r"<t[dh][^>]*>(.*?)</t[dh]>", r, re.S)]
            for r in rows
        ]
        out.append((html.unescape(cap.group(1)) if cap else "", cells[0], cells[1:]))
    return out


def slug(heading: str) -> str:
    """GitHub's anchor of a Markdown heading: lower case, punctuation dropped, spaces to hyphens."""
    keep = "".join(ch for ch in heading.strip().lower() if ch in " -_" or unicodedata.category(ch)[0] in "LNM")
    return keep.replace(" ", "-")


def _anchors(md: Path) -> set[str]:
    text = re.sub(r"```.*?```", "", md.read_text(), flags=re.S)
    return {slug(re.sub(r"^#+\s*", "", line)) for line in text.splitlines() if re.match(r"^#{1,6}\s", line)}


def test_slug_is_githubs():
    assert slug("5. The chapter's claims against these figures") == "5-the-chapters-claims-against-these-figures"
    assert slug("3. Pole placement (`pp`, `pp-classic`)") == "3-pole-placement-pp-pp-classic"
    assert slug("Force–length (Eq. 12)") == "forcelength-eq-12"


def test_every_figure_is_written_static_and_interactive(report):
    out, index, _ = report
    page = index.read_text()
    keys = set(re.findall(r"data-figure='([^']+)'", page))
    assert keys >= EXPECTED_FIGURES, EXPECTED_FIGURES - keys
    assert {"sweep-mpc-q", "sweep-pp-classic"} <= keys
    assert any(k.startswith("physiology-") for k in keys)
    for k in keys:
        assert (out / "figures" / f"{k}.png").stat().st_size > 1000
        assert (out / "figures" / f"{k}.svg").read_text().lstrip().startswith("<?xml")


def test_page_is_self_contained(report):
    _, index, _ = report
    page = index.read_text()
    assert not re.search(r"<script[^>]+src=", page), "scripts must be embedded"
    assert not re.search(r"<link[^>]+href=['\"]https?:", page)
    assert not re.search(r"<img[^>]+src=['\"](?!data:)", page), "images must be embedded"
    assert "Plotly" in page


def test_claims_table_is_measured_and_numbered(report):
    out, index, _ = report
    claims = json.loads((out / "claims.json").read_text())
    assert len(claims) >= 25
    assert all(c["measured"] and c["verdict"] in ("holds", "does not hold", "not assessed") for c in claims)
    ids = [c["id"] for c in claims]
    assert len(set(ids)) == len(ids) and all(re.fullmatch(r"C[1-7](\.\d+[ab]?)?", i) for i in ids), ids
    table = re.search(r"<table id='claims'>(.*?)</table>", index.read_text(), re.S).group(1)
    assert re.findall(r"data-claim='([^']+)'", table) == sorted(
        ids, key=lambda i: page.claim_order(base.Claim("", "", "", "", True, i))
    )
    md = (out / "claims.md").read_text().splitlines()
    assert len(md) == 2 + len(claims) and all(f"| {i} |" in "\n".join(md) for i in ids)
    # each verdict names the chain it was measured on: the closed-loop claims the raw chain, as their sections
    assert md[0].split(" | ")[3] == "chain"
    chain = {c["id"]: c["chain"] for c in claims}
    assert {chain[i] for i in ids if i.startswith(("C4", "C5", "C6", "C7"))} == {"envelope"}
    assert all(chain[i] for i in ids)
    for c in claims:
        row = re.search(rf"<tr[^>]*data-claim='{re.escape(c['id'])}'>(.*?)</tr>", table, re.S).group(1)
        assert f"<td>{base.CHAIN_LABEL[c['chain']]}</td>" in row


def test_every_claim_that_fails_gives_a_reason_with_numbers_and_an_existing_doc_section(report):
    out, index, _ = report
    claims = json.loads((out / "claims.json").read_text())
    failing = [c for c in claims if c["verdict"] != "holds"]
    assert failing, "the chapter's PP claims do not hold on this model: the table must say so"
    table = re.search(r"<table id='claims'>(.*?)</table>", index.read_text(), re.S).group(1)
    for c in failing:
        assert re.search(r"\d", c["reason"]), f"{c['id']}: a reason gives its numbers: {c['reason']!r}"
        path, _, anchor = c["doc"].partition("#")
        assert (REPOSITORY / path).is_file(), c["doc"]
        if anchor:
            assert anchor in _anchors(REPOSITORY / path), f"{c['id']}: no heading '{anchor}' in {path}"
        row = re.search(rf"<tr[^>]*data-claim='{re.escape(c['id'])}'>(.*?)</tr>", table, re.S).group(1)
        assert html.escape(c["reason"], quote=True)[:40] in row and html.escape(c["doc"]) in row
        href = re.search(r"<a href='([^']+)'>", row).group(1)
        assert (index.parent / href.partition("#")[0]).resolve() == (REPOSITORY / path).resolve()
    for c in claims:
        if c["verdict"] == "holds":
            row = re.search(rf"<tr[^>]*data-claim='{re.escape(c['id'])}'>(.*?)</tr>", table, re.S).group(1)
            assert row.endswith("<td class='why'></td>"), f"{c['id']} holds: no reason shown"


def test_every_doc_section_the_report_links_exists():
    for key, doc in DOCS.items():
        path, _, anchor = doc.partition("#")
        assert (REPOSITORY / path).is_file(), (key, doc)
        if anchor:
            assert anchor in _anchors(REPOSITORY / path), (key, doc)


def test_closed_loop_studies_and_sweeps_run_on_the_raw_chain_and_say_so(report):
    """Every study's verdict on the raw chain; the supervised runs are C6's figures beside them (4 controllers
    on extension-45), named as such in its rows."""
    out, index, chains = report
    assert len(chains) >= 20, "the spy saw the loop"
    assert set(chains) == {"envelope", "supervised"} and chains.count("supervised") == 4, chains
    claims = {c["id"]: c for c in json.loads((out / "claims.json").read_text())}
    for cid in ("C6.1a", "C6.1b", "C6.2a", "C6.2b", "C6.3", "C6.4"):
        assert "; supervised chain: " in claims[cid]["measured"] and claims[cid]["chain"] == "envelope", cid
    page = index.read_text()
    for key in CLOSED_LOOP_SECTIONS:
        assert "Chain: raw chain (safety=&quot;envelope&quot;" in _section(page, key), key
    assert "Chain: open loop" in _section(page, "fig11") and "Chain: no stimulation" in _section(page, "pendulum")


def test_robustness_section_shows_success_over_valid_plants_and_failure_causes(report):
    out, index, _ = report
    caption, head, rows = _tables(_section(index.read_text(), "sweeps"))[0]
    assert "success rate (valid plants)" in head and "failed: not_settled" in head
    assert {r[0] for r in rows} == {"mpc-q", "hosm", "pp-q", "pp-classic", "pid"}
    for r in rows:
        cells = dict(zip(head, r, strict=True))
        summary = json.loads((out / "sweeps" / r[0] / "summary.json").read_text())
        assert int(cells["runs"]) == summary["runs"] == 2
        assert cells["success rate (valid plants)"] == f"{100 * summary['success_rate_valid_plants']:.1f} %"
        causes = {k[len("failed: ") :]: int(v) for k, v in cells.items() if k.startswith("failed: ")}
        assert causes == summary["failures"]["by_cause"]
        assert sum(causes.values()) == int(cells["runs"]) - int(cells["successes"])
    # pp-classic keeps the offset of its one linearisation at 45 deg: at 60 deg it never enters the band
    pp_classic = dict(zip(head, next(r for r in rows if r[0] == "pp-classic"), strict=True))
    assert pp_classic["successes"] == "0" and pp_classic["failed: not_settled"] == "2"


def test_physiology_section_has_the_card_with_bands_sources_and_verdicts(report):
    _, index, _ = report
    section = _section(index.read_text(), "physiology")
    caption, head, rows = _tables(section)[0]
    assert head == ["property", "value", "unit", "band", "population", "in/out", "source"]
    assert len(rows) >= 10
    for r in rows:
        low, high = map(float, re.fullmatch(r"\[(.+), (.+)\]", r[3]).groups())
        inside = r[1] != "not reached" and low <= float(r[1]) <= high
        # the value is printed to 3 digits: a value on the band's edge may round across it
        if r[1] != "not reached" and min(abs(float(r[1]) - low), abs(float(r[1]) - high)) > 0.005 * abs(float(r[1])):
            assert r[5] == ("in" if inside else "OUT"), r
        assert r[6] and r[6] != "—", r
    n_in = sum(r[5] == "in" for r in rows)
    assert f"{n_in} of {len(rows)} properties inside their band" in caption
    assert "<img alt=" in section


def test_c6_and_c7_judge_pp_classic_beside_pp_and_state_the_poles(report):
    out, index, _ = report
    claims = {c["id"]: c for c in json.loads((out / "claims.json").read_text())}
    for cid in ("C6.1", "C6.2", "C7.2"):
        assert claims[f"{cid}a"]["claim"].endswith("— pp-q") and claims[f"{cid}b"]["claim"].endswith("— pp-classic")
    section = _section(index.read_text(), "fig15")
    _, head, rows = _tables(section)[0]
    by_name = {r[0]: dict(zip(head, r, strict=True)) for r in rows}
    healthy = load_subject("healthy")
    for name in ("pp-q", "pp-classic"):
        cfg = make_controller(name, healthy).config
        stated = by_name[name]["poles [1/s]"]
        for p in cfg.poles:
            assert f"{complex(p).real:g}" in stated and f"{abs(complex(p).imag):g}" in stated, (name, stated)
        for p in cfg.observer_poles:
            assert f"{complex(p).real:g}" in by_name[name]["observer poles [1/s]"]
    assert by_name["pp-classic"]["operating point"] == "45°" and by_name["pp-classic"]["disturbance state"] == "no"
    assert by_name["pp-q"]["disturbance state"] == "yes"
    assert "θ pp-classic" in _section(index.read_text(), "fig16") or "pp-classic" in _section(
        index.read_text(), "fig16"
    )


def test_parameters_versions_timings_and_command_are_in_the_page(report):
    _, index, _ = report
    page = index.read_text()
    assert "Table 2" in page and "casadi" in page and "fesknee reproduce --out" in page
    _, head, rows = _tables(_section(page, "timings"))[0]
    assert len(rows) == len(STEPS) - 2 and all(float(r[1]) >= 0 for r in rows)


def test_report_refuses_to_overwrite_a_foreign_directory(tmp_path):
    (tmp_path / "thesis.tex").write_text("precious")
    with pytest.raises(ValueError, match="fesknee did not write"):
        build_report(tmp_path, load_subject("healthy"), progress=False)
    assert (tmp_path / "thesis.tex").read_text() == "precious"


def test_report_refuses_an_unknown_part_before_any_study(tmp_path):
    with pytest.raises(ValueError, match="unknown report part"):
        build_report(tmp_path / "r", load_subject("healthy"), progress=False, only=["fig99"])
    assert not (tmp_path / "r").exists()


def test_report_marks_its_directory(report):
    out, _, _ = report
    assert (out / MARKER).exists()


@pytest.mark.skipif(CHROMIUM is None, reason="Debian's chromium is not installed (.ci/run installs it)")
def test_report_opens_in_headless_chromium_without_errors_and_draws_every_figure(report):
    _, index, _ = report
    profile = tempfile.mkdtemp()
    proc = subprocess.run(
        [
            CHROMIUM,
            *FLAGS,
            f"--user-data-dir={profile}",
            "--enable-logging=stderr",
            "--v=0",
            "--virtual-time-budget=20000",
            "--dump-dom",
            index.as_uri(),
        ],
        capture_output=True,
        text=True,
        timeout=240,
    )
    shutil.rmtree(profile, ignore_errors=True)
    assert proc.returncode == 0, proc.stderr[-2000:]
    console = [line for line in proc.stderr.splitlines() if "CONSOLE" in line]
    errors = [line for line in console if re.search(r"error|uncaught|failed", line, re.I)]
    assert not errors, errors
    dom = proc.stdout
    drawn = re.findall(r"<figure data-figure=\"([^\"]+)\">(.*?)</figure>", dom, re.S)
    assert {k for k, body in drawn if "main-svg" in body} >= EXPECTED_FIGURES
