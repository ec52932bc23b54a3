"""One live pose's geometry compiled: the rig's segment orientations from its nodes' and forward
kinematics, in one numba call (the live path's; :meth:`fusion.skeleton.rig.Rig.segment_orientations`
and :meth:`fusion.skeleton.rig.Rig.pose_positions` stay the reference).

The segments are gathered as :func:`fusion.skeleton.node_map.segment_orientations` gives them for a
rig (a segment with a node takes its node's orientation, one without follows its parent, a virtual
root stays the identity: the same numbers, copied); the positions are
:func:`fusion.skeleton.kinematics.forward_kinematics`'s arithmetic (the same bits as it, root at the
origin), which differs from ``Rig.pose_positions``'s rotation matrices in the last bit at times.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from fusion.skeleton.kinematics import rotate_add

__all__ = ["segment_sources", "pose_geometry", "shift_checked"]


def segment_sources(segments, parents, node_segments) -> np.ndarray:
    """``(S,)`` int64: for each skeleton segment the index of the node whose orientation it takes
    (its own, or its nearest ancestor's with one), -1 for the identity (a root without a node).
    ``parents``: each segment's parent index (-1 for the root), parents before children."""
    by_seg = {s: i for i, s in enumerate(node_segments)}
    src = np.full(len(segments), -1, dtype=np.int64)
    for i, (name, p) in enumerate(zip(segments, parents)):
        src[i] = by_seg[name] if name in by_seg else (src[p] if p >= 0 else -1)
    return src


@njit(cache=True)
def pose_geometry(
    q_nodes, src, parent, p_parent_joint, p_segment_end, site_seg, site_p, q_seg, joints, ends, sites
):
    """Fill ``q_seg (S, 4)`` from ``q_nodes (N, 4)`` (wxyz) by ``src`` (:func:`segment_sources`)
    and, if every one is finite, ``joints``, ``ends`` (S, 3) and ``sites`` (K, 3), m, root at the
    origin; returns whether they were finite (nothing else is written if not)."""
    finite = True
    for i in range(src.shape[0]):
        k = src[i]
        if k < 0:
            q_seg[i, 0], q_seg[i, 1], q_seg[i, 2], q_seg[i, 3] = 1.0, 0.0, 0.0, 0.0
        else:
            for d in range(4):
                x = q_nodes[k, d]
                q_seg[i, d] = x
                if not math.isfinite(x):
                    finite = False
    if not finite:
        return False
    for i in range(parent.shape[0]):
        p = parent[i]
        if p < 0:
            joints[i, 0], joints[i, 1], joints[i, 2] = 0.0, 0.0, 0.0
        else:
            rotate_add(q_seg[p], p_parent_joint[i], joints[p], joints[i])
    for i in range(parent.shape[0]):
        rotate_add(q_seg[i], p_segment_end[i], joints[i], ends[i])
    for k in range(site_seg.shape[0]):
        i = site_seg[k]
        rotate_add(q_seg[i], site_p[k], joints[i], sites[k])
    return True


@njit(cache=True)
def shift_checked(joints, ends, root):
    """``joints += root`` and ``ends += root`` (in place, (S, 3), m); returns whether all are finite."""
    finite = True
    for a in (joints, ends):
        for i in range(a.shape[0]):
            for d in range(3):
                x = a[i, d] + root[d]
                a[i, d] = x
                if not math.isfinite(x):
                    finite = False
    return finite
