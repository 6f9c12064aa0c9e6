#!/usr/bin/env bash
# Set up (if needed) and run the whole test suite: ruff, mypy, pytest.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
.venv/bin/python -m ruff check .
.venv/bin/python -m ruff format --check .
.venv/bin/python -m mypy scenegym agents
.venv/bin/python -m pytest -n 2 --dist loadgroup -q "$@"
