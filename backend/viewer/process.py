"""The 3D view in a process of its own: the server sends poses, the child draws them with viser.

Why: the 3D view's work (placing instances, viser's message encoding, its event loop, 30 scene
updates a second) is Python that held the server's GIL 25-30 % of the time, and the slowest
datagrams waited for it (``docs/reliability.md`` 5c: p99 pose latency 6.3 ms against the 5-ms
target). In a child process it runs on the other core and never blocks the pipeline.

- :class:`ViewProcess` (server side): :meth:`~ViewProcess.start` spawns
  ``python -m backend.viewer.process`` with one end of a private ``AF_UNIX`` ``SOCK_SEQPACKET``
  socket pair (no port, no file: nothing else on the machine can write to it) and waits for
  the child's hello (viser's host and port, for :mod:`backend.viewer.relay`);
  :meth:`~ViewProcess.send` pickles one pose and writes it without blocking: if the child is
  behind and the socket's queue is full the pose is dropped and counted (the view shows the
  latest pose anyway), so the pipeline never waits for the view; :meth:`~ViewProcess.stats`
  returns the child's latest counters (it sends them 4 times a second) plus the sender's.
- the child (:func:`main`): a :class:`backend.viewer.figure_feed.FigureFeed` drawing into a
  :class:`backend.viewer.SkeletonViewer`; of the poses queued when it looks, it hands each actor's
  newest to the feed (the viewer would draw only that one; the feed's coupled joints cost ~0.4 ms
  a pose); it exits when the server closes its end (also when the
  server was killed: the kernel closes it) or when its parent process is gone.

Messages are pickles (both ends are this program; the socket pair is private to them):
server -> child ``("pose", want, actor, segments, parents, q_world_segment, p_world_joint,
p_world_root, stance, body)`` (``body``: ``(height_m, segment_lengths_m)`` or None); child -> server ``("hello", host, port, key)`` (``key``: what viser's port asks of the relay,
:mod:`backend.viewer.viser_guard`), ``("stats", {...})``.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import pickle
import select
import socket
import subprocess
import sys
import threading
import time
from types import SimpleNamespace

from backend.viewer.figure_feed import FigureViewParams

log = logging.getLogger("imucap.view")

__all__ = ["ViewProcess", "main", "supported"]

#: largest message either way, bytes (a pose of 60 segments pickles to ~4 kB)
MAX_MESSAGE = 1 << 16
#: how often the child reports its counters, s
STATS_EVERY_S = 0.25


class ViewProcess:
    """The server's end of the 3D view's child process (see the module docstring).

    Parameters
    ----------
    view : backend.viewer.figure_feed.FigureViewParams
        What the child draws (the skeleton, the update rate, the figures' placement).
    start_timeout_s : float
        How long :meth:`start` waits for the child's viser to listen.
    """

    def __init__(self, view: FigureViewParams = FigureViewParams(), start_timeout_s: float = 60.0):
        from backend.viewer import ViewerParams

        self.params = ViewerParams(max_rate_hz=view.max_rate_hz)  # validates; its cameras serve the relay
        self.config = {
            "height_m": float(view.height_m),
            "hands": bool(view.hands),
            "max_rate_hz": float(view.max_rate_hz),
            "recentre_m": view.recentre_m,
            "figure_spacing_m": float(view.figure_spacing_m),
            "follow_recentre_m": float(view.follow_recentre_m),
        }
        self.start_timeout_s = start_timeout_s
        self._proc: subprocess.Popen | None = None
        self._sock: socket.socket | None = None
        self._host = self.params.host
        self._port: int | None = None
        self._key: str | None = None  # viser's key (backend.viewer.viser_guard), from the hello
        self._child_stats: dict = {}
        self._lock = threading.Lock()  # the socket's receive side (stats() from any thread)
        self.sent = 0
        self.dropped = 0

    # ---- lifecycle ---------------------------------------------------------------------------
    def start(self) -> ViewProcess:
        """Spawn the child and wait until its viser listens (blocking: run it in an executor)."""
        if self._proc is not None:
            raise RuntimeError("the view process is already running")
        ours, theirs = _socket_pair()
        try:
            cmd = [
                sys.executable,
                "-m",
                "backend.viewer.process",
                "--fd",
                str(theirs.fileno()),
                "--config",
                json.dumps(self.config),
            ]
            env = {
                **os.environ,
                "PYTHONPATH": os.pathsep.join(p for p in (_repo_root(), os.environ.get("PYTHONPATH")) if p),
            }
            self._proc = subprocess.Popen(cmd, pass_fds=(theirs.fileno(),), env=env, stdin=subprocess.DEVNULL)
        finally:
            theirs.close()
        self._sock = ours
        end = time.monotonic() + self.start_timeout_s
        while self._port is None:
            if self._proc.poll() is not None:
                code = self._proc.returncode
                self._close()
                raise RuntimeError(
                    f"the 3D view's process exited with status {code} before its viser listened "
                    "(see its messages above); start the server with --no-view to run without it"
                )
            left = end - time.monotonic()
            if left <= 0:
                self.stop()
                raise RuntimeError(f"the 3D view's process did not start within {self.start_timeout_s:.0f} s")
            ready, _, _ = select.select([ours], [], [], min(left, 0.5))
            if ready:
                self._drain()
        ours.setblocking(False)
        log.info("the 3D view runs in process %d (viser on %s:%d)", self._proc.pid, self._host, self._port)
        return self

    def stop(self, timeout: float = 5.0) -> None:
        """Close the socket (the child then stops its viser and exits); kill it after ``timeout``.
        Safe to call twice."""
        proc = self._proc
        self._close()
        if proc is not None:
            try:
                proc.wait(timeout)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()

    def _close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None
        self._proc = None
        self._port = None
        self._key = None

    @property
    def running(self) -> bool:
        return self._proc is not None and self._port is not None and self._proc.poll() is None

    @property
    def pid(self) -> int | None:
        return None if self._proc is None else self._proc.pid

    @property
    def host(self) -> str:
        return self._host

    @property
    def port(self) -> int:
        """viser's port in the child."""
        if self._port is None:
            raise RuntimeError("the view process is not running: call start() first")
        return self._port

    @property
    def upstream_headers(self) -> dict[str, str] | None:
        """The headers the relay sends to reach the child's viser (its key), None before start."""
        from backend.viewer.viser_guard import KEY_HEADER

        return None if self._key is None else {KEY_HEADER: self._key}

    def camera(self, view: str):
        """Initial camera of ``view`` (as :meth:`backend.viewer.SkeletonViewer.camera`)."""
        return self.params.camera(view)

    # ---- poses -------------------------------------------------------------------------------
    def send(self, pose, want: str) -> bool:
        """Send one pose (a :class:`backend.live.poses.Pose`) without blocking; False if dropped
        (the child is behind, or not running)."""
        sock = self._sock
        if sock is None:
            self.dropped += 1
            return False
        msg = pickle.dumps(
            (
                "pose",
                want,
                pose.actor,
                pose.segments,
                pose.parents,
                pose.q_world_segment,
                pose.p_world_joint,
                pose.p_world_root,
                tuple(getattr(pose, "stance", ())),
                _body_message(getattr(pose, "body", None)),
            ),
            protocol=pickle.HIGHEST_PROTOCOL,
        )
        try:
            sock.send(msg)
        except (BlockingIOError, InterruptedError):
            self.dropped += 1
            return False
        except OSError as exc:  # the child is gone (EPIPE, ECONNRESET): count, never stop the pipeline
            self.dropped += 1
            if self.dropped == 1:
                log.warning("the 3D view's process does not take poses: %s", exc)
            return False
        self.sent += 1
        return True

    def stats(self) -> dict:
        """The child's latest counters (``backend.viewer.ViewerStats`` fields, ``actors``,
        ``source``, ``feed_errors``, ``finger_nodes``, ``received``: poses that reached it) with ``running``, ``pid``, ``sent`` and ``dropped``."""
        self._drain()
        return {
            **self._child_stats,
            "running": self.running,
            "pid": self.pid,
            "sent": self.sent,
            "dropped": self.dropped,
        }

    def _drain(self) -> None:
        """Read every message the child has queued (hello, stats) without waiting."""
        with self._lock:
            sock = self._sock
            if sock is None:
                return
            while True:
                try:
                    data = sock.recv(MAX_MESSAGE, socket.MSG_DONTWAIT)
                except (BlockingIOError, InterruptedError):
                    return
                except OSError:
                    return
                if not data:
                    return  # the child closed its end
                msg = pickle.loads(data)
                if msg[0] == "hello":
                    self._host, self._port = msg[1], int(msg[2])
                    self._key = msg[3] if len(msg) > 3 else None
                elif msg[0] == "stats":
                    self._child_stats = msg[1]


def _body_message(body) -> tuple | None:
    """An actor's proportions as the child takes them: ``(height_m, {name: m})`` or None."""
    return None if body is None else (float(body.height_m), dict(body.lengths_m))


def _body_of(message, known: dict):
    """The :class:`~fusion.skeleton.body_model.BodyProportions` of a pose message's body (made
    once per proportions, kept in ``known``)."""
    if message is None:
        return None
    from fusion.skeleton.body_model import BodyProportions

    key = (message[0], tuple(sorted(message[1].items())))
    body = known.get(key)
    if body is None:
        body = known[key] = BodyProportions(message[0], message[1])
    return body


def supported() -> bool:
    """Whether this platform can run the view in a child process (Unix socket pairs and
    ``pass_fds``; not on Windows, where ``imucap serve`` draws the view in its own process)."""
    return os.name == "posix" and hasattr(socket, "AF_UNIX")


def _socket_pair() -> tuple[socket.socket, socket.socket]:
    """A private pair of message sockets: ``SOCK_SEQPACKET`` where the platform has it (Linux:
    the child sees the server's end close), else ``SOCK_DGRAM`` (macOS: the child notices a
    closed or vanished server from its failing sends and its parent process id)."""
    if not supported():
        raise RuntimeError("the 3D view's own process needs Unix sockets; use ViewFeed(process=False)")
    try:
        return socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
    except (AttributeError, OSError):
        return socket.socketpair(socket.AF_UNIX, socket.SOCK_DGRAM)


def _repo_root() -> str:
    """The folder holding ``backend/`` (the child imports it as the server does)."""
    return os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


# ---- the child ---------------------------------------------------------------------------------
def _child(sock: socket.socket, config: dict) -> int:
    import secrets

    from backend.viewer.viser_guard import require_key

    key = secrets.token_urlsafe(32)
    require_key(key)  # viser's port answers the relay only (the key comes over the private socket)
    feed = FigureViewParams(**config).build()
    viewer = feed.viewer
    viewer.start()
    parent = os.getppid()
    bodies: dict = {}
    received = 0  # poses that came (the feed gets each actor's newest of a batch)
    try:
        sock.send(pickle.dumps(("hello", viewer.host, viewer.port, key)))
        next_stats = 0.0
        while True:
            now = time.monotonic()
            if now >= next_stats:
                next_stats = now + STATS_EVERY_S
                try:
                    sock.send(
                        pickle.dumps(("stats", {**feed.stats(), "received": received})), socket.MSG_DONTWAIT
                    )
                except (BlockingIOError, InterruptedError):
                    pass  # the server does not read them now: the next one is as good
                if os.getppid() != parent:
                    return 0  # the server is gone
            ready, _, _ = select.select([sock], [], [], max(0.0, next_stats - now))
            if not ready:
                continue
            latest: dict[tuple, tuple] = {}  # (source, actor) -> its newest pose message
            while True:  # everything queued, then each actor's newest pose (the others would not be drawn)
                try:
                    data = sock.recv(MAX_MESSAGE, socket.MSG_DONTWAIT)
                except (BlockingIOError, InterruptedError):
                    break
                if not data:
                    return 0  # the server closed its end
                msg = pickle.loads(data)
                if msg[0] == "pose":
                    latest[(msg[1], msg[2])] = msg
                    received += 1
            for msg in latest.values():
                _, want, actor, segments, parents, q, joints, root, stance, body = msg
                feed.on_pose(
                    SimpleNamespace(
                        source=want,
                        actor=actor,
                        segments=segments,
                        parents=parents,
                        q_world_segment=q,
                        p_world_joint=joints,
                        p_world_root=root,
                        stance=stance,
                        body=_body_of(body, bodies),
                    ),
                    want,
                )
    except (BrokenPipeError, ConnectionResetError, ConnectionRefusedError):
        return 0  # the server closed its end
    finally:
        viewer.stop()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m backend.viewer.process",
        description="The 3D view's process (started by imucap serve; not for direct use).",
    )
    ap.add_argument("--fd", type=int, required=True, help="file descriptor of the server's socket pair end")
    ap.add_argument(
        "--config", required=True, help="JSON: the fields of backend.viewer.figure_feed.FigureViewParams"
    )
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="imucap view: %(message)s")
    sock = socket.socket(fileno=args.fd)
    try:
        return _child(sock, json.loads(args.config))
    except KeyboardInterrupt:  # Ctrl-C reaches the whole process group; the server stops us itself
        return 0
    except Exception as exc:  # noqa: BLE001 - one line for the server's console, not a traceback
        log.error("the 3D view cannot run: %s: %s", type(exc).__name__, exc)
        return 1
    finally:
        sock.close()


if __name__ == "__main__":
    sys.exit(main())
