"""The sessions page edits a take in a real headless Chromium against a real ``imucap serve``
(a session written by the virtual suit): rename it, play it, add a marker at the player's
position and see it on the scrubber, jump to it by a click, step frames with the ``.`` and ``,``
keys, read the timecode, trim between two player positions; the edits are in the server's
metadata; at a desktop's and a phone's size."""

from __future__ import annotations

import time

import httpx
import pytest

from backend.suit.session_writer import write_session
from backend.suit.virtual_suit import SuitParams, VirtualSuit
from backend.testing.browser import CHROMIUM, chromium_browser
from tests.backend.server_harness import running_server

pytest.importorskip(
    "playwright.sync_api", reason="the playwright package is not installed (pip install playwright)"
)
pytestmark = pytest.mark.skipif(
    CHROMIUM is None, reason="chromium is not installed (apt-get install -y chromium)"
)

SEGMENTS = ("pelvis", "chest", "head", "thigh_l", "shank_l")


@pytest.fixture
def take(tmp_path):
    root = tmp_path / "sessions"
    suit = VirtualSuit.from_bvh(params=SuitParams(loop=True, seed=7), segments=SEGMENTS)
    meta = write_session(root, suit, seconds=6.0, name="walk 2")
    with running_server(root, demo=False, samples=False, ready_timeout=60) as srv:
        yield srv, meta["id"]


def _position(srv) -> float:
    return float(srv.get("/api/playback")["position_s"])


@pytest.mark.parametrize("viewport", [(1100, 800), (390, 844)], ids=["desktop", "phone"])
def test_rename_a_take_and_add_a_marker_that_shows_on_the_scrubber(take, viewport):
    srv, sid = take
    with chromium_browser() as b:
        pg = b.new_page(viewport={"width": viewport[0], "height": viewport[1]})
        errors: list[str] = []
        pg.on("pageerror", lambda e: errors.append(str(e)))
        pg.goto(f"{srv.base}/sessions.html")
        row = pg.locator(f"#s-{sid}")
        row.wait_for(timeout=20_000)

        # rename from the row
        row.locator("[data-action=rename]").click()
        pg.fill("#rn-name", "Jump take")
        pg.click("#rn-go")
        pg.wait_for_selector(f"#s-{sid} strong:has-text('Jump take')", timeout=20_000)
        assert srv.get(f"/api/sessions/{sid}")["name"] == "Jump take"

        # play, pause, add a marker at the player's position
        pg.locator(f"#s-{sid} [data-action=play]").click()
        pg.wait_for_selector("#player:not([hidden])", timeout=20_000)
        time.sleep(1.0)
        pg.click("#pb-pause")
        pg.wait_for_function("document.getElementById('pb-pause').dataset.paused === '1'", timeout=20_000)
        pos = _position(srv)
        pg.fill("#pb-mark-label", "jump")
        pg.click("#pb-mark")
        mark = pg.locator("#pb-markers .marker", has_text="jump")
        mark.wait_for(timeout=20_000)
        markers = srv.get(f"/api/sessions/{sid}")["markers"]
        assert [m["label"] for m in markers] == ["jump"] and abs(markers[0]["t_s"] - pos) < 0.3, markers
        assert pg.locator("#pb-tc").inner_text().count(":") == 3  # hh:mm:ss:ff

        # frame stepping with the keys, then a click on the marker jumps to it
        pg.locator("body").click(position={"x": 5, "y": 5})
        before = _position(srv)
        pg.keyboard.press(".")
        pg.wait_for_function(
            f"Number(document.getElementById('player').dataset.position) > {before}", timeout=20_000
        )
        assert 0.0 < _position(srv) - before < 0.05
        pg.keyboard.press(",")
        pg.keyboard.press(",")
        pg.wait_for_function(
            f"Number(document.getElementById('player').dataset.position) < {before}", timeout=20_000
        )
        assert httpx.patch(f"{srv.base}/api/playback", json={"position_s": 4.5}).status_code == 200
        pg.wait_for_function("Number(document.getElementById('player').dataset.position) > 4", timeout=20_000)
        mark.click()
        pg.wait_for_function(
            f"Math.abs(Number(document.getElementById('player').dataset.position) - {markers[0]['t_s']}) < 0.05",
            timeout=20_000,
        )

        # trim from the marker's position to 4.5 s: a new derived session of that span
        pg.click("#pb-in")
        assert httpx.patch(f"{srv.base}/api/playback", json={"position_s": 4.5}).status_code == 200
        pg.wait_for_function("Number(document.getElementById('player').dataset.position) > 4", timeout=20_000)
        pg.click("#pb-out")
        pg.click("#pb-trim")
        pg.wait_for_selector("#message:has-text('Made')", timeout=30_000)
        trimmed = [s for s in srv.get("/api/sessions") if s.get("parent") == sid]
        assert len(trimmed) == 1 and trimmed[0]["kind"] == "derived", trimmed
        span = trimmed[0]["trim"]
        assert abs(span["start_s"] - markers[0]["t_s"]) < 0.05 and abs(span["end_s"] - 4.5) < 0.05, span
        assert abs(trimmed[0]["duration_s"] - (span["end_s"] - span["start_s"])) < 0.05, trimmed[0]
        pg.wait_for_selector(f"#s-{trimmed[0]['id']}", timeout=20_000)
        assert srv.get(f"/api/sessions/{sid}")["name"] == "Jump take"  # the original is unchanged
        assert not errors, errors
