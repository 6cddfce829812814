#!/usr/bin/env bash
# The static checks, in seconds (CI runs them before the tests): lint, format, types, the docs build.
#   bash scripts/check.sh            # all four
#   FESKNEE_DOCS=0 bash scripts/check.sh   # without the Sphinx build
# Run from anywhere, with the project's virtual environment active.
set -euo pipefail
cd "$(dirname "$0")/.."
echo "== ruff check";         ruff check src tests
echo "== ruff format --check"; ruff format --check src tests
echo "== mypy";                mypy                    # files and flags: [tool.mypy] in pyproject.toml
if [ "${FESKNEE_DOCS:-1}" != "0" ]; then
  echo "== sphinx-build -W";   sphinx-build -W -q -b html docs docs/_build
fi
