"""The dashboard in a real headless Chromium shows each node's health: when the virtual suit's
right hand comes near iron, a "MAG disturbed" badge (with what to do in its tooltip) appears on
that node's card and on no other; every card shows its gyro bias and the calibration's age, the
feet their contact.

Needs the Debian ``chromium`` package and the Python ``playwright`` package; skipped otherwise.
"""

from __future__ import annotations

import pytest

from backend.testing.browser import CHROMIUM, chromium_browser
from tests.backend.health_helpers import DISTURBED, disturbed_suit_server

pytest.importorskip(
    "playwright.sync_api", reason="the playwright package is not installed (pip install playwright)"
)
pytestmark = pytest.mark.skipif(
    CHROMIUM is None, reason="chromium is not installed (apt-get install -y chromium)"
)

BADGES = """() => Object.fromEntries([...document.querySelectorAll('#nodes .node')].map(e =>
    [e.dataset.segment, Object.fromEntries([...e.querySelectorAll('[data-badge]')].map(b =>
        [b.dataset.badge, {text: b.innerText, title: b.title}]))]))"""


def test_the_mag_badge_appears_on_the_disturbed_nodes_card_only(tmp_path):
    with chromium_browser() as browser, disturbed_suit_server(tmp_path) as (server, _, _):
        page = browser.new_page()
        errors = []
        page.on("pageerror", lambda e: errors.append(str(e)))
        page.goto(server.base + "/")
        page.wait_for_function(
            f"document.querySelector('#nodes .node[data-segment={DISTURBED}] [data-badge=mag]') !== null",
            timeout=30000,
        )
        page.wait_for_function("document.querySelectorAll('#nodes .node [data-badge=bias]').length === 15")
        cards = page.evaluate(BADGES)
        assert [seg for seg, b in cards.items() if "mag" in b] == [DISTURBED]
        mag = cards[DISTURBED]["mag"]
        assert mag["text"] == "MAG disturbed" and "move away from metal" in mag["title"].lower()
        assert all(
            b["bias"]["text"].startswith("bias ") and "/s" in b["bias"]["text"] for b in cards.values()
        )
        assert all(b["calibration"]["text"] == "calibrated 10 min ago" for b in cards.values())
        assert {"stance"} <= set(cards["foot_l"]) and {"stance"} <= set(cards["foot_r"])
        assert "stance" not in cards["pelvis"]
        assert not errors, errors
