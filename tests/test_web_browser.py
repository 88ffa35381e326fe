"""The web page in headless Chromium (Playwright driving Debian's /usr/bin/chromium).

``scripts/setup.sh --browser`` (run by scripts/test.sh) installs chromium; without it the test
is skipped, saying so.
"""

from __future__ import annotations

import os
import time

import pytest

CHROMIUM = "/usr/bin/chromium"
ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
        "--disable-component-update", "--disable-sync"]

pytestmark = pytest.mark.skipif(
    not os.path.exists(CHROMIUM),
    reason=f"{CHROMIUM} is absent: run `bash scripts/setup.sh --browser` to install chromium")


def test_pick_a_room_send_it_see_the_state_change_and_stop(tmp_path):
    from daemon_harness import TOKEN, SimDaemon
    from playwright.sync_api import expect, sync_playwright

    from mikes.records import Stop

    d = SimDaemon(tmp_path, show_gui=True)
    try:
        d.wait_ready()
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS, headless=True)
            try:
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
                expect(page.locator("#mode")).to_have_text("driving", timeout=15000)
                expect(page.locator("#s-goal")).to_have_text("I3")
                expect(page.locator("#s-eta")).not_to_have_text("–")
                # the live picture is there
                page.wait_for_function(
                    "document.getElementById('map').naturalWidth > 100", timeout=10000)
                t = time.monotonic()
                page.click("#stop")
                expect(page.locator("#mode")).to_have_text("stopped", timeout=5000)
                expect(page.locator("#s-reason")).to_have_text("STOP pressed")
                assert any(isinstance(c, Stop) for c in d.received_after(t))
                # the STOP button stays in view when the page is scrolled
                page.mouse.wheel(0, 3000)
                expect(page.locator("#stop")).to_be_in_viewport()
            finally:
                browser.close()
        assert d.status()["queue"] == []
        rc, _ = d.terminate()
        assert rc == 0, f"exit status {rc}\n{d.output()}"
    finally:
        d.close()
