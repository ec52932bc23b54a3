"""The shared actor picker in a real headless Chromium, on a phone-sized page, against a real
``imucap serve --demo`` that knows two actors (the demo suit, 1, and one saved in actors.json,
5): every page's picker lists both; the choice made on one page is the one of the next pages
(localStorage), of the dashboard's reset select, of the quick reset's request and of the wizard's
start; the dashboard's Actors card fills the empty lengths from the server's estimate.

Needs the Debian ``chromium`` package and the Python ``playwright`` package; skipped otherwise.
"""

from __future__ import annotations

import json
import time

import pytest

from backend.testing.browser import CHROMIUM, chromium_browser
from tests.backend.server_harness import running_server
from tests.e2e.doc_images import shot

pytest.importorskip(
    "playwright.sync_api", reason="the playwright package is not installed (pip install playwright)"
)
pytestmark = pytest.mark.skipif(
    CHROMIUM is None, reason="chromium is not installed (apt-get install -y chromium)"
)

PAGES = (
    "index.html", "wizard.html", "record.html", "sessions.html", "assign.html", "body.html",
    "hand.html", "traces.html", "angles.html", "streams.html",
)  # fmt: skip
SAVED = 5  # an actor known by its saved name alone (not sending)


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    sessions = tmp_path_factory.mktemp("picker")
    (sessions / "actors.json").write_text(
        json.dumps({"actors": {str(SAVED): {"name": "Bo", "height_m": 1.9, "segment_lengths_m": {}}}})
    )
    with running_server(sessions, samples=False) as srv:
        yield srv


@pytest.fixture(scope="module")
def page(server):
    with chromium_browser() as browser:
        ctx = browser.new_context(viewport={"width": 390, "height": 844})
        pg = ctx.new_page()
        pg.errors = []
        pg.on("pageerror", lambda e: pg.errors.append(str(e)))
        yield pg
        ctx.close()


def _options(pg, sel: str = "#actor-pick") -> list[str]:
    pg.wait_for_function(
        f"document.querySelectorAll('{sel} option[value]:not([value=\"\"])').length >= 2", timeout=20000
    )
    return pg.eval_on_selector_all(f"{sel} option", "os => os.map(o => o.value)")


def test_every_page_lists_the_actors_and_keeps_the_choice(page, server, tmp_path):
    page.goto(server.base + "/index.html")
    assert _options(page) == ["1", str(SAVED)]
    assert "Bo (suit 5)" in page.inner_text("#actor-pick")
    page.select_option("#actor-pick", str(SAVED))
    shot(page, tmp_path, "ui_actor_picker", locator=page.locator("header.top"))
    for name in PAGES:
        page.goto(f"{server.base}/{name}", wait_until="domcontentloaded")
        assert _options(page) == ["1", str(SAVED)], name
        assert page.input_value("#actor-pick") == str(SAVED), name  # remembered across pages
        box = page.locator("#actor-pick").bounding_box()
        assert box and box["x"] >= 0 and box["x"] + box["width"] <= 390, name  # on the phone's screen
        assert page.evaluate("document.documentElement.scrollWidth") <= 390, name
    assert not page.errors, page.errors


def test_the_choice_carries_to_a_reset_and_to_the_wizard(page, server):
    page.goto(server.base + "/index.html")
    assert _options(page, "#reset-actor") == ["1", str(SAVED)]
    assert page.input_value("#reset-actor") == str(SAVED)  # the reset select shows the shared choice
    with page.expect_request(lambda r: r.url.endswith("/api/calibration/reset"), timeout=20000) as req:
        page.click("#reset-heading")
    assert req.value.post_data_json == {"kind": "heading", "actor": SAVED}
    page.wait_for_selector("#message:not([hidden])", timeout=10000)  # actor 5 is not sending: said so
    assert "not sending" in page.inner_text("#message")
    # chosen on the reset select: the header's picker follows, and the next page has it
    page.select_option("#reset-actor", "1")
    assert page.input_value("#actor-pick") == "1"
    page.goto(server.base + "/wizard.html")
    _options(page, "#cal-actor")
    assert page.input_value("#cal-actor") == "1"
    with page.expect_request(lambda r: r.url.endswith("/api/calibration/start"), timeout=20000) as req:
        page.click("#begin")
    assert req.value.post_data_json["actor"] == 1
    page.wait_for_selector("#step:not([hidden])", timeout=10000)
    assert server.get("/api/calibration")["actor"] == 1
    server.post("/api/calibration/cancel")
    assert not page.errors, page.errors


def test_the_actors_card_estimates_the_empty_lengths(page, server, tmp_path):
    page.goto(server.base + "/index.html")
    page.click(f"#actors .actor[data-actor='{SAVED}'] button.edit", timeout=20000)
    form = f"#actors form[data-actor='{SAVED}']"
    page.fill(f"{form} input[name=height_m]", "1.8")
    page.fill(f"{form} input[name=len-thigh]", "0.47")
    page.click(f"{form} button.estimate")
    page.wait_for_function(
        "document.getElementById('actor-status').innerText.includes('Estimated')", timeout=20000
    )
    assert page.input_value(f"{form} input[name=len-shank]") == "0.44"  # 0.246 x 1.8, to 1 cm
    assert page.input_value(f"{form} input[name=len-thigh]") == "0.47"  # measured: kept
    assert server.get(f"/api/actors/{SAVED}")["segment_lengths_m"] == {}  # nothing saved yet
    # a viewport as tall as the page: the sticky top bar stays at the top, not over the card
    page.set_viewport_size({"width": 390, "height": page.evaluate("document.documentElement.scrollHeight")})
    shot(page, tmp_path, "ui_actors_card", locator=page.locator("#actors"))
    page.set_viewport_size({"width": 390, "height": 844})
    page.click(f"{form} button[type=submit]")
    page.wait_for_function(
        "document.getElementById('actor-status').innerText.includes('Saved')", timeout=20000
    )
    got = server.get(f"/api/actors/{SAVED}")
    assert got["height_m"] == 1.8 and got["segment_lengths_m"]["shank"] == 0.44
    assert got["segment_lengths_m"]["thigh"] == 0.47
    assert not page.errors, page.errors


def test_joint_angles_and_downloads_follow_the_choice(page, server):
    _, started = server.post("/api/sessions", {"kind": "recording", "name": "picked"})
    time.sleep(1.5)
    server.post(f"/api/sessions/{started['id']}/stop")
    sid = started["id"]
    page.goto(server.base + "/index.html")
    page.select_option("#actor-pick", "1")
    page.goto(f"{server.base}/angles.html?id={sid}")
    page.wait_for_selector("body[data-loaded]", timeout=30000)
    assert page.get_attribute("body", "data-actor") == "1" and "actor 1" in page.inner_text("#title")
    page.goto(f"{server.base}/sessions.html")
    page.wait_for_selector(f"#s-{sid} a[data-format=bvh]", timeout=20000)
    assert page.get_attribute(f"#s-{sid} a[data-format=bvh]", "href").endswith("/download/bvh?actor=1")
    assert page.get_attribute(f"#s-{sid} a[data-format=zip]", "href").endswith("/download/zip")  # every actor
    # an actor the session does not hold: the page says so and shows the session's own
    page.select_option("#actor-pick", str(SAVED))
    assert page.get_attribute(f"#s-{sid} a[data-format=bvh]", "href").endswith("/download/bvh")
    page.goto(f"{server.base}/angles.html?id={sid}")
    page.wait_for_function(
        "document.getElementById('message').innerText.includes('not in this session')", timeout=30000
    )
    assert page.get_attribute("body", "data-actor") == "1"
    assert not page.errors, page.errors
