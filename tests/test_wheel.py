"""The wheel: built from this tree, installed into a fresh venv outside the checkout, it finds its
bundled map and config, writes to the per-user state folder and runs ``mikes --sim`` until the
first localized status; SIGTERM, exit 0.

The fresh venv gets the wheel (``--no-deps``); its dependencies (numpy, scipy, pycairo, …) come
from the test environment through a ``.pth`` line, so no package index is needed. That line
adds the test venv's site-packages as a plain directory: its own ``.pth`` files — the editable
install of this checkout among them — are not processed, so ``mikes`` is the installed wheel,
which the test checks.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import site
import subprocess
import sys
import time
import urllib.request
import zipfile
from pathlib import Path

import pytest
from daemon_harness import free_port

REPO = Path(__file__).resolve().parents[1]
SKIP = shutil.ignore_patterns(".venv", ".git", "out", "logs", "build", "dist", "*.egg-info",
                              "__pycache__", ".pytest_cache", ".ruff_cache", ".hypothesis")


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    tree = tmp_path_factory.mktemp("tree") / "mikes"
    shutil.copytree(REPO, tree, symlinks=True, ignore=SKIP)
    dist = tmp_path_factory.mktemp("dist")
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation",
                    "-q", "-w", str(dist), str(tree)], check=True, timeout=300,
                   capture_output=True)
    (found,) = dist.glob("mikes-*.whl")
    return found


def test_wheel_carries_the_map_config_page_and_license(wheel):
    names = zipfile.ZipFile(wheel).namelist()
    for needed in ("mikes/data/maps/pavilion_i.svg", "mikes/data/mikes.yaml",
                   "mikes/web/static/index.html"):
        assert needed in names, needed
    assert any(n.endswith("licenses/LICENSE") or n.endswith("/LICENSE") for n in names), names


def test_installed_wheel_runs_the_simulator_anywhere(wheel, tmp_path):
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True,
                   timeout=120)
    py = venv / "bin" / "python"
    subprocess.run([sys.executable, "-m", "pip", "--python", str(py), "install", "-q",
                    "--no-deps", "--no-index", str(wheel)], check=True, timeout=300,
                   capture_output=True)
    fresh_site = subprocess.run([str(py), "-c", "import sysconfig; "
                                 "print(sysconfig.get_paths()['purelib'])"], check=True,
                                capture_output=True, text=True).stdout.strip()
    Path(fresh_site, "test-deps.pth").write_text("\n".join(site.getsitepackages()) + "\n",
                                                 encoding="utf-8")
    home = tmp_path / "home"
    work = tmp_path / "elsewhere"
    work.mkdir()
    port = free_port()
    (home / ".config" / "mikes").mkdir(parents=True)
    (home / ".config" / "mikes" / "mikes.yaml").write_text(
        f"web:\n  port: {port}\nlidar:\n  spinup_s: 0.3\n"
        # the daemon tests' start: in the west corridor, where it localizes standing still
        "start_pose: {x_mm: 860.0, y_mm: 35450.0, heading_deg: 0.0}\n", encoding="utf-8")
    env = {k: v for k, v in os.environ.items()
           if k not in ("PYTHONPATH", "XDG_STATE_HOME", "STATE_DIRECTORY", "VIRTUAL_ENV")}
    env["HOME"] = str(home)
    where = subprocess.run([str(py), "-c", "import mikes; print(mikes.__file__)"], env=env,
                           cwd=work, check=True, capture_output=True, text=True).stdout
    assert where.startswith(str(venv)), where  # the wheel, not this checkout
    proc = subprocess.Popen([str(venv / "bin" / "mikes"), "--sim"], cwd=work, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        deadline = time.monotonic() + 60
        status = None
        while time.monotonic() < deadline and proc.poll() is None:
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{port}/api/status",
                                            timeout=2) as r:
                    status = json.loads(r.read())
            except OSError:
                status = None
            if status is not None and status["localized"]:
                break
            time.sleep(0.2)
        assert status is not None and status["localized"], (status, proc.poll())
    finally:
        proc.send_signal(signal.SIGTERM)
        out, _ = proc.communicate(timeout=15)
    assert proc.returncode == 0, out
    state = home / ".local" / "state" / "mikes"
    assert (state / "logs" / "last").is_file() and (state / "out" / "map.png").is_file(), out
    assert list(work.iterdir()) == []  # nothing left in the folder it ran from
