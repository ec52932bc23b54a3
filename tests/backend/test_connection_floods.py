"""Connection floods: half-sent HTTP requests and WebSocket clients that
never read, against a real ``imucap serve`` on loopback with the demo suit over real UDP.

Bounded: 2,000 half-sent requests and 100 never-reading WebSocket clients, all 127.0.0.1, all
closed at the end. Settings go through the environment, which a server without them ignores,
so the test fails there for the real reason (the server never closes anything).
"""

from __future__ import annotations

import os
import socket
import statistics
import time
import urllib.request
from pathlib import Path

import pytest

from backend.testing.connection_flood import open_flood
from tests.backend.server_harness import Server, running_server

HALF_SENT = 2000
WS_CLIENTS = 100


def _open_fds(pid: int) -> int:
    return len(os.listdir(f"/proc/{pid}/fd"))


def _health_latencies(srv: Server, n: int) -> list[float]:
    out = []
    for _ in range(n):
        t0 = time.perf_counter()
        with urllib.request.urlopen(srv.base + "/api/health", timeout=10) as r:
            r.read()
        out.append(time.perf_counter() - t0)
        time.sleep(0.05)
    return out


def _closed_by_server(socks: list[socket.socket], quiet_s: float = 0.5) -> int:
    """How many of ``socks`` the server has closed (EOF or reset). Data before that is read
    away: what the server's kernel still had queued for a slow client arrives as it is read,
    before the close, so a socket counts as open once ``quiet_s`` passes without a byte (or
    it still sends after 3 s of reading: a client the server never dropped)."""
    n = 0
    for s in socks:
        s.settimeout(quiet_s)
        t_end = time.monotonic() + 3.0
        try:
            while time.monotonic() < t_end:
                d = s.recv(1 << 16)
                if not d:
                    n += 1
                    break
        except TimeoutError:
            pass
        except OSError:  # reset
            n += 1
    return n


@pytest.fixture()
def server(tmp_path, monkeypatch):
    monkeypatch.setenv("IMUCAP_HTTP_HEADER_TIMEOUT_S", "3")
    monkeypatch.setenv("IMUCAP_WS_SEND_TIMEOUT_S", "2")
    monkeypatch.setenv("IMUCAP_MAX_CONNECTIONS", "1500")
    sessions = tmp_path / "sessions"
    sessions.mkdir()
    with running_server(sessions, demo=True) as srv:
        yield srv


def test_half_sent_requests_and_never_reading_websockets_leave_health_answering(server):
    srv = server
    pid = srv.proc.pid
    fds_before = _open_fds(pid)
    baseline = _health_latencies(srv, 10)
    half, ws = [], []
    try:
        open_flood(srv.port, HALF_SENT, WS_CLIENTS, half, ws, timeout_s=5)  # and never read
        during = _health_latencies(srv, 20)
        poses_0 = srv.get("/api/health")["pipeline"]["poses"]
        time.sleep(6.0)  # > the 3 s request timeout and the 2 s send timeout
        after = _health_latencies(srv, 20)
        h = srv.get("/api/health")
        fds_held = _open_fds(pid)
        half_closed = _closed_by_server(half)
        ws_closed = _closed_by_server(ws)
    finally:
        for s in half + ws:
            s.close()
    print(f"\n/api/health before the flood: median {1e3 * statistics.median(baseline):.1f} ms")
    print("during, ms:", [round(1e3 * v) for v in during], "after, ms:", [round(1e3 * v) for v in after])
    print(
        f"/api/health during the flood: median {1e3 * statistics.median(during):.1f} ms, "
        f"max {1e3 * max(during):.1f} ms; after 6 s: median {1e3 * statistics.median(after):.1f} ms, "
        f"max {1e3 * max(after):.1f} ms"
    )
    print(f"server fds: {fds_before} before, {fds_held} with every client socket still open")
    print(f"closed by the server: {half_closed}/{HALF_SENT} half-sent, {ws_closed}/{WS_CLIENTS} WebSockets")
    print("connections:", h.get("connections"))
    assert half_closed == HALF_SENT, "half-sent requests are never closed"
    assert ws_closed == WS_CLIENTS, "never-reading WebSocket clients are never closed"
    assert fds_held < fds_before + 100, "the server still holds the flood's descriptors"
    c = h["connections"]
    assert c["header_timeouts"] + c["evicted"] >= HALF_SENT
    assert c["ws_refused"] == WS_CLIENTS - 32 and c["ws_slow_dropped"] + c["aborted"] >= 32
    assert c["upgrades_held"] >= 1, "the handshakes never gave way to the connections behind them"
    assert c["requests"] == 1, "requests answered are still counted as being answered"
    assert h["pipeline"]["poses"] > poses_0 + 100, "poses stopped during the flood"
    # the first request during the flood waits for the server to take in the 2,100 connections
    # just opened (0.1-0.5 s here, benchmarks/health_under_flood.py): printed, not asserted;
    # once they are in, a generous bound
    assert statistics.median(during) < 1.0 and max(after) < 1.0


