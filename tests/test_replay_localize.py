"""``mikes replay FILE --localize``: the driving fixture through odometry and MCL offline,
checked against the simulator's true poses recorded with it (driving.truth.json)."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
REC = ROOT / "tests" / "fixtures" / "recordings" / "driving.rec"
TRUTH = REC.with_suffix(".truth.json")


def test_replay_localize_follows_the_true_poses(tmp_path):
    # the fixture was recorded on our model of the building, from its old start place
    config = tmp_path / "model.yaml"
    config.write_text(f"map:\n  path: {ROOT / 'maps' / 'pavilion_i_model.svg'}\n"
                      "start_pose:\n  x_mm: 23500.0\n  y_mm: 41780.0\n  heading_deg: 90.0\n")
    res = subprocess.run([sys.executable, "-m", "mikes", "--config", str(config), "replay",
                          str(REC), "--localize", "--out", str(tmp_path)], cwd=ROOT,
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    summary = json.loads(res.stdout.strip().splitlines()[-1])
    ups = [json.loads(line) for line in (tmp_path / "driving-updates.jsonl").read_text()
           .splitlines()]
    assert len(ups) == summary["scans"] >= 20 and summary["updates"] >= 5
    assert json.loads((tmp_path / "driving-summary.json").read_text()) == summary
    assert (tmp_path / "driving-trajectory.png").stat().st_size > 5000
    truth = np.array(json.loads(TRUTH.read_text())["poses"])
    t = np.array([u["t_s"] for u in ups])
    # truth starts when the links deliver; the robot stands still until 0.1 s after
    assert truth[0, 0] - 0.1 <= t[0] and t[-1] <= truth[-1, 0] + 0.1
    tx = np.interp(t, truth[:, 0], truth[:, 1])
    ty = np.interp(t, truth[:, 0], truth[:, 2])
    th = np.degrees(np.interp(t, truth[:, 0], np.unwrap(truth[:, 3])))
    err = np.hypot([u["x_mm"] for u in ups] - tx, [u["y_mm"] for u in ups] - ty)
    herr = (np.array([u["heading_deg"] for u in ups]) - th + 180.0) % 360.0 - 180.0
    # the robot drove ~0.3 m and turned ~30°: an estimate stuck at the start would be off
    moved = math.hypot(truth[-1, 1] - truth[0, 1], truth[-1, 2] - truth[0, 2])
    assert moved > 200.0
    assert err.max() < 150.0 and np.abs(herr).max() < 5.0
    assert ups[-1]["localized"] and err[-1] < 100.0
