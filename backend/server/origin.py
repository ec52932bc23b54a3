"""Host allow-list and Origin checks: no DNS-rebinding page and no page of another origin steers
the server, with a token or without one.

Rules (:class:`HostOriginPolicy`, applied by :class:`HostOriginMiddleware` to every HTTP request
and every WebSocket, before the token is looked at):

- **Host.** The request's ``Host`` name (the port is not compared: a proxy may map it) must be a
  loopback name (``localhost``, ``127.0.0.1``, ``[::1]``, any 127.x.y.z), the address the server
  was told to bind (``--host``, when it is not a wildcard), the local address the connection
  came in on (so ``--host 0.0.0.0`` answers ``http://<lan-ip>:8000`` on every interface, also
  one that appears later), or a name given with ``--allow-host`` (``IMUCAP_ALLOW_HOSTS``).
  Anything else is a request for another name that resolved here (DNS rebinding, a stray
  proxy): ``421`` (HTTP) or close code ``4403`` (WebSocket), with what to add. Checked on
  requests that came over a network socket (the ASGI ``server`` is an IP address); an in-process
  client (Starlette's ``TestClient``) or a Unix socket has no DNS to rebind.
- **Origin.** Every WebSocket and every state-changing request (``POST``, ``PUT``, ``PATCH``,
  ``DELETE``) must come from the server's own origin: ``Origin`` (or, without it, ``Referer``)
  equal to scheme + host + port of the request's own ``Host``, or one of ``--cors-origins``.
  ``Origin: null`` (sandboxed frames, ``file:`` pages) is refused. Neither header: allowed only
  when the request is not a browser's cross-origin one, i.e. it has no ``Sec-Fetch-Site`` of
  ``cross-site`` or ``same-site`` (browsers always send ``Origin`` on cross-origin POSTs and on
  every WebSocket, so a request with neither header is curl, a script, the tests' httpx). Refused:
  ``403`` (HTTP) or close code ``4403`` (WebSocket), with the reason.

WebSockets are refused after accepting the handshake (``websocket.accept`` then
``websocket.close``): a browser then sees the close code and the reason (a handshake answered
with HTTP 403 reaches a page as code 1006, no reason, and the page retries forever).
"""

from __future__ import annotations

import ipaddress
import json
from dataclasses import dataclass, field
from urllib.parse import urlsplit

from backend.server.connections import ConnectionCounters

__all__ = [
    "HostOriginPolicy",
    "HostOriginMiddleware",
    "CLOSE_ORIGIN_REFUSED",
    "refuse_websocket",
    "split_host",
]

#: WebSocket close code: a refused Host or Origin (the page says why and stops retrying)
CLOSE_ORIGIN_REFUSED = 4403
#: methods that change state (an Origin check); GET/HEAD/OPTIONS only read
STATE_CHANGING = frozenset({"POST", "PUT", "PATCH", "DELETE"})
LOOPBACK_NAMES = frozenset({"localhost", "localhost.", "127.0.0.1", "::1"})
WILDCARDS = frozenset({"", "0.0.0.0", "::"})


def split_host(value: str) -> tuple[str, int | None]:
    """``(name, port)`` of a ``Host`` header value, the name lower-case and without brackets
    (``"[::1]:8000"`` -> ``("::1", 8000)``); port None when absent or not a number."""
    value = value.strip().lower()
    if value.startswith("["):
        end = value.find("]")
        if end < 0:
            return value, None
        name, rest = value[1:end], value[end + 1 :]
        port = rest[1:] if rest.startswith(":") else ""
    elif value.count(":") == 1:
        name, port = value.split(":")
    else:
        name, port = value, ""
    return name, (int(port) if port.isdigit() else None)


def _plain_ip(name: str) -> str | None:
    """The canonical text of an IP address (IPv4-mapped IPv6 as IPv4), None if not an address."""
    try:
        ip = ipaddress.ip_address(name.split("%")[0])
    except ValueError:
        return None
    if isinstance(ip, ipaddress.IPv6Address) and ip.ipv4_mapped is not None:
        ip = ip.ipv4_mapped
    return str(ip)


def _is_loopback_name(name: str) -> bool:
    if name in LOOPBACK_NAMES:
        return True
    ip = _plain_ip(name)
    # only canonical dotted forms: a browser normalises "127.1" or "0x7f000001" before sending them
    return ip is not None and ip == name and ipaddress.ip_address(ip).is_loopback


def _origin_of(url: str) -> str | None:
    """``scheme://host[:port]`` of a URL (default ports dropped), None if it has none."""
    try:
        u = urlsplit(url.strip())
        port = u.port
    except ValueError:
        return None
    if u.scheme not in ("http", "https") or not u.hostname:
        return None
    host = u.hostname.lower()
    host = f"[{host}]" if ":" in host else host
    default = {"http": 80, "https": 443}[u.scheme]
    return f"{u.scheme}://{host}" + ("" if port in (None, default) else f":{port}")