def _answer(s: socket.socket) -> bytes:
    """What the server sends on ``s`` until it closes it (or 5 s pass without a byte)."""
    s.settimeout(5)
    out = b""
    try:
        while chunk := s.recv(1 << 16):
            out += chunk
    except (TimeoutError, ConnectionResetError):
        pass
    return out


def test_a_request_head_in_pieces_is_answered_and_garbage_refused_at_once(tmp_path):
    """A new connection is held cheaply until its request head is complete: one sent a byte at a
    time is still answered, bytes that cannot be a request get uvicorn's 400 at once (not the
    request timeout's silent close), and a half-sent one does not hold up the server's exit."""
    sessions = tmp_path / "sessions"
    sessions.mkdir()
    with running_server(sessions, demo=False, samples=False) as srv:
        request = b"GET /api/health HTTP/1.1\r\nHost: 127.0.0.1:%d\r\nConnection: close\r\n\r\n" % srv.port
        with socket.create_connection(("127.0.0.1", srv.port), timeout=5) as s:
            s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            for i in range(len(request)):
                s.sendall(request[i : i + 1])
                time.sleep(0.002)
            assert _answer(s).startswith(b"HTTP/1.1 200"), "a request sent a byte at a time is not answered"
        for garbage in (b"\x16\x03\x01\x02\x00\x01\x00", b"HELLO THERE\r\n", b"get / http/1.1\r\n"):
            with socket.create_connection(("127.0.0.1", srv.port), timeout=5) as s:
                s.sendall(garbage)
                assert _answer(s).startswith(b"HTTP/1.1 400"), f"{garbage!r} is not refused with 400"
        half = socket.create_connection(("127.0.0.1", srv.port), timeout=5)
        half.sendall(b"GET /api/health HTTP/1.1\r\nHost: 127.0.0.1\r\n")
        srv.get("/api/health")  # the half-sent one is in by now
        srv.stop()
        assert srv.proc.returncode is not None and srv.proc.returncode != -9, "the server did not stop"
        assert _answer(half) == b"", "the half-sent connection was not closed at the exit"
        half.close()


def test_a_websocket_handshake_waits_while_a_request_is_answered_and_still_goes_through(tmp_path):
    """Queued WebSocket handshakes give way to plain requests being answered (a burst of them
    made each loop turn of a ``/api/health`` behind it longer), for a bounded time: a handshake
    sent while a request waits (a wizard step with no suit waits 2 s for samples) is held, then
    taken while that request still waits; the count of requests being answered comes back."""
    import threading
    import urllib.error

    sessions = tmp_path / "sessions"
    sessions.mkdir()
    with running_server(sessions, demo=False, samples=False) as srv:
        status, _ = srv.post("/api/calibration/start", {"name": "no suit", "facing_deg": 0})
        assert status == 201
        refused = []

        def step():
            try:
                srv.post("/api/calibration/step/still", {"duration_s": 1})
            except urllib.error.HTTPError as exc:  # no suit: 409 after its wait
                refused.append(exc.code)

        th = threading.Thread(target=step, daemon=True)
        th.start()
        try:
            t_end = time.monotonic() + 5
            while srv.get("/api/health")["connections"]["requests"] < 2 and time.monotonic() < t_end:
                time.sleep(0.02)  # the step is being answered (the health itself is the other)
            before = srv.get("/api/health")["connections"]
            with socket.create_connection(("127.0.0.1", srv.port), timeout=5) as gone:
                gone.sendall(  # a client that leaves while its handshake is held
                    b"GET /api/live HTTP/1.1\r\nHost: 127.0.0.1:%d\r\nUpgrade: websocket\r\n"
                    b"Connection: Upgrade\r\nSec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\n"
                    b"Sec-WebSocket-Version: 13\r\n\r\n" % srv.port
                )
            with socket.create_connection(("127.0.0.1", srv.port), timeout=5) as s:
                s.sendall(
                    b"GET /api/live HTTP/1.1\r\nHost: 127.0.0.1:%d\r\nUpgrade: websocket\r\n"
                    b"Connection: Upgrade\r\nSec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\n"
                    b"Sec-WebSocket-Version: 13\r\n\r\n" % srv.port
                )
                answer = b""
                while b"\r\n\r\n" not in answer and (chunk := s.recv(4096)):
                    answer += chunk
                step_still_waiting = th.is_alive()
            c = srv.get("/api/health")["connections"]
        finally:
            th.join(10)
            srv.post("/api/calibration/cancel")
        assert answer.startswith(b"HTTP/1.1 101"), answer[:200]
        assert step_still_waiting, "the step's request ended before the handshake was answered"
        assert c["upgrades_held"] >= before["upgrades_held"] + 1, (
            "the handshakes did not wait for the request"
        )
        assert c["ws_left_queued"] == before["ws_left_queued"] + 1, "a client gone while held was served"
        assert "without completing handshake" not in Path(srv.log.name).read_text()
        assert refused == [409]
        assert srv.get("/api/health")["connections"]["requests"] == 1, "requests answered still counted"
