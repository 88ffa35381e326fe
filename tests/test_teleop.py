"""Keyboard teleop: key decoding and mapping (pure), raw-mode restore through a pty."""

from __future__ import annotations

import os
import pty
import select
import termios
import threading
import time

from mikes.params import DaemonParams
from mikes.teleop import RawTerminal, TeleopAction, TeleopThread, decode_keys, key_action

P = DaemonParams(teleop_speed_dps=200, teleop_turn_dps=100)


def test_decode_arrows_letters_space_and_esc():
    data = b"\x1b[A\x1b[B\x1b[C\x1b[D\x1bOAw \x1b"
    assert decode_keys(data) == ["up", "down", "right", "left", "up", "w", "space", "esc"]


def test_decode_skips_other_escape_sequences():
    assert decode_keys(b"\x1b[15~q") == ["q"]  # F5, then q


def test_key_mapping():
    assert key_action("up", P) == TeleopAction("drive", 200, 200)
    assert key_action("w", P) == TeleopAction("drive", 200, 200)
    assert key_action("down", P) == TeleopAction("drive", -200, -200)
    assert key_action("s", P) == TeleopAction("drive", -200, -200)
    # heading grows clockwise: turning right drives the left wheel forward
    assert key_action("right", P) == TeleopAction("drive", 100, -100)
    assert key_action("d", P) == TeleopAction("drive", 100, -100)
    assert key_action("left", P) == TeleopAction("drive", -100, 100)
    assert key_action("a", P) == TeleopAction("drive", -100, 100)  # WASD: a turns left
    assert key_action("A", P) == TeleopAction("drive", -100, 100)
    assert key_action("space", P) == TeleopAction("stop")
    assert key_action("p", P) == TeleopAction("autopilot")  # not a direction key
    assert key_action("q", P) == TeleopAction("quit")
    assert key_action("esc", P) == TeleopAction("quit")
    assert key_action("x", P) is None


def test_status_line_says_mode_command_pose_localized_and_refusals():
    from mikes.teleop import status_line

    line = status_line({"mode": "teleop", "autopilot": False, "last_command": "Stop",
                        "pose": {"x_mm": 860.0, "y_mm": 35450.0, "heading_deg": 3.0},
                        "localized": True, "spread_mm": 42.0,
                        "reason": "obstacle ahead: forward refused"})
    assert line == ("teleop (autopilot off) · cmd Stop · x 0.86 m y 35.45 m heading 3° · "
                    "localized ±42 mm · obstacle ahead: forward refused")
    assert "\n" not in line
    assert len(status_line({"mode": "idle", "reason": "x" * 300}, 60)) == 60


def test_raw_terminal_is_restored():
    master, slave = pty.openpty()
    try:
        before = termios.tcgetattr(slave)
        term = RawTerminal(slave)
        assert term.enter()
        during = termios.tcgetattr(slave)
        assert during[3] & termios.ICANON == 0 and during[3] & termios.ECHO == 0
        term.restore()
        term.restore()  # idempotent
        assert termios.tcgetattr(slave) == before
    finally:
        os.close(master)
        os.close(slave)


def test_not_a_terminal_changes_nothing():
    r, w = os.pipe()
    try:
        assert RawTerminal(r).enter() is False
    finally:
        os.close(r)
        os.close(w)


def test_thread_reads_keys_from_a_pty_and_restores_it():
    master, slave = pty.openpty()
    before = termios.tcgetattr(slave)
    actions: list[TeleopAction] = []
    got = threading.Event()

    def on_action(a):
        actions.append(a)
        if a.kind == "quit":
            got.set()

    t = TeleopThread(slave, P, on_action)
    try:
        t.start()
        deadline = time.monotonic() + 5
        while termios.tcgetattr(slave)[3] & termios.ICANON and time.monotonic() < deadline:
            time.sleep(0.01)
        os.write(master, b"w\x1b[C q")
        assert got.wait(5)
        t.stop()
        t.join(5)
        assert [a.kind for a in actions] == ["drive", "drive", "stop", "quit"]
        assert termios.tcgetattr(slave) == before
    finally:
        os.close(master)
        os.close(slave)


# --------------------------------------------------------------------------------------------
# The whole daemon driven from a keyboard on a pseudo-terminal


def test_daemon_teleop_keys_reach_the_base_board_and_the_terminal_is_restored(tmp_path):
    from daemon_harness import SimDaemon

    from mikes.records import Stop, Velocity

    master, slave = pty.openpty()
    before = termios.tcgetattr(slave)
    d = SimDaemon(tmp_path, args=("--teleop",), stdin=slave,
                  extra={"daemon": {"teleop_speed_dps": 200, "teleop_turn_dps": 100}})
    try:
        d.wait_ready()
        # the daemon switched its terminal to cbreak mode
        deadline = time.monotonic() + 10
        while termios.tcgetattr(slave)[3] & termios.ICANON and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not termios.tcgetattr(slave)[3] & termios.ICANON

        def key_then_command(key: bytes, want, timeout_s: float = 3.0):
            t = time.monotonic()
            os.write(master, key)
            end = time.monotonic() + timeout_s
            while time.monotonic() < end:
                if any(c == want for c in d.received_after(t)):
                    return
                time.sleep(0.02)
            raise AssertionError(f"{key!r}: no {want} in {d.received_after(t)[:5]}")

        key_then_command(b"w", Velocity(200, 200))
        s = d.wait_status(lambda s: s["mode"] == "teleop", 3, "teleop mode")
        assert s["autopilot"] is False
        # the console keyboard latches: still driving well past the web's hold (0.5 s)
        t_latched = time.monotonic()
        time.sleep(1.2)
        assert not any(isinstance(c, Stop) for c in d.received_after(t_latched))
        assert Velocity(200, 200) in d.received_after(t_latched + 1.0)
        # the terminal shows the live status line, rewritten in place
        shown = b""
        end = time.monotonic() + 5
        while b"cmd Velocity 200 200" not in shown and time.monotonic() < end:
            if select.select([master], [], [], 0.1)[0]:
                shown += os.read(master, 4096)
        want = "\r\x1b[Kteleop (autopilot off) · cmd Velocity 200 200".encode()
        assert want in shown, shown[-300:]
        key_then_command(b"a", Velocity(-100, 100))
        key_then_command(b" ", Stop())
        key_then_command(b"\x1b[C", Velocity(100, -100))
        key_then_command(b"\x1b[A", Velocity(200, 200))
        t_quit = time.monotonic()
        os.write(master, b"q")
        rc = d.proc.wait(5)
        assert rc == 0, f"exit status {rc}\n{d.output()}"
        after = d.wait_received_after(t_quit)
        assert after and isinstance(after[-1], Stop), after
        assert termios.tcgetattr(slave) == before
    finally:
        d.close()
        os.close(master)
        os.close(slave)
