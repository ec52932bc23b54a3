"""Assigning SlimeVR trackers on the trackers page (``assign.html``) in a real headless Chromium:
the third-party ``slimevr-tracker-emulator`` sends to a real ``imucap serve``; a tap on a body
segment, then one emulated tracker shaken (rotating quaternions) is highlighted, confirmed and
saved (``GET /api/trackers``) and shown on the picture; a tracker tapped in the list is assigned
the same way and unassigned again; on a desktop and at phone size (390 px, nothing wider).

Needs the Debian ``chromium`` package and the Python ``playwright`` package; skipped otherwise.
"""

from __future__ import annotations

import pytest

from backend.testing.browser import CHROMIUM, chromium_browser
from fusion.math import quaternion as qt
from tests.backend.server_harness import running_server, wait_until
from tests.backend.slimevr_helpers import EMULATOR_MAC, Emulator

pytest.importorskip(
    "playwright.sync_api", reason="the playwright package is not installed (pip install playwright)"
)
pytestmark = pytest.mark.skipif(
    CHROMIUM is None, reason="chromium is not installed (apt-get install -y chromium)"
)


def _segments(server) -> dict[int, str | None]:
    board = next(b for b in server.get("/api/trackers")["boards"] if b["mac"] == EMULATOR_MAC)
    return {t["sensor"]: t["segment"] for t in board["trackers"]}


def _confirm(page, sensor: int) -> None:
    page.wait_for_selector("#confirm:not([hidden])", timeout=10000)
    assert page.eval_on_selector_all(
        "#trackers .tracker.candidate", "els => els.map(e => Number(e.dataset.sensor))"
    ) == [sensor]
    page.click("#confirm-assign")


@pytest.mark.parametrize("viewport", [(1100, 800), (390, 844)], ids=["desktop", "phone"])
def test_tap_a_segment_shake_a_tracker_confirm_and_it_is_assigned(tmp_path, viewport):
    width, height = viewport
    with running_server(tmp_path / "sessions", samples=False, demo=False) as server:
        with Emulator(server.slimevr_port, 3) as emu, chromium_browser() as browser:
            wait_until(lambda: len(_segments(server)) == 3, "the emulator's 3 trackers")
            page = browser.new_page(viewport={"width": width, "height": height})
            errors = []
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.goto(server.base + "/assign.html")
            page.wait_for_function(
                "document.querySelectorAll('#trackers .tracker').length === 3", timeout=20000
            )
            assert page.evaluate("document.documentElement.scrollWidth") <= width

            # tap the left thigh, shake tracker 1: it is picked, confirmed, saved and drawn
            page.click("svg.body [data-segment=thigh_l]")
            page.wait_for_selector("svg.body .seg.selected[data-segment=thigh_l]", timeout=5000)
            for k in range(400):  # at most 20 s: 0.5 rad one way, then the other, every 0.05 s
                emu.set(1, qt.from_axis_angle([1, 0, 0], 0.5 * (k % 2)))
                page.wait_for_timeout(50)
                if page.locator("#trackers .tracker.candidate").count():
                    break
            _confirm(page, 1)
            wait_until(lambda: _segments(server)[1] == "thigh_l", "tracker 1 on the left thigh")
            page.wait_for_selector("svg.body .seg.assigned[data-segment=thigh_l]", timeout=10000)
            assert "tracker 1" in page.get_attribute("svg.body [data-segment=thigh_l]", "data-tracker")
            assert _segments(server) == {0: None, 1: "thigh_l", 2: None}

            # tap the pelvis, then tracker 0 in the list
            page.click("svg.body [data-segment=pelvis]")
            page.click("#trackers .tracker[data-sensor='0'] .pick")
            _confirm(page, 0)
            wait_until(lambda: _segments(server)[0] == "pelvis", "tracker 0 on the pelvis")
            page.wait_for_selector("svg.body .seg.assigned[data-segment=pelvis]", timeout=10000)

            # and off again
            page.click("#trackers .tracker[data-sensor='0'] .unassign")
            wait_until(lambda: _segments(server)[0] is None, "tracker 0 unassigned")
            page.wait_for_selector("svg.body .seg[data-segment=pelvis]:not(.assigned)", timeout=10000)
            assert _segments(server) == {0: None, 1: "thigh_l", 2: None}
            assert page.evaluate("document.documentElement.scrollWidth") <= width
            box = page.locator("svg.body").bounding_box()
            assert box["x"] + box["width"] <= width
            assert not errors, errors
