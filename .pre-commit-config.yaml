# pre-commit: `pre-commit install` once, then ruff (lint + format) and mypy run on each commit.
# mypy runs from the project's own virtual environment (a local hook) so it sees the installed
# dependencies and the [tool.mypy] configuration in pyproject.toml.
repos:
  - repo: local
    hooks:
      - id: ruff
        name: ruff check
        entry: ruff check --force-exclude
        language: system
        types_or: [python, pyi]
        files: ^(src|tests|benchmarks|scripts|docs)/
      - id: ruff-format
        name: ruff format
        entry: ruff format --force-exclude
        language: system
        types_or: [python, pyi]
        files: ^(src|tests|benchmarks|scripts|docs)/
      - id: mypy
        name: mypy
        entry: mypy
        language: system
        types: [python]
        files: ^src/
        pass_filenames: false
