"""Helpers for the 3D view tests: a real uvicorn server on a free port, a token check,
and a decoder of viser's wire frames."""

from __future__ import annotations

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


def free_port() -> int:
    with socket.socket() as s:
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


def decode_viser_frame(data: bytes) -> list[dict]:
    """The messages in one viser WebSocket frame (zstd-compressed msgpack + raw buffers)."""
    import msgspec
    import zstandard

    n_plain = int.from_bytes(data[0:8], "little")
    n_comp = int.from_bytes(data[8:16], "little")
    plain = zstandard.ZstdDecompressor().decompress(data[16 : 16 + n_comp], max_output_size=n_plain)
    return msgspec.msgpack.decode(plain)["messages"]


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
