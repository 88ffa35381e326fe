"""The web page and its JSON API, on the standard library's ``ThreadingHTTPServer``.

The server only talks to a :class:`WebBackend` (the daemon implements it); it owns no robot
state. It binds ``WebParams.host`` (127.0.0.1 unless configured otherwise).

JSON API
========

All answers are JSON (``Content-Type: application/json``) except the page, its static files and
``/map.png``. Errors are ``{"error": "<one line naming the problem>"}`` with a 4xx status.
Commands carry the token of ``web.token`` in the header ``X-Mikes-Token``; a missing token gets
401, a wrong one 403. ``GET`` of status, doors and the map needs the token only when
``web.public_status`` is false. ``POST /api/stop`` needs no token while ``web.open_stop`` is true
(anyone may stop the robot).

``GET /api/status``
    The robot's state::

        {"mode": "driving", "reason": "", "autopilot": true,
         "pose": {"x_mm": 5230.0, "y_mm": 8120.0, "heading_deg": 91.5, "source": "mcl"},
         "localized": true, "spread_mm": 21.0, "spread_deg": 0.8,
         "goal": "I17", "queue": ["I17", "wc"], "arrived": ["H3"],
         "distance_to_goal_mm": 4210.0, "remaining_mm": 5020.0, "eta_s": 17.5,
         "plan_error": "", "last_command": "Velocity 210 180",
         "links": {"base": "ok", "lidar": "ok"}, "link_errors": {"base": "", "lidar": ""},
         "mcl": {"updates": 812, "update_ms": 4.6, "particles": 2000},
         "odometry_calibration": {"scale": 1.0213, "scale_sigma": 0.0061, ...},
         "errors": [], "uptime_s": 81.2,
         "true_pose": {"x_mm": ..., "y_mm": ..., "heading_deg": ...}}

    ``mode``: ``idle``, ``planning``, ``localizing``, ``driving``, ``arrived``, ``stopped`` (a
    safety stop or the STOP button; ``reason`` says which), ``failed`` (goal given up),
    ``teleop`` or ``shutdown``. ``pose.source``: ``start``, ``odometry`` or ``mcl``. Links:
    ``ok``, ``stale``, ``no data`` or ``down``. ``true_pose`` only in simulation; ``eta_s``,
    ``remaining_mm`` and ``distance_to_goal_mm`` are null without a goal. ``odometry_calibration``:
    what the odometry's self-calibration learned (:mod:`mikes.mcl.calibration`): ``scale``
    (true travel / odometry travel) and its σ ``scale_sigma``, ``drift_deg_per_m``,
    ``turn_scale`` with their σ, and the stretches used / rejected / dropped.

``GET /api/doors``
    The map's doors in the map's order:
    ``{"doors": [{"name": "I17", "label": "I17", "x_mm": 5230, "y_mm": 8120, "glass": false}]}``.

``GET /map.png``
    The newest live picture (PNG); 503 while none has been drawn yet (or ``show_gui`` is false).

``POST /api/goal`` with ``{"doors": ["I17", "wc"], "mode": "replace"}``
    Visit the doors in this order: ``"mode": "replace"`` (the default) replaces the goal queue,
    ``"append"`` adds them after it; a stop equal to the one before it is dropped. 200
    ``{"ok": true, "queue": [...]}`` (the whole new queue); an unknown door → 404 naming it (no
    file paths); bad JSON, not a non-empty list of names, another mode or field → 400.

``POST /api/stop``
    Stop the motors now and clear the goal queue. 200 ``{"ok": true}``. Never rate-limited.

``POST /api/teleop`` with ``{"command": "forward"|"backward"|"left"|"right"|"stop"}`` or
``{"autopilot": true|false}``
    Drive by hand (switches the autopilot off) or switch the autopilot; the safety stop still
    applies. A motion is held, not latched: it lasts ``web.teleop_hold_ms`` unless the same
    command comes again (the page repeats it while its button or key is held), then ``@S``;
    ``stop`` ends it at once. 200 ``{"ok": true, "autopilot": false, "hold_ms": 500.0,
    "repeat_ms": 166.7}`` (how often to repeat a held motion); anything else → 400.
    Optional ``"client"`` (a string of at most 64 characters the page draws once) and ``"seq"``
    (an integer it counts up per request): requests travel on separate connections, so a motion
    sent before a stop can arrive after it; one numbered below the newest stop (or below the
    newest request) of its client is answered ``{"ok": true, "ignored": "out of order"}`` and
    not applied.

Any other path → 404, a known path with another method → 405, a body over 64 KiB → 413.

Commands (goal, teleop motions and the autopilot switch) are rate-limited per client address:
``web.command_burst`` at once, ``web.commands_per_s`` on average; beyond that 429 with
``Retry-After`` (whole seconds) and the wait in the message. A refused command is not applied.
``POST /api/stop`` and the teleop ``stop`` are never limited or counted.

The page itself is ``GET /`` (``static/index.html``) with ``/static/app.js`` and
``/static/style.css``: no framework, no CDN.
"""

