"""Write docs/cli.md: the help of a few commands as a 100-column terminal shows it.

python scripts/help_screens.py            # rewrites docs/cli.md
python scripts/help_screens.py --check    # exit 1 if docs/cli.md differs from what the help shows now
"""

from __future__ import annotations

import sys
from pathlib import Path

from typer.testing import CliRunner

from fesknee.cli.app import app

WIDTH = 100
SCREENS = (["simulate"], ["synth", "pendulum"], ["run"])
"""The commands whose help docs/cli.md shows."""

DOC = Path(__file__).resolve().parents[1] / "docs" / "cli.md"

HEAD = """# The command line

Every command answers `--help`. A unit is written in brackets after what it measures (`[s]`,
`[deg]`, `[kg]`, `[mA]`), a flag shows no type, and the usage line names the arguments in capitals.
Below, three commands' help as a terminal 100 columns wide shows it (written by
`python scripts/help_screens.py`; `tests/test_cli_help.py` renders every command's help at that width
and checks that every text shows whole, units included).
"""


def screen(path: list[str]) -> str:
    """The help of ``fesknee PATH`` rendered at :data:`WIDTH` columns without colour."""
    res = CliRunner().invoke(app, [*path, "--help"], env={"COLUMNS": str(WIDTH), "NO_COLOR": "1"}, prog_name="fesknee")
    if res.exit_code != 0:
        raise SystemExit(f"fesknee {' '.join(path)} --help exited {res.exit_code}: {res.output}")
    return "\n".join(line.rstrip() for line in res.stdout.splitlines()).strip("\n")


def page() -> str:
    """docs/cli.md's text."""
    parts = [HEAD]
    for path in SCREENS:
        parts.append(f"\n## `fesknee {' '.join(path)} --help`\n\n```text\n{screen(path)}\n```\n")
    return "".join(parts)


if __name__ == "__main__":
    text = page()
    if "--check" in sys.argv[1:]:
        sys.exit(0 if DOC.read_text() == text else 1)
    DOC.write_text(text)
    print("wrote", DOC)
