"""Host allow-list, Origin checks, WebSocket refusals and the token's spellings, against a real
``imucap serve`` on 127.0.0.1 (the virtual suit over real UDP).

Forged ``Host`` headers stand for a DNS-rebinding page (its requests reach 127.0.0.1 with the
attacker's name in ``Host``); forged ``Origin``/``Referer``/``Sec-Fetch-Site`` headers stand for a
page of another site or of another port of 127.0.0.1. The browser itself is in
``tests/e2e/test_cross_site.py``.
"""

from __future__ import annotations

import socket
import subprocess
import sys
import time
from pathlib import Path
from urllib.parse import quote

import httpx
import pytest

from tests.backend.server_harness import ROOT, Server, free_port, running_server

TOKEN = "origin-test-token-0123456789"
EVIL = "https://evil.example"


@pytest.fixture(scope="module")
def open_server(tmp_path_factory):
    """The default: no token, loopback, the demo suit."""
    with running_server(tmp_path_factory.mktemp("open") / "sessions", ready_timeout=120) as srv:
        yield srv


@pytest.fixture(scope="module")
def token_server(tmp_path_factory):
    """A token and one extra name (``--allow-host studio.test``); no demo suit."""
    srv = Server(
        tmp_path_factory.mktemp("tok") / "sessions",
        demo=False,
        token=TOKEN,
        extra=["--allow-host", "studio.test"],
    )
    try:
        srv.wait_ready(samples=False, timeout=120)
        yield srv
    finally:
        srv.stop()


def _http(srv: Server, method: str, path: str, *, host: str | None = None, **kw) -> httpx.Response:
    headers = {**srv.headers(), **kw.pop("headers", {})}
    if host is not None:
        headers["Host"] = host
    with httpx.Client(base_url=srv.base, timeout=30) as c:
        return c.request(method, path, headers=headers, **kw)


def _ws(srv: Server, path: str, *, host: str | None = None, origin: str | None = None, auth: bool = True):
    """Open a real WebSocket to 127.0.0.1 (with ``Host`` as given); returns ``("open", first
    message)``, ``("closed", code, reason)`` (accepted, then closed) or ``("http", status)``
    (the handshake refused)."""
    from websockets.exceptions import ConnectionClosed, InvalidStatus
    from websockets.sync.client import connect

    sock = socket.create_connection(("127.0.0.1", srv.port), timeout=10)
    uri = f"ws://{host or f'127.0.0.1:{srv.port}'}{path}"
    try:
        with connect(
            uri, sock=sock, origin=origin, additional_headers=srv.headers() if auth else {}, open_timeout=10
        ) as ws:
            try:
                return ("open", ws.recv(timeout=10))
            except ConnectionClosed as exc:
                return ("closed", exc.rcvd.code if exc.rcvd else None, exc.rcvd.reason if exc.rcvd else "")
    except InvalidStatus as exc:
        return ("http", exc.response.status_code)
    finally:
        sock.close()


def _recording(srv: Server, sid: str) -> str:
    return _http(srv, "GET", f"/api/sessions/{sid}").json()["state"]


# ---- Host ----------------------------------------------------------------------------------------
def _refusals(srv: Server) -> tuple[int, int]:
    c = _http(srv, "GET", "/api/health").json()["connections"]
    return c["refused_host"], c["refused_origin"]


def test_a_forged_host_is_refused_with_what_to_do(open_server):
    srv = open_server
    n_before = len(_http(srv, "GET", "/api/sessions").json())
    hosts_0, origins_0 = _refusals(srv)
    for host in ("evil.example", f"evil.example:{srv.port}", f"127.0.0.1.evil.example:{srv.port}",
                 f"localhost.evil.example:{srv.port}", "0x7f000001", f"127.1:{srv.port}"):  # fmt: skip
        r = _http(srv, "GET", "/api/sessions", host=host)
        assert r.status_code == 421, (host, r.status_code, r.text[:200])
        assert "--allow-host" in r.json()["detail"], r.text
        r = _http(srv, "POST", "/api/sessions", host=host, json={"name": "rebound"})
        assert r.status_code == 421, (host, r.status_code)
        r = _http(srv, "GET", "/", host=host)
        assert r.status_code == 421, host
    assert len(_http(srv, "GET", "/api/sessions").json()) == n_before, "a rebinding page made a session"
    kind, *rest = _ws(srv, "/api/live", host=f"evil.example:{srv.port}")
    assert kind == "closed" and rest[0] == 4403 and "--allow-host" in rest[1], (kind, rest)
    assert _refusals(srv) == (hosts_0 + 6 * 3 + 1, origins_0), "refusals are counted in /api/health"


