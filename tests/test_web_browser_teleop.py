"""Driving from the page in headless Chromium: held, not latched (see test_web_browser.py)."""

from __future__ import annotations

import math
import re
import time

from test_web_browser import chromium, pytestmark  # noqa: F401 - the same skip

from mikes.records import Stop, Velocity


def _distance_mm(a, b) -> float:
    return math.hypot(a.x_mm - b.x_mm, a.y_mm - b.y_mm)


def test_hold_forward_for_2_s_drives_release_stops(tmp_path):
    from daemon_harness import TOKEN, SimDaemon
    from playwright.sync_api import expect

    d = SimDaemon(tmp_path)
    try:
        d.wait_ready()
        with chromium() as browser:
            page = browser.new_page()
            page.goto(f"{d.url}/#token={TOKEN}")
            forward = page.locator('#pad button[data-command="forward"]')
            expect(forward).to_be_visible()
            forward.hover()
            start = d.sim.robot.true_pose
            t_down = time.monotonic()
            page.mouse.down()
            expect(forward).to_have_class(re.compile(r"\bheld\b"))
            page.wait_for_timeout(2000)
            t_up = time.monotonic()
            held = [(t, c) for t, c in list(d.received) if t_down <= t <= t_up]
            moving = [t for t, c in held if isinstance(c, Velocity) and c.left_dps > 0
                      and c.right_dps > 0]
            assert len(moving) >= 10, held[:10]
            assert not any(isinstance(c, Stop) for t, c in held if t > moving[0]), held
            moved = d.sim.robot.true_pose
            assert _distance_mm(start, moved) > 100.0
            expect(page.locator("#mode")).to_have_text("teleop")
            page.mouse.up()
            expect(forward).not_to_have_class(re.compile(r"\bheld\b"))
            deadline = time.monotonic() + 2.0
            while d.first_stop_wall_after(t_up) is None and time.monotonic() < deadline:
                time.sleep(0.01)
            t_stop = d.first_stop_wall_after(t_up)
            assert t_stop is not None and t_stop - t_up < 1.0
            expect(page.locator("#drive-message")).to_contain_text("Stopped")
            time.sleep(0.5)
            after = d.received_after(t_stop)
            assert not any(isinstance(c, Velocity) and c.left_dps > 0 for c in after)
            still = d.sim.robot.true_pose
            time.sleep(0.5)
            assert _distance_mm(still, d.sim.robot.true_pose) < 5.0
        rc, _ = d.terminate()
        assert rc == 0, f"exit status {rc}\n{d.output()}"
    finally:
        d.close()
