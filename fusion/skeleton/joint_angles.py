"""Joint angles with anatomical names and signs; conventions in ``docs/joint_angles.md``.

Every joint angle comes from the relative rotation ``q_parent_child =
conj(q_world_parent) * q_world_child``, which is the identity in the N-pose (all segment
frames are FLU there), so every angle is zero in the N-pose. The relative rotation is
decomposed as an intrinsic Euler sequence about the parent-fixed axis first, a floating
axis second and the child's long axis last, the joint coordinate system of Grood &
Suntay (1983) that the ISB recommendations (Wu et al. 2002, 2005) build on. Each angle
is then multiplied by a sign so that flexion, abduction and internal rotation are
positive on both sides.

All angles are returned in radians; convert with ``np.rad2deg`` for display only.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np
from numba import njit
from scipy.spatial.transform import Rotation

from fusion.math import quaternion as qt
from fusion.math.euler import quat_euler_scalar, sequence_axes
from fusion.math.qscalar import qmul
from fusion.skeleton.segments import FINGERS, SIDES, finger_segment

__all__ = [
    "JointDef",
    "BODY_JOINTS",
    "HAND_JOINTS",
    "ALL_JOINTS",
    "relative_rotation",
    "euler_intrinsic",
    "joint_angles",
]


@dataclass(frozen=True)
class JointDef:
    """A joint between ``parent`` and ``child`` segments.

    ``sequence`` is the intrinsic Euler order (lower-case axes of the parent frame,
    e.g. ``"yxz"``: first about y, then about the new x, then about the new z);
    ``signs`` multiplies the three Euler angles; ``names`` labels them.
    """

    name: str
    parent: str
    child: str
    sequence: str
    signs: tuple[float, float, float]
    names: tuple[str, str, str]


def _body_joints() -> tuple[JointDef, ...]:
    j = [
        JointDef("spine", "pelvis", "chest", "yxz", (1, 1, 1),
                 ("flexion", "lateral_flexion_right", "axial_rotation_left")),
        JointDef("neck", "chest", "head", "yxz", (1, 1, 1),
                 ("flexion", "lateral_flexion_right", "axial_rotation_left")),
    ]  # fmt: skip
    for s in SIDES:
        k = 1.0 if s == "l" else -1.0  # left: abduction is +x, internal rotation is -z
        j += [
            JointDef(f"hip_{s}", "pelvis", f"thigh_{s}", "yxz", (-1, k, -k),
                     ("flexion", "abduction", "internal_rotation")),
            JointDef(f"knee_{s}", f"thigh_{s}", f"shank_{s}", "yxz", (1, k, -k),
                     ("flexion", "abduction", "internal_rotation")),
            JointDef(f"ankle_{s}", f"shank_{s}", f"foot_{s}", "yxz", (-1, -k, -k),
                     ("dorsiflexion", "inversion", "internal_rotation")),
            JointDef(f"shoulder_{s}", "chest", f"upper_arm_{s}", "yxz", (-1, k, -k),
                     ("flexion", "abduction", "internal_rotation")),
            JointDef(f"elbow_{s}", f"upper_arm_{s}", f"forearm_{s}", "yxz", (-1, k, -k),
                     ("flexion", "abduction", "pronation")),
            JointDef(f"wrist_{s}", f"forearm_{s}", f"hand_{s}", "xyz", (-k, -1, -k),
                     ("flexion", "radial_deviation", "pronation")),
        ]  # fmt: skip
    return tuple(j)


def _hand_joints() -> tuple[JointDef, ...]:
    j = []
    names = {"thumb": ("cmc", "mcp", "ip"), **{f: ("mcp", "pip", "dip") for f in FINGERS[1:]}}
    for s in SIDES:
        k = 1.0 if s == "l" else -1.0
        for f in FINGERS:
            parent = f"hand_{s}"
            for n in (1, 2, 3):
                child = finger_segment(f, n, s)
                j.append(
                    JointDef(f"{f}_{names[f][n - 1]}_{s}", parent, child, "xyz", (-k, -1, -k),
                             ("flexion", "radial_abduction", "pronation"))
                )  # fmt: skip
                parent = child
    return tuple(j)


#: the body joints of paper Fig. 2a
BODY_JOINTS: tuple[JointDef, ...] = _body_joints()
#: finger joints of paper Fig. 2b (thumb: CMC, MCP, IP; fingers: MCP, PIP, DIP)
HAND_JOINTS: tuple[JointDef, ...] = _hand_joints()
ALL_JOINTS: tuple[JointDef, ...] = BODY_JOINTS + HAND_JOINTS


def relative_rotation(q_world_parent, q_world_child) -> np.ndarray:
    """``q_parent_child = conj(q_world_parent) * q_world_child``, ``(..., 4)``."""
    return qt.mul(qt.conj(q_world_parent), q_world_child)


def euler_intrinsic(q, sequence: str) -> np.ndarray:
    """Intrinsic Euler angles (rad) of ``q (..., 4)`` for a lower-case ``sequence``.

    ``q = R_a(e0) R_b(e1) R_c(e2)`` with ``sequence = "abc"``; returns ``(..., 3)``.
    Near gimbal lock (middle angle +-90 deg, or 0/180 deg for symmetric sequences)
    the first and last angles are not separable; the split is then arbitrary.
    """
    if len(sequence) != 3 or set(sequence) - set("xyz"):
        raise ValueError(f"sequence must be three of x, y, z, got {sequence!r}")
    q = np.asarray(q, dtype=float)
    flat = q.reshape(-1, 4)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # scipy's gimbal-lock warning
        e = Rotation.from_quat(qt.as_xyzw(flat)).as_euler(sequence.upper())
    return e.reshape(q.shape[:-1] + (3,))


def joint_angles(segments, q_world_segment, joints=None, *, reference: bool = False) -> dict[str, np.ndarray]:
    """Anatomical joint angles (rad) for every joint whose two segments are present.

    Parameters
    ----------
    segments : sequence of str or Skeleton
        Segment names in the order of ``q_world_segment``'s segment axis.
    q_world_segment : (..., S, 4) array
    joints : sequence of JointDef, optional
        Defaults to :data:`ALL_JOINTS` (those with both segments in ``segments``).
    reference : bool
        The relative rotations by :func:`relative_rotation` and the angles by SciPy
        (:func:`euler_intrinsic`); else one compiled loop per sequence that does the same
        arithmetic (the product, SciPy's normalisation and Euler formula: the same bits), and
        SciPy where a relative rotation is zero or not finite.

    Returns
    -------
    dict
        Joint name -> ``(..., 3)`` angles in the joint's ``names`` order, rad.
    """
    names = tuple(getattr(segments, "segments", segments))
    q = np.asarray(q_world_segment, dtype=float)
    if q.ndim < 2 or q.shape[-2:] != (len(names), 4):
        raise ValueError(f"q_world_segment must have shape (..., {len(names)}, 4), got {q.shape}")
    idx = {n: i for i, n in enumerate(names)}
    present = [j for j in (ALL_JOINTS if joints is None else joints) if j.parent in idx and j.child in idx]
    angles: dict[str, np.ndarray] = {}
    flat = np.ascontiguousarray(q.reshape((-1,) + q.shape[-2:])) if not reference else None
    for sequence in dict.fromkeys(j.sequence for j in present):  # the joints of one sequence at once
        group = [j for j in present if j.sequence == sequence]
        parent = np.array([idx[j.parent] for j in group], np.int64)
        child = np.array([idx[j.child] for j in group], np.int64)
        signs = np.array([j.signs for j in group], dtype=float)
        if flat is not None:
            out = np.empty((len(group), len(flat), 3))  # a joint's angles contiguous
            if not _angles_kernel(flat, parent, child, signs, *sequence_axes(sequence.upper()), out):
                for k, j in enumerate(group):
                    angles[j.name] = out[k].reshape(q.shape[:-2] + (3,))
                continue
        rel = relative_rotation(q[..., parent, :], q[..., child, :])
        e = euler_intrinsic(rel, sequence)  # every value a joint's own: the bits of one at a time
        for k, j in enumerate(group):
            angles[j.name] = e[..., k, :] * signs[k]
    return {j.name: angles[j.name] for j in present}


@njit(cache=True, nogil=True, error_model="numpy")
def _angles_kernel(q, parent, child, signs, i, j, k, sign, symmetric, extrinsic, out):  # pragma: no cover
    """``out[g, f] = euler(conj(q[f, parent[g]]) * q[f, child[g]]) * signs[g]`` for ``q (F, S, 4)``
    wxyz, as :func:`relative_rotation` then :func:`euler_intrinsic` compute it; returns how many
    relative rotations were zero or not finite (``out`` is then not complete)."""
    bad = 0
    for f in range(q.shape[0]):
        for g in range(len(parent)):
            p, c = parent[g], child[g]
            w, x, y, z = qmul(
                q[f, p, 0],
                -q[f, p, 1],
                -q[f, p, 2],
                -q[f, p, 3],
                q[f, c, 0],
                q[f, c, 1],
                q[f, c, 2],
                q[f, c, 3],
            )
            ok, a0, a1, a2 = quat_euler_scalar(w, x, y, z, i, j, k, sign, symmetric, extrinsic)
            if not ok:
                bad += 1
                continue
            out[g, f, 0] = a0 * signs[g, 0]
            out[g, f, 1] = a1 * signs[g, 1]
            out[g, f, 2] = a2 * signs[g, 2]
    return bad
