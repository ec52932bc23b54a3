"""What the 3D view draws, as arrays: glyph meshes and the instance layout of a skeleton.

Pure numpy, no viser: :func:`layout_for` turns a :class:`fusion.skeleton.body_model.Skeleton` into
instance tables (one row per bone, joint ball and palm plate), and :func:`place` turns one
pose into the instances' world transforms. :mod:`backend.viewer.scene` hands those
arrays to viser's batched handles.

Frames and units: world ENU, z up, metres; quaternions ``wxyz``. Every glyph mesh lives in
its own unit frame:

- bone: a prism with pointed ends along +z from 0 to 1, radius 1; scaled per instance by
  ``(radius, radius, length)``;
- ball: a unit icosphere; scaled by the joint radius;
- plate: a unit cube centred at the origin; scaled by the palm's ``(x, y, z)`` extents.

Bones: one per segment from its origin (proximal joint) to its distal end, plus connectors
where a child's joint is not at its parent's end (hips, clavicles): from the parent's origin
or end, whichever is nearer the child's joint. A hand segment that has fingers draws a palm
plate instead of a bone, and its fingers get no connectors.

Hand stage: the hand view shows both hands in their palm frames, side by side, at a fixed
place of the scene away from the body, so fingers can be watched however the actor moves;
the wrist's own motion is seen in the body view. Stage frame: the hands face a viewer on
the +x side, palms towards the viewer, fingers up (+z), the left hand on +y.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fusion.math import quaternion as qt
from fusion.skeleton.body_model import Skeleton
from fusion.skeleton.segments import HAND_SEGMENTS, SIDES

__all__ = [
    "bone_mesh",
    "ball_mesh",
    "plate_mesh",
    "SideColours",
    "Layout",
    "Placed",
    "layout_for",
    "place",
    "stage_anchor",
    "stage_rotations",
    "STAGE_Q_HAND",
    "is_finger",
    "FastFK",
]

_Z = np.array([0.0, 0.0, 1.0])
_FINGER_SEGMENTS = frozenset(HAND_SEGMENTS)


def bone_mesh(sides: int = 8) -> tuple[np.ndarray, np.ndarray]:
    """A bone along +z from 0 to 1: a ``sides``-gon prism of radius 1 between z = 0.12 and
    0.88 with pointed ends (reads as a limb or a phalanx). ``vertices (2 sides + 2, 3)``,
    ``faces (4 sides, 3)``, outward and counter-clockwise."""
    a = 2 * np.pi * np.arange(sides) / sides
    ring = np.stack([np.cos(a), np.sin(a)], -1)
    lo = np.concatenate([ring, np.full((sides, 1), 0.12)], -1)
    hi = np.concatenate([ring, np.full((sides, 1), 0.88)], -1)
    v = np.concatenate([[[0.0, 0.0, 0.0]], lo, hi, [[0.0, 0.0, 1.0]]])
    f = []
    for k in range(sides):
        a0, a1 = 1 + k, 1 + (k + 1) % sides
        b0, b1 = a0 + sides, a1 + sides
        f += [[0, a1, a0], [a0, a1, b1], [a0, b1, b0], [2 * sides + 1, b0, b1]]
    return v, np.array(f)


def ball_mesh(subdivisions: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Unit icosphere: ``vertices (V, 3)``, ``faces (F, 3)`` (42 / 80 for one subdivision)."""
    t = (1.0 + 5.0**0.5) / 2.0
    v = [[-1, t, 0], [1, t, 0], [-1, -t, 0], [1, -t, 0], [0, -1, t], [0, 1, t],
         [0, -1, -t], [0, 1, -t], [t, 0, -1], [t, 0, 1], [-t, 0, -1], [-t, 0, 1]]  # fmt: skip
    f = [[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9], [5, 11, 4],
         [11, 10, 2], [10, 7, 6], [7, 1, 8], [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8],
         [3, 8, 9], [4, 9, 5], [2, 4, 11], [6, 2, 10], [8, 6, 7], [9, 8, 1]]  # fmt: skip
    verts = [np.array(p, dtype=float) / np.linalg.norm(p) for p in v]
    faces = [tuple(x) for x in f]
    for _ in range(subdivisions):
        cache: dict[tuple[int, int], int] = {}

        def mid(a: int, b: int, cache: dict[tuple[int, int], int] = cache) -> int:
            key = (min(a, b), max(a, b))
            if key not in cache:
                m = verts[a] + verts[b]
                verts.append(m / np.linalg.norm(m))
                cache[key] = len(verts) - 1
            return cache[key]

        new = []
        for a, b, c in faces:
            ab, bc, ca = mid(a, b), mid(b, c), mid(c, a)
            new += [(a, ab, ca), (b, bc, ab), (c, ca, bc), (ab, bc, ca)]
        faces = new
    return np.array(verts), np.array(faces)


