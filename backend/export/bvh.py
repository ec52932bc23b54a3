"""BVH export of a processed session: HIERARCHY (offsets in metres, N-pose rest) and MOTION.

Axes: BVH readers (Blender, MotionBuilder, most viewers) expect Y up. The body's FLU axes map
to BVH as X = left (y_flu), Y = up (z_flu), Z = forward (x_flu), a cyclic permutation, so
handedness is kept; the figure faces +Z in its rest pose. The root has six channels
``Xposition Yposition Zposition Zrotation Xrotation Yrotation``, every other joint three
rotations in the same order: a point of a joint's frame maps to its parent's frame by
``R = Rz(a) Rx(b) Ry(c)`` (angles in degrees) plus the joint's OFFSET. Every segment's rest
frame is parallel to the world's (all FLU in the N-pose), so rotations are the relative
segment rotations, and the root's is its world rotation.
"""

from __future__ import annotations

import io

import numpy as np
from scipy.spatial.transform import Rotation

from backend.sessions.processing import Processed
from fusion.math import quaternion as qt

__all__ = ["write_bvh", "bvh_text", "FLU_TO_BVH"]

#: rows: BVH axes X, Y, Z in FLU coordinates
FLU_TO_BVH = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])


def _v(p: np.ndarray) -> np.ndarray:
    return np.asarray(p) @ FLU_TO_BVH.T


def _zxy_deg(q_wxyz: np.ndarray) -> np.ndarray:
    """(F, 4) FLU quaternions -> (F, 3) BVH Z, X, Y angles, degrees."""
    R = qt.to_matrix(q_wxyz)  # (F, 3, 3)
    R_bvh = FLU_TO_BVH @ R @ FLU_TO_BVH.T
    return Rotation.from_matrix(R_bvh).as_euler("ZXY", degrees=True)


def _fmt(x: float) -> str:
    return f"{x:.6f}"


def bvh_text(p: Processed) -> str:
    return write_bvh(p, io.StringIO()).getvalue()


def write_bvh(p: Processed, out):
    S = len(p.segments)
    children = {i: [j for j in range(S) if p.parents[j] == i] for i in range(S)}
    lines: list[str] = ["HIERARCHY"]

    def joint(i: int, depth: int) -> None:
        ind = "  " * depth
        if p.parents[i] < 0:
            lines.append(f"ROOT {p.segments[i]}")
            off = np.zeros(3)
            chans = "CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation"
        else:
            lines.append(f"{ind}JOINT {p.segments[i]}")
            off = _v(p.p_parent_joint[i])
            chans = "CHANNELS 3 Zrotation Xrotation Yrotation"
        lines.append(f"{ind}{{")
        lines.append(f"{ind}  OFFSET {' '.join(_fmt(x) for x in off)}")
        lines.append(f"{ind}  {chans}")
        if children[i]:
            for c in children[i]:
                joint(c, depth + 1)
        else:
            end = _v(p.p_segment_end[i])
            lines.extend(
                [
                    f"{ind}  End Site",
                    f"{ind}  {{",
                    f"{ind}    OFFSET {' '.join(_fmt(x) for x in end)}",
                    f"{ind}  }}",
                ]
            )
        lines.append(f"{ind}}}")

    order: list[int] = []

    def visit(i: int) -> None:
        order.append(i)
        for c in children[i]:
            visit(c)

    root = p.parents.index(-1)
    joint(root, 0)
    visit(root)
    F = len(p.t)
    lines += ["MOTION", f"Frames: {F}", f"Frame Time: {1.0 / p.rate_hz:.6f}"]
    cols = [_v(p.p_world_root)]
    for i in order:
        q = (
            p.q_world_segment[:, i]
            if p.parents[i] < 0
            else qt.mul(qt.conj(p.q_world_segment[:, p.parents[i]]), p.q_world_segment[:, i])
        )
        cols.append(_zxy_deg(q))
    data = np.concatenate(cols, axis=1)
    out.write("\n".join(lines) + "\n")
    np.savetxt(out, data, fmt="%.5f", delimiter=" ")
    return out
