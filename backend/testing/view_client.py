"""A 3D-view client that connects to a running ``imucap serve`` the way a browser does.

The browser loads ``/view/body`` (with ``?token=`` when the server has a token: the page's
answer sets the login cookie), then opens a WebSocket on the same path with viser's
subprotocol ``viser-v<version>`` and the cookie; the server relays it to viser
(:mod:`backend.viewer.relay`). :class:`ViewClient` does the same from a thread, reads every
frame for as long as it runs, and decodes each one as the viser client would
(:func:`backend.testing.viewer_helpers.decode_viser_frame`), so a frame that is not a valid
viser window counts as an error rather than as traffic. Used by ``benchmarks/soak.py`` and its
tests.

``timestampSec`` is viser's ``time.perf_counter()`` when it encoded the window; on Linux that
is ``CLOCK_MONOTONIC``, shared by every process on the machine, so the client's own
``perf_counter()`` at arrival minus it is the frame's delay from viser through the relay.

    client = ViewClient("http://127.0.0.1:8000", token=None).start()
    client.mark()            # start of the measured window
    ...
    stats = client.stats()   # counters and delays since mark()
    client.stop()
"""

from __future__ import annotations

import http.cookiejar
import threading
import time
import urllib.error
import urllib.request
from dataclasses import dataclass, field
from urllib.parse import urlencode

from backend.testing.viewer_helpers import decode_viser_frame

__all__ = ["ViewClient", "ViewStats"]


@dataclass
class ViewStats:
    """What a :class:`ViewClient` received since :meth:`ViewClient.mark` (or since it connected).

    frames: WebSocket frames (viser message windows); messages: viser messages in them;
    bytes: frame payload bytes; seconds: length of the window, s; delay_s: per frame, client
    arrival minus viser's encoding time, s; max_gap_s: longest time without a frame, s;
    snapshot_bytes / connect_s: size of the first frame (the scene) and the time from opening
    the page to receiving it, s; errors: frames that did not decode; closed: why the
    connection ended early, None while it is open; types: messages per viser message type.
    """

    frames: int = 0
    messages: int = 0
    bytes: int = 0
    seconds: float = 0.0
    delay_s: list[float] = field(default_factory=list)
    max_gap_s: float = 0.0
    snapshot_bytes: int = 0
    connect_s: float = float("nan")
    errors: int = 0
    closed: str | None = None
    types: dict[str, int] = field(default_factory=dict)

    def per_s(self, what: str) -> float:
        return getattr(self, what) / self.seconds if self.seconds > 0 else float("nan")