from __future__ import annotations

import contextlib
import hmac
import json
import logging
import math
import os
import selectors
import threading
import time
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import Any, Protocol

from mikes.errors import MikesError
from mikes.params import WebParams
from mikes.web.ratelimit import RateLimiter

log = logging.getLogger(__name__)

STATIC_DIR = Path(__file__).with_name("static")
MAX_BODY_BYTES = 64 * 1024
TOKEN_HEADER = "X-Mikes-Token"
_CONTENT_TYPES = {
    ".html": "text/html; charset=utf-8",
    ".js": "text/javascript; charset=utf-8",
    ".css": "text/css; charset=utf-8",
    ".png": "image/png",
    ".svg": "image/svg+xml",
}
TELEOP_COMMANDS = ("forward", "backward", "left", "right", "stop")


class WebBackend(Protocol):
    """What the web server needs from the daemon."""

    def status(self) -> dict[str, Any]: ...

    def doors(self) -> list[dict[str, Any]]: ...

    def map_png(self) -> bytes | None: ...

    def set_goals(self, doors: list[str], append: bool = False) -> list[str]:
        """Queue the doors, replacing the queue or appended to it; the new queue (raises a
        MikesError whose message names an unknown door)."""
        ...

    def stop(self) -> None: ...

    def teleop(self, command: str | None, autopilot: bool | None, hold_s: float) -> bool:
        """Apply a keyboard-like command or an autopilot switch; return the autopilot flag.
        A motion lasts ``hold_s`` unless it is repeated."""
        ...


class RequestError(Exception):
    """A bad request: HTTP status and a one-line message."""

    def __init__(self, status: HTTPStatus, message: str,
                 headers: dict[str, str] | None = None) -> None:
        super().__init__(message)
        self.status = status
        self.headers = headers or {}


GOAL_MODES = ("replace", "append")


def _goal_request(body: Any) -> tuple[list[str], bool]:
    """``{"doors": [...], "mode": "replace"|"append"}`` → (names, append); 400 otherwise."""
    usage = 'expected {"doors": ["NAME", ...], "mode": "replace" or "append"}'
    if not isinstance(body, dict):
        raise RequestError(HTTPStatus.BAD_REQUEST, usage)
    unknown = set(body) - {"doors", "mode"}
    if unknown:
        raise RequestError(HTTPStatus.BAD_REQUEST,
                           f"unknown field(s): {', '.join(sorted(map(str, unknown)))}; {usage}")
    doors = body.get("doors")
    if (not isinstance(doors, list) or not doors
            or not all(isinstance(d, str) and d.strip() for d in doors)):
        raise RequestError(HTTPStatus.BAD_REQUEST, f"{usage} with at least one name")
    mode = body.get("mode", "replace")
    if mode not in GOAL_MODES:
        raise RequestError(HTTPStatus.BAD_REQUEST, f"mode {mode!r}: {usage}")
    return [d.strip() for d in doors], mode == "append"


#: the name of the thread that serves one client connection (one per kept-alive connection)
CONNECTION_THREAD = "web-connection"


class _Server(ThreadingHTTPServer):
    """The standard library's server, its connection threads named :data:`CONNECTION_THREAD`
    (not ``Thread-N (process_request_thread)``), so that the per-thread figures say what
    they are."""

    def process_request_thread(self, request: Any, client_address: Any) -> None:
        threading.current_thread().name = CONNECTION_THREAD
        super().process_request_thread(request, client_address)


def make_server(params: WebParams, backend: WebBackend, port: int | None = None
                ) -> ThreadingHTTPServer:
    """Bind the server (``port`` overrides the config, 0 picks a free port)."""
    import errno

    handler = _make_handler(params, backend)
    port = params.port if port is None else port
    try:
        server = _Server((params.host, port), handler)
    except OSError as exc:
        where = f"{params.host}:{port}"
        if exc.errno == errno.EADDRINUSE:
            raise MikesError(f"web.port {port}: {where} is already in use (another mikes?); "
                             "set web.port to a free port, or 0 to pick one") from None
        if exc.errno == errno.EACCES:
            raise MikesError(f"web.port {port}: not allowed to listen on {where} (ports below "
                             "1024 need privileges); set web.port") from None
        raise MikesError(f"web.host {params.host}: cannot listen on {where}: "
                         f"{exc.strerror or exc}") from None
    server.daemon_threads = True
    return server


