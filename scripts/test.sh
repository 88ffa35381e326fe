#!/usr/bin/env bash
# Set everything up and run the tests (the README's test command; .ci/run runs this).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh --browser
.venv/bin/ruff check -q .
.venv/bin/lint-imports --no-logo --no-cache  # the layer order in pyproject.toml, no cycles
exec .venv/bin/python -m pytest "$@"
