"""SlimeVR boards and their actors on the trackers page (``assign.html``) in a real headless
Chromium: the third-party emulator and a board of our own send to a real ``imucap serve`` over
real UDP; both boards are listed in the one default actor; choosing "a new actor" for ours moves
it (``GET /api/trackers``), the page shows it there, and choosing the first actor moves it back.

Needs the Debian ``chromium`` package and the Python ``playwright`` package; skipped otherwise.
"""

from __future__ import annotations

import pytest

from backend.ingest.slimevr_actors import DEFAULT_ACTOR
from backend.protocol import slimevr as sv
from backend.testing.browser import CHROMIUM, chromium_browser
from tests.backend.server_harness import running_server, wait_until
from tests.backend.slimevr_helpers import EMULATOR_MAC, Emulator, SocketBoard

pytest.importorskip(
    "playwright.sync_api", reason="the playwright package is not installed (pip install playwright)"
)
pytestmark = pytest.mark.skipif(
    CHROMIUM is None, reason="chromium is not installed (apt-get install -y chromium)"
)

MAC = bytes([2, 0, 0, 0, 0, 0xC])
OURS = sv.mac_text(MAC)


def _actors(server) -> dict[str, int]:
    return {b["mac"]: b["actor"] for b in server.get("/api/trackers")["boards"]}


def test_a_board_is_moved_to_a_new_actor_and_back_on_the_page(tmp_path):
    with running_server(tmp_path / "sessions", samples=False, demo=False) as server:
        board = SocketBoard(server.slimevr_port, MAC)
        with Emulator(server.slimevr_port, 2), chromium_browser() as browser:
            board.hello()

            def both():
                board.send()
                return len(_actors(server)) == 2

            wait_until(both, "the two boards")
            page = browser.new_page(viewport={"width": 390, "height": 844})
            errors = []
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.goto(server.base + "/assign.html")
            row = f"#boards .board[data-mac='{OURS}']"
            page.wait_for_selector(f"#boards .board[data-mac='{EMULATOR_MAC}'][data-actor='{DEFAULT_ACTOR}']")
            page.wait_for_selector(f"{row}[data-actor='{DEFAULT_ACTOR}']", timeout=20000)
            new = server.get("/api/trackers")["new_actor"]
            assert "a new actor" in page.inner_text(f"{row} select.actor")
            page.select_option(f"{row} select.actor", str(new))
            wait_until(lambda: _actors(server)[OURS] == new, "our board in the new actor")
            assert _actors(server)[EMULATOR_MAC] == DEFAULT_ACTOR
            board.send()  # its trackers come back in the new actor
            page.wait_for_selector(f"{row}[data-actor='{new}']", timeout=10000)
            page.wait_for_selector(
                f"#trackers .tracker[data-mac='{OURS}'][data-gateway='{new}']", timeout=10000
            )
            page.select_option(f"{row} select.actor", str(DEFAULT_ACTOR))
            wait_until(lambda: _actors(server)[OURS] == DEFAULT_ACTOR, "our board back")
            page.wait_for_selector(f"{row}[data-actor='{DEFAULT_ACTOR}']", timeout=10000)
            assert page.evaluate("document.documentElement.scrollWidth") <= 390
            assert not errors, errors
        board.close()
