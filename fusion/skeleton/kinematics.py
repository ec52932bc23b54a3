"""Forward kinematics: segment orientations and a root position to joint positions.

For segment ``i`` with parent ``p``::

    p_world_joint[i] = p_world_joint[p] + rotate(q_world_segment[p], p_parent_joint[i])
    p_world_end[i]   = p_world_joint[i] + rotate(q_world_segment[i], p_segment_end[i])

The root's joint is ``p_world_root`` (the pelvis origin, midpoint of the hip joints).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from fusion.math import quaternion as qt
from fusion.skeleton.body_model import Skeleton

__all__ = ["Pose", "forward_kinematics", "site_positions", "npose_orientations", "rotate_add"]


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


def forward_kinematics(skeleton: Skeleton, q_world_segment, p_world_root=None, *, reference=False) -> Pose:
    """Joint, end and site positions of every segment.

    Parameters
    ----------
    q_world_segment : (..., S, 4) array
        Orientation of each segment of ``skeleton`` (wxyz), e.g. ``(T, S, 4)``.
    p_world_root : (..., 3) array, optional
        World position of the root's origin, m; zeros if omitted.
    reference : bool
        Compute it segment by segment with :func:`fusion.math.quaternion.rotate` (the reference)
        instead of one compiled loop over samples and segments (the default; the same
        arithmetic in the same order, bit for bit the same).
    """
    q = _check_q(skeleton, q_world_segment)
    lead = q.shape[:-2]
    root = (
        np.zeros(lead + (3,))
        if p_world_root is None
        else np.broadcast_to(np.asarray(p_world_root, dtype=float), lead + (3,))
    )
    S = len(skeleton.segments)
    if not reference:
        return _compiled_pose(skeleton, q, root)
    joints = np.empty(lead + (S, 3))
    for i, p in enumerate(skeleton.parent_index):
        if p < 0:
            joints[..., i, :] = root
        else:
            joints[..., i, :] = joints[..., p, :] + qt.rotate(q[..., p, :], skeleton.p_parent_joint[i])
    ends = joints + qt.rotate(q, skeleton.p_segment_end)
    return Pose(joints=joints, ends=ends, sites=site_positions(skeleton, q, joints))


def sites_from_root(skeleton: Skeleton, q_world_segment, names, block: int = 4096) -> np.ndarray:
    """``(T, len(names), 3)`` positions (m, world) of the sites ``names`` relative to the root for
    ``q_world_segment (T, S, 4)``: :func:`forward_kinematics` ``block`` samples at a time (each
    sample on its own: the same bits as all at once, without the joints and ends of the whole
    take). KeyError for a name that is not a site."""
    q = np.asarray(q_world_segment, dtype=float)
    index = {n.name: k for k, n in enumerate(skeleton.sites)}
    which = [index[n] for n in names]
    out = np.empty((len(q), len(which), 3))
    for a in range(0, len(q), block):
        out[a : a + block] = forward_kinematics(skeleton, q[a : a + block]).sites[:, which]
    return out


def _compiled_pose(skeleton: Skeleton, q: np.ndarray, root: np.ndarray) -> Pose:
    lead, S, K = q.shape[:-2], len(skeleton.segments), len(skeleton.sites)
    n = int(np.prod(lead))
    site_seg = np.array([skeleton.index(s.segment) for s in skeleton.sites], dtype=np.int64)
    site_p = np.array([s.p_segment for s in skeleton.sites], dtype=float).reshape(K, 3)
    joints, ends, sites = np.empty((n, S, 3)), np.empty((n, S, 3)), np.empty((n, K, 3))
    _pose_kernel(
        np.ascontiguousarray(q.reshape(n, S, 4)),
        np.ascontiguousarray(root.reshape(n, 3)),
        np.asarray(skeleton.parent_index, dtype=np.int64),
        np.ascontiguousarray(skeleton.p_parent_joint, dtype=float),
        np.ascontiguousarray(skeleton.p_segment_end, dtype=float),
        site_seg,
        site_p,
        joints,
        ends,
        sites,
    )
    return Pose(
        joints=joints.reshape(lead + (S, 3)),
        ends=ends.reshape(lead + (S, 3)),
        sites=sites.reshape(lead + (K, 3)),
    )


@njit(cache=True)
def rotate_add(q, v, base, out):
    """``out = base + qt.rotate(q, v)`` for one quaternion (4,) and vector (3,), in the order of
    operations of ``qt.rotate`` (``np.cross`` term by term: ``a1 * b2 - a2 * b1``, ...)."""
    w, ux, uy, uz = q[0], q[1], q[2], q[3]
    vx, vy, vz = v[0], v[1], v[2]
    tx, ty, tz = 2.0 * (uy * vz - uz * vy), 2.0 * (uz * vx - ux * vz), 2.0 * (ux * vy - uy * vx)
    out[0] = base[0] + (vx + w * tx + (uy * tz - uz * ty))
    out[1] = base[1] + (vy + w * ty + (uz * tx - ux * tz))
    out[2] = base[2] + (vz + w * tz + (ux * ty - uy * tx))


@njit(cache=True)
def _pose_kernel(q, root, parent, p_parent_joint, p_segment_end, site_seg, site_p, joints, ends, sites):
    for t in range(q.shape[0]):
        for i in range(parent.shape[0]):
            p = parent[i]
            if p < 0:
                joints[t, i] = root[t]
            else:
                rotate_add(q[t, p], p_parent_joint[i], joints[t, p], joints[t, i])
        for i in range(parent.shape[0]):
            rotate_add(q[t, i], p_segment_end[i], joints[t, i], ends[t, i])
        for k in range(site_seg.shape[0]):
            i = site_seg[k]
            rotate_add(q[t, i], site_p[k], joints[t, i], sites[t, k])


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
