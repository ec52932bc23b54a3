"""Assigning an imucap suit's node on the trackers page (``assign.html``) in a real headless
Chromium: a virtual suit (one gateway, 15 nodes, standing still) sends over real UDP to a real
``imucap serve``; every node is listed; a tap on the head, then on the left hand's node, confirmed,
puts that node on the head (the head's node comes off), shown on the picture and in
``GET /api/nodes``; "Its own segment" gives it the one it announces back.

Needs the Debian ``chromium`` package and the Python ``playwright`` package; skipped otherwise.
"""

from __future__ import annotations

import pytest

from backend.testing.browser import CHROMIUM, chromium_browser
from tests.backend.conftest import suits_sharing_mountings
from tests.backend.server_harness import running_server, wait_until
from tests.e2e.doc_images import shot

pytest.importorskip(
    "playwright.sync_api", reason="the playwright package is not installed (pip install playwright)"
)
pytestmark = pytest.mark.skipif(
    CHROMIUM is None, reason="chromium is not installed (apt-get install -y chromium)"
)

GW = 7


def _segments(server) -> dict[int, tuple[str | None, bool]]:
    return {
        n["node"]: (n["segment"], n["segment_assigned"])
        for n in server.get("/api/nodes")
        if n["gateway_id"] == GW
    }


def test_a_suits_node_is_put_on_another_segment_and_back(tmp_path):
    suits, _ = suits_sharing_mountings([GW])
    suit = suits[0]
    suit.perform("npose")
    segs = suit.motion.segments
    hand, head = segs.index("hand_l"), segs.index("head")
    with running_server(tmp_path / "sessions", samples=False, demo=False) as server:
        runner = suit.start_udp("127.0.0.1", server.udp_port)
        try:
            wait_until(lambda: len(_segments(server)) == len(segs), "the suit's nodes")
            with chromium_browser() as browser:
                page = browser.new_page(viewport={"width": 1100, "height": 800})
                errors = []
                page.on("pageerror", lambda e: errors.append(str(e)))
                page.goto(server.base + "/assign.html")
                page.wait_for_function(
                    f"document.querySelectorAll('#trackers .tracker').length === {len(segs)}", timeout=20000
                )
                # the suit's own segments are drawn as its nodes name them
                page.wait_for_selector("svg.body .seg.assigned.fixed[data-segment=head]", timeout=10000)

                row = f"#trackers .tracker[data-gateway='{GW}'][data-node='{hand}']"
                page.click("svg.body [data-segment=head]")
                page.click(f"{row} .pick")
                page.wait_for_selector("#confirm:not([hidden])", timeout=10000)
                assert page.eval_on_selector_all(
                    "#trackers .tracker.candidate", "els => els.map(e => Number(e.dataset.node))"
                ) == [hand]
                page.click("#confirm-assign")
                wait_until(lambda: _segments(server)[hand] == ("head", True), "the hand's node on the head")
                assert _segments(server)[head] == (None, True)  # the head's node came off
                page.wait_for_selector("svg.body .seg.assigned:not(.fixed)[data-segment=head]", timeout=10000)
                assert f"node {hand} of gateway {GW}" in page.get_attribute(
                    "svg.body [data-segment=head]", "data-tracker"
                )
                page.wait_for_selector("svg.body .seg[data-segment=hand_l]:not(.assigned)", timeout=10000)
                assert "it says left hand" in page.inner_text(row)
                shot(page, tmp_path, "ui_assign", full_page=False)
                page.set_viewport_size({"width": 390, "height": 844})  # the trackers page on a phone
                page.wait_for_timeout(300)
                shot(page, tmp_path, "ui_assign_phone", full_page=False)
                page.set_viewport_size({"width": 1100, "height": 800})

                # and back to what it announces
                page.click(f"{row} .restore")
                wait_until(lambda: _segments(server)[hand] == ("hand_l", False), "the hand's node back")
                page.wait_for_selector("svg.body .seg.assigned.fixed[data-segment=hand_l]", timeout=10000)
                assert not errors, errors
        finally:
            runner.stop()
