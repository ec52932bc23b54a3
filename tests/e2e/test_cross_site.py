"""Cross-site control in a real headless Chromium against a real ``imucap serve`` on 127.0.0.1.

- A page served from another port of 127.0.0.1 (a tiny ``http.server`` here: same *site* as the
  server, so the SameSite=Strict cookie goes along) tries to stop a running recording with
  ``fetch`` POSTs (``text/plain`` in no-cors mode, and JSON) and to read ``/api/live``: all
  refused, the recording still runs, the WebSocket is closed with 4403 before any message.
- DNS rebinding: Chromium resolves ``rebind.test`` to 127.0.0.1 (``--host-resolver-rules``), so a
  page of ``http://rebind.test:PORT`` is same-origin with the server as far as the browser
  knows; the server refuses its ``Host`` (421).
- ``/docs`` loads nothing from elsewhere and renders; ``?token=`` leaves the address bar of the
  3D view, of ``/docs`` and of the pages (in any spelling the server accepts).

Needs the Debian ``chromium`` package and the Python ``playwright`` package (never
``playwright install``); skipped with the reason otherwise.
"""

from __future__ import annotations

import functools
import http.server
import json
import threading

import pytest

from backend.testing.browser import CHROMIUM, chromium_browser
from tests.backend.server_harness import Server, free_port, running_server

pw = pytest.importorskip(
    "playwright.sync_api", reason="the playwright package is not installed (pip install playwright)"
)
pytestmark = pytest.mark.skipif(
    CHROMIUM is None, reason="chromium is not installed (apt-get install -y chromium)"
)
REBIND = "--host-resolver-rules=MAP rebind.test 127.0.0.1"  # one name resolved to 127.0.0.1 (DNS rebinding)
TOKEN = "cross-site-token-0123456789"

ATTACK = """<!doctype html><meta charset="utf-8"><title>another page</title><script>
const T = "http://127.0.0.1:%(port)d", SID = %(sid)s, out = {};
async function go() {
  try {
    const r = await fetch(T + "/api/sessions/" + SID + "/stop", {method: "POST", mode: "no-cors",
      credentials: "include", headers: {"Content-Type": "text/plain"}, body: "{}"});
    out.plain = r.type;
  } catch (e) { out.plain = "error"; }
  try {
    const r = await fetch(T + "/api/sessions/" + SID + "/stop", {method: "POST", credentials: "include",
      headers: {"Content-Type": "application/json"}, body: "{}"});
    out.json = r.status;
  } catch (e) { out.json = "error"; }
  try {
    await fetch(T + "/api/calibration/cancel", {method: "POST", mode: "no-cors", credentials: "include", body: ""});
  } catch (e) {}
  out.messages = 0;
  await new Promise(done => {
    const ws = new WebSocket("ws://127.0.0.1:%(port)d/api/live");
    ws.onmessage = () => { out.messages++; };
    ws.onclose = ev => { out.close = ev.code; out.reason = ev.reason; done(); };
    setTimeout(() => { out.close = out.close || "still open"; done(); }, 8000);
  });
  window.result = out;
}
go();
</script>"""


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    """With a token and the 3D view; no suit (a recording runs without one)."""
    with running_server(
        tmp_path_factory.mktemp("xsite") / "sessions",
        demo=False,
        token=TOKEN,
        view=True,
        samples=False,
        ready_timeout=120,
    ) as srv:
        yield srv


@pytest.fixture(scope="module")
def open_server(tmp_path_factory):
    """The default: no token, loopback."""
    with running_server(
        tmp_path_factory.mktemp("xsite_open") / "sessions", demo=False, samples=False, ready_timeout=120
    ) as srv:
        yield srv


@pytest.fixture(scope="module")
def other_site(tmp_path_factory):
    """``(folder, port)`` of a plain static server on another port of 127.0.0.1."""
    root = tmp_path_factory.mktemp("other_site")
    handler = functools.partial(http.server.SimpleHTTPRequestHandler, directory=str(root))
    httpd = http.server.ThreadingHTTPServer(("127.0.0.1", free_port()), handler)
    th = threading.Thread(target=httpd.serve_forever, daemon=True)
    th.start()
    try:
        yield root, httpd.server_address[1]
    finally:
        httpd.shutdown()
        httpd.server_close()


@pytest.fixture(scope="module")
def browser():
    with chromium_browser((REBIND,)) as b:
        yield b


def _state(srv: Server, sid: str) -> str:
    return srv.get(f"/api/sessions/{sid}")["state"]


