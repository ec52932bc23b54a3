"""One actor: the figure that one suit (one gateway) drives, on that gateway's clock.

Several suits feeding one server are several actors, as in Xsens MVN or Rokoko Studio: each
has its own rig (the segments its nodes announce), its own root tracker and its own pose
sequence, and its poses carry its gateway's sample times only. A suit is one gateway id: a
gathering node (UDP) or the CAN bus(es) of one suit (every bus's ``CanSource`` given the suit's
gateway id; node ids are unique within a suit). Nodes of different gateways never share a
figure, because their clocks differ and nothing aligns them.
"""

from __future__ import annotations

import math

import numpy as np

from backend.live.poses import Pose
from fusion.skeleton.body_model import BodyProportions
from fusion.skeleton.live_root import LiveRoot
from fusion.skeleton.rig import Rig
from fusion.skeleton.root_velocity import foot_motion, pelvis_motion

__all__ = ["Actor"]


class Actor:
    """The figure of one gateway's nodes.

    Parameters
    ----------
    gateway_id : int
        The suit's gateway id; the actor's id in its poses (``Pose.actor``).
    body : BodyProportions
        The actor's height and segment lengths, m (set it, then :meth:`rebuild`).
    source : str
        ``"live"`` or ``"playback"`` (``Pose.source``).
    """

    def __init__(self, gateway_id: int, body: BodyProportions, source: str):
        self.gateway_id = gateway_id
        self.body = body
        self.source = source
        self.rig: Rig | None = None
        self.rig_slots = np.zeros(0, np.int64)  # pipeline slot of each node that drives the figure
        # pipeline slots of the nodes the root's stance test reads: the feet, and the pelvis (flight)
        self.stance_slots: dict[str, int | None] = {"l": None, "r": None, "pelvis": None}
        self.seq = 0
        self.nan_replaced = 0
        #: the root's stance of each foot at the last pose, ``{"l": bool, "r": bool}`` (empty before one)
        self.stance: dict[str, bool] = {}
        self._root: LiveRoot | None = None
        self._pelvis_index: int | None = None  # of the pelvis in the rig's segments
        self._last_pose: Pose | None = None

    def rebuild(self, slots: list[tuple[int, str | None]]) -> None:
        """Rebuild the figure from this gateway's nodes: ``(pipeline slot, segment)`` in slot
        order; the first node of each segment drives it."""
        taken: dict[str, int] = {}
        for i, seg in slots:
            if seg is not None and seg not in taken:
                taken[seg] = i
        rig = Rig(list(taken), self.body.height_m, self.body.lengths_m)
        self.rig = rig
        self.rig_slots = np.array([taken[s] for s in rig.node_segments], dtype=np.int64)
        self.stance_slots = {side: taken.get(f"foot_{side}") for side in "lr"} | {
            "pelvis": taken.get("pelvis")
        }
        self._root = LiveRoot([site.name for site in rig.skeleton.sites])
        self._pelvis_index = rig.segments.index("pelvis") if "pelvis" in rig.segments else None
        self._last_pose = None

    def renumber(self, new_index: np.ndarray) -> None:
        """The pipeline dropped other actors' rows: ``new_index[old slot]`` is each slot's new
        number (this actor's slots are all kept; its figure and root go on unchanged)."""
        self.rig_slots = new_index[self.rig_slots]
        self.stance_slots = {
            k: None if i is None else int(new_index[i]) for k, i in self.stance_slots.items()
        }

    def pose(
        self,
        t: float,
        recv_time: float,
        q_world_segment_nodes: np.ndarray,
        feet: dict,
        fresh: tuple[str, ...],
        playback_position_s: float | None,
    ) -> Pose | None:
        """The next pose, or the last good one when this one is not finite (counted); None
        before the figure has a node.

        Parameters
        ----------
        t : float
            Newest sample time, s, on this actor's gateway clock.
        recv_time : float
            Host ``time.time()`` of that sample's packet, s.
        q_world_segment_nodes : (len(rig_slots), 4) array
            Calibrated segment orientation under each node of :attr:`rig_slots`, wxyz.
        feet : dict
            ``{"l"|"r"|"pelvis": (gyr (3,) rad/s, acc (3,) m/s^2) or None}``: the foot nodes'
            and the pelvis node's newest sample (None for a foot: no foot node, the root
            tracker assumes that foot stands; the pelvis tells flight, see
            :meth:`fusion.skeleton.live_root.LiveRoot.support`). Each may hold a third item, the node's
            ``q_world_sensor`` (4,) in the calibrated world: with the pelvis's the root's
            horizontal velocity also uses the node's acceleration, with a foot's that foot's
            horizontal acceleration doubts its pin (:mod:`fusion.skeleton.root_velocity`).
        fresh : tuple of str
            Segments whose node delivered a sample in this pose.
        playback_position_s : float or None
            Position in the recording, s (playback only).
        """
        rig = self.rig
        if rig is None or not len(self.rig_slots):
            return None
        q_seg = rig.segment_orientations(q_world_segment_nodes)
        if not np.all(np.isfinite(q_seg)):
            self.nan_replaced += 1
            return self._last_pose
        joints, ends, sites = rig.pose_positions(q_seg)
        stance = self._root.support(feet)
        self.stance = stance
        dt = None if self._last_pose is None else t - self._last_pose.t
        pelvis, rate, accel = self._imu_motion(q_seg, feet)
        root = self._root.step(sites, stance, dt, pelvis, rate, accel)
        joints, ends = joints + root, ends + root
        if not (np.all(np.isfinite(joints)) and np.all(np.isfinite(ends))):
            self.nan_replaced += 1
            return self._last_pose
        self.seq += 1
        pose = Pose(
            self.seq,
            self.source,
            t,
            recv_time,
            rig.segments,
            rig.parents,
            q_seg,
            joints,
            ends,
            root.copy(),
            fresh,
            playback_position_s,
            actor=self.gateway_id,
            stance=tuple(side for side in "lr" if stance.get(side)),
            body=self.body,
        )
        self._last_pose = pose
        return pose

    def _imu_motion(self, q_seg: np.ndarray, feet: dict):
        """The pelvis node's :class:`~fusion.skeleton.root_velocity.PelvisMotion` (None without its
        orientation), the feet nodes' angular rates (rad/s; 0 without a foot node) and
        horizontal accelerations (m/s^2; 0 without the node's orientation)."""
        rate, accel = [0.0, 0.0], [0.0, 0.0]
        for j, s in enumerate("lr"):
            f = feet.get(s)
            if f is None:
                continue
            if len(f) > 2:
                rate[j], accel[j] = foot_motion(f[2], f[0], f[1])
            else:
                rate[j] = math.hypot(*f[0])
        pelvis = feet.get("pelvis")
        if pelvis is None or len(pelvis) < 3 or self._pelvis_index is None:
            return None, tuple(rate), tuple(accel)
        gyr, acc, q_ws = pelvis
        return pelvis_motion(q_seg[self._pelvis_index], q_ws, gyr, acc), tuple(rate), tuple(accel)
