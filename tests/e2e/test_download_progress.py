"""The sessions page downloads a long take with a progress bar, in a real headless Chromium against
a real ``imucap serve``: the bar shows while the file comes, and the file the browser saves is
the server's cached one, byte for byte.

Needs the Debian ``chromium`` package and the Python ``playwright`` package; skipped otherwise."""

from __future__ import annotations

import pytest

from backend.sessions.processed_cache import CACHE_DIR
from backend.suit.session_writer import write_session
from backend.suit.virtual_suit import SuitParams, VirtualSuit
from backend.testing.browser import CHROMIUM, chromium_browser
from fusion.skeleton.segments import BODY_SEGMENTS
from tests.backend.server_harness import running_server

pytest.importorskip(
    "playwright.sync_api", reason="the playwright package is not installed (pip install playwright)"
)
pytestmark = pytest.mark.skipif(
    CHROMIUM is None, reason="chromium is not installed (apt-get install -y chromium)"
)


def test_the_sessions_page_shows_a_download_progress_bar(tmp_path):
    sessions = tmp_path / "sessions"
    suit = VirtualSuit.from_bvh(params=SuitParams(loop=True, seed=8), segments=BODY_SEGMENTS[:8])
    sid = write_session(sessions, suit, seconds=120.0, name="long take")["id"]
    with running_server(sessions, demo=False, samples=False) as srv, chromium_browser() as browser:
        ctx = browser.new_context(accept_downloads=True)
        page = ctx.new_page()
        errors = []
        page.on("pageerror", lambda e: errors.append(str(e)))
        page.goto(f"{srv.base}/sessions.html")
        link = page.locator(f"tr[data-id='{sid}'] a[data-format=csv]")
        link.wait_for(timeout=20000)
        with page.expect_download(timeout=300000) as dl:
            link.click()
            page.wait_for_selector(f"tr[data-id='{sid}'] .download-progress", timeout=20000)
        saved = dl.value.path().read_bytes()
        assert dl.value.suggested_filename == f"long_take_{sid}.csv"
        page.wait_for_selector(".download-progress", state="detached", timeout=20000)
        ctx.close()
    cached = [f.read_bytes() for f in (sessions / sid / CACHE_DIR).glob("*.bin")]
    assert len(saved) > 1_000_000 and cached == [saved]
    assert not errors, errors