def test_a_page_on_another_port_cannot_stop_a_recording_or_read_live(browser, server, other_site):
    root, other_port = other_site
    ctx = browser.new_context()
    try:
        own = ctx.new_page()
        own.goto(f"{server.base}/?token={TOKEN}")  # the cookie, as a user who logged in
        made = own.evaluate(
            """async () => { const r = await fetch("/api/sessions", {method: "POST",
                 headers: {"Content-Type": "application/json"}, body: JSON.stringify({name: "keep"})});
               return [r.status, await r.json()]; }"""
        )
        assert made[0] == 201, made  # the server's own page may
        sid = made[1]["id"]
        (root / "attack.html").write_text(ATTACK % {"port": server.port, "sid": json.dumps(sid)})
        evil = ctx.new_page()
        evil.goto(f"http://127.0.0.1:{other_port}/attack.html")
        evil.wait_for_function("window.result !== undefined", timeout=30000)
        result = evil.evaluate("window.result")
        print("\nthe other page's attempts:", result)
        assert _state(server, sid) == "recording", result
        assert result["json"] == "error", result  # no CORS: the JSON POST's preflight fails
        assert result["messages"] == 0 and result["close"] == 4403, result
        assert "origin" in result["reason"].lower()
        # the server's own page still stops it
        st = own.evaluate(
            f"""async () => (await fetch("/api/sessions/{sid}/stop", {{method: "POST"}})).status"""
        )
        assert st == 200
        assert _state(server, sid) == "complete"
    finally:
        ctx.close()


def test_a_rebound_name_is_refused(browser, open_server):
    srv = open_server
    n = len(srv.get("/api/sessions"))
    ctx = browser.new_context()
    try:
        pg = ctx.new_page()
        r = pg.goto(f"http://rebind.test:{srv.port}/api/sessions")
        assert r.status == 421, (r.status, pg.content()[:300])
        assert "--allow-host" in pg.content()
        st = pg.evaluate(
            """async () => (await fetch("/api/sessions", {method: "POST",
                 headers: {"Content-Type": "application/json"}, body: "{}"})).status"""
        )
        assert st == 421
        assert len(srv.get("/api/sessions")) == n, "the rebound page made a session"
    finally:
        ctx.close()


def test_docs_load_nothing_from_elsewhere_and_render(browser, open_server):
    srv = open_server
    ctx = browser.new_context()
    seen: list[str] = []
    try:
        pg = ctx.new_page()
        pg.on("request", lambda req: seen.append(req.url))
        pg.goto(f"{srv.base}/docs")
        pg.wait_for_selector(".swagger-ui .info .title", timeout=30000)
        assert "imucap" in pg.inner_text(".swagger-ui .info .title")
        pg.wait_for_selector(".opblock-tag", timeout=30000)  # the routes, from /openapi.json
        elsewhere = [u for u in seen if not u.startswith(srv.base) and not u.startswith("data:")]
        assert not elsewhere, elsewhere
    finally:
        ctx.close()


def test_the_token_leaves_every_address_bar(browser, server):
    ctx = browser.new_context()
    no_token = "!new URLSearchParams(location.search).has('token') && !location.search.includes('%74oken')"
    try:
        pg = ctx.new_page()
        pg.goto(f"{server.base}/view/body?token={TOKEN}")
        pg.wait_for_function(no_token, timeout=30000)
        assert "initialCameraPosition" in pg.url, pg.url  # the view's own options stay
        pg.goto("about:blank")  # software WebGL is costly: leave the 3D scene at once
        ctx.clear_cookies()
        pg.goto(f"{server.base}/docs?token={TOKEN}")
        pg.wait_for_function(no_token, timeout=30000)
        assert pg.url == f"{server.base}/docs", pg.url
        pg.wait_for_selector(".swagger-ui .info .title", timeout=30000)
        ctx.clear_cookies()
        pg.goto(f"{server.base}/sessions.html?%74oken={TOKEN}#abc")
        pg.wait_for_function(no_token, timeout=30000)
        assert pg.url == f"{server.base}/sessions.html#abc", pg.url
        # the cookie was set by that load: the page works without the token in its address
        assert pg.evaluate("""async () => (await fetch("/api/sessions")).status""") == 200
    finally:
        ctx.close()
    # and the server's access log has none of them
    log = server.output()
    assert not [ln for ln in log.splitlines() if TOKEN in ln and "imucap server: open" not in ln
                and "3D view:" not in ln], "token in the log"  # fmt: skip
