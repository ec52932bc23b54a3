"""Helpers for the 3D view's tests and benchmarks: a real uvicorn server on a free port, a
viewer behind the relay, a token check, a decoder of viser's wire frames and test poses."""

from __future__ import annotations

import contextlib
import secrets
import socket
import threading
import time

import numpy as np
from fastapi import FastAPI, HTTPException
from starlette.requests import HTTPConnection

TOKEN = "s3cret-token"
COOKIE = "imucap_token"


def require_token(conn: HTTPConnection) -> None:
    """A token check like the server's: Bearer header, ?token= or a cookie (constant time)."""
    got = conn.headers.get("authorization", "")
    got = got[7:] if got.lower().startswith("bearer ") else ""
    got = got or conn.query_params.get("token", "") or conn.cookies.get(COOKIE, "")
    if not secrets.compare_digest(got.encode(), TOKEN.encode()):
        raise HTTPException(401, "a token is needed")


def free_port(kind=socket.SOCK_STREAM) -> int:
    """A free loopback port for ``kind`` (``socket.SOCK_STREAM``: TCP, ``SOCK_DGRAM``: UDP)."""
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class UvicornThread:
    """``uvicorn.Server`` for ``app`` on 127.0.0.1 in a daemon thread (``.url``, ``.stop()``)."""

    def __init__(self, app: FastAPI):
        import uvicorn

        self.port = free_port()
        config = uvicorn.Config(app, host="127.0.0.1", port=self.port, log_level="warning",
                                lifespan="off")  # fmt: skip
        self.server = uvicorn.Server(config)
        self.thread = threading.Thread(target=self.server.run, daemon=True)
        self.thread.start()
        end = time.monotonic() + 10
        while not self.server.started:
            if time.monotonic() > end or not self.thread.is_alive():
                raise RuntimeError("uvicorn did not start")
            time.sleep(0.02)
        self.url = f"http://127.0.0.1:{self.port}"

    def stop(self) -> None:
        self.server.should_exit = True
        self.thread.join(10)


def decode_viser_frame(data: bytes) -> tuple[list[dict], float]:
    """One viser WebSocket frame -> ``(messages, timestampSec)``, decoded as the viser client
    does (viser's wire format: 8-byte decompressed size, 8-byte compressed size, zstd-compressed
    msgpack ``{"messages", "timestampSec", "binaryBufferLengths"}``, then raw buffers).

    Raises
    ------
    ValueError
        The frame is not in viser's wire format (too short, sizes that do not fit, a payload
        that does not decompress or decode).
    """
    import msgspec
    import zstandard

    if not isinstance(data, (bytes, bytearray)) or len(data) < 16:
        raise ValueError(
            f"a viser frame is binary and at least 16 bytes, got {type(data).__name__} of {len(data)}"
        )
    n_raw = int.from_bytes(data[0:8], "little")
    n_comp = int.from_bytes(data[8:16], "little")
    if 16 + n_comp > len(data):
        raise ValueError(
            f"viser frame says {n_comp} compressed bytes, only {len(data) - 16} follow the header"
        )
    try:
        inner = zstandard.ZstdDecompressor().decompress(bytes(data[16 : 16 + n_comp]), max_output_size=n_raw)
        body = msgspec.msgpack.decode(inner)
    except (zstandard.ZstdError, msgspec.DecodeError) as exc:
        raise ValueError(f"viser frame does not decode: {exc}") from exc
    if len(inner) != n_raw or not isinstance(body, dict) or "messages" not in body:
        raise ValueError("viser frame decodes to something other than a message window")
    return list(body["messages"]), float(body.get("timestampSec", float("nan")))


@contextlib.contextmanager
def relayed_viewer(skeleton, params=None):
    """A started :class:`backend.viewer.SkeletonViewer` of ``skeleton`` behind the relay
    (:func:`backend.viewer.relay.mount_viewer`, no token) of a FastAPI app served by a
    :class:`UvicornThread`; yields ``(viewer, server)``, stops both at the end."""
    from backend.viewer import SkeletonViewer, ViewerParams
    from backend.viewer.relay import mount_viewer

    viewer = SkeletonViewer(skeleton, ViewerParams() if params is None else params).start()
    app = FastAPI()
    mount_viewer(app, viewer)
    srv = UvicornThread(app)
    try:
        yield viewer, srv
    finally:
        srv.stop()
        viewer.stop()


def random_pose(skeleton, rng: np.random.Generator, root=(0.0, 0.0, 1.0)):
    """A random but plausible pose: small rotations about the N-pose; ``(q, joints, root)``."""
    from fusion.math import quaternion as qt
    from fusion.skeleton.kinematics import forward_kinematics

    S = len(skeleton.segments)
    q = qt.from_rotvec(rng.normal(0.0, 0.3, (S, 3)))
    root = np.asarray(root, dtype=float)
    return q, forward_kinematics(skeleton, q, root).joints, root


def demo_pose(skeleton, root=(0.0, 0.0, 0.93)):
    """A recognisable pose: left arm raised forward, right elbow bent, right fingers curled,
    left knee bent; ``(q_world_segment, joints, root)``."""
    from fusion.math import quaternion as qt
    from fusion.skeleton.kinematics import forward_kinematics

    def rel(axis, ang):
        return qt.from_axis_angle(np.asarray(axis, dtype=float), ang)

    S = len(skeleton.segments)
    q_rel = np.tile(qt.IDENTITY, (S, 1))
    want = {"upper_arm_l": rel([0, 1, 0], -1.2), "forearm_r": rel([0, 1, 0], -1.0),
            "thigh_l": rel([0, 1, 0], -0.5), "shank_l": rel([0, 1, 0], 0.7)}  # fmt: skip
    for f in ("index", "middle", "ring", "little"):
        for k, a in ((1, 0.6), (2, 0.9), (3, 0.6)):
            want[f"{f}{k}_r"] = rel([1, 0, 0], a)
    for name, q in want.items():
        if name in skeleton:
            q_rel[skeleton.index(name)] = q
    q = np.empty_like(q_rel)
    for i, p in enumerate(skeleton.parent_index):
        q[i] = q_rel[i] if p < 0 else qt.mul(q[p], q_rel[i])
    root = np.asarray(root, dtype=float)
    return q, forward_kinematics(skeleton, q, root).joints, root
