"""The dashboard in a real headless Chromium says which nodes bring their own orientation: the
third-party ``slimevr-tracker-emulator`` sends to a real ``imucap serve`` (no demo suit) and its
trackers' cards read "orientation from tracker".

Needs the Debian ``chromium`` package and the Python ``playwright`` package; skipped otherwise.
"""

from __future__ import annotations

import pytest

from backend.testing.browser import CHROMIUM, chromium_browser
from tests.backend.server_harness import running_server, wait_until
from tests.backend.slimevr_helpers import EMULATOR_MAC, Emulator

pytest.importorskip(
    "playwright.sync_api", reason="the playwright package is not installed (pip install playwright)"
)
pytestmark = pytest.mark.skipif(
    CHROMIUM is None, reason="chromium is not installed (apt-get install -y chromium)"
)


def test_the_dashboard_says_orientation_from_tracker(tmp_path):
    with running_server(tmp_path / "sessions", samples=False, demo=False) as server:
        with Emulator(server.slimevr_port, 2), chromium_browser() as browser:
            wait_until(
                lambda: any(b["mac"] == EMULATOR_MAC for b in server.get("/api/trackers")["boards"]),
                "the emulator to connect",
            )
            server.post(f"/api/trackers/{EMULATOR_MAC}/0", {"segment": "pelvis"}, method="PUT")
            page = browser.new_page()
            errors = []
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.goto(server.base + "/")
            page.wait_for_function(
                "[...document.querySelectorAll('#nodes .node')]"
                ".filter(e => e.innerText.includes('orientation from tracker')).length === 2",
                timeout=20000,
            )
            segs = page.eval_on_selector_all("#nodes .node", "els => els.map(e => e.dataset.segment)")
            assert "pelvis" in segs
            assert not errors, errors
