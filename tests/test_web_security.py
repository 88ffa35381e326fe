"""No stranger drives the robot: a real token off the loopback, install.sh makes one, commands
are rate-limited per client (STOP never), the token stays out of the logs."""

from __future__ import annotations

import json
import os
import re
import stat
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import yaml
from daemon_harness import http_call

from mikes.config import ConfigError, config_from_dict, load_config
from mikes.errors import MikesError
from mikes.params import WebParams
from mikes.web.ratelimit import RateLimiter
from mikes.web.server import WebServerThread
from mikes.webtoken import (
    DEFAULT_TOKEN,
    config_token,
    ensure_token,
    is_loopback,
    serving_problem,
    with_token,
)

ROOT = Path(__file__).resolve().parents[1]
GOOD = "Zq3-8kP_w2LrT5vYx9mN"  # 20 characters
#: one command a second (room for the page's repetition of a 5 s hold)
SLOW = WebParams(token=GOOD, commands_per_s=1.0, command_burst=1, teleop_hold_ms=5000.0)


# --------------------------------------------------------------------------------------------
# Refuse, don't warn


@pytest.mark.parametrize("host", ["127.0.0.1", "127.0.1.1", "localhost", "::1", "[::1]"])
def test_loopback_hosts(host):
    assert is_loopback(host)
    assert serving_problem(host, DEFAULT_TOKEN) is None


@pytest.mark.parametrize("host", ["0.0.0.0", "::", "158.195.1.2", "mikes.local", ""])
def test_other_hosts_need_a_real_token(host):
    assert not is_loopback(host)
    assert "default" in serving_problem(host, DEFAULT_TOKEN)
    assert "16" in serving_problem(host, "short-token")
    assert serving_problem(host, GOOD) is None


def test_the_check_sits_with_the_web_settings():
    with pytest.raises(ValueError, match="shipped default"):
        WebParams(host="0.0.0.0")
    assert WebParams(host="0.0.0.0", token=GOOD).token == GOOD
    assert WebParams(host="0.0.0.0", enabled=False).host == "0.0.0.0"  # serves nothing
    for show_gui in (True, False):
        with pytest.raises(ConfigError, match="web: web.token has 5 characters"):
            config_from_dict({"show_gui": show_gui, "web": {"host": "0.0.0.0", "token": "abcde"}})


def _daemon_config(tmp_path: Path, web: dict, show_gui: bool) -> Path:
    cfg = tmp_path / f"cfg-{show_gui}.yaml"
    text = (f"show_gui: {str(show_gui).lower()}\nlog_dir: {tmp_path / 'logs'}\n"
            f"map:\n  path: {ROOT / 'maps/pavilion_i.svg'}\n"
            f"render:\n  output_dir: {tmp_path / 'out'}\nweb:\n")
    text += "".join(f"  {k}: {json.dumps(v)}\n" for k, v in web.items())
    cfg.write_text(text, encoding="utf-8")
    return cfg


@pytest.mark.parametrize("show_gui", [True, False])
@pytest.mark.parametrize(("token", "needle"), [
    (None, "web.token is the shipped default"),
    (DEFAULT_TOKEN, "web.token is the shipped default"),
    ("", "web.token: must not be empty"),
    ("fifteen-chars15", "web.token has 15 characters, fewer than the 16"),
])
def test_daemon_off_loopback_with_a_weak_token_exits_2_with_one_line(tmp_path, token, needle,
                                                                     show_gui):
    web = {"host": "0.0.0.0"} | ({} if token is None else {"token": token})
    cfg = _daemon_config(tmp_path, web, show_gui)
    proc = subprocess.run([sys.executable, "-m", "mikes", "--config", str(cfg), "--sim"],
                          capture_output=True, text=True, timeout=60, check=False)
    assert proc.returncode == 2, proc.stderr
    assert proc.stdout == ""
    lines = proc.stderr.splitlines()
    assert len(lines) == 1 and needle in lines[0] and str(cfg) in lines[0], proc.stderr
    if token and token != DEFAULT_TOKEN:
        assert token not in proc.stderr
    assert not (tmp_path / "out").exists() and not (tmp_path / "logs").exists()  # not started


def test_config_check_reports_it_and_never_shows_a_token(tmp_path):
    cfg = _daemon_config(tmp_path, {"host": "0.0.0.0", "token": "tiny-secret"}, False)
    proc = subprocess.run([sys.executable, "-m", "mikes", "config", "check", str(cfg)],
                          capture_output=True, text=True, timeout=60, check=False)
    assert proc.returncode == 2 and "fewer than the 16" in proc.stderr
    assert "tiny-secret" not in proc.stderr
    path = tmp_path / "int.yaml"
    path.write_text("web:\n  token: 98765432109876543210\n", encoding="utf-8")
    with pytest.raises(ConfigError, match="web.token: expected a string") as info:
        load_config(path)
    assert "98765432109876543210" not in str(info.value)


# --------------------------------------------------------------------------------------------
# A real token from the start


