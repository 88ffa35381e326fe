"""Config: defaults in one place, the shipped file equal to them, bad files named clearly."""

import subprocess
import sys
from pathlib import Path

import pytest

from mikes.config import ConfigError, config_from_dict, dump_defaults, load_config
from mikes.params import Config

ROOT = Path(__file__).resolve().parents[1]


def test_shipped_config_is_the_generated_defaults():
    shipped = (ROOT / "config" / "mikes.yaml").read_text(encoding="utf-8")
    assert shipped == dump_defaults(), "run: mikes config defaults > config/mikes.yaml"


def test_shipped_config_loads_to_defaults():
    assert load_config(ROOT / "config" / "mikes.yaml") == Config()


def test_every_key_has_a_comment():
    lines = dump_defaults().splitlines()
    for i, line in enumerate(lines):
        if line.strip() and not line.lstrip().startswith("#"):
            assert lines[i - 1].lstrip().startswith("#"), f"no comment above {line!r}"


def test_values_override_defaults():
    cfg = config_from_dict({"sim": True, "map": {"grid_cell_mm": 100}})
    assert cfg.sim is True
    assert cfg.map.grid_cell_mm == 100.0
    assert cfg.robot == Config().robot


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("autostrat: true\n", "autostrat: unknown key (did you mean 'autostart'?)"),
        ("map:\n  grid_cell_mm: wide\n", "map.grid_cell_mm: expected a number, got 'wide'"),
        ("sim: 1\n", "sim: expected true or false, got 1"),
        ("web:\n  port: 70000\n", "web.port: 70000 is above the maximum 65535"),
        ("base:\n  firmware: 2019\n", "base.firmware: expected"),
        ("robot: [1, 2]\n", "robot: expected a mapping"),
        ("map: {path: ''}\n", "map.path: must not be empty"),
        ("sim: [\n", "not valid YAML at line"),
        ("- 1\n- 2\n", "top level: expected a mapping"),
    ],
)
def test_bad_config_one_line(tmp_path, text, needle):
    path = tmp_path / "bad.yaml"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(ConfigError) as info:
        load_config(path)
    message = str(info.value)
    assert message.startswith(str(path))
    assert needle in message
    assert "\n" not in message


@pytest.mark.parametrize(
    "text", ["sim: yes please\n", "mcl:\n  beemz: 60\n", "robot:\n  wheel_base_mm: [1]\n"]
)
def test_bad_config_exits_2_without_traceback(tmp_path, text):
    path = tmp_path / "bad.yaml"
    path.write_text(text, encoding="utf-8")
    proc = subprocess.run(
        [sys.executable, "-m", "mikes", "config", "check", str(path)],
        capture_output=True, text=True, check=False,
    )
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    assert proc.stderr.count("\n") == 1 and str(path) in proc.stderr


def test_missing_config_file_is_named(tmp_path):
    from mikes.config import find_config

    with pytest.raises(ConfigError, match="nope.yaml: config file not found"):
        find_config(tmp_path / "nope.yaml")


def test_check_lists_every_problem_and_the_map(tmp_path):
    path = tmp_path / "bad.yaml"
    path.write_text("autostrat: true\nmap:\n  grid_cell_mm: wide\n  path: nowhere/x.svg\n"
                    "web:\n  port: 70000\n", encoding="utf-8")
    proc = subprocess.run([sys.executable, "-m", "mikes", "config", "check", str(path)],
                          capture_output=True, text=True, timeout=60, check=False, cwd=tmp_path)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 4 and all(line.startswith(f"mikes: {path}: ") for line in lines)
    assert "autostrat: unknown key" in lines[0]
    assert "map.grid_cell_mm: expected a number" in lines[1]
    assert "web.port: 70000 is above" in lines[2]
    assert "map.path:" in lines[3] and "no such map file" in lines[3]


def test_check_loads_the_map(tmp_path):
    missing = tmp_path / "missing.yaml"
    missing.write_text(f"map:\n  path: {tmp_path / 'none.svg'}\n", encoding="utf-8")
    broken = tmp_path / "broken.svg"
    broken.write_text("<svg><line x1=", encoding="utf-8")
    bad_map = tmp_path / "badmap.yaml"
    bad_map.write_text(f"map:\n  path: {broken}\n", encoding="utf-8")
    for cfg, needle in ((missing, "no such map file"), (bad_map, "broken.svg")):
        proc = subprocess.run([sys.executable, "-m", "mikes", "config", "check", str(cfg)],
                              capture_output=True, text=True, timeout=60, check=False)
        assert proc.returncode == 2
        assert len(proc.stderr.strip().splitlines()) == 1 and needle in proc.stderr
    good = tmp_path / "good.yaml"
    good.write_text(f"map:\n  path: {ROOT / 'maps/pavilion_i.svg'}\n", encoding="utf-8")
    proc = subprocess.run([sys.executable, "-m", "mikes", "config", "check", str(good)],
                          capture_output=True, text=True, timeout=60, check=True)
    assert proc.stdout.startswith(f"{good}: ok") and " doors, " in proc.stdout


def test_several_problems_one_line_naming_the_first(tmp_path):
    path = tmp_path / "bad.yaml"
    path.write_text("autostrat: true\nsim: 1\n", encoding="utf-8")
    with pytest.raises(ConfigError) as info:
        load_config(path)
    assert len(info.value.problems) == 2
    assert "autostrat" in str(info.value) and "1 more problem" in str(info.value)
    assert "\n" not in str(info.value)


def test_bundled_files_are_package_data():
    from mikes.paths import bundled

    assert bundled("mikes.yaml").read_text(encoding="utf-8") == dump_defaults()
    assert (ROOT / "config" / "mikes.yaml").resolve() == bundled("mikes.yaml")
    assert (ROOT / "maps" / "pavilion_i.svg").resolve() == bundled("maps/pavilion_i.svg")


def test_default_map_path_resolves_from_any_folder(tmp_path, monkeypatch):
    from mikes.mapmodel import resolve_map_path
    from mikes.paths import bundled

    monkeypatch.chdir(tmp_path)
    assert resolve_map_path(Config().map.path) == bundled("maps/pavilion_i.svg")
    (tmp_path / "maps").mkdir()
    (tmp_path / "maps" / "pavilion_i.svg").write_text("<svg/>", encoding="utf-8")
    assert resolve_map_path(Config().map.path) == Path("maps/pavilion_i.svg")  # a local one wins
