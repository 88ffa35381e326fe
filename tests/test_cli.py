"""The top-level command line: daemon options that fail before anything starts."""

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_unknown_goal_door_exits_2_before_starting(tmp_path):
    cfg = tmp_path / "cfg.yaml"
    cfg.write_text(f"log_dir: {tmp_path / 'logs'}\nmap:\n  path: {ROOT / 'maps/pavilion_i.svg'}\n"
                   f"render:\n  output_dir: {tmp_path / 'out'}\n", encoding="utf-8")
    proc = subprocess.run(
        [sys.executable, "-m", "mikes", "--config", str(cfg), "--sim", "--goal", "I99"],
        capture_output=True, text=True, timeout=60, check=False,
    )
    assert proc.returncode == 2
    assert "unknown door 'I99'" in proc.stderr and "Traceback" not in proc.stderr
    assert not (tmp_path / "out" / "map.png").exists()  # nothing was started
