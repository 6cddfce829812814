#!/usr/bin/env bash
# The static checks, in seconds (CI runs them before the tests): lint, format, types, the docs build.
#   bash scripts/check.sh                    # all four (the tutorial rendered without running it)
#   FESKNEE_DOCS=0 bash scripts/check.sh     # without the Sphinx build
#   FESKNEE_DOCS_EXECUTE=1 bash scripts/check.sh   # the site as published: the tutorial run (minutes)
# The tutorial's execution is tested by tests/test_tutorial.py; the fast build only renders it.
# Run from anywhere, with the project's virtual environment active.
set -euo pipefail
cd "$(dirname "$0")/.."
echo "== ruff check";         ruff check src tests
echo "== ruff format --check"; ruff format --check src tests
echo "== mypy";                mypy                    # files and flags: [tool.mypy] in pyproject.toml
if [ "${FESKNEE_DOCS:-1}" != "0" ]; then
  execute=(-D nb_execution_mode=off)
  [ "${FESKNEE_DOCS_EXECUTE:-0}" = "1" ] && execute=()
  echo "== sphinx-build -W";   sphinx-build -W -q -b html "${execute[@]}" docs docs/_build
fi
