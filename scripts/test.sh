#!/usr/bin/env bash
# Set everything up (idempotent), then lint, check formatting and run the test suite.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
echo "test: ruff check"
.venv/bin/python -m ruff check .
echo "test: ruff format --check"
.venv/bin/python -m ruff format --check .
echo "test: pytest"
.venv/bin/python -m pytest -q "$@"
