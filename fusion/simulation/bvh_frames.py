"""Segment frames of a BVH whose zero pose is not a standing human (Unity/Maya exports).

A BVH joint's frame is rigid on its bone, but where its axes point is the exporter's choice.
Most files (CMU, Daz, Mixamo) are built so that all rotations zero is a T- or N-pose, Y up,
facing +Z: then a segment's frame is its joint's (:func:`fusion.simulation.bvh.segment_rest_corrections`).
Files exported with joint orients baked in (Bandai Namco's Unity-style files: bones along the
joints' x axes, legs pointing up in the zero pose) are not. For them the frame of each segment
is found in its joint's own coordinates, from the motion itself:

- pelvis: up toward the chest joint, left from the right to the left hip joint;
- chest: up toward the head joint, left from the right to the left shoulder (upper arm) joint;
- thigh, shank, upper arm, forearm: up along the bone (toward the proximal joint), left along
  the knee's / elbow's hinge axis, with the sign that makes knee flexion move the shank back
  and elbow flexion the forearm forward;
- foot, head and hand: the parent segment's frame carried by the mean joint rotation over the
  clip (a foot at right angles to the shank at the mean ankle angle, as in a standard zero pose).

Every direction is a mean over the clip of a vector expressed in the joint's frame (constant
for a rigid bone), so any frame of the motion counts and none has to be a rest pose.
Frames here are in "BVH axes" order: the columns of ``q_joint_segment``'s matrix are the
segment's left, up and forward axes (BVH x, y, z of a standard figure).
"""

from __future__ import annotations

import numpy as np

from fusion.math import quaternion as quat

__all__ = ["zero_pose_is_standard", "anatomical_corrections"]


def _unit(v: np.ndarray) -> np.ndarray | None:
    n = float(np.linalg.norm(v))
    return None if n < 1e-9 else v / n


def zero_pose_is_standard(rest_positions: np.ndarray, seg_joint: dict) -> bool:
    """True if all rotations zero is a standing figure, Y up, left at +X: the pelvis-to-chest
    and knee-to-ankle directions point up and down, and the left hip is at +X of the right."""
    p = rest_positions
    up = _unit(p[seg_joint["chest"]] - p[seg_joint["pelvis"]])
    legs = [_unit(p[seg_joint[f"foot_{s}"]] - p[seg_joint[f"shank_{s}"]]) for s in "lr"]
    left = _unit(p[seg_joint["thigh_l"]] - p[seg_joint["thigh_r"]])
    if up is None or left is None or any(v is None for v in legs):
        return True  # nothing better to go by
    return bool(up[1] > 0.7 and all(v[1] < -0.7 for v in legs) and left[0] > 0.5)


def _frame(left: np.ndarray, up: np.ndarray) -> np.ndarray:
    """``q_joint_segment`` from a segment's up and (roughly) left axes in joint coordinates."""
    up = up / np.linalg.norm(up)
    left = left - (left @ up) * up
    left = left / np.linalg.norm(left)
    fwd = np.cross(left, up)  # BVH axes: x left, y up, z forward (x = y cross z)
    return quat.from_matrix(np.column_stack([left, up, fwd]))


def anatomical_corrections(qw: np.ndarray, pw: np.ndarray, parents, seg_joint: dict) -> dict:
    """``q_joint_segment`` per segment from the motion's world joint orientations ``qw (F, J, 4)``
    and positions ``pw (F, J, 3)`` (BVH axes, any unit); see the module docstring."""
    parents = np.asarray(parents)

    def rel_pos(j: int, k: int) -> np.ndarray:
        """Mean position of joint ``k`` in joint ``j``'s frame."""
        return quat.rotate(quat.conj(qw[:, j]), pw[:, k] - pw[:, j]).mean(axis=0)

    def carried(j: int, k: int, v: np.ndarray) -> np.ndarray:
        """A vector fixed in joint ``j``'s frame, seen in joint ``k``'s (mean over the clip)."""
        r = quat.mul(quat.conj(qw[:, k]), qw[:, j])
        return quat.rotate(r, np.broadcast_to(v, (len(r), 3))).mean(axis=0)

    out: dict = {}
    sj = seg_joint
    out["pelvis"] = _frame(rel_pos(sj["pelvis"], sj["thigh_l"]) - rel_pos(sj["pelvis"], sj["thigh_r"]),
                           rel_pos(sj["pelvis"], sj["chest"]))  # fmt: skip
    out["chest"] = _frame(
        rel_pos(sj["chest"], sj["upper_arm_l"]) - rel_pos(sj["chest"], sj["upper_arm_r"]),
        rel_pos(sj["chest"], sj["head"]),
    )
    for side in "lr":
        for upper, lower, distal, sign in (
            ("thigh", "shank", "foot", 1.0),
            ("upper_arm", "forearm", "hand", -1.0),
        ):
            u, m, d = sj[f"{upper}_{side}"], sj[f"{lower}_{side}"], sj[f"{distal}_{side}"]
            down_u = rel_pos(u, m)  # the upper bone, in the upper joint's frame
            # the lower bone's direction in the upper joint's frame, per frame
            dl = quat.rotate(quat.conj(qw[:, u]), pw[:, d] - pw[:, m])
            dl = dl / np.maximum(np.linalg.norm(dl, axis=1, keepdims=True), 1e-12)
            axis = np.cross(down_u / np.linalg.norm(down_u), dl).mean(axis=0)  # sin(flexion) x hinge
            if np.linalg.norm(axis) < 0.05:  # hardly bends in the clip: take the parent's left
                parent = sj["pelvis" if upper == "thigh" else "chest"]
                axis = carried(parent, u, quat.rotate(out["pelvis" if upper == "thigh" else "chest"],
                                                      np.array([1.0, 0, 0])))  # fmt: skip
                sign = 1.0
            left_u = sign * axis
            out[f"{upper}_{side}"] = _frame(left_u, -down_u)
            left_m = carried(u, m, left_u)
            out[f"{lower}_{side}"] = _frame(left_m, -rel_pos(m, d))
        f, sh = sj[f"foot_{side}"], sj[f"shank_{side}"]
        ex, ey = (
            quat.rotate(out[f"shank_{side}"], e) for e in (np.array([1.0, 0, 0]), np.array([0, 1.0, 0]))
        )
        out[f"foot_{side}"] = _frame(carried(sh, f, ex), carried(sh, f, ey))
        h, fa = sj[f"hand_{side}"], sj[f"forearm_{side}"]
        ex, ey = (
            quat.rotate(out[f"forearm_{side}"], e) for e in (np.array([1.0, 0, 0]), np.array([0, 1.0, 0]))
        )
        out[f"hand_{side}"] = _frame(carried(fa, h, ex), carried(fa, h, ey))
    ex, ey = (quat.rotate(out["chest"], e) for e in (np.array([1.0, 0, 0]), np.array([0, 1.0, 0])))
    out["head"] = _frame(carried(sj["chest"], sj["head"], ex), carried(sj["chest"], sj["head"], ey))
    return out