def test_mikes_config_token_prints_a_fresh_strong_token():
    tokens = [subprocess.run([sys.executable, "-m", "mikes", "config", "token"],
                             capture_output=True, text=True, timeout=60, check=True).stdout
              for _ in range(2)]
    for t in tokens:
        assert re.fullmatch(r"[A-Za-z0-9_-]{32}\n", t), t
        assert serving_problem("0.0.0.0", t.strip()) is None
    assert tokens[0] != tokens[1]


def test_token_put_into_config_text():
    shipped = (ROOT / "config" / "mikes.yaml").read_text(encoding="utf-8")
    assert config_token(shipped) == DEFAULT_TOKEN
    text = with_token(shipped, "-0x1e5_abc")  # YAML would read it unquoted as something else
    assert config_token(text) == "-0x1e5_abc"
    assert config_from_dict(yaml.safe_load(text)).web.token == "-0x1e5_abc"
    assert text.replace("'-0x1e5_abc'", DEFAULT_TOKEN) == shipped  # nothing else changed
    assert config_token("show_gui: false\n") is None
    added = with_token("show_gui: false\n", "abc")
    assert yaml.safe_load(added) == {"show_gui": False, "web": {"token": "abc"}}
    section = "web:\n    host: 0.0.0.0  # everyone\nrender:\n  period_s: 2\n"
    assert yaml.safe_load(with_token(section, "xyz"))["web"] == {
        "host": "0.0.0.0", "token": "xyz"}
    assert config_token('web:\n  token: "quoted one"  # note\n') == "quoted one"
    assert config_token("web:\n  token: bare  # note\n") == "bare"


def test_ensure_token_keeps_an_existing_one(tmp_path):
    path = tmp_path / "mikes.yaml"
    path.write_text(f"web:\n  host: 0.0.0.0\n  token: {GOOD}\n", encoding="utf-8")
    assert ensure_token(str(path)) is False
    assert load_config(path).web.token == GOOD
    path.write_text("web:\n  host: 0.0.0.0\n", encoding="utf-8")
    assert ensure_token(str(path)) is True
    token = load_config(path).web.token
    assert len(token) >= 22 and ensure_token(str(path)) is False
    assert load_config(path).web.token == token


def _install(destdir: Path) -> subprocess.CompletedProcess:
    env = dict(os.environ, DESTDIR=str(destdir))
    return subprocess.run(["bash", str(ROOT / "scripts" / "install.sh"), "--no-enable"],
                          env=env, capture_output=True, text=True, timeout=120, check=False)


def test_install_sh_writes_a_random_token_and_keeps_it(tmp_path):
    tokens = []
    for n in range(2):
        root = tmp_path / f"root{n}"
        proc = _install(root)
        assert proc.returncode == 0, proc.stderr
        conf = root / "etc" / "mikes" / "mikes.yaml"
        assert stat.S_IMODE(conf.stat().st_mode) == 0o640  # root and the mikes group only
        token = load_config(conf).web.token
        assert len(token) >= 22 and token != DEFAULT_TOKEN
        assert serving_problem("0.0.0.0", token) is None
        assert token not in proc.stdout + proc.stderr  # says how to read it, never prints it
        assert "generated a random web.token" in proc.stdout and "grep" in proc.stdout
        assert (root / "opt" / "mikes" / "src" / "mikes" / "webtoken.py").is_file()
        assert (root / "etc" / "systemd" / "system" / "mikes.service").is_file()
        tokens.append(token)
    assert tokens[0] != tokens[1]
    # a second run keeps the config and its token
    root = tmp_path / "root0"
    proc = _install(root)
    assert proc.returncode == 0 and "kept the existing web.token" in proc.stdout
    assert load_config(root / "etc" / "mikes" / "mikes.yaml").web.token == tokens[0]


