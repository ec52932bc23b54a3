"""Access token: every HTTP request and WebSocket of the app needs it when one is set.

Accepted as ``Authorization: Bearer <token>``, as ``?token=<token>`` (then a cookie is set, so
the browser's later requests, WebSockets and the 3D view need not carry it), or as that
cookie. Comparisons are constant-time (:func:`hmac.compare_digest`). The cookie holds an HMAC
of the token, not the token. No log line shows the token, in any spelling (:func:`redact`,
installed in the process's log record factory by :func:`install_log_redaction`). Without it: 401
(HTTP), or a WebSocket accepted and then closed with :data:`CLOSE_TOKEN_NEEDED` (4401) so the
page can say what to do. Pages take the token out of their address with :data:`STRIP_TOKEN_JS`.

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
from urllib.parse import parse_qsl, quote, quote_plus, unquote_plus

from backend.server.origin import refuse_websocket

__all__ = [
    "TokenAuth",
    "AuthMiddleware",
    "BodyLimitMiddleware",
    "RedactTokenFilter",
    "install_log_redaction",
    "COOKIE_NAME",
    "CLOSE_TOKEN_NEEDED",
    "redact",
    "STRIP_TOKEN_JS",
]

COOKIE_NAME = "imucap_token"
#: WebSocket close code: the access token is missing or wrong
CLOSE_TOKEN_NEEDED = 4401
#: ``key=value`` in anything that looks like a query string (after ``?``, ``&`` or ``;``)
_PAIR_RE = re.compile(r"(?P<lead>^|[?&;\s\"'])(?P<key>[^=&;?\s\"'#]{1,40})=(?P<value>[^&;\s\"'#]*)")
_BEARER_RE = re.compile(r"(bearer\s+)[^\s\"',]+", re.IGNORECASE)
#: the known tokens (and their URL spellings), redacted wherever they appear in a log line
_SECRETS: set[str] = set()

#: a script for pages: take ``?token=`` (any spelling the server accepts) out of the address bar
#: once the page has loaded with it (the server set its cookie with that response)
STRIP_TOKEN_JS = (
    "(function(){var u=new URL(location.href),k=[];u.searchParams.forEach(function(v,n){"
    "if(n.trim().toLowerCase()==='token')k.push(n)});if(k.length){k.forEach(function(n)"
    "{u.searchParams.delete(n)});history.replaceState(history.state,'',u.pathname+u.search+u.hash)}})();"
)


def _key_is_token(key: str) -> bool:
    for _ in range(3):  # %2574oken -> %74oken -> token
        k = unquote_plus(key)
        if k == key:
            break
        key = k
    return key.strip().lower() == "token"


def redact(text: str) -> str:
    """``text`` with every token value replaced by ``***``: ``token=`` in any spelling of the key
    (``TOKEN``, ``%74oken``, ``t%6Fken``...), any value encoding, ``Bearer ...``, and the known
    tokens themselves (:func:`install_log_redaction`) wherever they appear."""
    if not text:
        return text
    if "=" in text:
        text = _PAIR_RE.sub(lambda m: f"{m['lead']}{m['key']}=***" if _key_is_token(m["key"]) else m[0], text)
    if "earer" in text or "EARER" in text:
        text = _BEARER_RE.sub(r"\1***", text)
    for secret in _SECRETS:
        if secret in text:
            text = text.replace(secret, "***")
    return text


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
            if scope["type"] == "websocket":  # accepted, then closed: the page sees 4401 and says what to do
                return await refuse_websocket(
                    receive, send, CLOSE_TOKEN_NEEDED, "token needed: open the URL the server printed once"
                )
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
    """Redact tokens (:func:`redact`) from a log record's message and string arguments.

    uvicorn's access formatter unpacks ``record.args`` (client, method, path, version, status), so
    arguments are redacted one by one and keep their places."""

    def filter(self, record: logging.LogRecord) -> bool:
        _redact_record(record)
        return True


def _redact_record(record: logging.LogRecord) -> None:
    if isinstance(record.msg, str):
        record.msg = redact(record.msg)
    if isinstance(record.args, tuple):
        record.args = tuple(redact(a) if isinstance(a, str) else a for a in record.args)
    elif isinstance(record.args, dict):
        record.args = {k: redact(v) if isinstance(v, str) else v for k, v in record.args.items()}
    if record.args and record.name != "uvicorn.access":  # an argument that is not a str (a URL object)
        try:
            text = record.getMessage()
        except Exception:  # noqa: BLE001 - a malformed record: logging reports it itself
            return
        clean = redact(text)
        if clean != text:
            record.msg, record.args = clean, ()


def install_log_redaction(token: str | None = None) -> None:
    """Redact tokens from every log record of this process, whatever logger or handler (the
    record factory redacts each record as it is made); ``token`` is also redacted verbatim and in
    its URL spellings wherever it appears."""
    if token:
        _SECRETS.update(s for s in {token, quote(token, safe=""), quote_plus(token)} if len(s) >= 4)
    factory = logging.getLogRecordFactory()
    if getattr(factory, "redacts_tokens", False):
        return

    def redacting_factory(*args, **kwargs):
        record = factory(*args, **kwargs)
        try:
            _redact_record(record)
        except Exception:  # noqa: BLE001 - a log line is never lost for its redaction
            pass
        return record

    redacting_factory.redacts_tokens = True
    logging.setLogRecordFactory(redacting_factory)
    f = RedactTokenFilter()
    for name in ("uvicorn.access", "uvicorn.error"):
        lg = logging.getLogger(name)
        if not any(isinstance(x, RedactTokenFilter) for x in lg.filters):
            lg.addFilter(f)
