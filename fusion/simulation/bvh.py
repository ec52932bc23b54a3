"""BVH motion files: parsing, forward kinematics, and mapping joints to imucap segments.

Pure functions on text and arrays (the caller reads the file).

Conventions of a BVH file: a joint's rotation channels are Euler angles in degrees, applied
in the order listed (``Zrotation Xrotation Yrotation`` means ``R = Rz @ Rx @ Ry``); a joint's
world transform is its parent's times ``[R_local | offset]``; the root also has position
channels. Most files (CMU, Mixamo, Biovision) are Y-up with the figure facing +Z and its left
at +X in the rest pose.

World frame here (``docs/conventions.md``): ENU, z up. :func:`to_enu` maps BVH axes as
``x_world = z_bvh`` (forward), ``y_world = x_bvh`` (left), ``z_world = y_bvh`` (up), so a
BVH figure in its rest pose faces world +x with its left at world +y: every segment's FLU
body frame then coincides with the world frame (before the rest-pose corrections of
:func:`segment_rest_corrections`). Lengths are converted to metres by :func:`guess_unit_m`.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, replace

import numpy as np

from fusion.math import quaternion as quat
from fusion.simulation.bvh_frames import anatomical_corrections, zero_pose_is_standard
from fusion.simulation.bvh_names import SegmentMap, detect_segments, segments_from_map
from fusion.skeleton.segments import BODY_SEGMENTS, FINGERS

__all__ = [
    "Bvh",
    "parse_bvh",
    "local_rotations",
    "forward_kinematics",
    "guess_unit_m",
    "Q_ENU_BVH",
    "to_enu",
    "map_segments",
    "segment_map",
    "with_map",
    "UNIT_CANDIDATES_M",
    "LEG_LENGTH_M",
    "segment_rest_corrections",
    "bone_vector",
]


@dataclass(frozen=True)
class Bvh:
    """A parsed BVH file.

    Attributes
    ----------
    names : tuple of str
        Joint names (End Sites excluded), in file order; joint 0 is the root.
    parents : (J,) int array
        Parent index per joint, -1 for the root.
    offsets : (J, 3) array
        Offset of each joint from its parent, file units, BVH axes.
    end_offsets : (J, 3) array
        Offset of a joint's End Site (zeros when it has none), file units.
    has_end : (J,) bool array
    channels : tuple of tuple of str
        Channel names per joint, e.g. ``("Zrotation", "Xrotation", "Yrotation")``.
    frame_time : float
        Seconds per frame.
    motion : (F, C) array
        Channel values per frame, in file order (degrees and file units).
    segment_map : dict of str to str, optional
        imucap segment -> joint name, from a ``--map`` file (:func:`with_map`); None: the
        segments are detected from the hierarchy.
    """

    names: tuple[str, ...]
    parents: np.ndarray
    offsets: np.ndarray
    end_offsets: np.ndarray
    has_end: np.ndarray
    channels: tuple[tuple[str, ...], ...]
    frame_time: float
    motion: np.ndarray
    segment_map: dict | None = None

    @property
    def n_frames(self) -> int:
        return self.motion.shape[0]

    @property
    def rate_hz(self) -> float:
        return 1.0 / self.frame_time

    def index(self, name: str) -> int:
        return self.names.index(name)

    def children(self, j: int) -> list[int]:
        return [int(c) for c in np.flatnonzero(self.parents == j)]


_CHANNELS = {"Xposition", "Yposition", "Zposition", "Xrotation", "Yrotation", "Zrotation"}


def parse_bvh(text: str) -> Bvh:
    """Parse BVH text; raises ValueError with the line number on malformed input."""
    tokens = re.findall(r"[^\s{}]+|[{}]", text)
    pos = 0

    def take(expect: str | None = None) -> str:
        nonlocal pos
        if pos >= len(tokens):
            raise ValueError("BVH ended early" + (f", expected {expect!r}" if expect else ""))
        tok = tokens[pos]
        pos += 1
        if expect is not None and tok != expect:
            raise ValueError(f"BVH: expected {expect!r}, got {tok!r} (token {pos})")
        return tok

    def number() -> float:
        tok = take()
        try:
            return float(tok)
        except ValueError:
            raise ValueError(f"BVH: expected a number, got {tok!r} (token {pos})") from None

    names, parents, offsets, channels = [], [], [], []
    end_offsets: dict[int, list[float]] = {}
    take("HIERARCHY")
    if take() != "ROOT":
        raise ValueError("BVH: the hierarchy must start with ROOT")

    def joint(parent: int) -> None:
        j = len(names)
        names.append(take())
        parents.append(parent)
        take("{")
        take("OFFSET")
        offsets.append([number(), number(), number()])
        take("CHANNELS")
        n = int(number())
        ch = tuple(take() for _ in range(n))
        bad = [c for c in ch if c not in _CHANNELS]
        if bad:
            raise ValueError(f"BVH: unknown channel(s) {bad} on joint {names[j]!r}")
        channels.append(ch)
        while True:
            tok = take()
            if tok == "}":
                return
            if tok == "JOINT":
                joint(j)
            elif tok == "End":
                take("Site")
                take("{")
                take("OFFSET")
                end_offsets[j] = [number(), number(), number()]
                take("}")
            else:
                raise ValueError(f"BVH: unexpected {tok!r} in joint {names[j]!r}")

    joint(-1)
    take("MOTION")
    take("Frames:")
    n_frames = int(number())
    take("Frame")
    take("Time:")
    frame_time = number()
    if frame_time <= 0:
        raise ValueError(f"BVH: Frame Time must be positive, got {frame_time}")
    n_ch = sum(len(c) for c in channels)
    values = tokens[pos : pos + n_frames * n_ch]
    if len(values) < n_frames * n_ch:
        raise ValueError(
            f"BVH: {n_frames} frames of {n_ch} channels need {n_frames * n_ch} values, got {len(values)}"
        )
    try:
        motion = np.asarray(values, dtype=float).reshape(n_frames, n_ch)
    except ValueError:
        raise ValueError("BVH: non-numeric value in MOTION") from None
    J = len(names)
    end = np.zeros((J, 3))
    has_end = np.zeros(J, bool)
    for j, o in end_offsets.items():
        end[j] = o
        has_end[j] = True
    return _fold_translations(
        Bvh(
            tuple(names),
            np.asarray(parents),
            np.asarray(offsets, float),
            end,
            has_end,
            tuple(channels),
            frame_time,
            motion,
        )
    )


def _fold_translations(bvh: Bvh) -> Bvh:
    """Position channels below the root, as Unity/Maya exports write them on every joint.

    A root that does not move (all its channels constant, no rotation, e.g. Bandai Namco's
    ``joint_Root``, MotionBuilder's ``Reference``) above a single child with position channels
    is dropped: the child becomes the root and its position channels the root motion. Position
    channels of other joints replace their offsets by their mean (the local translation; a bone
    keeps its length in a rigid skeleton) and are otherwise ignored.
    """
    cols, c = [], 0
    for ch in bvh.channels:
        cols.append(list(range(c, c + len(ch))))
        c += len(ch)
    kids = bvh.children(0)
    root_still = bool(np.all(np.ptp(bvh.motion[:, cols[0]], axis=0) < 1e-9)) if cols[0] else True
    root_rot = [k for k, n in zip(cols[0], bvh.channels[0]) if n.endswith("rotation")]
    root_pos = [k for k, n in zip(cols[0], bvh.channels[0]) if n.endswith("position")]
    if (
        len(kids) == 1
        and root_still
        and (not root_rot or np.all(np.abs(bvh.motion[0, root_rot]) < 1e-9))
        and (not root_pos or np.all(np.abs(bvh.motion[0, root_pos]) < 1e-9))
        and np.allclose(bvh.offsets[0], 0.0)
        and any(n.endswith("position") for n in bvh.channels[kids[0]])
    ):
        keep = np.arange(1, len(bvh.names))
        offsets = bvh.offsets[keep].copy()
        offsets[0] = 0.0  # the child's position channels are its whole translation
        parents = np.where(bvh.parents[keep] > 0, bvh.parents[keep] - 1, -1)
        motion = bvh.motion[:, [k for j in keep for k in cols[j]]]
        bvh = Bvh(
            bvh.names[1:], parents, offsets, bvh.end_offsets[keep], bvh.has_end[keep],
            bvh.channels[1:], bvh.frame_time, motion,
        )  # fmt: skip
        cols = [[k - len(cols[0]) for k in cj] for cj in cols[1:]]
    offsets = bvh.offsets.copy()
    changed = False
    for j in range(1, len(bvh.names)):
        pos = {n[0]: k for k, n in zip(cols[j], bvh.channels[j]) if n.endswith("position")}
        if len(pos) == 3:
            offsets[j] = bvh.motion[:, [pos["X"], pos["Y"], pos["Z"]]].mean(axis=0)
            changed = True
    if not changed:
        return bvh
    return replace(bvh, offsets=offsets)


_AXIS = {"X": np.array([1.0, 0, 0]), "Y": np.array([0, 1.0, 0]), "Z": np.array([0, 0, 1.0])}


def local_rotations(bvh: Bvh) -> tuple[np.ndarray, np.ndarray]:
    """Per frame: the root position ``(F, 3)`` (file units, BVH axes) and every joint's local
    rotation ``q_parent_joint`` ``(F, J, 4)`` (BVH axes)."""
    F, J = bvh.n_frames, len(bvh.names)
    q = np.tile(quat.IDENTITY, (F, J, 1))
    root = np.zeros((F, 3))
    col = 0
    for j, ch in enumerate(bvh.channels):
        for c in ch:
            v = bvh.motion[:, col]
            col += 1
            if c.endswith("position"):
                if j == 0:
                    root[:, "XYZ".index(c[0])] = v
                continue
            q[:, j] = quat.mul(q[:, j], quat.from_axis_angle(_AXIS[c[0]], np.deg2rad(v)))
    return root, q


def forward_kinematics(bvh: Bvh, root_pos=None, q_local=None) -> tuple[np.ndarray, np.ndarray]:
    """World orientation ``q_bvh_joint (F, J, 4)`` and position ``p_bvh_joint (F, J, 3)`` (file
    units, BVH axes) of every joint; optional precomputed/edited ``root_pos`` and ``q_local``."""
    if root_pos is None or q_local is None:
        r, ql = local_rotations(bvh)
        root_pos = r if root_pos is None else root_pos
        q_local = ql if q_local is None else q_local
    F, J = q_local.shape[:2]
    qw = np.empty((F, J, 4))
    pw = np.empty((F, J, 3))
    for j in range(J):
        p = bvh.parents[j]
        if p < 0:
            qw[:, j] = q_local[:, j]
            pw[:, j] = root_pos + bvh.offsets[j]
        else:
            qw[:, j] = quat.mul(qw[:, p], q_local[:, j])
            pw[:, j] = pw[:, p] + quat.rotate(qw[:, p], bvh.offsets[j])
    return qw, pw


#: BVH axes -> ENU world: x_w = z_b, y_w = x_b, z_w = y_b (a cyclic permutation, det +1)
_R_ENU_BVH = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
Q_ENU_BVH = quat.from_matrix(_R_ENU_BVH)


def to_enu(q_bvh_x: np.ndarray, p_bvh: np.ndarray, unit_m: float) -> tuple[np.ndarray, np.ndarray]:
    """BVH-world orientations/positions to ENU: ``q_world_x = Q q_bvh_x Q^-1`` (so the rest pose
    is the identity) and ``p_world = unit_m * R p_bvh`` in metres."""
    q = quat.mul(quat.mul(Q_ENU_BVH, q_bvh_x), quat.conj(Q_ENU_BVH))
    return q, unit_m * (np.asarray(p_bvh) @ _R_ENU_BVH.T)


def _rest_positions(bvh: Bvh) -> np.ndarray:
    p = np.zeros((len(bvh.names), 3))
    for j, par in enumerate(bvh.parents):
        if par >= 0:
            p[j] = p[par] + bvh.offsets[j]
    return p


#: metres per file unit that BVH files use: metres, CMU's ASF-derived units (0.45 inch scale),
#: decimetres, inches, centimetres, millimetres
UNIT_CANDIDATES_M = (1.0, 0.0254 / 0.45, 0.1, 0.0254, 0.01, 0.001)
#: hip-to-ankle length of a 1.7 m adult (thigh + shank, Winter's 0.491 H), m
LEG_LENGTH_M = 0.491 * 1.7


def _chain_length(bvh: Bvh, top: int, bottom: int) -> float:
    """Sum of bone lengths from joint ``top`` down to ``bottom`` (file units, pose-free)."""
    n, j = 0.0, bottom
    while j != top and j >= 0:
        n += float(np.linalg.norm(bvh.offsets[j]))
        j = int(bvh.parents[j])
    return n


def guess_unit_m(bvh: Bvh) -> float:
    """Metres per file unit, from the skeleton's size.

    The mean hip-to-ankle length (the sum of the bone offsets from thigh to foot, so it holds
    whatever the rest pose is) against :data:`LEG_LENGTH_M`; when the legs cannot be mapped,
    the rest-pose height (head top to lowest joint) against 1.7 m. The candidate of
    :data:`UNIT_CANDIDATES_M` nearest on a log scale wins (neighbours differ by 2.2x or more,
    so children and tall adults get the same unit as a 1.7 m adult).
    """
    candidates = np.array(UNIT_CANDIDATES_M)
    try:
        m = segment_map(bvh).seg_joint
    except ValueError:
        m = None
    if m is not None:
        leg = np.mean([_chain_length(bvh, m[f"thigh_{s}"], m[f"foot_{s}"]) for s in "lr"])
        if leg > 0:
            return float(candidates[np.argmin(np.abs(np.log(leg * candidates / LEG_LENGTH_M)))])
    p = _rest_positions(bvh)
    ends = p + np.where(bvh.has_end[:, None], bvh.end_offsets, 0.0)
    allp = np.vstack([p, ends[bvh.has_end]])
    height = allp[:, 1].max() - allp[:, 1].min()
    if height <= 0:
        raise ValueError("cannot guess the BVH length unit: the rest pose has no height")
    return float(candidates[np.argmin(np.abs(np.log(height * candidates / 1.7)))])


def with_map(bvh: Bvh, mapping: dict) -> Bvh:
    """The same BVH with its segments named by ``mapping`` (imucap segment -> joint name, a
    ``--map`` file) instead of detected; raises ValueError naming a missing segment or joint."""
    segments_from_map(bvh, mapping)
    return replace(bvh, segment_map=dict(mapping))


def segment_map(bvh: Bvh) -> SegmentMap:
    """The :class:`fusion.simulation.bvh_names.SegmentMap` of a BVH: from its ``segment_map``
    if it has one, else detected; with the convention and one note per composition."""
    if bvh.segment_map is not None:
        return segments_from_map(bvh, bvh.segment_map)
    return detect_segments(bvh)


def map_segments(bvh: Bvh, mapping: dict | None = None) -> dict[str, int]:
    """Map imucap segment names to BVH joint indices (the joint whose rotation moves the segment).

    Without ``mapping``, detected from the hierarchy
    (:func:`fusion.simulation.bvh_names.detect_segments`: CMU, Daz/Poser, Unity/VRM, Mixamo,
    HumanIK, Rigify names); with it (imucap segment -> joint name, a ``--map`` file), checked
    by :func:`fusion.simulation.bvh_names.segments_from_map`. Raises ValueError naming the
    segments or joints that could not be found.
    """
    sm = segment_map(bvh) if mapping is None else segments_from_map(bvh, mapping)
    return dict(sm.seg_joint)


def segment_rest_corrections(bvh: Bvh, seg_joint: dict[str, int]) -> dict[str, np.ndarray]:
    """``q_joint_segment`` (wxyz, BVH axes) per segment, so that the segment's FLU frame is the
    N-pose one: for arm and finger segments whose rest-pose bone is not hanging down (a T-pose,
    more than 30 deg off), the minimal rotation from "down" to the rest bone direction; for the
    thighs and shanks the same whenever the bone is more than 1 deg off "down" (CMU's ASF-derived
    files splay the legs 20 deg in the zero pose: taken as the N-pose, the knee was no hinge about
    the segment's y axis, a wide stance read as adduction, and a body model with its legs along
    -z, as :func:`fusion.skeleton.body_model.build_body` has them, walked off); identity for the
    others (the feet keep the file's frame: flat in the zero pose).

    When all rotations zero is not a standing figure (Unity/Maya exports with the joint
    orients baked in), the body segments' frames come from the motion instead
    (:func:`fusion.simulation.bvh_frames.anatomical_corrections`)."""
    p = _rest_positions(bvh)
    out = {}
    if all(s in seg_joint for s in BODY_SEGMENTS) and not zero_pose_is_standard(p, seg_joint):
        qw, pw = forward_kinematics(bvh)
        out = anatomical_corrections(qw, pw, bvh.parents, seg_joint)
    down = np.array([0.0, -1.0, 0.0])  # BVH axes
    for seg, j in seg_joint.items():
        if seg in out:
            continue
        q = quat.IDENTITY.copy()
        if seg.startswith(("upper_arm", "forearm", "hand")) or seg[:-2] in [
            f"{f}{k}" for f in FINGERS for k in (1, 2, 3)
        ]:
            d = _bone_direction(bvh, p, j)
            if d is not None and np.degrees(np.arccos(np.clip(d @ down, -1, 1))) > 30.0:
                q = quat.from_two_vectors(down, d)
        elif seg.startswith(("thigh", "shank")):  # the N-pose's legs hang straight down
            d = _bone_direction(bvh, p, j)
            if d is not None and np.degrees(np.arccos(np.clip(d @ down, -1, 1))) > 1.0:
                q = quat.from_two_vectors(down, d)
        out[seg] = q
    return out


def _bone_offset(bvh: Bvh, p: np.ndarray, j: int) -> np.ndarray | None:
    """Vector (rest pose, file units, BVH axes) from joint ``j`` to its first child (or end site)
    at a non-zero distance, following zero-length joints; None if there is none."""
    frontier = [j]
    while frontier:
        k = frontier.pop(0)
        for c in bvh.children(k):
            v = p[c] - p[j]
            if np.linalg.norm(v) > 1e-6:
                return v
            frontier.append(c)
        if bvh.has_end[k]:
            v = p[k] + bvh.end_offsets[k] - p[j]
            if np.linalg.norm(v) > 1e-6:
                return v
    return None


def _bone_direction(bvh: Bvh, p: np.ndarray, j: int) -> np.ndarray | None:
    """Unit direction of :func:`_bone_offset` (None if there is no bone)."""
    v = _bone_offset(bvh, p, j)
    return None if v is None else v / np.linalg.norm(v)


def bone_vector(bvh: Bvh, j: int) -> np.ndarray:
    """Rest-pose vector (file units, BVH axes) from joint ``j`` to its distal end (zeros if none)."""
    v = _bone_offset(bvh, _rest_positions(bvh), j)
    return np.zeros(3) if v is None else v
