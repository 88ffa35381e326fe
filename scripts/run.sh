#!/usr/bin/env bash
# Set everything up and run the main job on the simulator (the README's main command).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
.venv/bin/mikes map info maps/pavilion_i.svg
.venv/bin/mikes map render maps/pavilion_i.svg -o out/pavilion_i.png
echo "map picture: out/pavilion_i.png"
