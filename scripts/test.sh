#!/usr/bin/env bash
# Set everything up and run the tests (the README's test command; .ci/run runs this).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh --browser
.venv/bin/ruff check -q .
exec .venv/bin/python -m pytest "$@"
