"""Poses and their publishers: what the live pipeline (or a playback) hands to the viewer, the
WebSocket clients and anyone else who subscribes.

A subscriber is a plain callable ``fn(pose)`` called on the server's event loop right after the
pose is made; it must return quickly (copy what it needs, hand heavy work to a thread).
Exceptions in a subscriber are counted and logged, never propagated.

The viewer subscribes with ``ctx.poses.subscribe(fn)`` in its ``attach(ctx)``.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from fusion.skeleton.body_model import BodyProportions

__all__ = ["Pose", "PoseHub", "PoseSubscriber"]

log = logging.getLogger("imucap.poses")


@dataclass(frozen=True, eq=False)
class Pose:
    """One skeleton pose. Positions in m, world frame ENU (z up); quaternions wxyz.

    Attributes
    ----------
    seq : int
        Pose counter of its actor in its source (restarts with a new playback).
    source : str
        ``"live"`` or ``"playback"``.
    t : float
        Sample time of the newest sample in the pose, s, on the gateway clock.
    recv_time : float
        Host wall-clock time (``time.time()``) when that sample's packet arrived.
    segments : tuple of str
        Skeleton segment names (parents first).
    parents : tuple of int
        Parent index of each segment (-1 for the root).
    q_world_segment : (S, 4) array
    p_world_joint : (S, 3) array
        Proximal joint of each segment (the root's is the pelvis origin).
    p_world_end : (S, 3) array
        Distal end of each segment.
    p_world_root : (3,) array
    nodes_fresh : tuple of str
        Segments whose node delivered a sample in this pose.
    playback_position_s : float or None
        Position in the recording, s (playback only).
    actor : int
        The actor (figure) of the pose: its suit's gateway id (:mod:`backend.live.actor`). ``t`` is
        on that gateway's clock; ``seq`` counts that actor's poses.
    stance : tuple of str
        The feet the root estimate holds on the ground at this pose: ``"l"``, ``"r"`` (the 3D
        view's contact markers).
    body : fusion.skeleton.body_model.BodyProportions or None
        The actor's proportions the pose was made with (the 3D view draws them); None if unknown.
    """

    seq: int
    source: str
    t: float
    recv_time: float
    segments: tuple[str, ...]
    parents: tuple[int, ...]
    q_world_segment: np.ndarray
    p_world_joint: np.ndarray
    p_world_end: np.ndarray
    p_world_root: np.ndarray
    nodes_fresh: tuple[str, ...] = ()
    playback_position_s: float | None = None
    actor: int = 0
    stance: tuple[str, ...] = ()
    body: BodyProportions | None = None
    _angles: dict = field(default_factory=dict, repr=False)
    _json: dict = field(default_factory=dict, repr=False)

    def joint_angles(self) -> dict[str, np.ndarray]:
        """Anatomical joint angles (rad) by joint name (``docs/joint_angles.md``), computed once."""
        if not self._angles:
            from fusion.skeleton.joint_angles import joint_angles

            self._angles.update(joint_angles(self.segments, self.q_world_segment[None]))
        return {k: v[0] for k, v in self._angles.items()}

    def to_message(self, *, angles: bool = False, digits: int = 5) -> dict:
        """A JSON-ready dict (``type: "pose"``) for WebSocket clients."""
        msg = {
            "type": "pose",
            "source": self.source,
            "actor": self.actor,
            "seq": self.seq,
            "t": round(self.t, 6),
            "recv_time": round(self.recv_time, 6),
            "q_world_segment": np.round(self.q_world_segment, digits).ravel().tolist(),
            "p_world_joint": np.round(self.p_world_joint, digits).ravel().tolist(),
            "p_world_end": np.round(self.p_world_end, digits).ravel().tolist(),
            "p_world_root": np.round(self.p_world_root, digits).tolist(),
        }
        if self.playback_position_s is not None:
            msg["playback_position_s"] = round(self.playback_position_s, 3)
        if angles:
            msg["joint_angles_rad"] = {
                k: np.round(v, digits).tolist() for k, v in self.joint_angles().items()
            }
        return msg

    def to_json(self, *, angles: bool = False) -> str:
        """:meth:`to_message` as JSON text, made once per pose: every WebSocket client that sends
        this pose sends the same text (msgspec: ~17 us a pose where ``json.dumps`` takes ~110)."""
        import msgspec

        text = self._json.get(angles)
        if text is None:
            text = self._json[angles] = msgspec.json.encode(self.to_message(angles=angles)).decode()
        return text


PoseSubscriber = Callable[[Pose], None]


class PoseHub:
    """The registry of pose subscribers (viewer, WebSocket clients, tests)."""

    def __init__(self) -> None:
        self._subs: list[PoseSubscriber] = []
        self.errors = 0
        self.published = 0
        self.latest: dict[tuple[str, int], Pose] = {}  # (source, actor) -> newest pose

    def subscribe(self, fn: PoseSubscriber) -> Callable[[], None]:
        """Call ``fn(pose)`` for every pose; returns a function that unsubscribes."""
        self._subs.append(fn)

        def unsubscribe() -> None:
            if fn in self._subs:
                self._subs.remove(fn)

        return unsubscribe

    @property
    def n_subscribers(self) -> int:
        return len(self._subs)

    def publish(self, pose: Pose) -> None:
        self.published += 1
        self.latest[(pose.source, pose.actor)] = pose
        for fn in list(self._subs):
            try:
                fn(pose)
            except Exception:  # noqa: BLE001 - a subscriber must not stop the pipeline
                self.errors += 1
                log.exception("pose subscriber %r failed", fn)
