"""The web server and JSON API against a fake backend (no robot, no daemon)."""

from __future__ import annotations

import dataclasses
import json
import threading

import pytest
from daemon_harness import http_call

from mikes.errors import MikesError
from mikes.params import WebParams
from mikes.web.server import CONNECTION_THREAD, WebServerThread

TOKEN = "s3cret"


class FakeBackend:
    def __init__(self) -> None:
        self.goals: list[list[str]] = []
        self.appends: list[bool] = []
        self.stops = 0
        self.teleops: list[tuple] = []
        self.autopilot = True

    def status(self):
        return {"mode": "idle", "queue": [], "goal": None}

    def doors(self):
        return [{"name": "I17", "label": "I17", "x_mm": 1.0, "y_mm": 2.0, "glass": False},
                {"name": "wc", "label": "wc", "x_mm": 3.0, "y_mm": 4.0, "glass": True}]

    def map_png(self):
        return b"\x89PNG fake"

    def set_goals(self, doors, append=False):
        for d in doors:
            if d not in ("I17", "wc"):
                raise MikesError(f"unknown door {d!r}; close names: I17")
        self.goals.append(doors)
        self.appends.append(append)
        return doors

    def stop(self):
        self.stops += 1

    def teleop(self, command, autopilot, hold_s):
        self.teleops.append((command, autopilot))
        self.hold_s = hold_s
        if autopilot is not None:
            self.autopilot = autopilot
        return self.autopilot


@pytest.fixture
def server():
    backend = FakeBackend()
    params = WebParams(token=TOKEN)
    thread = WebServerThread(params, backend, port=0)
    thread.start()
    yield thread.url.rstrip("/"), backend
    thread.stop()


def call(url, path, body=None, token=None, method=None, raw=None):
    return http_call(url, path, body, token=token, method=method, raw=raw)


def test_binds_localhost_by_default():
    assert WebParams().host == "127.0.0.1"
    thread = WebServerThread(WebParams(), FakeBackend(), port=0)
    try:
        assert thread.server.server_address[0] == "127.0.0.1"
    finally:
        thread.server.server_close()


def test_a_connection_is_served_by_a_thread_named_for_it(server):
    url, backend = server
    names = []
    backend.status = lambda: names.append(threading.current_thread().name) or {"mode": "idle"}
    status, _, _ = call(url, "/api/status")
    assert status == 200
    assert names == [CONNECTION_THREAD]


def test_page_and_static_files(server):
    url, _ = server
    status, kind, body = call(url, "/")
    assert status == 200 and kind.startswith("text/html")
    assert b'id="stop"' in body and b"/static/app.js" in body
    for name, kind_prefix in (("app.js", "text/javascript"), ("style.css", "text/css")):
        status, kind, _ = call(url, "/static/" + name)
        assert status == 200 and kind.startswith(kind_prefix)
    status, _, body = call(url, "/static/../server.py")
    assert status == 404


def test_status_doors_map_are_public(server):
    url, _ = server
    status, _, body = call(url, "/api/status")
    assert status == 200 and json.loads(body)["mode"] == "idle"
    status, _, body = call(url, "/api/doors")
    assert [d["name"] for d in json.loads(body)["doors"]] == ["I17", "wc"]
    status, kind, body = call(url, "/map.png")
    assert status == 200 and kind == "image/png" and body.startswith(b"\x89PNG")


def test_status_needs_token_when_not_public():
    thread = WebServerThread(WebParams(token=TOKEN, public_status=False), FakeBackend(), port=0)
    thread.start()
    try:
        url = thread.url.rstrip("/")
        assert call(url, "/api/status")[0] == 401
        assert call(url, "/api/status", token=TOKEN)[0] == 200
    finally:
        thread.stop()


def test_goal_needs_the_token(server):
    url, backend = server
    status, _, body = call(url, "/api/goal", {"doors": ["I17"]})
    assert status == 401 and "X-Mikes-Token" in json.loads(body)["error"]
    status, _, body = call(url, "/api/goal", {"doors": ["I17"]}, token="wrong")
    assert status == 403
    status, _, body = call(url, "/api/goal", {"doors": ["I17", "wc"]}, token=TOKEN)
    assert status == 200 and json.loads(body) == {"ok": True, "queue": ["I17", "wc"]}
    assert backend.goals == [["I17", "wc"]]


def test_bad_goal_requests(server):
    url, backend = server
    status, _, body = call(url, "/api/goal", {"doors": ["I99"]}, token=TOKEN)
    assert status == 404 and "I99" in json.loads(body)["error"]
    status, _, body = call(url, "/api/goal", raw=b"{not json", token=TOKEN)
    assert status == 400 and "JSON" in json.loads(body)["error"]
    for bad in ({"doors": []}, {"doors": "I17"}, {"door": ["I17"]}, [1, 2], {"doors": [3]}):
        status, kind, body = call(url, "/api/goal", bad, token=TOKEN)
        assert status == 400, bad
        assert kind.startswith("application/json") and json.loads(body)["error"]
    assert backend.goals == []


