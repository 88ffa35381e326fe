#!/usr/bin/env bash
# Set everything up and run the main job on the simulator (the README's main command): the
# daemon against the built-in emulators, with the web page and the PNG pictures, sent to room I2
# at once. It prints the page's URL; pick more rooms there. Ctrl-C stops it (motors first).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
exec .venv/bin/mikes --sim --goal "${1:-I2}"
