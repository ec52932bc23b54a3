"""Forward kinematics: segment orientations and a root position to joint positions.

For segment ``i`` with parent ``p``::

    p_world_joint[i] = p_world_joint[p] + rotate(q_world_segment[p], p_parent_joint[i])
    p_world_end[i]   = p_world_joint[i] + rotate(q_world_segment[i], p_segment_end[i])

The root's joint is ``p_world_root`` (the pelvis origin, midpoint of the hip joints).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fusion.math import quaternion as qt
from fusion.skeleton.body_model import Skeleton

__all__ = ["Pose", "forward_kinematics", "site_positions", "npose_orientations"]


@dataclass(frozen=True)
class Pose:
    """Positions in the world frame, m.

    ``joints (..., S, 3)``: each segment's origin (proximal joint); ``ends (..., S, 3)``:
    each segment's distal end; ``sites (..., K, 3)``: ``skeleton.sites`` in order.
    """

    joints: np.ndarray
    ends: np.ndarray
    sites: np.ndarray


def _check_q(skeleton: Skeleton, q_world_segment) -> np.ndarray:
    q = np.asarray(q_world_segment, dtype=float)
    S = len(skeleton.segments)
    if q.ndim < 2 or q.shape[-2:] != (S, 4):
        raise ValueError(f"q_world_segment must have shape (..., {S}, 4), got {q.shape}")
    if not np.all(np.isfinite(q)):
        raise ValueError("q_world_segment contains NaN or infinite values")
    return q


def forward_kinematics(skeleton: Skeleton, q_world_segment, p_world_root=None) -> Pose:
    """Joint, end and site positions of every segment.

    Parameters
    ----------
    q_world_segment : (..., S, 4) array
        Orientation of each segment of ``skeleton`` (wxyz), e.g. ``(T, S, 4)``.
    p_world_root : (..., 3) array, optional
        World position of the root's origin, m; zeros if omitted.
    """
    q = _check_q(skeleton, q_world_segment)
    lead = q.shape[:-2]
    root = (
        np.zeros(lead + (3,))
        if p_world_root is None
        else np.broadcast_to(np.asarray(p_world_root, dtype=float), lead + (3,))
    )
    S = len(skeleton.segments)
    joints = np.empty(lead + (S, 3))
    for i, p in enumerate(skeleton.parent_index):
        if p < 0:
            joints[..., i, :] = root
        else:
            joints[..., i, :] = joints[..., p, :] + qt.rotate(q[..., p, :], skeleton.p_parent_joint[i])
    ends = joints + qt.rotate(q, skeleton.p_segment_end)
    return Pose(joints=joints, ends=ends, sites=site_positions(skeleton, q, joints))


def site_positions(skeleton: Skeleton, q_world_segment, joints) -> np.ndarray:
    """World positions ``(..., K, 3)`` of ``skeleton.sites`` given the segments' joints."""
    q = np.asarray(q_world_segment, dtype=float)
    K = len(skeleton.sites)
    out = np.empty(q.shape[:-2] + (K, 3))
    for k, s in enumerate(skeleton.sites):
        i = skeleton.index(s.segment)
        out[..., k, :] = joints[..., i, :] + qt.rotate(q[..., i, :], np.array(s.p_segment))
    return out


def npose_orientations(skeleton: Skeleton, facing_rad: float = 0.0, shape=()) -> np.ndarray:
    """``q_world_segment`` of the N-pose facing ``facing_rad`` (heading of x, ENU): ``shape + (S, 4)``."""
    q = qt.from_heading(np.full(tuple(shape) + (len(skeleton.segments),), float(facing_rad)))
    return q