def test_loopback_names_are_accepted_with_or_without_the_port(open_server):
    srv = open_server
    for host in (f"127.0.0.1:{srv.port}", "127.0.0.1", f"localhost:{srv.port}", "localhost",
                 f"LOCALHOST:{srv.port}", f"[::1]:{srv.port}", "[::1]"):  # fmt: skip
        r = _http(srv, "GET", "/api/health", host=host)
        assert r.status_code == 200, (host, r.status_code, r.text[:200])


def test_allow_host_adds_a_name(token_server):
    srv = token_server
    assert _http(srv, "GET", "/api/health", host=f"studio.test:{srv.port}").status_code == 200
    assert _http(srv, "GET", "/api/health", host=f"other.test:{srv.port}").status_code == 421
    own = f"http://studio.test:{srv.port}"
    r = _http(srv, "POST", "/api/playback/stop", host=f"studio.test:{srv.port}", headers={"Origin": own})
    assert r.status_code == 200, r.text
    kind, *rest = _ws(srv, "/api/live", host=f"studio.test:{srv.port}", origin=own)
    assert kind == "open" and '"hello"' in rest[0], (kind, rest)


# ---- Origin on state-changing requests --------------------------------------------------------------
def test_cross_origin_posts_do_not_stop_a_recording(open_server):
    srv = open_server
    r = _http(srv, "POST", "/api/sessions", json={"name": "keep me"})  # curl-like: no Origin
    assert r.status_code == 201, r.text
    sid = r.json()["id"]
    try:
        other_port = f"http://127.0.0.1:{free_port()}"
        attempts = [
            {"Origin": EVIL, "Content-Type": "text/plain"},
            {"Origin": other_port, "Content-Type": "text/plain"},
            {"Origin": other_port, "Content-Type": "application/json"},
            {"Origin": "null", "Content-Type": "text/plain"},
            {"Referer": f"{other_port}/x.html", "Content-Type": "text/plain"},
            {"Sec-Fetch-Site": "same-site", "Content-Type": "text/plain"},
            {"Sec-Fetch-Site": "cross-site", "Content-Type": "application/json"},
        ]
        for h in attempts:
            r = _http(srv, "POST", f"/api/sessions/{sid}/stop", headers=h, content=b"{}")
            assert r.status_code == 403, (h, r.status_code, r.text[:200])
            assert "origin" in r.json()["detail"].lower(), r.text
            assert _recording(srv, sid) == "recording", h
        for method, path in (("DELETE", f"/api/sessions/{sid}"), ("PATCH", "/api/playback"),
                             ("POST", "/api/playback/stop"), ("POST", "/api/calibration/cancel")):  # fmt: skip
            r = _http(
                srv, method, path, headers={"Origin": EVIL, "Content-Type": "text/plain"}, content=b"{}"
            )
            assert r.status_code == 403, (method, path, r.status_code)
        assert _recording(srv, sid) == "recording"
        # the server's own origin (the pages), and its Referer when a browser sends no Origin
        own = f"http://127.0.0.1:{srv.port}"
        r = _http(srv, "POST", f"/api/sessions/{sid}/markers", headers={"Referer": own + "/record.html"},
                  json={"t_s": 0.1, "label": "own page"})  # fmt: skip
        assert r.status_code == 201, r.text
        r = _http(
            srv, "POST", f"/api/sessions/{sid}/stop", headers={"Origin": own, "Sec-Fetch-Site": "same-origin"}
        )
        assert r.status_code == 200, r.text
        sid = None
    finally:
        if sid is not None:
            _http(srv, "POST", f"/api/sessions/{sid}/stop")


def test_a_cross_origin_post_does_not_cancel_a_calibration(open_server):
    srv = open_server
    r = _http(srv, "POST", "/api/calibration/start", json={})
    assert r.status_code == 201, r.text
    try:
        r = _http(srv, "POST", "/api/calibration/cancel", headers={"Origin": EVIL, "Content-Type": "text/plain"},
                  content=b"")  # fmt: skip
        assert r.status_code == 403, r.text
        assert _http(srv, "GET", "/api/calibration").json()["state"] == "capturing"
    finally:
        assert _http(srv, "POST", "/api/calibration/cancel").status_code == 200


