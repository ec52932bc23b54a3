"""The dashboard's "Actors" card in a real headless Chromium: the demo's actor is listed, its
height and thigh length are edited in the card and saved (the server has them), and an implausible
length is refused with the server's reason naming it.

Needs the Debian ``chromium`` package and the Python ``playwright`` package; skipped otherwise.
"""

from __future__ import annotations

import pytest

from backend.testing.browser import CHROMIUM, chromium_browser
from tests.backend.server_harness import running_server

pytest.importorskip(
    "playwright.sync_api", reason="the playwright package is not installed (pip install playwright)"
)
pytestmark = pytest.mark.skipif(
    CHROMIUM is None, reason="chromium is not installed (apt-get install -y chromium)"
)


def _edit_the_actor(server, browser):
    """The demo's one actor, a phone-sized page on the dashboard with the actor's edit form open
    and the page errors it collects: ``(actor, page, form selector, errors)``."""
    (actor,) = server.get("/api/actors")["actors"]
    page = browser.new_page(viewport={"width": 390, "height": 844})
    errors = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.goto(server.base + "/")
    page.click(f"#actors .actor[data-actor='{actor['id']}'] button.edit", timeout=20000)
    return actor, page, f"#actors form[data-actor='{actor['id']}']", errors


def test_the_actors_card_edits_height_and_segment_lengths(tmp_path):
    with running_server(tmp_path / "sessions") as server, chromium_browser() as browser:
        actor, page, form, errors = _edit_the_actor(server, browser)
        page.fill(f"{form} input[name=name]", "Ana")
        page.fill(f"{form} input[name=height_m]", "1.6")
        page.fill(f"{form} input[name=len-thigh]", "0.45")
        page.click(f"{form} button[type=submit]")
        page.wait_for_function(
            "document.querySelector('#actors .actor') && "
            "document.querySelector('#actors .actor').innerText.includes('measured: thigh')",
            timeout=20000,
        )
        got = server.get(f"/api/actors/{actor['id']}")
        assert (got["name"], got["height_m"], got["segment_lengths_m"]) == ("Ana", 1.6, {"thigh": 0.45})
        page.click(f"#actors .actor[data-actor='{actor['id']}'] button.edit")
        page.fill(f"{form} input[name=len-thigh]", "5")
        page.click(f"{form} button[type=submit]")
        page.wait_for_function(
            "document.getElementById('actor-status').innerText.includes('Not saved')", timeout=20000
        )
        assert "thigh" in page.inner_text("#actor-status")
        assert server.get(f"/api/actors/{actor['id']}")["segment_lengths_m"] == {"thigh": 0.45}
        assert not errors, errors


def test_from_the_walk_says_what_to_do_without_a_calibration_walk(tmp_path):
    with running_server(tmp_path / "sessions") as server, chromium_browser() as browser:
        _, page, form, errors = _edit_the_actor(server, browser)
        page.click(f"{form} button.estimate-walk")
        page.wait_for_function(
            "document.getElementById('actor-status').innerText.includes('No estimate')", timeout=20000
        )
        assert "calibrate it with the wizard" in page.inner_text("#actor-status")
        assert not errors, errors
