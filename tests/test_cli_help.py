"""What the screen shows: every command's help rendered at 100 columns, as a terminal shows it.

Every help text (the command's and each option's) appears whole on the rendered screen -- a unit in
brackets is text, not markup that the renderer eats (``[s]`` would strike the rest of the line
through) --, no flag shows a type, the usage line names arguments in capitals, no line is wider
than the screen. ``fesknee --help`` and a refused ``--out`` import nothing of the numerical stack.
"""

from __future__ import annotations

import json
import re
import subprocess
import sys

import pytest
import typer
from typer.testing import CliRunner

from fesknee.cli.app import _as_text, app

WIDTH = 100
BOX = re.compile(r"[│╭╮╰╯─]")


def _commands():
    out = []

    def walk(cmd, path):
        out.append((path, cmd))
        for name, sub in getattr(cmd, "commands", {}).items():
            walk(sub, [*path, name])

    walk(typer.main.get_command(app), [])
    return out


COMMANDS = _commands()


def _flat(text: str) -> str:
    """The rendered text without the panels' frames, every run of white space one space (a wrapped
    sentence reads as one line again)."""
    return " ".join(BOX.sub(" ", text).split())


def _render(path: list[str]) -> str:
    res = CliRunner().invoke(app, [*path, "--help"], env={"COLUMNS": str(WIDTH), "NO_COLOR": "1"})
    assert res.exit_code == 0, res.output
    return res.stdout


@pytest.mark.parametrize("path, cmd", COMMANDS, ids=lambda x: " ".join(x) or "fesknee" if isinstance(x, list) else "")
def test_the_rendered_help_shows_every_text_as_written(path, cmd):
    screen = _render(path)
    flat = _flat(screen)
    texts = [cmd.help or ""] + [p.help or "" for p in cmd.params]
    for text in texts:
        shown = _as_text(text)
        assert shown is not None
        for paragraph in shown.replace("\\[", "[").split("\n\n"):
            assert " ".join(paragraph.split()) in flat, f"fesknee {' '.join(path)} --help lost: {paragraph!r}"
    assert "<bool>" not in screen
    assert "{" not in screen.splitlines()[1], screen.splitlines()[1]  # placeholders filled, no {arg}
    assert max(len(line) for line in screen.splitlines()) <= WIDTH


def test_units_are_on_the_screen_where_the_issue_found_them_eaten():
    synth = _flat(_render(["synth", "pendulum"]))
    for shown in ("body mass [kg]", "stature [m]", "[kg m^2]", "centre of mass [m]", "after release [s]"):
        assert shown in synth, shown
    run = _flat(_render(["run"]))
    assert "run time [s]" in run and "time [s], theta_ref_deg [deg]" in run
    assert "hosm, " in run  # the controllers' names filled in when shown


def test_usage_names_arguments_in_capitals_and_flags_have_no_type():
    export = _render(["export"])
    assert "Usage: root export [OPTIONS] RUN" in export
    assert "[NAME]" in _render(["subjects"]).splitlines()[1]
    for _path, cmd in COMMANDS:
        for p in cmd.params:
            if getattr(p, "is_flag", False):
                assert p.metavar is None  # set only while the help renders


def test_the_check_catches_eaten_text():
    """The comparison fails on a screen where rich markup ate a unit."""
    from rich.console import Console
    from rich.text import Text

    console = Console(width=WIDTH, record=True, no_color=True)
    console.print(Text.from_markup("simulated time [s] strikes the rest"), highlight=False)
    assert "[s]" not in _flat(console.export_text())


def _modules_after(args: list[str]) -> tuple[int, list[str]]:
    code = (
        "import sys, json\n"
        f"sys.argv = ['fesknee', *{args!r}]\n"
        "from fesknee.cli import main\n"
        "try:\n    main()\n    rc = 0\n"
        "except SystemExit as e:\n    rc = e.code or 0\n"
        "heavy = sorted(m for m in sys.modules if m.split('.')[0] in ('casadi', 'numpy', 'scipy', 'pandas', "
        "'matplotlib') or m.startswith('fesknee.model'))\n"
        "print(json.dumps([rc, heavy]), file=sys.stderr)\n"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    rc, heavy = json.loads(res.stderr.strip().splitlines()[-1])
    return rc, heavy


def test_help_and_a_refused_out_import_nothing_of_the_numerical_stack(tmp_path):
    rc, heavy = _modules_after(["--help"])
    assert rc == 0 and heavy == []
    existing = tmp_path / "a-file"
    existing.write_text("mine")
    for command in (
        ["simulate", "--scenario", "pendulum"],
        ["compare", "--scenario", "mpc-steps"],
        ["robustness", "--controller", "pid", "--scenario", "mpc-steps", "--n", "2"],
        ["reproduce"],
        ["physiology", "healthy"],
    ):
        rc, heavy = _modules_after([*command, "--out", str(existing)])
        assert rc == 2 and heavy == [], (command, heavy)
    assert existing.read_text() == "mine"
