"""Write docs/files.md, the reference of the files a user writes, from the pydantic schemas.

    python scripts/make_files_doc.py            # (re)write docs/files.md
    python scripts/make_files_doc.py --check    # exit 1 when docs/files.md is not up to date

Every field of a subject file and of a scenario file, with its type, meaning, unit, allowed range and
default, read from :class:`fesknee.model.params.Subject` and :class:`fesknee.studies.scenarios.Scenario`
by :func:`fesknee.model.params.schema_rows`. Nothing in docs/files.md is written by hand.
"""

from __future__ import annotations

import argparse
import inspect
import math
import sys
from pathlib import Path

from fesknee.model.params import Subject, schema_rows
from fesknee.studies.scenarios import ANGLE_RANGE_DEG, Scenario

OUT = Path(__file__).resolve().parents[1] / "docs" / "files.md"

INTRO = """\
# The files a user writes: subjects and scenarios

This page is generated from the schemas that read the files (`python scripts/make_files_doc.py`);
a test checks that it is up to date. Both kinds of file are TOML. A value outside its allowed range,
an unknown field or a missing one is refused with the file's name, the field and the allowed range
(exit code 2, nothing run).

Start from a shipped file rather than from nothing:

```
fesknee subjects healthy --toml > me.toml      # every value, with its meaning, unit and range
fesknee simulate --scenario extension-45 --subject me.toml --out out/me
fesknee scenarios extension-45 --toml > my-step.toml
fesknee simulate --scenario my-step.toml --out out/my-step
```

Angles in files are degrees of knee flexion (0 = full extension, 90 = shank hanging; names end in
`_deg`); times are seconds. Inside fesknee and in the Python API angles are radians
(`docs/conventions.md`).
"""

SUBJECT = """\
## Subject files

A subject is the leg fesknee simulates (the plant) or designs a controller on (the model):
`--subject FILE.toml` or `--model-subject FILE.toml` wherever a shipped name is accepted. Its tables
are `[segment]`, `[passive]`, `[geometry]`, `[quadriceps]`, `[hamstrings]`, `[fatigue]` and `[sources]`, where
`sources` says, for any `"table.field"`, where its value comes from (`fesknee subjects NAME` prints
them).
"""

SCENARIO = """\
## Scenario files

A scenario is one study: its kind, duration, start and inputs (`--scenario FILE.toml`, or a shipped
name: `fesknee scenarios` lists them, `fesknee scenarios NAME --toml` prints one). A closed-loop
scenario's reference is `reference_default_deg` except inside the windows of its moves (`steps`,
`ramps`, `min_jerk`, `sines` and the span of `reference_file`), which may not overlap; the loop also
gets the reference's rate. A closed-loop scenario names its `controller`, or the command must be
given `--controller`.

An example (a flexion from rest to 60 deg, held, a minimum-jerk extension, then a sine):

```toml
name = "my-moves"
kind = "closed-loop"
duration = 20.0
theta0_deg = "rest"                 # the plant's passive rest angle
reference_default_deg = "rest"      # the model's passive rest angle
controller = "pid"
ramps = [{ start = 1.0, duration = 2.0, to_deg = 60.0, stop = 6.0 }]
min_jerk = [{ start = 6.0, duration = 1.5, from_deg = 60.0, to_deg = 30.0, stop = 10.0 }]
sines = [{ start = 11.0, stop = 19.0, mean_deg = 45.0, amplitude_deg = 10.0, frequency = 0.25 }]
perturbations = [{ start = 8.0, duration = 0.1, torque = 3.0 }]
```
"""


def _value(v) -> str:
    if isinstance(v, str):
        return "required" if v == "required" else (f'`"{v}"`' if v else '`""`')
    if v is None or v == () or v == {}:
        return "none"
    if isinstance(v, bool):
        return f"`{str(v).lower()}`"
    if isinstance(v, float):
        return "`inf`" if math.isinf(v) else f"`{v:g}`"
    return f"`{v}`"


def _cell(text: str) -> str:
    return str(text).replace("|", "\\|").replace("\n", " ")


def _table(model, title: str, level: str = "###") -> list[str]:
    doc = inspect.getdoc(model) or ""
    first = doc.split("\n\n", 1)[0].replace("\n", " ")
    lines = [f"{level} {title}", ""]
    if first:
        lines += [first, ""]
    lines += ["| field | type | meaning | unit | allowed | default |", "|---|---|---|---|---|---|"]
    nested = []
    for row in schema_rows(model):
        kind, allowed = row["type"], row["allowed"]
        if 'one of "rest"' in kind:  # an AngleOrRest field
            lo, hi = ANGLE_RANGE_DEG
            kind, allowed = 'number or "rest"', f'{lo:g} <= value <= {hi:g}, or "rest" (the passive rest angle)'
        if row["model"] is not None:
            sub = row["model"].__name__
            kind = f"{kind} ({sub}, below)"
            nested.append((row["field"], row["model"]))
            if not row["meaning"]:
                row = {**row, "meaning": (inspect.getdoc(row["model"]) or "").split("\n\n", 1)[0].replace("\n", " ")}
        lines.append(
            "| "
            + " | ".join(
                _cell(x)
                for x in (
                    f"`{row['field']}`",
                    kind,
                    row["meaning"],
                    row["unit"] or "-",
                    allowed or "-",
                    _value(row["default"]),
                )
            )
            + " |"
        )
    lines.append("")
    return lines, nested


def render() -> str:
    """The text of docs/files.md."""
    out = [INTRO, SUBJECT]
    lines, nested = _table(Subject, "The file (top level)")
    out += lines
    seen = set()
    for field, model in nested:
        if model in seen:
            first = next(f for f, m in nested if m is model)
            out += [f"### `[{field}]`", "", f"The same fields as `[{first}]`.", ""]
            continue
        title = f"`[{field}]`" + (f" ({model.__name__})" if model.__name__.lower() != field else "")
        lines, _ = _table(model, title)
        out += lines
        seen.add(model)
    out += [SCENARIO]
    lines, nested = _table(Scenario, "The file (top level)")
    out += lines
    for field, model in nested:
        if model in seen:
            first = next(f for f, m in nested if m is model)
            out += [f"### `[{field}]`", "", f"The same fields as `[{first}]`.", ""]
            continue
        seen.add(model)
        array = any(r["field"] == field and r["type"].startswith("array") for r in schema_rows(Scenario))
        title = f"`{field} = [{{ ... }}, ...]`" if array else f"`[{field}]`"
        lines, _ = _table(model, f"{title} ({model.__name__})")
        out += lines
    return "\n".join(out).rstrip() + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--check", action="store_true", help="exit 1 when docs/files.md is not up to date")
    a = ap.parse_args(argv)
    text = render()
    if a.check:
        current = OUT.read_text() if OUT.exists() else ""
        if current != text:
            print(f"{OUT} is not up to date: run python scripts/make_files_doc.py", file=sys.stderr)
            return 1
        return 0
    OUT.write_text(text)
    print(f"wrote {OUT}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
