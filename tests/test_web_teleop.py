"""The whole daemon against the emulators: web teleop is held (a deadman), commands are
rate-limited per client while STOP always passes, and the token never reaches a log."""

from __future__ import annotations

import http.client
import json
import threading
import time

import pytest
from daemon_harness import TOKEN, SimDaemon

from mikes.records import Stop, Velocity
from mikes.state import TeleopWish

HOLD_S = 0.5  # web.teleop_hold_ms default
PERIOD_S = 0.02  # safety.check_period_ms default: the control period without a new scan
SLACK_S = 0.25  # scheduling on a loaded 2-core machine


def test_teleop_wish_held_or_latched():
    latched = TeleopWish.held(100, 100, 10.0, None)
    assert latched.active and not latched.expired(1e9)
    held = TeleopWish.held(100, 100, 10.0, 0.5)
    assert not held.expired(10.49) and held.expired(10.5)
    assert not TeleopWish().expired(1e9)  # no wish: nothing to expire


@pytest.fixture
def daemon(tmp_path):
    d = SimDaemon(tmp_path)
    yield d
    d.close()


def forward_velocities(commands) -> list:
    return [c for c in commands if isinstance(c, Velocity) and c.left_dps > 0 and c.right_dps > 0]


def first_stop_after(d: SimDaemon, t: float, timeout_s: float) -> float | None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        stop = d.first_stop_wall_after(t)
        if stop is not None:
            return stop
        time.sleep(0.005)
    return None


def first_forward_wall_after(d: SimDaemon, t: float, timeout_s: float = 2.0) -> float:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        for tw, cmd in list(d.received):
            if tw >= t and forward_velocities([cmd]):
                return tw
        time.sleep(0.005)
    raise AssertionError(f"no forward command after the request: {d.received_after(t)[:5]}")


def test_web_forward_not_repeated_stops_within_the_hold(daemon):
    d = daemon
    d.wait_ready()
    t_request = time.monotonic()
    code, body = d.request("POST", "/api/teleop", {"command": "forward"})
    assert code == 200 and body["hold_ms"] == HOLD_S * 1000 and body["autopilot"] is False
    t_forward = first_forward_wall_after(d, t_request)
    t_stop = first_stop_after(d, t_forward, HOLD_S + 2.0)
    assert t_stop is not None, d.received_after(t_request)[:20]
    held_s = t_stop - t_request
    print(f"web forward, not repeated: @S {held_s * 1000:.0f} ms after the request")
    assert HOLD_S - 0.01 <= held_s <= HOLD_S + PERIOD_S + SLACK_S
    # and it stays stopped, saying why
    time.sleep(0.5)
    assert not forward_velocities(d.received_after(t_stop))
    s = d.status()
    assert s["mode"] == "teleop" and "released" in s["reason"], s


def test_web_forward_repeated_keeps_driving_then_stops(daemon):
    d = daemon
    d.wait_ready()
    start = d.sim.robot.true_pose
    t_request = time.monotonic()
    t_last = t_request
    while time.monotonic() - t_request < 2.0:  # the page's repetition: every hold / 3
        t_last = time.monotonic()
        assert d.request("POST", "/api/teleop", {"command": "forward"})[0] == 200
        time.sleep(HOLD_S / 3)
    t_forward = first_forward_wall_after(d, t_request)
    during = [c for t, c in list(d.received) if t_forward <= t <= t_last]
    assert not any(isinstance(c, Stop) for c in during), during
    assert len(forward_velocities(during)) >= 10
    moved = d.sim.robot.true_pose
    assert ((moved.x_mm - start.x_mm) ** 2 + (moved.y_mm - start.y_mm) ** 2) ** 0.5 > 100.0
    assert d.status()["mode"] == "teleop"
    t_stop = first_stop_after(d, t_last, HOLD_S + 2.0)
    assert t_stop is not None
    print(f"web forward, repeated for 2 s: @S {(t_stop - t_last) * 1000:.0f} ms after the last")
    assert t_stop - t_last <= HOLD_S + PERIOD_S + SLACK_S


