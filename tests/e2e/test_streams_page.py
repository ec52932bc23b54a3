"""The Streaming page in a real headless Chromium against a real ``imucap serve --demo --token``:
a VMC stream started from the page reaches an independent python-osc receiver in the test, the
page lists it as sending (rate asked and measured, frames sent), a bad request shows the server's
message, and the page's Stop ends the bundles. On a phone's viewport the page fits its width."""

from __future__ import annotations

import socket
import time

import pytest

from backend.testing.browser import CHROMIUM, chromium_browser
from tests.backend.osc_receiver import Receiver
from tests.backend.server_harness import running_server
from tests.e2e.doc_images import shot

pytest.importorskip(
    "playwright.sync_api", reason="the playwright package is not installed (pip install playwright)"
)
pytestmark = pytest.mark.skipif(
    CHROMIUM is None, reason="chromium is not installed (apt-get install -y chromium)"
)

TOKEN = "e2e-streams-token-0123456789"
RATE_HZ = 30


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    with running_server(tmp_path_factory.mktemp("streams") / "sessions", token=TOKEN) as srv:
        yield srv


@pytest.fixture(scope="module")
def browser():
    with chromium_browser() as b:
        yield b


def _open(browser, server, viewport: dict):
    ctx = browser.new_context(viewport=viewport)
    pg = ctx.new_page()
    pg.errors = []
    pg.on("pageerror", lambda e: pg.errors.append(str(e)))
    pg.goto(f"{server.base}/streams.html?token={TOKEN}")
    pg.wait_for_selector("#rows #none, #rows tr[data-id]", timeout=15000)
    return ctx, pg


def test_start_a_vmc_stream_from_the_page_see_it_sending_and_stop_it(browser, server, tmp_path):
    ctx, pg = _open(browser, server, {"width": 1100, "height": 800})
    try:
        assert "token=" not in pg.url
        assert pg.locator("header nav a.here").inner_text() == "Streaming"
        # a bad request: the server's message (the field and what to do) in the page's banner
        pg.fill("#host", "no-such-host.invalid")
        pg.click("#add-go")
        pg.wait_for_selector("#message.error", timeout=15000)
        assert "cannot resolve host" in pg.inner_text("#message")
        with Receiver() as rx:
            pg.select_option("#kind", "vmc")
            pg.fill("#host", "127.0.0.1")
            pg.fill("#port", str(rx.port))
            pg.fill("#rate", str(RATE_HZ))
            pg.click("#add-go")
            pg.wait_for_selector("#message.ok", timeout=15000)
            rx.wait_for("/VMC/Ext/T", 2 * RATE_HZ)
            assert len(rx.taken("/VMC/Ext/T")) >= 2 * RATE_HZ, "no VMC bundles from the page's stream"
            assert {"Hips", "LeftUpperLeg", "Head"} <= {m[2][0] for m in rx.taken("/VMC/Ext/Bone/Pos")}
            row = pg.locator("#rows tr[data-id]")
            assert row.count() == 1
            sid = row.get_attribute("data-id")
            pg.wait_for_function(  # the page's list refreshes itself: measured rate near the asked one
                f"""() => {{ const r = document.querySelector('#st-{sid} [data-field=rate-measured]');
                    return r && Math.abs(parseFloat(r.textContent) - {RATE_HZ}) < {0.15 * RATE_HZ}; }}""",
                timeout=15000,
            )
            assert pg.inner_text(f"#st-{sid} [data-field=to]") == f"127.0.0.1:{rx.port}"
            assert pg.inner_text(f"#st-{sid} [data-field=state]") == "sending"
            assert int(pg.inner_text(f"#st-{sid} [data-field=sent]")) > RATE_HZ
            assert pg.inner_text(f"#st-{sid} [data-field=errors]").startswith("0")
            shot(pg, tmp_path, "ui_streams")
            assert [s["id"] for s in server.get("/api/streams")["streams"]] == [sid]
            pg.click(f"#st-{sid} [data-action=remove]")
            pg.wait_for_selector("#rows #none", timeout=15000)
            time.sleep(0.5)  # bundles already on their way
            n = len(rx.taken("/VMC/Ext/T"))
            time.sleep(1.5)
            assert len(rx.taken("/VMC/Ext/T")) == n, "bundles still arrive after Stop"
        assert server.get("/api/streams")["streams"] == []
        assert not pg.errors, pg.errors
    finally:
        ctx.close()


def test_on_a_phone_the_stream_list_fits_the_screen(browser, server, tmp_path):
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as rx:  # a port that takes the datagrams
        rx.bind(("127.0.0.1", 0))
        body = {"kind": "vrchat", "host": "127.0.0.1", "port": rx.getsockname()[1], "rate_hz": 10}
        _, started = server.post("/api/streams", body)
        ctx, pg = _open(browser, server, {"width": 390, "height": 844})
        try:
            pg.wait_for_selector(f"#st-{started['id']} [data-field=state]", timeout=15000)
            assert pg.evaluate("document.documentElement.scrollWidth") <= 390
            box = pg.locator(f"#st-{started['id']} [data-action=remove]").bounding_box()
            assert box["x"] + box["width"] <= 390 and box["height"] >= 40  # a thumb can reach and hit it
            shot(pg, tmp_path, "ui_streams_phone")
            pg.click(f"#st-{started['id']} [data-action=remove]")
            pg.wait_for_selector("#rows #none", timeout=15000)
            assert not pg.errors, pg.errors
        finally:
            ctx.close()
