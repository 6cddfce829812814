"""Resuming a sweep: the journal of finished runs in ``DIR/.partial/journal.jsonl`` and the check that a
rerun has the same arguments.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    pass
from ...files import to_json
from .spec import METRIC_COLUMNS, SweepMismatch

__all__ = []

# --------------------------------------------------------------------------- journal and outputs


def _partial(out: Path) -> Path:
    return out / ".partial"


def _load_journal(path: Path, n: int) -> dict[int, dict]:
    rows: dict[int, dict] = {}
    if not path.exists():
        return rows
    for line in path.read_text().splitlines():
        try:
            r = json.loads(line)
        except json.JSONDecodeError:  # a line cut short by a kill
            continue
        if isinstance(r, dict) and isinstance(r.get("run"), int) and 0 <= r["run"] < n:
            rows[r["run"]] = _from_json(r)
    return rows


def _to_json(row: dict) -> str:
    return to_json(row, indent=None, nonfinite="null")  # a record: a run's NaN metrics as null


def _from_json(row: dict) -> dict:
    return {k: (math.nan if v is None and k in METRIC_COLUMNS else v) for k, v in row.items()}


def _describe_mismatch(old: dict, new: dict) -> str:
    diffs = [
        f"{k}: {old.get(k)!r} there, {new.get(k)!r} now" for k in new if old.get(k) != new.get(k) and k != "code_sha256"
    ]
    if old.get("code_sha256") != new.get("code_sha256"):
        diffs.append("fesknee's code has changed since that sweep was computed")
    return "; ".join(diffs)


def _existing(out: Path, fp: dict) -> dict[int, dict]:
    """Finished rows already in ``out`` for this sweep; raise :class:`SweepMismatch` on other arguments."""
    part = _partial(out)
    if (part / "sweep.json").exists():
        old = json.loads((part / "sweep.json").read_text())
        if old != fp:
            raise SweepMismatch(
                f"{out} holds a partial sweep with other arguments ({_describe_mismatch(old, fp)}); "
                "rerun with the same arguments to resume, or use another --out"
            )
        return _load_journal(part / "journal.jsonl", fp["n"])
    summary, runs = out / "summary.json", out / "runs.parquet"
    if summary.exists():
        try:
            old = json.loads(summary.read_text()).get("sweep")
        except json.JSONDecodeError:
            old = None
        if old != fp:
            raise SweepMismatch(
                f"{out} holds a finished sweep with other arguments "
                f"({_describe_mismatch(old or {}, fp)}); use another --out"
            )
        if runs.exists():
            import pandas as pd

            df = pd.read_parquet(runs)
            return {
                int(r["run"]): {k: (v.item() if hasattr(v, "item") else v) for k, v in r.items()}
                for r in df.to_dict("records")
            }
    return {}