def test_goal_flood_is_limited_while_stop_answers_and_reaches_the_board(daemon):
    d = daemon
    d.wait_ready()
    port = int(d.url.rsplit(":", 1)[1])
    body = json.dumps({"doors": ["I3"]})
    headers = {"Content-Type": "application/json", "X-Mikes-Token": TOKEN}
    codes: list[int] = []
    lock = threading.Lock()

    def flood(n: int) -> None:
        conn = http.client.HTTPConnection("127.0.0.1", port, timeout=10)
        mine = []
        for _ in range(n):
            conn.request("POST", "/api/goal", body=body, headers=headers)
            r = conn.getresponse()
            r.read()
            mine.append(r.status)
        conn.close()
        with lock:
            codes.extend(mine)

    threads = [threading.Thread(target=flood, args=(250,)) for _ in range(4)]
    t0 = time.monotonic()
    for t in threads:
        t.start()
    time.sleep(0.2)  # mid-flood
    stops = []
    for _ in range(3):
        t_send = time.monotonic()
        code, answer = d.request("POST", "/api/stop", {}, token=None)
        t_answer = time.monotonic()
        stops.append((code, t_send, t_answer))
        time.sleep(0.05)
    for t in threads:
        t.join(30)
    elapsed = time.monotonic() - t0
    n_ok = codes.count(200)
    print(f"1000 goal posts in {elapsed:.2f} s: {n_ok} accepted, {codes.count(429)} got 429")
    assert len(codes) == 1000 and set(codes) == {200, 429}
    assert 20 <= n_ok <= 20 + 10.0 * elapsed + 2  # web.command_burst, web.commands_per_s
    for code, t_send, t_answer in stops:
        assert code == 200
        # STOP's own @S (sent before the answer) reached the board
        assert any(t_send <= tw <= t_answer + 0.1 and isinstance(c, Stop)
                   for tw, c in list(d.received)), (t_send, t_answer)
    # the flood is over: a STOP now stays
    assert d.request("POST", "/api/stop", {}, token=None)[0] == 200
    s = d.wait_status(lambda s: s["mode"] == "stopped", 3, "stopped")
    assert s["reason"] == "STOP pressed" and s["queue"] == []


def test_the_token_never_reaches_a_log(tmp_path):
    token = "Known-Token_for-the-log-search-42"
    d = SimDaemon(tmp_path, show_gui=True, extra={
        "web": {"token": token}, "print_debug_logs": True, "print_all_logs_to_console": True})
    try:
        d.wait_ready()
        assert d.request("POST", "/api/goal", {"doors": ["I3"]}, token=token)[0] == 200
        assert d.request("POST", "/api/goal", {"doors": ["I3"]}, token=token[:-1])[0] == 403
        assert d.request("POST", "/api/goal", {"doors": ["I3"]}, token=None)[0] == 401
        assert d.request("POST", "/api/goal", {"doors": [token]}, token=token)[0] == 404
        assert d.request("POST", "/api/teleop", {"command": "left"}, token=token)[0] == 200
        assert d.request("POST", "/api/teleop", {"command": "stop"}, token=token)[0] == 200
        assert d.request("GET", f"/api/status?token={token}", token=token)[0] == 200
        assert d.request("GET", f"/nothing/{token}", token=token)[0] == 404
        assert d.request("POST", "/api/stop", {}, token=token)[0] == 200
        time.sleep(1.0)
        rc, _ = d.terminate()
        assert rc == 0, d.output()
    finally:
        d.close()
    logs = [p for p in (tmp_path / "logs").iterdir() if p.is_file()]
    assert logs
    texts = {str(p): p.read_text(errors="replace") for p in logs}
    texts["console"] = d.out_path.read_text(errors="replace")  # what the journal would get
    assert "web page at" in texts["console"] and "goals: I3" in "".join(texts.values())
    assert "POST /api/goal" in "".join(texts.values())  # the request lines are logged (debug)
    for name, text in texts.items():
        assert token not in text, f"the token is in {name}"
