"""The report: every study present, self-contained, opened in headless Chromium without console errors."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import tempfile

import pytest

from fesknee.model.params import load_subject
from fesknee.studies.report import MARKER, build_report

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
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


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    out = tmp_path_factory.mktemp("r") / "report"
    index = build_report(out, load_subject("healthy"), sweep_n=2, progress=False)
    return out, index


def test_every_figure_is_written_static_and_interactive(report):
    out, index = report
    page = index.read_text()
    keys = set(re.findall(r"data-figure='([^']+)'", page))
    assert EXPECTED_FIGURES <= keys, EXPECTED_FIGURES - keys
    for k in keys:
        assert (out / "figures" / f"{k}.png").stat().st_size > 1000
        assert (out / "figures" / f"{k}.svg").read_text().lstrip().startswith("<?xml")


def test_page_is_self_contained(report):
    _, index = report
    page = index.read_text()
    assert not re.search(r"<script[^>]+src=", page), "scripts must be embedded"
    assert not re.search(r"<link[^>]+href=['\"]https?:", page)
    assert "Plotly" in page


def test_claims_table_is_measured(report):
    out, index = report
    claims = json.loads((out / "claims.json").read_text())
    assert len(claims) >= 15
    assert all(c["measured"] and c["verdict"] in ("holds", "does not hold", "not assessed") for c in claims)
    assert index.read_text().count("<tr class=") == len(claims)


def test_parameters_versions_and_command_are_in_the_page(report):
    _, index = report
    page = index.read_text()
    assert "Table 2" in page and "casadi" in page and "fesknee reproduce --out" in page


def test_report_refuses_to_overwrite_a_foreign_directory(tmp_path):
    (tmp_path / "thesis.tex").write_text("precious")
    with pytest.raises(ValueError, match="fesknee did not write"):
        build_report(tmp_path, load_subject("healthy"), progress=False)
    assert (tmp_path / "thesis.tex").read_text() == "precious"


def test_report_marks_its_directory(report):
    out, _ = report
    assert (out / MARKER).exists()


@pytest.mark.skipif(CHROMIUM is None, reason="Debian's chromium is not installed (.ci/run installs it)")
def test_report_opens_in_headless_chromium_without_errors_and_draws_every_figure(report):
    _, index = report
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
