#!/usr/bin/env bash
# The test command: ruff (lint + format check), mypy, then pytest, after setting up
# .venv if needed. Extra arguments go to pytest. Two xdist workers by default
# (the scenario and multi-process runs are CPU-bound): PYTEST_WORKERS=0 for serial.
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bash "$here/scripts/bootstrap.sh"
cd "$here"
export PATH="$here/.venv/bin:$PATH"  # the venv's tools (the rerun viewer/CLI) come first
.venv/bin/ruff check .
.venv/bin/ruff format --check .
.venv/bin/mypy  # files and settings: pyproject's [tool.mypy]
workers="${PYTEST_WORKERS:-2}"
if [ "$workers" = "0" ]; then
  exec .venv/bin/python -m pytest "$@"
fi
exec .venv/bin/python -m pytest -n "$workers" "$@"
