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