class TeleopOrder:
    """Per page, the newest teleop request number seen: a request numbered below it arrived
    out of order (a motion overtaken by the stop that followed it) and must not drive.
    Bounded: the oldest clients are forgotten first."""

    MAX_CLIENTS = 64

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._newest: dict[str, int] = {}

    def admit(self, client: str, seq: int) -> bool:
        """True when ``seq`` is the newest of ``client`` so far (and remember it)."""
        with self._lock:
            last = self._newest.pop(client, None)
            if last is not None and seq < last:
                self._newest[client] = last
                return False
            self._newest[client] = seq
            while len(self._newest) > self.MAX_CLIENTS:
                del self._newest[next(iter(self._newest))]
            return True


class WebServerThread(threading.Thread):
    """Serves until :meth:`stop`; the bound address is known once constructed.

    The serve loop sleeps until a request or :meth:`stop` arrives (a wake-up pipe), instead of
    polling for the stop 20 times a second as ``serve_forever`` would have to."""

    def __init__(self, params: WebParams, backend: WebBackend, port: int | None = None) -> None:
        super().__init__(name="web", daemon=True)
        self.server = make_server(params, backend, port)
        host, bound_port = self.server.server_address[:2]
        self.url = f"http://{host}:{bound_port}/"
        self._quit = threading.Event()
        self._wake_r, self._wake_w = os.pipe()
        os.set_blocking(self._wake_w, False)
        self._closed = False

    def run(self) -> None:
        server = self.server
        with selectors.DefaultSelector() as selector:
            selector.register(server, selectors.EVENT_READ)
            selector.register(self._wake_r, selectors.EVENT_READ)
            while not self._quit.is_set():
                ready = selector.select()
                if self._quit.is_set():
                    break
                if any(key.fileobj is server for key, _ in ready):
                    server._handle_request_noblock()  # accept; the handler gets its thread
                server.service_actions()

    def stop(self, timeout_s: float = 1.0) -> bool:
        """Stop serving, waiting at most ``timeout_s``; True when the server stopped.

        The serve loop is woken at once. Request threads are daemon threads: a client that
        keeps its connection open holds only its own thread, never the exit.
        """
        if self._closed:
            return True  # (its pipe's descriptors may belong to another file by now)
        self._quit.set()
        with contextlib.suppress(OSError):  # full: it is woken already
            os.write(self._wake_w, b"x")
        if self.is_alive():
            self.join(timeout_s)
            if self.is_alive():
                return False
        if not self._closed:
            self._closed = True
            self.server.server_close()
            for fd in (self._wake_r, self._wake_w):
                with contextlib.suppress(OSError):
                    os.close(fd)
        return True


