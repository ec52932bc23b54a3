"""The 3D view in its own process (``backend.viewer.process``): a real child with a real viser,
fed over the private socket pair; the server's side never blocks, and the child never outlives
its server."""

from __future__ import annotations

import os
import signal
import time
import urllib.request

import numpy as np
import pytest

from backend.live.poses import Pose
from backend.viewer.figure_feed import FigureViewParams
from backend.viewer.process import ViewProcess
from fusion.skeleton.body_model import build_body


def _pose(actor: int, sk, x: float = 0.0, source: str = "live") -> Pose:
    S = len(sk.segments)
    q = np.tile([1.0, 0.0, 0.0, 0.0], (S, 1))
    joints = np.zeros((S, 3))
    joints[:, 0] = x
    joints[:, 2] = 1.0
    return Pose(
        seq=0,
        source=source,
        t=0.0,
        recv_time=time.time(),
        segments=tuple(sk.segments),
        parents=tuple(-1 if p is None else sk.index(p) for p in sk.parents),
        q_world_segment=q,
        p_world_joint=joints,
        p_world_end=joints.copy(),
        p_world_root=joints[0].copy(),
        nodes_fresh=(),
        actor=actor,
    )


def _wait(cond, timeout: float = 10.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        v = cond()
        if v:
            return v
        time.sleep(0.05)
    return cond()


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    with open(f"/proc/{pid}/stat") as f:
        return f.read().rsplit(")", 1)[1].split()[0] != "Z"


@pytest.fixture(params=["seqpacket", "dgram"])
def view(request, monkeypatch):
    """The child on Linux's SOCK_SEQPACKET pair, and on the SOCK_DGRAM pair that platforms
    without it (macOS) get."""
    import socket

    import backend.viewer.process as vp

    if request.param == "dgram":
        monkeypatch.setattr(vp, "_socket_pair", lambda: socket.socketpair(socket.AF_UNIX, socket.SOCK_DGRAM))
    v = ViewProcess(FigureViewParams(height_m=1.75, hands=True, max_rate_hz=60.0)).start()
    try:
        yield v
    finally:
        v.stop()


def test_the_child_draws_every_actor_and_reports_its_counters(view):
    sk = build_body(1.75, hands=True)
    assert view.running and view.pid != os.getpid()
    # viser listens in the child, on loopback (the relay's upstream; it needs the view's key)
    req = urllib.request.Request(f"http://{view.host}:{view.port}/", headers=view.upstream_headers)
    with urllib.request.urlopen(req, timeout=5) as r:
        assert r.status == 200
    for i in range(20):
        for actor in (4, 9):
            assert view.send(_pose(actor, sk, x=0.01 * i), "live")
    st = _wait(lambda: (s := view.stats()) and s.get("received", 0) >= 40 and s.get("drawn", 0) > 0 and s)
    print(
        "child stats:",
        {k: st[k] for k in ("received", "published", "drawn", "coalesced", "actors", "sent", "dropped")},
    )
    assert (
        st["actors"] == [4, 9] and st["source"] == "live" and st["rejected"] == 0 and st["feed_errors"] == 0
    )
    assert st["sent"] == 40 and st["dropped"] == 0 and st["running"]
    # a pose with NaN is refused in the child, never drawn
    bad = _pose(4, sk)
    bad.q_world_segment[3] = np.nan
    view.send(bad, "live")
    assert _wait(lambda: view.stats().get("rejected") == 1)


def test_sending_never_blocks_when_the_child_is_stuck(view):
    """A stopped child (SIGSTOP) fills the socket's queue: poses are dropped and counted, and
    each send returns at once (the pipeline must never wait for the view)."""
    sk = build_body(1.75, hands=True)
    os.kill(view.pid, signal.SIGSTOP)
    try:
        t0 = time.monotonic()
        results = [view.send(_pose(1, sk), "live") for _ in range(5000)]
        dt = time.monotonic() - t0
    finally:
        os.kill(view.pid, signal.SIGCONT)
    print(
        f"5000 sends to a stopped child in {dt * 1e3:.0f} ms: {sum(results)} queued, {view.dropped} dropped"
    )
    assert not all(results) and view.dropped == results.count(False) > 0
    assert dt < 5.0  # blocking would hang here for good (the child is stopped), not be slow
    assert _wait(lambda: view.stats().get("received", 0) >= sum(results) - 1)  # the queued ones still arrive


def test_the_child_exits_when_the_server_is_gone(view):
    """The server killed (its end of the socket closed by the kernel): no orphaned viser."""
    pid = view.pid
    view._sock.close()  # what SIGKILL of the server does to the child's peer
    view._sock = None
    assert _wait(lambda: not _alive(pid), timeout=10.0), "the view's process outlived its server"


def test_a_child_that_cannot_start_says_so():
    v = ViewProcess(FigureViewParams(height_m=-1.0))  # build_body refuses a negative height in the child
    with pytest.raises(RuntimeError, match="exited with status"):
        v.start()
    assert not v.running


def test_the_server_sends_the_view_each_actors_newest_pose_not_every_pose():
    """``ViewFeed`` with the view in its own process keeps each actor's newest pose and sends it
    from a timer on the loop (twice the draw rate): a burst of poses published at once reaches
    the child as each actor's last one, and the pose path pickles nothing. Before, every pose was
    pickled and sent from the pose path (here 10 a burst per actor)."""
    import asyncio
    from types import SimpleNamespace

    from backend.live.poses import PoseHub
    from backend.viewer.feed import ViewFeed

    sk = build_body(1.75, hands=True)
    hub = PoseHub()
    feed = ViewFeed(process=True)
    sent: list[tuple[int, float]] = []
    send = feed.viewer.send

    def recording_send(pose, want):
        sent.append((pose.actor, float(pose.p_world_joint[0, 0])))
        return send(pose, want)

    feed.viewer.send = recording_send

    async def run() -> dict:
        await feed.start(SimpleNamespace(poses=hub, playback=None))
        try:
            for burst in range(5):
                for i in range(10):
                    for actor in (1, 2, 3):
                        hub.publish(_pose(actor, sk, x=burst + 0.01 * i))
                assert sent == [] or len(sent) == 3 * burst  # nothing sent from the pose path
                await asyncio.sleep(0.1)
            return _wait(lambda: (s := feed.stats()) and s.get("received", 0) >= 15 and s)
        finally:
            await feed.stop()

    stats = asyncio.run(run())
    print(f"150 poses published, {len(sent)} sent to the view's process: {sent[-3:]}")
    assert len(sent) == 15  # one per actor and burst
    for burst in range(5):
        assert sorted(sent[3 * burst : 3 * burst + 3]) == [(a, burst + 0.09) for a in (1, 2, 3)]
    assert stats["sent"] == 15 and stats["dropped"] == 0 and stats["actors"] == [1, 2, 3]
