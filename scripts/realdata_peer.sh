#!/usr/bin/env bash
# mikes against nav2's AMCL (the `bench` extra: pip install 'mikes[bench]') on the three shared
# CARMEN logs, tracking start, default noise, seeds 1-3, one core each; prints the README's table.
#
# Usage: bash scripts/realdata_peer.sh [LOG_DIR] [OUT_DIR]   (JOBS=2 runs two logs at once)
# LOG_DIR defaults to ../shared/data/carmen, OUT_DIR to out/realdata-peer. Each log's full output
# is in OUT_DIR/NAME.txt, its JSON summary in OUT_DIR/NAME.json.
set -euo pipefail
cd "$(dirname "$0")/.."
logs=${1:-../shared/data/carmen}
out=${2:-out/realdata-peer}
jobs=${JOBS:-1}
mikes=${MIKES:-.venv/bin/mikes}
mkdir -p "$out"
echo "load before: $(uptime)"
run() {
    local name=$1
    OPENBLAS_NUM_THREADS=1 "$mikes" bench realdata "$logs/$name-corrected.log.gz" --seed 1 \
        --runs 3 --peer amcl --json --out "$out/$name" > "$out/$name.txt"
    tail -n 1 "$out/$name.txt" > "$out/$name.json"
}
running=0
for name in freiburg-079 aces csail; do  # the longest first
    run "$name" &
    running=$((running + 1))
    if (( running >= jobs )); then wait -n; running=$((running - 1)); fi
done
wait
echo "load after: $(uptime)"
.venv/bin/python - "$out" <<'EOF'
import json
import sys
from pathlib import Path

out = Path(sys.argv[1])
print("| log | mikes error median / p95 / max | RMSE mikes / amcl | ratio "
      "| update median mikes / amcl, wall | CPU | CPU ratio |")
print("|---|---|---|---|---|---|---|")
for name in ("aces", "csail", "freiburg-079"):
    s = json.loads((out / f"{name}.json").read_text())
    m, a = s["mikes"], s["amcl"]
    e = m["error_mm"]
    rm, ra = e["rmse"], a["error_mm"]["rmse"]
    wm, wa = m["update_ms"]["median"], a["update_ms"]["median"]
    cm, ca = m["update_cpu_ms"]["median"], a["update_cpu_ms"]["median"]
    print(f"| {name} | {e['median']:.0f} / {e['p95']:.0f} / {e['max']:.0f} mm "
          f"| {rm:.0f} / {ra:.0f} mm | {rm / ra:.3f} | {wm:.1f} / {wa:.1f} ms "
          f"| {cm:.1f} / {ca:.1f} ms | {cm / ca:.2f} |")
EOF
