"""The web page in headless Chromium (Playwright driving Debian's /usr/bin/chromium).

``scripts/setup.sh --browser`` (run by scripts/test.sh) installs chromium; without it the test
is skipped, saying so.
"""

from __future__ import annotations

import os
import time
from collections.abc import Iterator
from contextlib import contextmanager

import pytest

CHROMIUM = "/usr/bin/chromium"
ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
        "--disable-component-update", "--disable-sync"]

pytestmark = pytest.mark.skipif(
    not os.path.exists(CHROMIUM),
    reason=f"{CHROMIUM} is absent: run `bash scripts/setup.sh --browser` to install chromium")


@contextmanager
def chromium() -> Iterator:
    """Headless Debian Chromium under Playwright, closed however the test ends."""
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS, headless=True)
        try:
            yield browser
        finally:
            browser.close()


def test_pick_a_room_send_it_see_the_state_change_and_stop(tmp_path):
    from daemon_harness import TOKEN, SimDaemon
    from playwright.sync_api import expect

    from mikes.records import Stop

    d = SimDaemon(tmp_path, show_gui=True)
    try:
        d.wait_ready()
        with chromium() as browser:
            page = browser.new_page()
            page.goto(f"{d.url}/#token={TOKEN}")
            expect(page.locator("#stop")).to_be_visible()
            expect(page.locator("#doors li")).not_to_have_count(0)
            page.fill("#search", "I3")
            room = page.locator('#doors li[data-name="I3"]')
            expect(room).to_be_visible()
            room.click()
            expect(page.locator("#stops li")).to_have_text(["I3remove"])
            page.click("#send-button")
            expect(page.locator("#message")).to_contain_text("Sent: I3")
            # Enter in the search box adds the room; the same room twice in a row does not
            page.fill("#search", "wc")
            page.press("#search", "Enter")
            page.press("#search", "Enter")
            expect(page.locator("#stops li")).to_have_text(["wcremove"])
            expect(page.locator("#message")).to_contain_text("already the last stop")
            page.click("#append-button")
            expect(page.locator("#message")).to_contain_text(
                "Added; the route is now: I3 → wc")
            page.fill("#search", "zzz")
            expect(page.locator("#doors li")).to_have_text(["No room matches “zzz”."])
            expect(page.locator("#mode")).to_have_text("driving", timeout=15000)
            expect(page.locator("#s-goal")).to_have_text("I3")
            expect(page.locator("#s-queue")).to_have_text("wc")
            expect(page.locator("#s-eta")).not_to_have_text("–")
            # the live picture is there
            page.wait_for_function(
                "document.getElementById('map').naturalWidth > 100", timeout=10000)
            t = time.monotonic()
            page.click("#stop")
            expect(page.locator("#mode")).to_have_text("stopped", timeout=5000)
            expect(page.locator("#s-reason")).to_have_text("STOP pressed")
            expect(page.locator("#s-problems")).to_have_text("none")
            assert any(isinstance(c, Stop) for c in d.received_after(t))
            # the STOP button stays in view when the page is scrolled
            page.mouse.wheel(0, 3000)
            expect(page.locator("#stop")).to_be_in_viewport()
        assert d.status()["queue"] == []
        rc, _ = d.terminate()
        assert rc == 0, f"exit status {rc}\n{d.output()}"
    finally:
        d.close()


def _colour_share(png: bytes, rgb: tuple[int, int, int], rows: int) -> float:
    """Share of the screenshot's first ``rows`` rows within 6 of ``rgb`` (the map's colours)."""
    import io

    import cairo
    import numpy as np

    surf = cairo.ImageSurface.create_from_png(io.BytesIO(png))
    h, w = surf.get_height(), surf.get_width()
    data = np.frombuffer(surf.get_data(), dtype=np.uint8).reshape(h, surf.get_stride())
    img = data[:rows, : w * 4].reshape(min(rows, h), w, 4)[..., 2::-1].astype(int)
    return float((np.abs(img - np.array(rgb)).max(axis=2) <= 6).mean())


def test_phone_shows_the_map_first_and_legible_and_asks_for_the_token(tmp_path):
    from daemon_harness import SimDaemon
    from playwright.sync_api import expect

    d = SimDaemon(tmp_path, show_gui=True)
    try:
        d.wait_ready()
        with chromium() as browser:
            phone = browser.new_context(viewport={"width": 390, "height": 844},
                                        device_scale_factor=1, is_mobile=True,
                                        has_touch=True)
            page = phone.new_page()
            page.goto(f"{d.url}/")  # no token in the link
            page.wait_for_function(
                "document.getElementById('map').naturalWidth > 100", timeout=15000)
            box = page.locator("#map").bounding_box()
            assert box["y"] < 200 and box["height"] > 400, box  # first, and large
            scale = page.evaluate("(() => { const m = document.getElementById('map');"
                                  " return m.clientWidth / m.naturalWidth; })()")
            assert scale * 12 >= 8, scale  # door labels (12 px in the PNG) stay legible
            shot = page.screenshot()
            (tmp_path / "phone.png").write_bytes(shot)
            # the map's corridor white and block grey fill the first screen's upper half
            assert _colour_share(shot, (219, 219, 214), 844 // 2) > 0.05
            expect(page.locator("#stop")).to_be_in_viewport()
            # without a token the page says so (401), not "wrong token"
            page.fill("#search", "I3")
            page.press("#search", "Enter")
            page.click("#send-button")
            expect(page.locator("#message")).to_contain_text("needs the robot's access token")
            page.fill("#token", "not-the-token")
            page.click("#send-button")
            expect(page.locator("#message")).to_contain_text("Wrong access token")
            # the status's problems are shown, newest last
            shown = page.evaluate(
                "(() => { renderProblems({plan_error: 'no path to I4', link_errors: "
                "{base: '', lidar: 'read timeout'}, errors: ['gave up on I4']}); "
                "return document.getElementById('s-problems').innerText; })()")
            assert shown.split("\n") == ["plan: no path to I4", "lidar: read timeout",
                                          "gave up on I4"], shown
    finally:
        d.close()
