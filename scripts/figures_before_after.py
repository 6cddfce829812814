"""Render three figures with an earlier fesknee and with this one, into docs/figures/.

    python scripts/figures_before_after.py [--before 7f313ab]

The earlier code is taken from git (``git archive``) into a temporary folder and run from there in a
child process (same Python, same dependencies); the current one is the installed package. Each case
is one ``fesknee simulate`` call, with the option names of its version.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "docs" / "figures"

CASES = {
    # name: (arguments before, arguments now)
    "extension-45-mpc": (
        ["--scenario", "extension-45", "--controller", "mpc-q"],
        ["--scenario", "extension-45", "--controller", "mpc-q"],
    ),
    "pendulum": (["--scenario", "pendulum"], ["--scenario", "pendulum"]),
    "perturbation-hosm-fault": (
        ["--scenario", "perturbation", "--controller", "hosm", "--fault", "sensor-nan@3:0.5"],
        ["--scenario", "perturbation", "--controller", "hosm", "--fault", "sensor-nan@3:0.5"],
    ),
}


def simulate(args: list[str], out: Path, pythonpath: str | None) -> None:
    env = {**os.environ, "MPLBACKEND": "Agg", "OPENBLAS_NUM_THREADS": "1"}
    if pythonpath:
        env["PYTHONPATH"] = pythonpath
    cmd = [sys.executable, "-c", "from fesknee.cli import main; main()", "simulate", *args, "--out", str(out)]
    done = subprocess.run(cmd, env=env, capture_output=True, text=True)
    if done.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)}: {done.stderr.strip()}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--before", default="7f313ab", help="the earlier commit")
    a = ap.parse_args()
    OUT.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        archive = subprocess.run(["git", "archive", a.before, "src"], cwd=ROOT, capture_output=True, check=True)
        subprocess.run(["tar", "-x", "-C", str(tmp)], input=archive.stdout, check=True)
        for name, (before, now) in CASES.items():
            simulate(before, tmp / f"{name}-before", str(tmp / "src"))
            simulate(now, tmp / f"{name}-after", None)
            for when in ("before", "after"):
                shutil.copy(tmp / f"{name}-{when}" / "figure.png", OUT / f"{name}-{when}.png")
                print(f"wrote {OUT / f'{name}-{when}.png'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
