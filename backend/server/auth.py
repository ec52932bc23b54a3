"""Access token: every HTTP request and WebSocket of the app needs it when one is set.

Accepted as ``Authorization: Bearer <token>``, as ``?token=<token>`` (then a cookie is set, so
the browser's later requests, WebSockets and the 3D view need not carry it), or as that
cookie. Comparisons are constant-time (:func:`hmac.compare_digest`). The cookie holds an HMAC
of the token, not the token. Access logs never show the token (:class:`RedactTokenFilter`).

Also here: the request body size limit (413) -- both are plain ASGI middleware, so they cover
every route, static files, WebSockets and anything the viewer mounts.
"""

from __future__ import annotations

import hashlib
import hmac
import json
import logging
import re
from http.cookies import SimpleCookie
from urllib.parse import parse_qsl

__all__ = [
    "TokenAuth",
    "AuthMiddleware",
    "BodyLimitMiddleware",
    "RedactTokenFilter",
    "install_log_redaction",
    "COOKIE_NAME",
]

COOKIE_NAME = "imucap_token"
_TOKEN_RE = re.compile(r"(token=)[^&\s\"']+", re.IGNORECASE)


class TokenAuth:
    """Checks credentials against one token (or lets everything through when there is none)."""

    def __init__(self, token: str | None):
        self.token = token or None
        self._tok = token.encode() if token else b""
        self._cookie = hmac.new(self._tok, b"imucap-cookie-v1", hashlib.sha256).hexdigest() if token else ""

    @property
    def enabled(self) -> bool:
        return self.token is not None

    @property
    def cookie_value(self) -> str:
        return self._cookie

    def _eq(self, given: str | None, expected: str | bytes) -> bool:
        if given is None:
            return False
        g = given.encode() if isinstance(given, str) else given
        e = expected.encode() if isinstance(expected, str) else expected
        return hmac.compare_digest(g, e)

    def check_scope(self, scope) -> tuple[bool, bool]:
        """``(allowed, came_from_query)`` for an ASGI http/websocket scope."""
        if not self.enabled:
            return True, False
        headers = {k.decode("latin-1").lower(): v.decode("latin-1") for k, v in scope.get("headers", [])}
        auth = headers.get("authorization", "")
        # header bytes were decoded as latin-1: back to the bytes sent (a UTF-8 token matches)
        if auth[:7].lower() == "bearer " and self._eq(auth[7:].strip().encode("latin-1"), self._tok):
            return True, False
        for k, v in parse_qsl(scope.get("query_string", b"").decode("latin-1"), keep_blank_values=True):
            if k == "token" and self._eq(v, self._tok):
                return True, True
        if "cookie" in headers:
            c = SimpleCookie()
            try:
                c.load(headers["cookie"])
            except Exception:  # noqa: BLE001 - a malformed cookie header is just no credential
                return False, False
            if COOKIE_NAME in c and self._eq(c[COOKIE_NAME].value, self._cookie):
                return True, False
        return False, False


_HTML_401 = """<!doctype html><html lang="en"><head><meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1"><title>imucap: token needed</title>
<style>body{font:18px/1.5 system-ui,sans-serif;max-width:36em;margin:3em auto;padding:0 1em;color:#222}
code{background:#eee;padding:.1em .3em;border-radius:3px}</style></head><body id="token-needed">
<h1>imucap needs its access token</h1>
<p>This server was started with an access token. Open the address it printed when it started, the
one ending in <code>?token=...</code>, once in this browser; after that every page works without it.</p>
<p>Lost it? Restart the server with <code>imucap serve --token YOUR-TOKEN</code> and open
<code>http://THIS-ADDRESS/?token=YOUR-TOKEN</code>.</p></body></html>"""