def plate_mesh() -> tuple[np.ndarray, np.ndarray]:
    """Unit cube centred at the origin: ``vertices (8, 3)``, ``faces (12, 3)`` (outward)."""
    v = np.array([[x, y, z] for x in (-0.5, 0.5) for y in (-0.5, 0.5) for z in (-0.5, 0.5)])
    f = np.array(
        [
            [0, 1, 3],
            [0, 3, 2],
            [4, 6, 7],
            [4, 7, 5],
            [0, 4, 5],
            [0, 5, 1],
            [2, 3, 7],
            [2, 7, 6],
            [0, 2, 6],
            [0, 6, 4],
            [1, 5, 7],
            [1, 7, 3],
        ]  # fmt: skip
    )
    return v, f


@dataclass(frozen=True)
class SideColours:
    """RGB 0..255 of the glyphs: left side, right side, the midline, joints, palms."""

    left: tuple[int, int, int] = (52, 120, 246)
    right: tuple[int, int, int] = (246, 120, 40)
    centre: tuple[int, int, int] = (60, 190, 120)
    joint: tuple[int, int, int] = (235, 235, 240)
    palm_left: tuple[int, int, int] = (120, 165, 250)
    palm_right: tuple[int, int, int] = (250, 170, 120)


def _side(name: str) -> str | None:
    if name.endswith("_l"):
        return "l"
    if name.endswith("_r"):
        return "r"
    return None


def is_finger(name: str) -> bool:
    """True for a phalanx (:data:`fusion.skeleton.segments.HAND_SEGMENTS`)."""
    return name in _FINGER_SEGMENTS


#: stage orientation of each hand frame: palm normal -> +x (towards the viewer), fingers -> +z
STAGE_Q_HAND = {
    # left hand: palm faces -y_hand, fingers -z_hand; map -y -> +x, -z -> +z
    "l": qt.from_matrix(np.array([[0.0, -1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])),
    # right hand: palm faces +y_hand; map +y -> +x, -z -> +z
    "r": qt.from_matrix(np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])),
}


@dataclass(frozen=True, eq=False)
class Layout:
    """Instance tables of one skeleton (see the module docstring). ``B`` bones, ``K`` balls,
    ``P`` palms; ``S`` segments.

    bone_segment (B,) int: segment whose frame carries the bone
    bone_start (B, 3): start point in that segment's frame, m
    bone_q (B, 4): ``q_segment_bone`` (the bone's +z along the bone)
    bone_scale (B, 3): ``(width, width, length)``, m
    bone_colour (B, 3) uint8
    bone_is_connector (B,) bool: a connector (hip, clavicle), not a segment's own bone
    ball_segment (K,) int, ball_offset (K, 3): ball at ``joint[seg] + R(seg) offset``, m
    ball_radius (K,), ball_colour (K, 3) uint8
    palm_segment (P,) int, palm_centre (P, 3) m in the hand frame, palm_scale (P, 3) m,
    palm_colour (P, 3) uint8, palm_side (P,) "l"/"r"
    hand_bones (Bh,) int, hand_balls (Kh,) int: the bone and ball rows shown on the hand stage
    hand_root_of_bone (Bh,) int, hand_root_of_ball (Kh,) int: the hand segment of each row
    hand_segments: {side: hand segment index} of the hands that have fingers (the stage)
    """

    n_segments: int
    bone_segment: np.ndarray
    bone_start: np.ndarray
    bone_q: np.ndarray
    bone_scale: np.ndarray
    bone_colour: np.ndarray
    bone_is_connector: np.ndarray
    ball_segment: np.ndarray
    ball_offset: np.ndarray
    ball_radius: np.ndarray
    ball_colour: np.ndarray
    palm_segment: np.ndarray
    palm_centre: np.ndarray
    palm_scale: np.ndarray
    palm_colour: np.ndarray
    palm_side: tuple[str, ...]
    hand_bones: np.ndarray
    hand_balls: np.ndarray
    hand_root_of_bone: np.ndarray
    hand_root_of_ball: np.ndarray
    hand_segments: dict

    @property
    def has_fingers(self) -> bool:
        return len(self.palm_segment) > 0


