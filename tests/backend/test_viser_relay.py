"""The 3D view through a real FastAPI app: viser's client page and the WebSocket relay."""

from __future__ import annotations

import asyncio

import httpx
import pytest
from fastapi import FastAPI

from backend.testing.viewer_helpers import COOKIE, TOKEN, UvicornThread, decode_viser_frame, require_token
from backend.viewer import SkeletonViewer
from backend.viewer.relay import client_html, mount_viewer
from fusion.skeleton.body_model import build_body


@pytest.fixture(scope="module")
def viewer():
    v = SkeletonViewer(build_body(1.75, hands=True)).start()
    yield v
    v.stop()


@pytest.fixture(scope="module")
def open_server(viewer):
    app = FastAPI()
    mount_viewer(app, viewer)
    srv = UvicornThread(app)
    yield srv
    srv.stop()


@pytest.fixture(scope="module")
def auth_server(viewer):
    app = FastAPI()
    mount_viewer(app, viewer, require_token)
    srv = UvicornThread(app)
    yield srv
    srv.stop()


def _ws_url(http_url: str, path: str) -> str:
    return http_url.replace("http://", "ws://") + path


async def _first_messages(url: str, headers=None, n_frames: int = 1, timeout: float = 10.0):
    """Connect as viser's client does and collect the messages of the first frames."""
    import viser
    from websockets.asyncio.client import connect

    async with connect(url, subprotocols=[f"viser-v{viser.__version__}"], max_size=None,
                       additional_headers=headers or {}, open_timeout=timeout) as ws:  # fmt: skip
        assert ws.subprotocol == f"viser-v{viser.__version__}"
        msgs = []
        for _ in range(n_frames):
            data = await asyncio.wait_for(ws.recv(), timeout)
            assert isinstance(data, bytes)
            msgs += decode_viser_frame(data)[0]
        return msgs


def test_body_page_is_viser_client_with_camera(open_server, viewer):
    r = httpx.get(open_server.url + "/view/body", follow_redirects=False)
    assert r.status_code == 307
    loc = r.headers["location"]
    assert loc.startswith("/view/body?") and "initialCameraPosition=" in loc and "initialCameraLookAt=" in loc
    r = httpx.get(open_server.url + "/view/body", follow_redirects=True)
    assert r.status_code == 200
    assert r.headers["content-type"].startswith("text/html")
    assert r.content == client_html()[0]  # httpx undoes the gzip
    assert b"<title>Viser</title>" in r.content
    cam = viewer.camera("body").query()["initialCameraPosition"]
    assert cam in str(r.url).replace("%2C", ",")


def test_hand_page_camera_differs_from_body(open_server):
    body = httpx.get(open_server.url + "/view/body").headers["location"]
    hand = httpx.get(open_server.url + "/view/hand").headers["location"]
    assert hand.startswith("/view/hand?") and hand.split("?")[1] != body.split("?")[1]
    assert httpx.get(open_server.url + "/view").headers["location"] == "/view/body"


def test_unknown_view_is_404(open_server):
    assert httpx.get(open_server.url + "/view/feet?initialCameraPosition=1,1,1").status_code == 404


def test_page_served_gzipped_to_browsers(open_server):
    r = httpx.get(open_server.url + "/view/hand?initialCameraPosition=1,1,1",
                  headers={"accept-encoding": "gzip"})  # fmt: skip
    assert r.headers.get("content-encoding") == "gzip"
    assert int(r.headers["content-length"]) < len(client_html()[0])


def test_relayed_websocket_carries_the_scene(open_server):
    msgs = asyncio.run(_first_messages(_ws_url(open_server.url, "/view/body")))
    names = {m.get("name") for m in msgs}
    assert "/body/bones" in names and "/body/joints" in names
    assert "/hands/bones" in names and "/floor" in names


def test_relay_forwards_pose_updates(open_server, viewer):
    import numpy as np

    from backend.testing.viewer_helpers import random_pose

    async def run():
        import viser
        from websockets.asyncio.client import connect

        url = _ws_url(open_server.url, "/view/hand")
        async with connect(url, subprotocols=[f"viser-v{viser.__version__}"], max_size=None) as ws:
            # drain the initial scene, then publish and wait for the bones' update
            rng = np.random.default_rng(3)
            seen = set()
            for _ in range(200):
                q, joints, root = random_pose(viewer.skeleton, rng)
                viewer.publish(q, joints, root)
                try:
                    data = await asyncio.wait_for(ws.recv(), 0.2)
                except asyncio.TimeoutError:
                    continue
                for m in decode_viser_frame(data)[0]:
                    if m.get("type") == "SceneNodeUpdateMessage":
                        seen.add(m.get("name"))
                if "/body/bones" in seen and "/hands/bones" in seen:
                    return seen
            return seen

    seen = asyncio.run(run())
    assert {"/body/bones", "/hands/bones"} <= seen


def test_auth_rejects_without_token(auth_server):
    r = httpx.get(auth_server.url + "/view/body?initialCameraPosition=1,1,1")
    assert r.status_code == 401
    assert httpx.get(auth_server.url + "/view/hand").status_code == 401
    from websockets.exceptions import InvalidStatus

    with pytest.raises(InvalidStatus) as e:
        asyncio.run(_first_messages(_ws_url(auth_server.url, "/view/body"), n_frames=1))
    assert e.value.response.status_code in (401, 403)


def test_auth_accepts_token_header_query_and_cookie(auth_server):
    ok = httpx.get(auth_server.url + "/view/body?token=" + TOKEN, follow_redirects=True)
    assert ok.status_code == 200 and b"<title>Viser</title>" in ok.content
    assert "token=" + TOKEN in str(ok.url)  # the redirect keeps the token
    hdr = {"authorization": f"Bearer {TOKEN}"}
    assert httpx.get(auth_server.url + "/view/hand", headers=hdr, follow_redirects=True).status_code == 200
    msgs = asyncio.run(_first_messages(_ws_url(auth_server.url, "/view/body"), headers=hdr, n_frames=1))
    assert msgs
    msgs = asyncio.run(
        _first_messages(
            _ws_url(auth_server.url, "/view/hand"), headers={"cookie": f"{COOKIE}={TOKEN}"}, n_frames=1
        )
    )
    assert msgs


def test_relay_closes_when_viewer_not_running():
    import viser
    from websockets.asyncio.client import connect
    from websockets.exceptions import ConnectionClosed

    v = SkeletonViewer(build_body(1.75))  # never started
    app = FastAPI()
    mount_viewer(app, v)
    srv = UvicornThread(app)

    async def run():
        url = _ws_url(srv.url, "/view/body")
        async with connect(url, subprotocols=[f"viser-v{viser.__version__}"]) as ws:
            await asyncio.wait_for(ws.recv(), 5)

    try:
        with pytest.raises(ConnectionClosed) as e:
            asyncio.run(run())
        assert e.value.rcvd is not None and e.value.rcvd.code == 1013
        assert "not running" in e.value.rcvd.reason
    finally:
        srv.stop()


def test_mount_viewer_checks_prefix_and_dependency(viewer):
    from starlette.requests import Request

    with pytest.raises(ValueError):
        mount_viewer(FastAPI(), viewer, prefix="view/")

    def needs_request(request: Request) -> None: ...

    with pytest.raises(TypeError, match="HTTPConnection"):
        mount_viewer(FastAPI(), viewer, needs_request)