def test_install_sh_keeps_a_token_set_by_hand(tmp_path):
    conf = tmp_path / "etc" / "mikes" / "mikes.yaml"
    conf.parent.mkdir(parents=True)
    conf.write_text(f"web:\n  host: 0.0.0.0\n  token: {GOOD}\n", encoding="utf-8")
    conf.chmod(0o644)
    proc = _install(tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert conf.read_text(encoding="utf-8") == f"web:\n  host: 0.0.0.0\n  token: {GOOD}\n"
    assert stat.S_IMODE(conf.stat().st_mode) == 0o640


# --------------------------------------------------------------------------------------------
# Rate limits


def test_the_rate_limit_leaves_room_for_driving_by_hand():
    assert WebParams().commands_per_s >= 1000.0 / WebParams().teleop_repeat_ms
    with pytest.raises(ValueError, match="while driving by hand"):
        WebParams(teleop_hold_ms=200.0, commands_per_s=10.0)  # the page sends 15 a second
    assert WebParams(teleop_hold_ms=200.0, commands_per_s=15.0).teleop_repeat_ms == 200.0 / 3


def test_rate_limiter_bucket_per_client():
    lim = RateLimiter(rate_per_s=10.0, burst=3)
    assert [lim.allow("a", 0.0) for _ in range(3)] == [0.0, 0.0, 0.0]
    assert lim.allow("a", 0.0) == pytest.approx(0.1)
    assert lim.allow("b", 0.0) == 0.0  # another client has its own bucket
    assert lim.allow("a", 0.05) == pytest.approx(0.05)  # refused commands do not count
    assert lim.allow("a", 0.1) == 0.0
    assert lim.allow("a", 0.1) > 0.0
    assert [lim.allow("a", 10.0) for _ in range(4)][:3] == [0.0, 0.0, 0.0]  # refilled to burst


def test_rate_limiter_forgets_idle_clients():
    from mikes.web import ratelimit

    lim = RateLimiter(rate_per_s=1.0, burst=1)
    for i in range(ratelimit.MAX_CLIENTS):
        lim.allow(f"c{i}", 0.0)
    lim.allow("late", 5.0)
    assert len(lim._buckets) == 1


class Backend:
    def __init__(self) -> None:
        self.goals = 0
        self.stops = 0
        self.lock = threading.Lock()

    def status(self):
        return {"mode": "idle"}

    def doors(self):
        return []

    def map_png(self):
        return None

    def set_goals(self, doors, append=False):
        with self.lock:
            self.goals += 1
        if doors != ["I17"]:
            raise MikesError(f"unknown door {doors[0]!r}")
        return doors

    def stop(self):
        with self.lock:
            self.stops += 1

    def teleop(self, command, autopilot, hold_s):
        return False


def test_goal_flood_gets_429_after_the_burst_and_stop_still_passes():
    backend = Backend()
    # One token per 10 s: however slow a loaded machine makes the 40 requests, at most one or
    # two tokens come back during them, so what is counted is the limiter, not the speed.
    params = WebParams(token=GOOD, commands_per_s=0.1, command_burst=10,
                       teleop_hold_ms=30000.0)
    thread = WebServerThread(params, backend, port=0)
    thread.start()
    url = thread.url.rstrip("/")
    try:
        start_s = time.monotonic()
        codes = [http_call(url, "/api/goal", {"doors": ["I17"]}, token=GOOD)[0]
                 for _ in range(40)]
        refilled = int(0.1 * (time.monotonic() - start_s)) + 1
        assert codes[:10] == [200] * 10
        assert codes.count(200) <= 10 + refilled and set(codes) == {200, 429}
        status, _, body = http_call(url, "/api/goal", {"doors": ["I17"]}, token=GOOD)
        assert status == 429 and "too many commands" in json.loads(body)["error"]
        assert http_call(url, "/api/goal", {"doors": ["I17"]}, token="wrong")[0] == 403
        assert http_call(url, "/api/teleop", {"command": "forward"}, token=GOOD)[0] == 429
        assert http_call(url, "/api/teleop", {"autopilot": True}, token=GOOD)[0] == 429
        assert http_call(url, "/api/teleop", {"command": "stop"}, token=GOOD)[0] == 200
        for _ in range(30):  # STOP is never limited, with or without the token
            assert http_call(url, "/api/stop", {}, token=GOOD)[0] == 200
            assert http_call(url, "/api/stop", {})[0] == 200
        assert backend.stops == 60
        assert backend.goals == codes.count(200)  # a refused command is not applied
    finally:
        thread.stop()


def test_429_says_when_to_retry():
    import urllib.error
    import urllib.request

    thread = WebServerThread(SLOW, Backend(), port=0)
    thread.start()
    try:
        url = thread.url.rstrip("/")
        assert http_call(url, "/api/goal", {"doors": ["I17"]}, token=GOOD)[0] == 200
        req = urllib.request.Request(url + "/api/goal", data=b'{"doors": ["I17"]}',
                                     headers={"X-Mikes-Token": GOOD})
        with pytest.raises(urllib.error.HTTPError) as info:
            urllib.request.urlopen(req, timeout=5)
        assert info.value.code == 429 and info.value.headers["Retry-After"] == "1"
        assert "retry in" in json.loads(info.value.read())["error"]
    finally:
        thread.stop()


def test_refused_commands_on_a_kept_alive_connection_leave_the_next_request_intact():
    """Every refusal (401, 429) drains its body, also after an earlier request on the same
    connection read one: the next request is parsed as a request, not as a leftover body."""
    import http.client

    backend = Backend()
    thread = WebServerThread(SLOW, backend, port=0)
    thread.start()
    try:
        conn = http.client.HTTPConnection("127.0.0.1", int(thread.url.rsplit(":", 1)[1][:-1]),
                                          timeout=5)
        body = json.dumps({"doors": ["I17"]})
        statuses = []
        for token in (GOOD, None, GOOD, GOOD):
            headers = {"Content-Type": "application/json"} | (
                {"X-Mikes-Token": token} if token else {})
            conn.request("POST", "/api/goal", body=body, headers=headers)
            r = conn.getresponse()
            r.read()
            statuses.append(r.status)
        conn.request("POST", "/api/stop", body="{}")
        r = conn.getresponse()
        r.read()
        statuses.append(r.status)
        assert statuses == [200, 401, 429, 429, 200]
        conn.close()
    finally:
        thread.stop()
