"""An independent OSC receiver for the stream tests: a python-osc server on loopback that keeps
every message it gets with its arrival time."""

from __future__ import annotations

import threading
import time

from pythonosc import dispatcher, osc_server

__all__ = ["Receiver"]


class Receiver:
    """An OSC server on a free loopback UDP port that keeps every message with its arrival time."""

    def __init__(self):
        self.messages: list[tuple[float, str, tuple]] = []
        self.lock = threading.Lock()
        d = dispatcher.Dispatcher()
        d.set_default_handler(self._keep)
        self.server = osc_server.ThreadingOSCUDPServer(("127.0.0.1", 0), d)
        self.port = self.server.server_address[1]
        self.thread = threading.Thread(target=self.server.serve_forever, daemon=True)

    def _keep(self, address, *args):
        with self.lock:
            self.messages.append((time.monotonic(), address, args))

    def __enter__(self):
        self.thread.start()
        return self

    def __exit__(self, *exc):
        self.server.shutdown()
        self.server.server_close()

    def taken(self, prefix: str = "") -> list[tuple[float, str, tuple]]:
        with self.lock:
            return [m for m in self.messages if m[1].startswith(prefix)]

    def wait_for(self, address: str, n: int, timeout: float = 20.0) -> None:
        t_end = time.monotonic() + timeout
        while time.monotonic() < t_end and len(self.taken(address)) < n:
            time.sleep(0.05)