class AuthMiddleware:
    """ASGI middleware: 401 (HTTP) or a refused handshake (WebSocket, code 4401) without the token."""

    def __init__(self, app, auth: TokenAuth):
        self.app = app
        self.auth = auth

    async def __call__(self, scope, receive, send):
        if scope["type"] not in ("http", "websocket") or not self.auth.enabled:
            return await self.app(scope, receive, send)
        ok, from_query = self.auth.check_scope(scope)
        if not ok:
            if scope["type"] == "websocket":
                await send({"type": "websocket.close", "code": 4401, "reason": "token required"})
                return
            message = (
                "this server needs its access token: open the URL printed at "
                "start-up (with ?token=...), or send 'Authorization: Bearer <token>'"
            )
            accept = next((v for k, v in scope.get("headers", []) if k.lower() == b"accept"), b"")
            if b"text/html" in accept:  # a person with a browser: a page, not JSON
                body, ctype = _HTML_401.encode(), b"text/html; charset=utf-8"
            else:
                body, ctype = json.dumps({"detail": message}).encode(), b"application/json"
            await send(
                {
                    "type": "http.response.start",
                    "status": 401,
                    "headers": [
                        (b"content-type", ctype),
                        (b"www-authenticate", b"Bearer"),
                        (b"content-length", str(len(body)).encode()),
                    ],
                }
            )
            await send({"type": "http.response.body", "body": body})
            return
        if from_query and scope["type"] == "http":
            cookie = f"{COOKIE_NAME}={self.auth.cookie_value}; Path=/; HttpOnly; SameSite=Strict".encode()

            async def send_with_cookie(msg):
                if (
                    msg["type"] == "http.response.start"
                ):  # never cached: a cached copy would not set the cookie
                    headers = [(k, v) for k, v in msg.get("headers", []) if k.lower() != b"cache-control"]
                    msg = {
                        **msg,
                        "headers": headers + [(b"set-cookie", cookie), (b"cache-control", b"no-store")],
                    }
                await send(msg)

            return await self.app(scope, receive, send_with_cookie)
        return await self.app(scope, receive, send)


class _TooLarge(Exception):
    pass


class BodyLimitMiddleware:
    """413 for request bodies above ``max_bytes`` (declared or streamed)."""

    def __init__(self, app, max_bytes: int):
        self.app = app
        self.max_bytes = max_bytes

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        for k, v in scope.get("headers", []):
            if k.lower() == b"content-length":
                try:
                    n = int(v)
                except ValueError:
                    n = self.max_bytes + 1
                if n > self.max_bytes:
                    return await self._reject(send)
        seen = 0
        started = False

        async def limited_receive():
            nonlocal seen
            msg = await receive()
            if msg["type"] == "http.request":
                seen += len(msg.get("body", b""))
                if seen > self.max_bytes:
                    raise _TooLarge()
            return msg

        async def tracking_send(msg):
            nonlocal started
            if msg["type"] == "http.response.start":
                started = True
            await send(msg)

        try:
            await self.app(scope, limited_receive, tracking_send)
        except _TooLarge:
            if not started:
                await self._reject(send)

    async def _reject(self, send):
        body = json.dumps({"detail": f"request body too large (limit {self.max_bytes} bytes)"}).encode()
        await send(
            {
                "type": "http.response.start",
                "status": 413,
                "headers": [
                    (b"content-type", b"application/json"),
                    (b"content-length", str(len(body)).encode()),
                ],
            }
        )
        await send({"type": "http.response.body", "body": body})


class RedactTokenFilter(logging.Filter):
    """Replace ``token=...`` in log records (uvicorn's access log prints query strings)."""

    def filter(self, record: logging.LogRecord) -> bool:
        if isinstance(record.msg, str) and "token=" in record.msg.lower():
            record.msg = _TOKEN_RE.sub(r"\1***", record.msg)
        if record.args:
            args = record.args if isinstance(record.args, tuple) else (record.args,)
            record.args = tuple(_TOKEN_RE.sub(r"\1***", a) if isinstance(a, str) else a for a in args)
        return True


def install_log_redaction() -> None:
    f = RedactTokenFilter()
    for name in ("uvicorn.access", "uvicorn.error", "uvicorn", "imucap"):
        lg = logging.getLogger(name)
        if not any(isinstance(x, RedactTokenFilter) for x in lg.filters):
            lg.addFilter(f)