def _make_handler(params: WebParams, backend: WebBackend) -> type[BaseHTTPRequestHandler]:
    limiter = RateLimiter(params.commands_per_s, params.command_burst)
    teleop_order = TeleopOrder()

    class Handler(BaseHTTPRequestHandler):
        server_version = "mikes/0.1"
        protocol_version = "HTTP/1.1"
        # headers and body go out in two writes: without TCP_NODELAY the body of every answer
        # on a kept-alive connection waits for the client's delayed ACK (~40 ms)
        disable_nagle_algorithm = True

        def log_message(self, fmt: str, *args: Any) -> None:  # route to logging, not stderr
            if not log.isEnabledFor(logging.DEBUG):
                return  # (every request comes here: no formatting for a line not logged)
            # a request line may carry the token (someone typed ?token=…): never log it
            log.debug("%s %s", self.address_string(),
                      (fmt % args).replace(params.token, "<token>"))

        # -- dispatch ------------------------------------------------------------------------
        def do_GET(self) -> None:  # noqa: N802 - the standard library's name
            self._dispatch("GET")

        def do_POST(self) -> None:  # noqa: N802
            self._dispatch("POST")

        def do_PUT(self) -> None:  # noqa: N802
            self._dispatch("PUT")

        def do_DELETE(self) -> None:  # noqa: N802
            self._dispatch("DELETE")

        def _dispatch(self, method: str) -> None:
            self._body_read = False  # one handler serves every request of a kept-alive connection
            path = self.path.split("?", 1)[0].split("#", 1)[0]
            routes = {
                ("GET", "/"): self._page,
                ("GET", "/index.html"): self._page,
                ("GET", "/api/status"): self._status,
                ("GET", "/api/doors"): self._doors,
                ("GET", "/map.png"): self._map,
                ("POST", "/api/goal"): self._goal,
                ("POST", "/api/stop"): self._stop,
                ("POST", "/api/teleop"): self._teleop,
            }
            try:
                route = routes.get((method, path))
                if route is None and method == "GET" and path.startswith("/static/"):
                    self._static(path[len("/static/"):])
                    return
                if route is None:
                    if any(p == path for (_, p) in routes):
                        raise RequestError(HTTPStatus.METHOD_NOT_ALLOWED,
                                           f"{method} is not allowed on {path}")
                    raise RequestError(HTTPStatus.NOT_FOUND, f"no such page: {path}")
                route()
            except RequestError as exc:
                self._drain_body()
                self._json(exc.status, {"error": str(exc)}, exc.headers)
            except MikesError as exc:
                self._json(HTTPStatus.BAD_REQUEST, {"error": str(exc)})
            except Exception:  # a bug in a backend call: answer, log, keep serving
                log.exception("web request %s %s failed", method, path)
                self._json(HTTPStatus.INTERNAL_SERVER_ERROR, {"error": "internal error"})

        # -- helpers -------------------------------------------------------------------------
        def _send(self, status: HTTPStatus, body: bytes, content_type: str,
                  cache: bool = False, headers: dict[str, str] | None = None) -> None:
            self.send_response(status)
            self.send_header("Content-Type", content_type)
            for name, value in (headers or {}).items():
                self.send_header(name, value)
            self.send_header("Content-Length", str(len(body)))
            if not cache:
                self.send_header("Cache-Control", "no-store")
            self.end_headers()
            if self.command != "HEAD":
                self.wfile.write(body)

        def _json(self, status: HTTPStatus, payload: Any,
                  headers: dict[str, str] | None = None) -> None:
            body = json.dumps(payload, ensure_ascii=False, allow_nan=False).encode("utf-8")
            self._send(status, body, "application/json; charset=utf-8", headers=headers)

        def _check_token(self) -> None:
            given = self.headers.get(TOKEN_HEADER)
            if given is None:
                raise RequestError(HTTPStatus.UNAUTHORIZED,
                                   f"this needs the token in the header {TOKEN_HEADER}")
            if not hmac.compare_digest(given.encode("utf-8"), params.token.encode("utf-8")):
                raise RequestError(HTTPStatus.FORBIDDEN, "wrong token")

        def _check_rate(self) -> None:
            """A command over this client's rate → 429 (checked after the token: requests
            with a wrong one never reach the robot and do not use up the owner's budget)."""
            client = self.client_address[0]
            wait_s = limiter.allow(client, time.monotonic())
            if wait_s > 0.0:
                raise RequestError(
                    HTTPStatus.TOO_MANY_REQUESTS,
                    f"too many commands from {client}: at most {params.command_burst} at once "
                    f"and {params.commands_per_s:g} a second; retry in {wait_s:.2f} s",
                    {"Retry-After": str(max(1, math.ceil(wait_s)))})

        def _check_read(self) -> None:
            if not params.public_status:
                self._check_token()

        def _drain_body(self) -> None:
            length = self.headers.get("Content-Length")
            try:
                n = int(length) if length else 0
            except ValueError:
                n = 0
            if 0 < n <= MAX_BODY_BYTES and not getattr(self, "_body_read", False):
                self._body_read = True
                self.rfile.read(n)
            elif n > MAX_BODY_BYTES:
                self.close_connection = True

        def _body_json(self) -> Any:
            length = self.headers.get("Content-Length")
            try:
                n = int(length) if length is not None else 0
            except ValueError:
                raise RequestError(HTTPStatus.BAD_REQUEST, "bad Content-Length") from None
            if n > MAX_BODY_BYTES:
                raise RequestError(HTTPStatus.REQUEST_ENTITY_TOO_LARGE,
                                   f"request body over {MAX_BODY_BYTES} bytes")
            raw = self.rfile.read(n) if n > 0 else b""
            self._body_read = True
            if not raw.strip():
                raise RequestError(HTTPStatus.BAD_REQUEST, "the request needs a JSON body")
            try:
                return json.loads(raw.decode("utf-8"))
            except (UnicodeDecodeError, json.JSONDecodeError) as exc:
                raise RequestError(HTTPStatus.BAD_REQUEST, f"body is not valid JSON: {exc}") \
                    from None

        # -- routes --------------------------------------------------------------------------
        def _page(self) -> None:
            self._static("index.html")

        def _static(self, name: str) -> None:
            target = (STATIC_DIR / name).resolve()
            if STATIC_DIR.resolve() not in target.parents or not target.is_file():
                raise RequestError(HTTPStatus.NOT_FOUND, f"no such file: {name}")
            kind = _CONTENT_TYPES.get(target.suffix, "application/octet-stream")
            self._send(HTTPStatus.OK, target.read_bytes(), kind)

        def _give_way(self) -> None:
            """The page's periodic reads (status, map) let a pending localizer update go first
            (the backend's ``give_way``, bounded; a backend without it does not wait). Never
            for STOP, goals or teleop."""
            give_way = getattr(backend, "give_way", None)
            if give_way is not None:
                give_way()

        def _status(self) -> None:
            self._check_read()
            self._give_way()
            self._json(HTTPStatus.OK, backend.status())

        def _doors(self) -> None:
            self._check_read()
            self._json(HTTPStatus.OK, {"doors": backend.doors()})

        def _map(self) -> None:
            self._check_read()
            self._give_way()
            png = backend.map_png()
            if png is None:
                raise RequestError(HTTPStatus.SERVICE_UNAVAILABLE, "no picture drawn yet")
            self._send(HTTPStatus.OK, png, "image/png")

        def _goal(self) -> None:
            self._check_token()
            self._check_rate()
            body = self._body_json()
            doors, append = _goal_request(body)
            try:
                queue = backend.set_goals(doors, append=append)
            except MikesError as exc:  # no server paths in an answer: the public message
                raise RequestError(HTTPStatus.NOT_FOUND, getattr(exc, "public", str(exc))) \
                    from None
            self._json(HTTPStatus.OK, {"ok": True, "queue": queue})

        def _stop(self) -> None:
            if not params.open_stop:
                self._check_token()
            self._drain_body()
            backend.stop()
            self._json(HTTPStatus.OK, {"ok": True})

        def _teleop(self) -> None:
            self._check_token()
            body = self._body_json()
            if not isinstance(body, dict):
                raise RequestError(HTTPStatus.BAD_REQUEST, "expected a JSON object")
            command = body.get("command")
            autopilot = body.get("autopilot")
            client, seq = body.get("client"), body.get("seq")
            unknown = set(body) - {"command", "autopilot", "client", "seq"}
            if unknown:
                raise RequestError(HTTPStatus.BAD_REQUEST,
                                   f"unknown field(s): {', '.join(sorted(unknown))}")
            if command is None and autopilot is None:
                raise RequestError(HTTPStatus.BAD_REQUEST, 'expected "command" or "autopilot"')
            if command is not None and command not in TELEOP_COMMANDS:
                raise RequestError(HTTPStatus.BAD_REQUEST,
                                   f"unknown command {command!r}; use one of "
                                   + ", ".join(TELEOP_COMMANDS))
            if autopilot is not None and not isinstance(autopilot, bool):
                raise RequestError(HTTPStatus.BAD_REQUEST, '"autopilot" must be true or false')
            if (client is None) != (seq is None):
                raise RequestError(HTTPStatus.BAD_REQUEST, '"client" and "seq" go together')
            if client is not None and (not isinstance(client, str) or not 0 < len(client) <= 64):
                raise RequestError(HTTPStatus.BAD_REQUEST,
                                   '"client" must be a string of 1 to 64 characters')
            if seq is not None and (isinstance(seq, bool) or not isinstance(seq, int)
                                    or seq < 0):
                raise RequestError(HTTPStatus.BAD_REQUEST, '"seq" must be an integer >= 0')
            if command != "stop" or autopilot is not None:  # a stop is never limited
                self._check_rate()
            # A stop always applies; only a motion or switch overtaken by a newer request of
            # the same page is dropped.
            if (client is not None and not teleop_order.admit(client, seq)
                    and command != "stop"):
                self._json(HTTPStatus.OK, {"ok": True, "ignored": "out of order"})
                return
            state = backend.teleop(command, autopilot, params.teleop_hold_ms / 1000.0)
            self._json(HTTPStatus.OK, {"ok": True, "autopilot": state,
                                       "hold_ms": params.teleop_hold_ms,
                                       "repeat_ms": params.teleop_repeat_ms})

    return Handler
