"""The docs speak of fesknee alone, and every command-line option names its unit.

What a user reads -- README.md, docs/, the package's module docstrings, the shipped subject and data
files, the command's help and ``fesknee subjects NAME`` -- refers to no file that does not ship, to
no issue number, to no private note or other people's work; every option that carries a physical
quantity says its unit (the rule of docs/conventions.md, "On the command line").
"""

from __future__ import annotations

import ast
import re
import subprocess
import typing
from pathlib import Path

import pytest
import typer
from typer.testing import CliRunner

from fesknee.cli.app import app

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "src" / "fesknee"

LEAKS = re.compile(
    r"SPEC-NOTES|PHYSIOLOGY-NOTES|ARCHITECTURE-SKETCH|STYLE\.md|\bseed/|/work/|"
    r"(?<!python-control )\bissues? ?#?\d|\bPR ?#\d|other engineers?|working tree|work in progress|"
    r"being edited|still being",
    re.IGNORECASE,
)
"""What a shipped text must not say: private notes, issue numbers, others' work in progress."""

PATH = re.compile(r"(?<![\w./-])((?:[\w-]+/)+[\w.-]+\.(?:md|py|png|toml|ipynb|rst|csv|sh))\b")
"""A path to a file of the repository (a folder, then a file with one of the repository's extensions)."""

_UNIT = r"(?:deg|rad|s|ms|us|mA|Hz|kg|m|mm|N|uC|ppm|%|1)"
UNITS = re.compile(rf"\[{_UNIT}(?:[ /^]?(?:{_UNIT}|\d))*\]")
"""A unit in brackets, as the help of an option gives it."""


def _shipped() -> set[str]:
    out = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True, check=True).stdout
    return set(out.split()) | {str(p.relative_to(ROOT)) for p in ROOT.glob("docs/**/*") if p.is_file()}


def _texts() -> dict[str, str]:
    """Every shipped text a user reads, by where it comes from."""
    texts = {"README.md": (ROOT / "README.md").read_text()}
    for p in sorted((ROOT / "docs").rglob("*")):
        if p.suffix in (".md", ".rst", ".py", ".toml", ".ipynb") and p.is_file():
            texts[str(p.relative_to(ROOT))] = p.read_text()
    for p in sorted(PACKAGE.rglob("*.py")):
        doc = ast.get_docstring(ast.parse(p.read_text()))
        if doc:
            texts[f"{p.relative_to(ROOT)} (module docstring)"] = doc
    for p in sorted((PACKAGE / "data").rglob("*.toml")):
        texts[str(p.relative_to(ROOT))] = p.read_text()
    return texts


def _cli_texts() -> dict[str, str]:
    """The command's help texts (every command and option) and ``fesknee subjects NAME``'s output."""
    texts = {}

    def walk(cmd, path):
        texts[" ".join(path) + " --help"] = (cmd.help or "") + "\n" + "\n".join(p.help or "" for p in cmd.params)
        for name, sub in getattr(cmd, "commands", {}).items():
            walk(sub, [*path, name])

    walk(typer.main.get_command(app), ["fesknee"])
    from fesknee.model.params import list_subjects

    for name in list_subjects():
        res = CliRunner().invoke(app, ["subjects", name])
        assert res.exit_code == 0, res.output
        texts[f"fesknee subjects {name}"] = res.stdout
    return texts


def _options():
    """(command, option name, option) of every option of the ``fesknee`` command."""
    out = []

    def walk(cmd, path):
        for p in cmd.params:
            if p.param_type_name == "option":
                out.append((" ".join(path), max(p.opts, key=len), p))
        for name, sub in getattr(cmd, "commands", {}).items():
            walk(sub, [*path, name])

    walk(typer.main.get_command(app), ["fesknee"])
    return out


def test_no_private_notes_issue_numbers_or_others_work_in_what_users_read():
    found = []
    for where, text in {**_texts(), **_cli_texts()}.items():
        for k, line in enumerate(text.splitlines(), 1):
            for m in LEAKS.finditer(line):
                found.append(f"{where}:{k}: {m.group(0)!r} in {line.strip()[:120]}")
    assert not found, "\n".join(found)


def test_every_file_the_docs_name_ships():
    shipped = _shipped()
    roots = ("", "src/fesknee/", "docs/", "src/")
    folders = {str(Path(f).parent.relative_to(r)).split("/")[0] for f in shipped for r in roots if f.startswith(r)}
    missing = []
    for where, text in {**_texts(), **_cli_texts()}.items():
        for m in PATH.finditer(text):
            path = m.group(1)
            if path.split("/")[0] not in folders - {"."} or re.search(r"\b[A-Z]{3,}\b", path):
                continue  # a user's file (out/figure.png) or a pattern, not a file of fesknee
            if not any(f"{r}{path}" in shipped for r in roots):
                missing.append(f"{where}: {path}")
    assert not missing, "files named in the docs that do not ship:\n" + "\n".join(sorted(set(missing)))


PHYSICAL = re.compile(
    r"angle|theta|duration|time|timeout|rate|frequency|current|pulse|mass|height|inertia|com\b|noise|"
    r"viscosity|stiffness|torque|cutoff|spread|fallback|watchdog|deadman|average|reference|extension|rest"
)
"""Words in an option's name that mean a physical quantity."""

NOT_PHYSICAL = {"--rate-limit", "--live-port"}


@pytest.mark.parametrize("command, name, option", _options(), ids=lambda x: x if isinstance(x, str) else "")
def test_every_option_with_a_physical_quantity_names_its_unit(command, name, option):
    annotation = option.type_descriptor.annotation
    is_float = annotation is float or float in typing.get_args(annotation)
    physical = is_float or bool(PHYSICAL.search(name.lstrip("-")))
    if not physical or name in NOT_PHYSICAL or option.is_flag:
        return
    assert UNITS.search(option.help or ""), f"{command} {name}: the help names no unit in brackets: {option.help!r}"
    unit = UNITS.search(option.help).group(0)
    if unit in ("[deg]", "[s]", "[ms]") and is_float:
        # angles and times carry their unit in the name too (docs/conventions.md)
        suffix = {"[deg]": "-deg", "[s]": "-s", "[ms]": "-ms"}[unit]
        assert name.endswith(suffix), f"{command} {name}: an option in {unit} is named ...{suffix}"


def test_the_check_catches_what_it_is_for():
    assert LEAKS.search("see SPEC-NOTES 2") and LEAKS.search("(issue 12)") and LEAKS.search("seed/000.txt")
    assert not LEAKS.search("python-control issue #1152") and not LEAKS.search("the seed of the noise")
    assert PATH.search("see docs/nothing.md").group(1) == "docs/nothing.md"
    assert not UNITS.search("simulated time, default the scenario's") and UNITS.search("time [s]")
    for unit in ("[kg m^2]", "[N m s/rad]", "[deg/s]", "[%]", "[1]", "[Hz]"):
        assert UNITS.fullmatch(unit), unit
    assert not UNITS.search("KIND@T[:DURATION]") and not UNITS.search("[default]")