def _bone_width(length: float, finger: bool) -> float:
    if finger:
        return float(np.clip(0.2 * length, 0.0045, 0.0065))
    return float(np.clip(0.1 * length, 0.012, 0.032))


def layout_for(skeleton: Skeleton, colours: SideColours = SideColours()) -> Layout:
    """Instance tables for drawing ``skeleton`` (see :class:`Layout`)."""
    segs = skeleton.segments
    S = len(segs)
    col = {"l": colours.left, "r": colours.right, None: colours.centre}
    has_fingers = {s: any(is_finger(c) for c in skeleton.children(f"hand_{s}"))
                   for s in SIDES if f"hand_{s}" in skeleton}  # fmt: skip
    b_seg, b_start, b_q, b_scale, b_col, b_conn = [], [], [], [], [], []
    k_seg, k_off, k_rad, k_col = [], [], [], []

    def add_bone(seg: int, start, vec, finger: bool, colour, connector: bool = False):
        length = float(np.linalg.norm(vec))
        if length < 1e-4:
            return
        b_conn.append(connector)
        w = _bone_width(length, finger)
        b_seg.append(seg)
        b_start.append(np.asarray(start, dtype=float))
        b_q.append(qt.from_two_vectors(_Z, np.asarray(vec, dtype=float)))
        b_scale.append((w, w, length))
        b_col.append(colour)

    for i, name in enumerate(segs):
        side = _side(name)
        finger = is_finger(name)
        end = skeleton.p_segment_end[i]
        is_palm = name.startswith("hand_") and has_fingers.get(side, False)
        if not is_palm:
            add_bone(i, np.zeros(3), end, finger, col[side])
        p = skeleton.parent_index[i]
        if p >= 0 and not finger:
            pj = skeleton.p_parent_joint[i]
            p_end = skeleton.p_segment_end[p]
            start = p_end if np.linalg.norm(pj - p_end) < np.linalg.norm(pj) else np.zeros(3)
            if np.linalg.norm(pj - start) > 1e-3:
                add_bone(int(p), start, pj - start, False, col[side], connector=True)
        # balls: every segment's proximal joint; leaf ends too
        length = float(np.linalg.norm(end))
        r_ball = (0.8 if finger else 0.9) * _bone_width(max(length, 0.02), finger)
        if finger:
            r_ball = max(r_ball, 0.0045)
        k_seg.append(i)
        k_off.append(np.zeros(3))
        k_rad.append(r_ball)
        k_col.append(colours.joint)
        if not skeleton.children(name) and length > 1e-4:
            k_seg.append(i)
            k_off.append(end.copy())
            k_rad.append(0.8 * r_ball)
            k_col.append(colours.joint)

    palm_seg, palm_c, palm_s, palm_col, palm_side = [], [], [], [], []
    for s, yes in has_fingers.items():
        if not yes:
            continue
        h = skeleton.index(f"hand_{s}")
        bases = np.array([skeleton.p_parent_joint[skeleton.index(c)]
                          for c in skeleton.children(f"hand_{s}") if not c.startswith("thumb")])  # fmt: skip
        if len(bases) == 0:
            continue
        lo = np.minimum(bases.min(axis=0), 0.0)
        hi = np.maximum(bases.max(axis=0), 0.0)
        width = max(hi[0] - lo[0], 0.02) * 1.15
        length = max(hi[2] - lo[2], 0.02)
        thick = 0.3 * width
        palm_seg.append(h)
        palm_c.append(np.array([0.5 * (lo[0] + hi[0]), 0.0, 0.5 * (lo[2] + hi[2])]))
        palm_s.append((width, thick, length))
        palm_col.append(colours.palm_left if s == "l" else colours.palm_right)
        palm_side.append(s)

    # rows of the hand stage: the hand segment's descendants (and its own ball)
    hand_segments = {}
    for s, yes in has_fingers.items():
        if not yes:
            continue
        h = skeleton.index(f"hand_{s}")
        members = {h}
        for j in range(S):
            if skeleton.parent_index[j] in members:
                members.add(j)
        hand_segments[s] = (h, members)
    hb, hbr, hk, hkr = [], [], [], []
    for h, members in hand_segments.values():
        for r, seg in enumerate(b_seg):
            if seg in members:
                hb.append(r)
                hbr.append(h)
        for r, seg in enumerate(k_seg):
            if seg in members:
                hk.append(r)
                hkr.append(h)

    def arr(x, shape, dtype=float):
        return np.array(x, dtype=dtype).reshape(shape)

    return Layout(
        n_segments=S,
        bone_segment=arr(b_seg, (-1,), int),
        bone_start=arr(b_start, (-1, 3)),
        bone_q=arr(b_q, (-1, 4)),
        bone_scale=arr(b_scale, (-1, 3)),
        bone_colour=arr(b_col, (-1, 3), np.uint8),
        bone_is_connector=arr(b_conn, (-1,), bool),
        ball_segment=arr(k_seg, (-1,), int),
        ball_offset=arr(k_off, (-1, 3)),
        ball_radius=arr(k_rad, (-1,)),
        ball_colour=arr(k_col, (-1, 3), np.uint8),
        palm_segment=arr(palm_seg, (-1,), int),
        palm_centre=arr(palm_c, (-1, 3)),
        palm_scale=arr(palm_s, (-1, 3)),
        palm_colour=arr(palm_col, (-1, 3), np.uint8),
        palm_side=tuple(palm_side),
        hand_bones=arr(hb, (-1,), int),
        hand_balls=arr(hk, (-1,), int),
        hand_root_of_bone=arr(hbr, (-1,), int),
        hand_root_of_ball=arr(hkr, (-1,), int),
        hand_segments={s: h for s, (h, _) in hand_segments.items()},
    )