@dataclass(frozen=True)
class HostOriginPolicy:
    """Which Host names and Origins the server answers (see the module docstring).

    Parameters
    ----------
    bind_host : str
        The address the server binds (``--host``); a wildcard (``0.0.0.0``, ``::``) adds nothing
        by itself: the connection's local address is accepted instead.
    allow_hosts : tuple of str
        Extra names (``--allow-host``), e.g. ``studio.local`` or a reverse proxy's name; ``*``
        accepts any name (not recommended: it turns the Host check off).
    allow_origins : tuple of str
        Extra origins allowed to change state and open WebSockets (``--cors-origins``).
    """

    bind_host: str = "127.0.0.1"
    allow_hosts: tuple[str, ...] = ()
    allow_origins: tuple[str, ...] = ()
    _names: frozenset = field(init=False, repr=False, compare=False)
    _origins: frozenset = field(init=False, repr=False, compare=False)

    def __post_init__(self):
        names = {split_host(h)[0] for h in self.allow_hosts if h.strip()}
        bind = self.bind_host.strip("[]").lower()
        if bind not in WILDCARDS:
            names.add(bind)
        object.__setattr__(self, "_names", frozenset(_plain_ip(n) or n for n in names))
        object.__setattr__(self, "_origins", frozenset(o for o in map(_origin_of, self.allow_origins) if o))

    # ---- Host --------------------------------------------------------------------------------
    def host_refusal(self, host: str | None, local_addr: str | None) -> str | None:
        """None if ``host`` (the ``Host`` header) names this server, else the reason to refuse."""
        if host is None or not host.strip():
            return None  # HTTP/1.0 without Host: nothing a browser sends, nothing to rebind
        name, _ = split_host(host)
        if "*" in self._names or _is_loopback_name(name) or name in self._names:
            return None
        ip = _plain_ip(name)
        if ip is not None and ip == name and (ip in self._names or ip == _plain_ip(local_addr or "")):
            return None
        shown = name if len(name) <= 40 else name[:40] + "..."
        return (
            f"unknown host name {shown!r}: if it is this server's, restart it with --allow-host {shown} "
            "(a page of another site may be reaching this server through its own DNS name)"
        )

    # ---- Origin ------------------------------------------------------------------------------
    def origin_refusal(self, scheme: str, host: str | None, headers: dict[str, str]) -> str | None:
        """None if the request comes from the server's own origin (or from no browser page)."""
        own_scheme = "https" if scheme in ("https", "wss") else "http"
        own = _origin_of(f"{own_scheme}://{host}") if host else None
        raw = headers.get("origin")
        source = "Origin"
        if raw is None and headers.get("referer"):
            raw, source = headers["referer"], "Referer"
        if raw is None:
            site = headers.get("sec-fetch-site", "").lower()
            if site in ("cross-site", "same-site"):
                return f"refused: a {site} browser request without an Origin may not change anything here"
            return None
        given = _origin_of(raw)
        if given is not None and (given == own or given in self._origins):
            return None
        shown = raw if len(raw) <= 40 else raw[:40] + "..."
        return (
            f"origin {shown!r} refused ({source}): open the imucap pages from {own} itself "
            "(no other site or port may control this server)"
        )


def _headers(scope) -> dict[str, str]:
    out: dict[str, str] = {}
    for k, v in scope.get("headers", []):
        out.setdefault(k.decode("latin-1").lower(), v.decode("latin-1"))
    return out


async def refuse_websocket(receive, send, code: int, reason: str) -> None:
    """Accept a WebSocket handshake, then close it with ``code`` and ``reason`` (so a browser's
    ``onclose`` sees both; a refused handshake reaches a page as code 1006 with nothing else)."""
    msg = await receive()
    if msg.get("type") != "websocket.connect":
        return
    await send({"type": "websocket.accept"})
    # a close reason is at most 123 bytes of UTF-8
    await send(
        {"type": "websocket.close", "code": code, "reason": reason.encode()[:123].decode(errors="ignore")}
    )


async def _refuse_http(send, status: int, detail: str) -> None:
    body = json.dumps({"detail": detail}).encode()
    await send(
        {
            "type": "http.response.start",
            "status": status,
            "headers": [
                (b"content-type", b"application/json"),
                (b"content-length", str(len(body)).encode()),
                (b"cache-control", b"no-store"),
            ],
        }
    )
    await send({"type": "http.response.body", "body": body})


class HostOriginMiddleware:
    """ASGI middleware applying a :class:`HostOriginPolicy` to every HTTP request and WebSocket."""

    def __init__(self, app, policy: HostOriginPolicy, counters: ConnectionCounters | None = None):
        self.app = app
        self.policy = policy
        #: ``refused_host`` and ``refused_origin`` are counted here (the app's ``ctx.connections``,
        #: shown by ``GET /api/health``)
        self.counters = ConnectionCounters() if counters is None else counters

    async def __call__(self, scope, receive, send):
        kind = scope["type"]
        if kind not in ("http", "websocket"):
            return await self.app(scope, receive, send)
        headers = _headers(scope)
        host = headers.get("host")
        local = (scope.get("server") or (None, None))[0]
        # only a request that came over a network socket can carry a rebound name: an in-process
        # ASGI client (Starlette's TestClient, server "testserver") or a Unix socket has no DNS
        over_network = local is not None and _plain_ip(str(local)) is not None
        why = self.policy.host_refusal(host, local) if over_network else None
        if why is not None:
            self.counters.refused_host += 1
            if kind == "websocket":
                return await refuse_websocket(receive, send, CLOSE_ORIGIN_REFUSED, why)
            return await _refuse_http(send, 421, why)
        if kind == "websocket" or scope.get("method", "GET").upper() in STATE_CHANGING:
            why = self.policy.origin_refusal(scope.get("scheme", "http"), host, headers)
            if why is not None:
                self.counters.refused_origin += 1
                if kind == "websocket":
                    return await refuse_websocket(receive, send, CLOSE_ORIGIN_REFUSED, why)
                return await _refuse_http(send, 403, why)
        return await self.app(scope, receive, send)
