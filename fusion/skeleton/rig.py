"""The skeleton a set of nodes drives: which segments have nodes, the body model, the node map.

Built from the segments the nodes announce (hello/config); rebuilt when a node with a new
segment appears. A body without a pelvis node still gets a root (held upright).
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from fusion.math import quaternion as qt
from fusion.skeleton.body_model import Skeleton, build_body
from fusion.skeleton.kinematics import forward_kinematics
from fusion.skeleton.live_pose_kernel import pose_geometry, segment_sources
from fusion.skeleton.node_map import NodeMap, segment_orientations
from fusion.skeleton.segments import HAND_SEGMENTS

__all__ = ["Rig"]


class Rig:
    """Skeleton + node map for the node segments present.

    ``node_segments`` lists the segment of each node that drives the figure, in the order
    :meth:`segment_orientations` expects its input; ``height_m`` (m) and ``lengths`` (m, some of
    :data:`fusion.skeleton.body_model.BODY_LENGTH_NAMES`) are the body's proportions.
    """

    def __init__(self, node_segments, height_m: float = 1.75, lengths: Mapping[str, float] | None = None):
        present = [s for s in dict.fromkeys(node_segments) if s is not None]
        hands = any(s in HAND_SEGMENTS for s in present)
        self.skeleton: Skeleton = build_body(height_m, lengths=lengths, hands=hands)
        in_skel = [s for s in present if s in self.skeleton]
        self._virtual_root = self.skeleton.segments[0] not in in_skel
        segs = ([self.skeleton.segments[0]] if self._virtual_root else []) + in_skel
        self.node_map = NodeMap(tuple(segs))
        self.node_segments: tuple[str, ...] = tuple(in_skel)
        self.segments = self.skeleton.segments
        self.parents = tuple(int(i) for i in self.skeleton.parent_index)
        sk = self.skeleton
        self._parent = sk.parent_index
        self._site_seg = np.array([sk.index(x.segment) for x in sk.sites], dtype=np.int64)
        self._site_p = np.array([x.p_segment for x in sk.sites], dtype=float).reshape(-1, 3)
        # path[i, j] = 1 where segment j is segment i or one of its ancestors below the root: a
        # joint is the sum of the joint offsets along its path (parents come before children)
        path = np.zeros((len(self._parent), len(self._parent)))
        for i in range(1, len(self._parent)):
            path[i] = path[self._parent[i]]
            path[i, i] = 1.0
        self._path = path
        # the compiled live pose (pose_geometry): its arrays, made once
        self._src = segment_sources(self.segments, self.parents, self.node_segments)
        self._geometry = (
            np.ascontiguousarray(self._parent, dtype=np.int64),
            np.ascontiguousarray(sk.p_parent_joint, dtype=float),
            np.ascontiguousarray(sk.p_segment_end, dtype=float),
            self._site_seg,
            np.ascontiguousarray(self._site_p),
        )
        self._sites = np.empty((len(sk.sites), 3))

    def segment_orientations(self, q_world_segment_nodes: np.ndarray) -> np.ndarray:
        """``(..., len(node_segments), 4)`` -> ``q_world_segment (..., S, 4)`` of the skeleton."""
        q = np.asarray(q_world_segment_nodes, dtype=float)
        if self._virtual_root:
            root = np.broadcast_to(qt.IDENTITY, q.shape[:-2] + (1, 4))
            q = np.concatenate([root, q], axis=-2)
        return segment_orientations(self.node_map, self.skeleton, q)

    def forward_kinematics(self, q_world_segment, p_world_root=None):
        """Batch forward kinematics (:func:`fusion.skeleton.kinematics.forward_kinematics`)."""
        return forward_kinematics(self.skeleton, q_world_segment, p_world_root)

    def pose_positions(self, q_world_segment: np.ndarray):
        """Forward kinematics of one pose ``(S, 4)``, root at the origin, with rotation matrices
        (the live path; the same result as :meth:`forward_kinematics`, ~10x faster for one pose).

        Returns ``(joints (S, 3), ends (S, 3), sites (K, 3))`` in m.
        """
        sk = self.skeleton
        R = qt.to_matrix(q_world_segment)  # (S, 3, 3)
        off = np.einsum("sij,sj->si", R[np.maximum(self._parent, 0)], sk.p_parent_joint)
        joints = self._path @ off
        ends = joints + np.einsum("sij,sj->si", R, sk.p_segment_end)
        sites = joints[self._site_seg] + np.einsum("kij,kj->ki", R[self._site_seg], self._site_p)
        return joints, ends, sites

    def pose_geometry(self, q_world_segment_nodes: np.ndarray):
        """:meth:`segment_orientations` and :meth:`pose_positions` of one pose in one compiled call
        (:func:`fusion.skeleton.live_pose_kernel.pose_geometry`; the positions with
        :func:`fusion.skeleton.kinematics.forward_kinematics`'s arithmetic): ``(len(node_segments),
        4)`` -> ``(q_world_segment (S, 4), joints (S, 3), ends (S, 3), sites (K, 3))``, root at the
        origin, m; None if an orientation is not finite. ``sites`` is one buffer, overwritten by the
        next call."""
        q = np.ascontiguousarray(q_world_segment_nodes, dtype=float)
        S = len(self.segments)
        if q.shape != (len(self.node_segments), 4):
            raise ValueError(f"q_world_segment_nodes must be ({len(self.node_segments)}, 4), got {q.shape}")
        q_seg, joints, ends = np.empty((S, 4)), np.empty((S, 3)), np.empty((S, 3))
        if not pose_geometry(q, self._src, *self._geometry, q_seg, joints, ends, self._sites):
            return None
        return q_seg, joints, ends, self._sites