@dataclass(frozen=True)
class Placed:
    """World transforms of every instance for one pose (m, wxyz; float32 for viser).

    ``bone_wxyz (B, 4)``, ``bone_pos (B, 3)``, ``ball_pos (K, 3)``, ``palm_wxyz (P, 4)``,
    ``palm_pos (P, 3)``; the hand stage: ``stage_bone_wxyz``, ``stage_bone_pos``,
    ``stage_ball_pos``, ``stage_palm_wxyz``, ``stage_palm_pos``.
    """

    bone_wxyz: np.ndarray
    bone_pos: np.ndarray
    ball_pos: np.ndarray
    palm_wxyz: np.ndarray
    palm_pos: np.ndarray
    stage_bone_wxyz: np.ndarray
    stage_bone_pos: np.ndarray
    stage_ball_pos: np.ndarray
    stage_palm_wxyz: np.ndarray
    stage_palm_pos: np.ndarray


def stage_anchor(layout: Layout, stage_origin, spacing_m: float) -> dict[int, np.ndarray]:
    """Where each hand's wrist sits on the stage, by hand segment index: left on +y."""
    o = np.asarray(stage_origin, dtype=float)
    out = {}
    for s, h in layout.hand_segments.items():
        out[h] = o + np.array([0.0, spacing_m if s == "l" else -spacing_m, 0.0])
    return out


def stage_rotations(layout: Layout) -> dict[int, np.ndarray]:
    """``q_stage_hand`` of each hand segment index (see :data:`STAGE_Q_HAND`)."""
    return {h: STAGE_Q_HAND[s] for s, h in layout.hand_segments.items()}


