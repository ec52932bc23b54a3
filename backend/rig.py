"""The skeleton a set of nodes drives: which segments have nodes, the body model, the node map.

Built from the segments the nodes announce (hello/config); rebuilt when a node with a new
segment appears. A body without a pelvis node still gets a root (held upright).
"""

from __future__ import annotations

import numpy as np

from fusion import quaternion as qt
from fusion.body_model import Skeleton, build_body
from fusion.kinematics import forward_kinematics
from fusion.node_map import NodeMap, segment_orientations
from fusion.segments import HAND_SEGMENTS

__all__ = ["Rig"]


class Rig:
    """Skeleton + node map for the node segments present.

    ``node_segments`` lists the segment of each node that drives the figure, in the order
    :meth:`segment_orientations` expects its input.
    """

    def __init__(self, node_segments, height_m: float = 1.75):
        present = [s for s in dict.fromkeys(node_segments) if s is not None]
        hands = any(s in HAND_SEGMENTS for s in present)
        self.skeleton: Skeleton = build_body(height_m, hands=hands)
        in_skel = [s for s in present if s in self.skeleton]
        self._virtual_root = self.skeleton.segments[0] not in in_skel
        segs = ([self.skeleton.segments[0]] if self._virtual_root else []) + in_skel
        self.node_map = NodeMap(tuple(segs))
        self.node_segments: tuple[str, ...] = tuple(in_skel)
        self.segments = self.skeleton.segments
        self.parents = tuple(int(i) for i in self.skeleton.parent_index)

    def segment_orientations(self, q_world_segment_nodes: np.ndarray) -> np.ndarray:
        """``(..., len(node_segments), 4)`` -> ``q_world_segment (..., S, 4)`` of the skeleton."""
        q = np.asarray(q_world_segment_nodes, dtype=float)
        if self._virtual_root:
            root = np.broadcast_to(qt.IDENTITY, q.shape[:-2] + (1, 4))
            q = np.concatenate([root, q], axis=-2)
        return segment_orientations(self.node_map, self.skeleton, q)

    def forward_kinematics(self, q_world_segment, p_world_root=None):
        return forward_kinematics(self.skeleton, q_world_segment, p_world_root)