# ---- WebSockets ------------------------------------------------------------------------------------
def test_websockets_from_another_origin_are_closed_with_4403(open_server):
    srv = open_server
    hosts_0, origins_0 = _refusals(srv)
    for path in ("/api/live", "/api/live/samples?gateway=1&node=1"):
        for origin in (EVIL, f"http://127.0.0.1:{free_port()}", "null", f"http://localhost:{srv.port}"):
            kind, *rest = _ws(srv, path, origin=origin)
            assert kind == "closed" and rest[0] == 4403, (path, origin, kind, rest)
            assert "origin" in rest[1].lower()
        kind, *rest = _ws(srv, "/api/live", origin=f"http://127.0.0.1:{srv.port}")
        assert kind == "open", (kind, rest)
    kind, *rest = _ws(srv, "/api/live")  # a non-browser client (no Origin)
    assert kind == "open" and '"hello"' in rest[0]
    kind, *rest = _ws(srv, "/api/live?actor=x", origin=f"http://127.0.0.1:{srv.port}")
    assert kind == "closed" and rest[0] == 4400, (kind, rest)
    assert _refusals(srv) == (hosts_0, origins_0 + 2 * 4), "refusals are counted in /api/health"


def test_a_websocket_without_the_token_is_accepted_then_closed_with_4401(token_server):
    srv = token_server
    kind, *rest = _ws(srv, "/api/live", origin=f"http://127.0.0.1:{srv.port}", auth=False)
    assert kind == "closed" and rest[0] == 4401, (kind, rest)
    kind, *rest = _ws(srv, f"/api/live?token={TOKEN}", origin=f"http://127.0.0.1:{srv.port}", auth=False)
    assert kind == "open"
    # a bad origin is refused before the token is looked at
    kind, *rest = _ws(srv, f"/api/live?token={TOKEN}", origin=EVIL, auth=False)
    assert kind == "closed" and rest[0] == 4403, (kind, rest)


# ---- the token ---------------------------------------------------------------------------------------
def test_every_spelling_of_the_token_is_redacted_from_the_log(token_server):
    srv = token_server
    enc = "".join(f"%{b:02X}" for b in TOKEN.encode())
    spellings = [
        f"/api/health?token={TOKEN}",
        f"/api/health?%74oken={TOKEN}",
        f"/api/health?TOKEN={TOKEN}",
        f"/api/health?t%6Fken={TOKEN}&x=1",
        f"/api/health?x=1&token={enc}",
        f"/api/health?token={quote(TOKEN[:10])}{TOKEN[10:]}",
    ]
    with httpx.Client(base_url=srv.base, timeout=30) as c:
        for s in spellings:
            c.get(s)
        c.get("/api/health", headers={"Authorization": f"Bearer {TOKEN}"})
    _ws(srv, f"/api/live?token={TOKEN}", auth=False)
    _ws(srv, f"/api/live?%74oken={enc}", auth=False)
    time.sleep(0.5)
    log = srv.output()
    lines = [ln for ln in log.splitlines() if "/api/health" in ln or "/api/live" in ln]
    assert len(lines) >= len(spellings), log[-3000:]
    leaked = [ln for ln in lines if TOKEN in ln or enc in ln or TOKEN[10:] in ln or TOKEN[:10] in ln]
    assert not leaked, leaked