def place(
    layout: Layout,
    q_world_segment: np.ndarray,
    p_world_joint: np.ndarray,
    stage_anchor_by_hand: dict[int, np.ndarray],
    stage_q_by_hand: dict[int, np.ndarray],
    stage: bool = True,
) -> Placed:
    """World transforms of all instances for one pose.

    Parameters
    ----------
    q_world_segment : (S, 4) array, unit quaternions (wxyz)
    p_world_joint : (S, 3) array, each segment's origin in the world, m
    stage_anchor_by_hand, stage_q_by_hand : from :func:`stage_anchor` / :func:`stage_rotations`
    stage : bool
        Place the hand stage too (default); False leaves its arrays empty (a figure whose
        hands the stage does not show).
    """
    q = q_world_segment
    pj = p_world_joint
    qs = q[layout.bone_segment]
    bone_wxyz = qt.mul(qs, layout.bone_q)
    bone_pos = pj[layout.bone_segment] + qt.rotate(qs, layout.bone_start)
    ball_pos = pj[layout.ball_segment] + qt.rotate(q[layout.ball_segment], layout.ball_offset)
    qp = q[layout.palm_segment]
    palm_wxyz = qp
    palm_pos = pj[layout.palm_segment] + qt.rotate(qp, layout.palm_centre)

    # hand stage: T_stage_world = anchor * q_stage_hand * conj(q_world_hand), about the wrist
    if stage and len(layout.hand_segments):
        hands = np.array(sorted(stage_q_by_hand))
        q_rel = {h: qt.mul(stage_q_by_hand[h], qt.conj(q[h])) for h in hands}

        def to_stage(rows_root, p_world, wxyz=None):
            q_r = np.stack([q_rel[h] for h in rows_root]) if len(rows_root) else np.zeros((0, 4))
            anchor = (
                np.stack([stage_anchor_by_hand[h] for h in rows_root]) if len(rows_root) else np.zeros((0, 3))
            )
            wrist = pj[rows_root] if len(rows_root) else np.zeros((0, 3))
            p = anchor + qt.rotate(q_r, p_world - wrist)
            return p, (qt.mul(q_r, wxyz) if wxyz is not None else None)

        sb_pos, sb_wxyz = to_stage(layout.hand_root_of_bone, bone_pos[layout.hand_bones],
                                   bone_wxyz[layout.hand_bones])  # fmt: skip
        sk_pos, _ = to_stage(layout.hand_root_of_ball, ball_pos[layout.hand_balls])
        sp_pos, sp_wxyz = to_stage(layout.palm_segment, palm_pos, palm_wxyz)
    else:
        sb_pos = sk_pos = sp_pos = np.zeros((0, 3))
        sb_wxyz = sp_wxyz = np.zeros((0, 4))
    f = np.float32
    return Placed(
        bone_wxyz=bone_wxyz.astype(f), bone_pos=bone_pos.astype(f), ball_pos=ball_pos.astype(f),
        palm_wxyz=palm_wxyz.astype(f), palm_pos=palm_pos.astype(f),
        stage_bone_wxyz=sb_wxyz.astype(f), stage_bone_pos=sb_pos.astype(f),
        stage_ball_pos=sk_pos.astype(f), stage_palm_wxyz=sp_wxyz.astype(f),
        stage_palm_pos=sp_pos.astype(f),
    )  # fmt: skip


class FastFK:
    """Joint positions of a skeleton, vectorised over the tree's depth levels.

    Gives the same result as :func:`fusion.skeleton.kinematics.forward_kinematics` (its ``joints``)
    for one pose, with one batched rotation per level of the tree instead of one per
    segment (about 7 times faster for the 45-segment body with hands).
    """

    def __init__(self, skeleton: Skeleton):
        parent = skeleton.parent_index
        depth = np.zeros(len(parent), int)
        for i, p in enumerate(parent):  # parents come before children
            depth[i] = 0 if p < 0 else depth[p] + 1
        self.root = int(np.flatnonzero(parent < 0)[0])
        self.levels = [np.flatnonzero(depth == d) for d in range(1, int(depth.max()) + 1)]
        self.parent = parent
        self.offset = skeleton.p_parent_joint

    def joints(self, q_world_segment: np.ndarray, p_world_root) -> np.ndarray:
        """``(S, 3)`` origins (m, world) from ``q_world_segment (S, 4)`` and the root ``(3,)``."""
        out = np.empty((len(self.parent), 3))
        out[self.root] = p_world_root
        for idx in self.levels:
            par = self.parent[idx]
            out[idx] = out[par] + qt.rotate(q_world_segment[par], self.offset[idx])
        return out
