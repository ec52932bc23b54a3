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
from fusion.skeleton.live_pose_kernel import shift_checked
from fusion.skeleton.live_root import CompiledLiveRoot, LiveRoot
from fusion.skeleton.live_root_state import FEET_COLS
from fusion.skeleton.rig import Rig
from fusion.skeleton.root_velocity import foot_motion, pelvis_motion

__all__ = ["Actor", "feet_rows", "feet_dict", "FEET"]

#: the rows of a pose's ``feet`` array: the left foot's node, the right foot's, the pelvis node's
FEET = ("l", "r", "pelvis")


def feet_rows(feet: dict) -> np.ndarray:
    """``{"l"|"r"|"pelvis": (gyr, acc[, q_world_sensor]) or None}`` -> the ``(3, FEET_COLS)``
    array :meth:`Actor.pose` takes (:data:`fusion.skeleton.live_root_state.FEET_COLS`)."""
    out = np.zeros((3, FEET_COLS))
    for j, k in enumerate(FEET):
        f = feet.get(k)
        if f is None or f[0] is None or f[1] is None:
            continue
        out[j, 0] = 1.0
        out[j, 2:5], out[j, 5:8] = f[0], f[1]
        if len(f) > 2 and f[2] is not None:
            out[j, 1] = 1.0
            out[j, 8:12] = f[2]
    return out


def feet_dict(feet: np.ndarray) -> dict:
    """The ``(3, FEET_COLS)`` array -> the dict of ``(gyr, acc[, q_world_sensor])`` (or None) that
    :class:`fusion.skeleton.live_root.LiveRoot` takes."""
    out = {}
    for j, k in enumerate(FEET):
        row = feet[j]
        if row[0] == 0.0:
            out[k] = None
        elif row[1] == 0.0:
            out[k] = (row[2:5].copy(), row[5:8].copy())
        else:
            out[k] = (row[2:5].copy(), row[5:8].copy(), row[8:12].copy())
    return out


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
    reference : bool
        Make each pose in Python and numpy (:meth:`fusion.skeleton.rig.Rig.segment_orientations`,
        :meth:`~fusion.skeleton.rig.Rig.pose_positions`, :class:`fusion.skeleton.live_root.LiveRoot`),
        the reference, instead of the two compiled calls (``Rig.pose_geometry`` and
        :class:`~fusion.skeleton.live_root.CompiledLiveRoot`; the default, held to the reference by
        ``tests/backend/test_live_pose_compiled.py``).
    """

    def __init__(self, gateway_id: int, body: BodyProportions, source: str, reference: bool = False):
        self.reference = reference
        self.gateway_id = gateway_id
        self.body = body
        self.source = source
        self.rig: Rig | None = None
        self.rig_slots = np.zeros(0, np.int64)  # pipeline slot of each node that drives the figure
        # pipeline slots of the nodes the root's stance test reads: the feet, and the pelvis (flight)
        self.stance_slots: dict[str, int | None] = {"l": None, "r": None, "pelvis": None}
        self.feet_slots = np.full(3, -1, np.int64)  # the same in :data:`FEET` order, -1: none
        self.seq = 0
        self.nan_replaced = 0
        #: the root's stance of each foot at the last pose, ``{"l": bool, "r": bool}`` (empty before one)
        self.stance: dict[str, bool] = {}
        self._root: LiveRoot | CompiledLiveRoot | None = None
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
        self.feet_slots = np.array(
            [-1 if self.stance_slots[k] is None else self.stance_slots[k] for k in FEET], np.int64
        )
        self._root = (LiveRoot if self.reference else CompiledLiveRoot)(
            [site.name for site in rig.skeleton.sites]
        )
        self._pelvis_index = rig.segments.index("pelvis") if "pelvis" in rig.segments else None
        self._last_pose = None

    def renumber(self, new_index: np.ndarray) -> None:
        """The pipeline dropped other actors' rows: ``new_index[old slot]`` is each slot's new
        number (this actor's slots are all kept; its figure and root go on unchanged)."""
        self.rig_slots = new_index[self.rig_slots]
        self.stance_slots = {
            k: None if i is None else int(new_index[i]) for k, i in self.stance_slots.items()
        }
        self.feet_slots = np.where(self.feet_slots >= 0, new_index[np.maximum(self.feet_slots, 0)], -1)

    def pose(
        self,
        t: float,
        recv_time: float,
        q_world_segment_nodes: np.ndarray,
        feet,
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
        feet : (3, FEET_COLS) array or dict
            The foot nodes' and the pelvis node's newest sample, rows in :data:`FEET` order
            (:data:`fusion.skeleton.live_root_state.FEET_COLS`: present, has its orientation,
            gyr (3,) rad/s, acc (3,) m/s^2, the node's ``q_world_sensor`` (4,) in the calibrated
            world), or the dict :func:`feet_rows` turns into it: ``{"l"|"r"|"pelvis": (gyr, acc[,
            q_world_sensor]) or None}``. No foot node: the root tracker assumes that foot stands;
            the pelvis tells flight (:meth:`fusion.skeleton.live_root.LiveRoot.support`); with the
            pelvis node's orientation the root's horizontal velocity also uses the node's
            acceleration, with a foot's that foot's horizontal acceleration doubts its pin
            (:mod:`fusion.skeleton.root_velocity`).
        fresh : tuple of str
            Segments whose node delivered a sample in this pose.
        playback_position_s : float or None
            Position in the recording, s (playback only).
        """
        rig = self.rig
        if rig is None or not len(self.rig_slots):
            return None
        if isinstance(feet, dict):
            feet = feet_rows(feet)
        dt = None if self._last_pose is None else t - self._last_pose.t
        made = (self._reference_pose if self.reference else self._compiled_pose)(
            q_world_segment_nodes, feet, dt
        )
        if made is None:
            self.nan_replaced += 1
            return self._last_pose
        q_seg, joints, ends, root, stance = made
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
            root,
            fresh,
            playback_position_s,
            actor=self.gateway_id,
            stance=tuple(side for side in "lr" if stance[side]),
            body=self.body,
        )
        self._last_pose = pose
        return pose

    def _compiled_pose(self, q_nodes: np.ndarray, feet: np.ndarray, dt: float | None):
        """``(q_seg, joints, ends, root, stance)`` of one pose in two compiled calls, None if not finite."""
        made = self.rig.pose_geometry(q_nodes)
        if made is None:
            return None
        q_seg, joints, ends, sites = made
        q_pelvis = None if self._pelvis_index is None else q_seg[self._pelvis_index]
        root, st_l, st_r = self._root.step(sites, feet, q_pelvis, dt)
        self.stance = {"l": st_l, "r": st_r}
        if not shift_checked(joints, ends, root):
            return None
        return q_seg, joints, ends, root, self.stance

    def _reference_pose(self, q_nodes: np.ndarray, feet: np.ndarray, dt: float | None):
        """The same in Python and numpy: the reference of :meth:`_compiled_pose`."""
        rig = self.rig
        q_seg = rig.segment_orientations(q_nodes)
        if not np.all(np.isfinite(q_seg)):
            return None
        joints, ends, sites = rig.pose_positions(q_seg)
        feet = feet_dict(feet)
        stance = self._root.support(feet)
        self.stance = stance
        pelvis, rate, accel = self._imu_motion(q_seg, feet)
        root = self._root.step(sites, stance, dt, pelvis, rate, accel)
        joints, ends = joints + root, ends + root
        if not (np.all(np.isfinite(joints)) and np.all(np.isfinite(ends))):
            return None
        return q_seg, joints, ends, root.copy(), stance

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