def test_unknown_route_and_method(server):
    url, _ = server
    status, _, body = call(url, "/api/nothing")
    assert status == 404 and json.loads(body)["error"]
    status, _, body = call(url, "/api/goal", method="GET")
    assert status == 405


def test_stop_is_open_by_default_and_can_require_the_token(server):
    url, backend = server
    assert call(url, "/api/stop", {})[0] == 200
    assert backend.stops == 1
    closed = WebServerThread(dataclasses.replace(WebParams(token=TOKEN), open_stop=False),
                             backend, port=0)
    closed.start()
    try:
        u = closed.url.rstrip("/")
        assert call(u, "/api/stop", {})[0] == 401
        assert call(u, "/api/stop", {}, token=TOKEN)[0] == 200
    finally:
        closed.stop()
    assert backend.stops == 2


def test_teleop(server):
    url, backend = server
    status, _, body = call(url, "/api/teleop", {"command": "forward"}, token=TOKEN)
    assert status == 200
    status, _, body = call(url, "/api/teleop", {"autopilot": False}, token=TOKEN)
    assert json.loads(body) == {"ok": True, "autopilot": False, "hold_ms": 500.0,
                                "repeat_ms": 500.0 / 3}
    for bad in ({"command": "jump"}, {}, {"autopilot": "yes"}, {"command": "stop", "x": 1}):
        assert call(url, "/api/teleop", bad, token=TOKEN)[0] == 400, bad
    assert call(url, "/api/teleop", {"command": "stop"})[0] == 401
    assert backend.teleops == [("forward", None), (None, False)]
    assert backend.hold_s == 0.5  # web.teleop_hold_ms: a motion from the web is held


def test_teleop_motion_overtaken_by_a_stop_is_not_applied(server):
    """A motion numbered before the page's stop but arriving after it must not drive again."""
    url, backend = server

    def send(body):
        status, _, raw = call(url, "/api/teleop", body, token=TOKEN)
        assert status == 200, raw
        return json.loads(raw)

    send({"command": "forward", "client": "page1", "seq": 1})
    send({"command": "stop", "client": "page1", "seq": 3})
    late = send({"command": "forward", "client": "page1", "seq": 2})  # overtaken in transit
    assert late.get("ignored") == "out of order"
    send({"command": "forward", "client": "page2", "seq": 1})  # another page counts alone
    send({"command": "stop", "client": "page1", "seq": 2})  # a stop applies however late
    send({"command": "left", "client": "page1", "seq": 4})  # pressed again: newer, drives
    assert backend.teleops == [("forward", None), ("stop", None), ("forward", None),
                               ("stop", None), ("left", None)]
    for bad in ({"command": "stop", "seq": 1}, {"command": "stop", "client": "p", "seq": -1},
                {"command": "stop", "client": "", "seq": 1},
                {"command": "stop", "client": "p", "seq": True},
                {"command": "stop", "client": 5, "seq": 1}):
        assert call(url, "/api/teleop", bad, token=TOKEN)[0] == 400, bad


def test_keep_alive_survives_an_error_with_a_body(server):
    """An error answered before the body was read must not poison the next request."""
    import http.client

    url, _ = server
    host, port = url.removeprefix("http://").split(":")
    conn = http.client.HTTPConnection(host, int(port), timeout=5)
    conn.request("POST", "/api/goal", body=json.dumps({"doors": ["I17"]}),
                 headers={"Content-Type": "application/json"})
    r = conn.getresponse()
    assert r.status == 401
    r.read()
    conn.request("GET", "/api/status")
    r = conn.getresponse()
    assert r.status == 200 and json.loads(r.read())["mode"] == "idle"
    conn.close()


def test_the_pages_periodic_reads_give_way_and_stop_never_does(server):
    """GET /api/status and /map.png first let a pending localizer update go (the backend's
    give_way); STOP, goals and teleop never wait for it."""
    url, backend = server
    backend.gave_way = 0

    def give_way():
        backend.gave_way += 1

    backend.give_way = give_way
    call(url, "/api/status")
    call(url, "/map.png")
    assert backend.gave_way == 2
    call(url, "/api/stop", body={}, token=TOKEN)
    call(url, "/api/goal", body={"doors": ["wc"]}, token=TOKEN)
    assert backend.gave_way == 2 and backend.stops == 1 and backend.goals == [["wc"]]


def test_stop_ends_the_serve_loop_and_may_be_called_again():
    thread = WebServerThread(WebParams(), FakeBackend(), port=0)
    thread.start()
    assert http_call(thread.url.rstrip("/"), "/api/status")[0] == 200
    assert thread.stop() and not thread.is_alive()
    assert thread.stop()  # again: nothing left to do
    never_started = WebServerThread(WebParams(), FakeBackend(), port=0)
    assert never_started.stop()
