#!/usr/bin/env bash
# The README's test command: set up .venv, lint, run the whole test suite.
set -euo pipefail
source "$(dirname "$0")/env.sh"
cd "$ROOT"
echo "[splatloc] ruff"
ruff check .
ruff format --check .
echo "[splatloc] pytest"
python -m pytest -q "$@"