def _serve(tmp_path: Path, *args: str, env=None, timeout=60) -> subprocess.CompletedProcess:
    import os

    return subprocess.run(
        [sys.executable, "-m", "backend.cli", "serve", "--no-view", "--sessions", str(tmp_path / "s"), *args],
        cwd=ROOT,
        env={**os.environ, "PYTHONPATH": str(ROOT), **(env or {})},
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def test_a_short_token_is_refused_beyond_loopback(tmp_path):
    # 192.0.2.1 (TEST-NET-1) is on no interface here: nothing listens beyond loopback even if the
    # check were missing (the bind would fail instead, with another message)
    r = _serve(tmp_path, "--host", "192.0.2.1", "--port", str(free_port()), "--token", "a")
    assert r.returncode == 2, r
    assert "16 characters" in r.stderr, r.stderr
    r = _serve(
        tmp_path, "--host", "192.0.2.1", "--port", str(free_port()), env={"IMUCAP_TOKEN": "short-15-chars!"}
    )
    assert r.returncode == 2 and "16 characters" in r.stderr, r.stderr


def test_token_file_and_environment_keep_the_token_out_of_ps(tmp_path, monkeypatch):
    secret_file = tmp_path / "token.txt"
    secret_file.write_text("from-a-file-0123456789\n")
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    srv = Server(tmp_path / "a" / "sessions", demo=False, extra=["--token-file", str(secret_file)])
    try:
        srv.token = "from-a-file-0123456789"
        srv.wait_ready(samples=False, timeout=120)
        cmdline = Path(f"/proc/{srv.proc.pid}/cmdline").read_bytes()
        assert b"from-a-file" not in cmdline
        assert _http(srv, "GET", "/api/health", headers={"Authorization": "Bearer wrong"}).status_code == 401
    finally:
        srv.stop()
    monkeypatch.setenv("IMUCAP_TOKEN", "from-the-environment-0123")
    srv = Server(tmp_path / "b" / "sessions", demo=False)
    try:
        srv.token = "from-the-environment-0123"
        srv.wait_ready(samples=False, timeout=120)
        assert b"from-the-environment" not in Path(f"/proc/{srv.proc.pid}/cmdline").read_bytes()
        assert _http(srv, "GET", "/api/health", headers={"Authorization": "Bearer wrong"}).status_code == 401
    finally:
        srv.stop()
    monkeypatch.delenv("IMUCAP_TOKEN")
    (tmp_path / "empty.txt").write_text("\n")
    r = _serve(tmp_path, "--token-file", str(tmp_path / "empty.txt"), "--port", str(free_port()))
    assert r.returncode == 2 and "token" in r.stderr.lower(), r.stderr
    r = _serve(tmp_path, "--token-file", str(tmp_path / "missing.txt"), "--port", str(free_port()))
    assert r.returncode == 2 and "missing.txt" in r.stderr, r.stderr


def test_docs_load_nothing_from_elsewhere(token_server):
    import re

    srv = token_server
    r = _http(srv, "GET", "/docs")
    assert r.status_code == 200
    html = r.text
    assert not re.search(r"https?://", html), re.findall(r"https?://[^\"' ]+", html)
    assets = re.findall(r"""(?:src|href)=["']([^"']+)["']""", html)
    assert any(a.endswith(".js") for a in assets) and any(a.endswith(".css") for a in assets), assets
    for a in assets:
        if a.startswith("data:"):
            continue
        ra = _http(srv, "GET", a)
        assert ra.status_code == 200 and len(ra.content) > 100, (a, ra.status_code)
    assert _http(srv, "GET", "/redoc").status_code == 404  # ReDoc would load from a CDN: not served


# ---- the policy on its own: a phone on the LAN, a wildcard bind, IPv6 ------------------------------
def test_a_wildcard_bind_answers_its_own_addresses_and_nothing_else():
    from backend.server.origin import HostOriginPolicy

    p = HostOriginPolicy(bind_host="0.0.0.0")
    # a phone opens http://192.168.1.20:8000/?token=...: the connection's local address is that one
    assert p.host_refusal("192.168.1.20:8000", "192.168.1.20") is None
    assert p.host_refusal("192.168.1.20:8000", "::ffff:192.168.1.20") is None  # a dual-stack socket
    assert p.host_refusal("192.168.1.21:8000", "192.168.1.20") is not None  # not this interface
    assert p.host_refusal("studio.example:8000", "192.168.1.20") is not None
    own = "http://192.168.1.20:8000"
    assert p.origin_refusal("http", "192.168.1.20:8000", {"origin": own}) is None
    assert p.origin_refusal("ws", "192.168.1.20:8000", {"origin": own}) is None
    assert p.origin_refusal("http", "192.168.1.20:8000", {"origin": "https://192.168.1.20:8000"}) is not None
    assert p.origin_refusal("http", "192.168.1.20:8000", {"origin": "http://192.168.1.20:8001"}) is not None
    # default ports, IPv6 and an explicit --host
    assert p.origin_refusal("http", "localhost", {"origin": "http://localhost:80"}) is None
    q = HostOriginPolicy(bind_host="fd00::5", allow_hosts=("Studio.Local:8000",))
    assert q.host_refusal("[fd00::5]:8000", "fd00::5") is None
    assert q.host_refusal("studio.local", "fd00::5") is None
    assert q.origin_refusal("http", "[fd00::5]:8000", {"origin": "http://[fd00::5]:8000"}) is None
    assert q.host_refusal("[fd00::6]:8000", "fd00::5") is not None
