"""viser's own loopback port in the 3D view's process answers the app's relay only: a request
without the view's key (any local process, any web page open in a browser here) gets 403; the
relay's, with the key it learnt over the private socket pair, gets viser."""

from __future__ import annotations

import urllib.error
import urllib.request

import pytest

from backend.viewer.figure_feed import FigureViewParams
from backend.viewer.process import ViewProcess


@pytest.fixture(scope="module")
def view():
    v = ViewProcess(FigureViewParams(height_m=1.75, hands=False, max_rate_hz=10.0)).start()
    try:
        yield v
    finally:
        v.stop()


def test_viser_refuses_anyone_without_the_key(view):
    import viser
    from websockets.exceptions import InvalidStatus
    from websockets.sync.client import connect

    url = f"ws://127.0.0.1:{view.port}/"
    proto = [f"viser-v{viser.__version__}"]
    for origin in (None, "https://evil.example", f"http://127.0.0.1:{view.port}"):
        with pytest.raises(InvalidStatus) as e:
            with connect(url, subprotocols=proto, origin=origin, open_timeout=10):
                pass
        assert e.value.response.status_code == 403
    with pytest.raises(urllib.error.HTTPError) as e:
        urllib.request.urlopen(f"http://127.0.0.1:{view.port}/", timeout=10)
    assert e.value.code == 403
    with pytest.raises(InvalidStatus):
        with connect(url, subprotocols=proto, additional_headers={"X-Imucap-View-Key": "guess" * 8}):
            pass
    # the relay's way in: the key from the hello
    headers = view.upstream_headers
    assert headers and len(next(iter(headers.values()))) >= 32
    with connect(url, subprotocols=proto, additional_headers=headers, open_timeout=10) as ws:
        assert ws.subprotocol == proto[0]
        assert ws.recv(timeout=10)  # viser's first messages


def _listening_ports(pid: int) -> set[int]:
    """The TCP ports process ``pid`` listens on (from /proc: its socket inodes in LISTEN state)."""
    import os

    inodes = set()
    for fd in os.listdir(f"/proc/{pid}/fd"):
        try:
            target = os.readlink(f"/proc/{pid}/fd/{fd}")
        except OSError:
            continue
        if target.startswith("socket:["):
            inodes.add(target[8:-1])
    ports = set()
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        with open(table) as f:
            for line in f.readlines()[1:]:
                cols = line.split()
                if cols[3] == "0A" and cols[9] in inodes:
                    ports.add(int(cols[1].rsplit(":", 1)[1], 16))
    return ports


def _refused(port: int) -> bool:
    try:
        urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=10)
    except urllib.error.HTTPError as e:
        return e.code == 403
    return False


def test_viser_in_the_servers_process_takes_the_relays_key_only(tmp_path):
    """``imucap serve --view-in-process``: viser runs in the server's own process, guarded too;
    the server's page and the relayed view still answer."""
    import time

    import viser
    from websockets.sync.client import connect

    from tests.backend.server_harness import running_server

    sessions = tmp_path / "sessions"
    with running_server(sessions, demo=False, samples=False, view=True, extra=["--view-in-process"]) as srv:
        t_end = time.monotonic() + 30
        while not (others := _listening_ports(srv.proc.pid) - {srv.port}):
            if time.monotonic() > t_end:
                raise AssertionError("viser does not listen in the server's process")
            time.sleep(0.2)
        for port in others:  # viser's (the server's own port is srv.port)
            assert _refused(port), f"port {port} of the server's process answers without the key"
        assert urllib.request.urlopen(srv.base + "/view/body", timeout=10).status == 200
        proto = [f"viser-v{viser.__version__}"]
        with connect(f"ws://127.0.0.1:{srv.port}/view/body", subprotocols=proto, open_timeout=10) as ws:
            assert ws.recv(timeout=10)  # viser's first messages, through the relay