class ViewClient:
    """One browser-like client of the 3D view of the server at ``base`` (``http://host:port``).

    Parameters
    ----------
    base : str
        The server's HTTP address.
    token : str or None
        The server's access token, if it has one (sent once in the page URL, then as the cookie).
    view : str
        ``"body"`` or ``"hand"``.
    open_timeout_s : float
        Limit for loading the page and opening the WebSocket, s.
    """

    def __init__(
        self, base: str, token: str | None = None, view: str = "body", *, open_timeout_s: float = 10.0
    ):
        if not base.startswith("http://"):
            raise ValueError(f"base must be an http:// address, got {base!r}")
        self.base, self.token, self.view, self.open_timeout_s = base, token, view, open_timeout_s
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._connected = threading.Event()
        self._thread: threading.Thread | None = None
        self._s = ViewStats()
        self._mark = time.perf_counter()
        self._last_frame: float | None = None
        self.page_bytes = 0
        self.subprotocol: str | None = None

    # ---- control ---------------------------------------------------------------------------
    def start(self) -> ViewClient:
        self._thread = threading.Thread(target=self._run, name="soak-view-client", daemon=True)
        self._thread.start()
        return self

    def wait_connected(self, timeout: float) -> bool:
        """True once the scene (the first frame) arrived; False after ``timeout`` s or on failure."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self._connected.wait(0.1):
                return True
            if self._s.closed is not None:
                return False
        return False

    def mark(self) -> None:
        """Start the measured window: counters restart (the scene snapshot is kept apart)."""
        with self._lock:
            now = time.perf_counter()
            snap, connect_s, closed = self._s.snapshot_bytes, self._s.connect_s, self._s.closed
            self._s = ViewStats(snapshot_bytes=snap, connect_s=connect_s, closed=closed)
            self._mark = now
            self._last_frame = now

    def stats(self) -> ViewStats:
        """A copy of the counters since :meth:`mark`; ``seconds`` and ``max_gap_s`` up to now."""
        with self._lock:
            now = time.perf_counter()
            s = self._s
            out = ViewStats(
                s.frames,
                s.messages,
                s.bytes,
                now - self._mark,
                list(s.delay_s),
                max(s.max_gap_s, now - (self._last_frame or self._mark)),
                s.snapshot_bytes,
                s.connect_s,
                s.errors,
                s.closed,
                dict(s.types),
            )
        return out

    def stop(self, timeout: float = 5.0) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout)

    # ---- the connection --------------------------------------------------------------------
    def _open_page(self) -> str | None:
        """GET the view's page as a browser does; returns the ``Cookie`` header to send, if any."""
        jar = http.cookiejar.CookieJar()
        opener = urllib.request.build_opener(urllib.request.HTTPCookieProcessor(jar))
        q = f"?{urlencode({'token': self.token})}" if self.token else ""
        with opener.open(f"{self.base}/view/{self.view}{q}", timeout=self.open_timeout_s) as r:
            if "initialCameraPosition" not in r.url:
                raise RuntimeError(
                    f"/view/{self.view} did not redirect to a page with its camera (got {r.url})"
                )
            self.page_bytes = len(r.read())
        cookies = "; ".join(f"{c.name}={c.value}" for c in jar)
        return cookies or None

    def _run(self) -> None:
        import viser
        from websockets.exceptions import ConnectionClosed, InvalidHandshake
        from websockets.sync.client import connect

        t_open = time.perf_counter()
        try:
            cookie = self._open_page()
            url = self.base.replace("http://", "ws://", 1) + f"/view/{self.view}"
            headers = {"Cookie": cookie} if cookie else None
            ws = connect(
                url,
                subprotocols=[f"viser-v{viser.__version__}"],
                additional_headers=headers,
                max_size=None,
                compression=None,
                open_timeout=self.open_timeout_s,
            )
        except urllib.error.HTTPError as exc:
            self._s.closed = (
                f"could not open the 3D view: GET /view/{self.view} answered {exc.code} {exc.reason}"
                + (" (is the server's 3D view on?)" if exc.code == 404 else "")
            )
            return
        except (OSError, InvalidHandshake, RuntimeError, TimeoutError) as exc:
            self._s.closed = f"could not open the 3D view: {exc!r}"
            return
        self.subprotocol = ws.subprotocol
        try:
            with ws:
                while not self._stop.is_set():
                    try:
                        data = ws.recv(timeout=0.5)
                    except TimeoutError:
                        continue
                    self._on_frame(data, t_open)
        except ConnectionClosed as exc:
            if not self._stop.is_set():
                rcvd = exc.rcvd
                self._s.closed = (
                    f"the server closed the 3D view's WebSocket (code {rcvd.code}: {rcvd.reason!r})"
                    if rcvd is not None
                    else f"the 3D view's WebSocket broke: {exc!r}"
                )
        except Exception as exc:  # noqa: BLE001 - reported, never raised in the thread
            self._s.closed = f"3D view client failed: {exc!r}"

    def _on_frame(self, data, t_open: float) -> None:
        now = time.perf_counter()
        try:
            messages, ts = decode_viser_frame(data)
        except ValueError:
            with self._lock:
                self._s.errors += 1
            return
        with self._lock:
            s = self._s
            if not self._connected.is_set():
                s.snapshot_bytes, s.connect_s = len(data), now - t_open
                self._connected.set()
                return  # the scene: not part of the steady-state figures
            s.frames += 1
            s.messages += len(messages)
            s.bytes += len(data)
            s.delay_s.append(now - ts)
            if self._last_frame is not None:
                s.max_gap_s = max(s.max_gap_s, now - self._last_frame)
            self._last_frame = now
            for m in messages:
                t = m.get("type", "?") if isinstance(m, dict) else "?"
                s.types[t] = s.types.get(t, 0) + 1
