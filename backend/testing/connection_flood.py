"""The connection flood of the flood test and its benchmark: half-sent HTTP requests and
WebSocket clients that never read, opened on a local server (tests and benchmarks only)."""

from __future__ import annotations

import socket

__all__ = ["open_flood"]


def open_flood(
    port: int, half_sent: int, ws_clients: int, half: list, ws: list, timeout_s: float = 10.0
) -> None:
    """Open ``half_sent`` requests whose head never ends, then ``ws_clients`` WebSocket handshakes
    (``/api/live`` at 240 poses/s, a 4-KB receive buffer) to 127.0.0.1:``port``, appending the
    sockets to ``half`` and ``ws`` as they open (so a caller closes what was opened, also when
    opening fails midway). The sockets are left open and never read."""
    for _ in range(half_sent):
        s = socket.create_connection(("127.0.0.1", port), timeout=timeout_s)
        s.sendall(b"GET /api/health HTTP/1.1\r\nHost: 127.0.0.1\r\nX-Slow: ")  # never finished
        half.append(s)
    for _ in range(ws_clients):
        s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        s.settimeout(timeout_s)
        s.connect(("127.0.0.1", port))
        s.sendall(
            b"GET /api/live?rate=240 HTTP/1.1\r\nHost: 127.0.0.1:%d\r\nUpgrade: websocket\r\n"
            b"Connection: Upgrade\r\nSec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\n"
            b"Sec-WebSocket-Version: 13\r\n\r\n" % port
        )
        ws.append(s)
