"""What the 3D view shows of each figure (actor): its body (:class:`FigureBody`: its own skeleton,
the instance layout and the feet's sole points), its last drawn pose, where its instances are, its
feet's contact markers and its root's trail on the floor; and the figures stacked for viser's
batched handles (every figure's instances, figure after figure).

Feet never go below the floor: :meth:`FigureBody.floor_lift` is how far a pose must be raised so
that its lowest sole point (heel, ball or toe; the feet's ends without those sites) is on the
floor (0 when it is above: a jump stays a jump).

Frames and units: world ENU, z up, metres; quaternions ``wxyz``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from backend.viewer import geometry as geo
from fusion.math import quaternion as qt
from fusion.skeleton.body_model import Skeleton
from fusion.skeleton.kinematics import forward_kinematics
from fusion.skeleton.segments import SIDES

__all__ = [
    "FigureBody",
    "Figure",
    "placed_all",
    "stacked_pose",
    "trail_segments",
    "stacked_contacts",
    "checked_pose",
    "CONTACT_RADIUS_M",
]

#: radius of a foot's contact marker on the floor, m
CONTACT_RADIUS_M = 0.07
_CONTACT_THICKNESS_M = 0.008
_HIDDEN = 1e-5  # the scale of a marker not shown (viser's batched meshes keep a fixed count)


@dataclass(frozen=True, eq=False)
class FigureBody:
    """What a figure is drawn with: its skeleton, the instance layout and the FK of it, and
    the feet's sole points (heel, ball, toe sites; their segment, their offset in its frame m,
    their side ``"l"``/``"r"``)."""

    skeleton: Skeleton
    layout: geo.Layout
    fk: geo.FastFK
    sole_segment: np.ndarray
    sole_offset: np.ndarray
    sole_side: tuple[str, ...]

    @classmethod
    def of(cls, skeleton: Skeleton) -> FigureBody:
        seg, off, side = [], [], []
        for s in skeleton.sites:
            kind, _, sd = s.name.rpartition("_")
            if kind in ("heel", "ball", "toe") and s.segment == f"foot_{sd}":
                seg.append(skeleton.index(s.segment)), off.append(s.p_segment), side.append(sd)
        if not seg:  # no sole sites: the feet's ends
            for sd in SIDES:
                if f"foot_{sd}" in skeleton:
                    i = skeleton.index(f"foot_{sd}")
                    seg.append(i), off.append(skeleton.p_segment_end[i]), side.append(sd)
        return cls(skeleton, geo.layout_for(skeleton), geo.FastFK(skeleton),
                   np.array(seg, dtype=np.int64), np.array(off, dtype=float).reshape(-1, 3), tuple(side))  # fmt: skip

    def rest_pose(self, floor_z_m: float) -> tuple[np.ndarray, np.ndarray]:
        """The N-pose facing +x, standing on the floor at the origin: ``q (S, 4)``, joints ``(S, 3)`` m."""
        sk = self.skeleton
        q = np.tile(qt.IDENTITY, (len(sk.segments), 1))
        pose = forward_kinematics(sk, q)
        low = pose.sites[:, 2].min() if len(sk.sites) else pose.ends[:, 2].min()
        return q, forward_kinematics(sk, q, [0.0, 0.0, floor_z_m - low]).joints

    def sole_points(self, q_world_segment: np.ndarray, p_world_joint: np.ndarray) -> np.ndarray:
        """The sole points in the world ``(M, 3)``, m, for a pose (``(S, 4)``, ``(S, 3)``)."""
        i = self.sole_segment
        return p_world_joint[i] + qt.rotate(q_world_segment[i], self.sole_offset)

    @staticmethod
    def floor_lift(soles: np.ndarray, floor_z_m: float) -> float:
        """How far (m, >= 0) a pose must go up for its lowest sole point (``soles (M, 3)``, world
        m, from :meth:`sole_points`) to be on the floor; 0 without sole points."""
        return max(0.0, floor_z_m - float(soles[:, 2].min())) if len(soles) else 0.0

    def contacts(self, soles: np.ndarray, stance: tuple[str, ...], floor_z_m: float):
        """The contact markers of both feet for the sole points ``soles`` (:meth:`sole_points`):
        positions ``(2, 3)`` (left, right: on the floor under the middle of the foot's sole
        points; the others at the origin) and scales ``(2, 3)`` (flat discs under the feet in
        ``stance``, too small to see under the others), float32."""
        pos = np.zeros((2, 3))
        scale = np.full((2, 3), _HIDDEN)
        for k, sd in enumerate(SIDES):
            rows = [j for j, x in enumerate(self.sole_side) if x == sd]
            if rows and sd in stance:  # a hidden marker stays at the origin (nothing to send)
                pos[k, :2] = soles[rows, :2].mean(axis=0)
                scale[k] = (CONTACT_RADIUS_M, CONTACT_RADIUS_M, _CONTACT_THICKNESS_M)
        pos[:, 2] = floor_z_m + 0.5 * _CONTACT_THICKNESS_M
        return pos.astype(np.float32), scale.astype(np.float32)


@dataclass
class Figure:
    """One figure of the scene.

    Attributes
    ----------
    q : (S, 4) array
        Its segments' orientations, wxyz, as last drawn.
    joints : (S, 3) array
        Its joints, world m, as last drawn.
    placed : backend.viewer.geometry.Placed
        Its instances (:func:`backend.viewer.geometry.place`).
    body : FigureBody
        What it is drawn with.
    trail : (T, 3) array
        Its root's trail on the floor, world m, oldest first.
    contact_pos, contact_scale : (2, 3) float32 arrays
        Its feet's contact markers (:meth:`FigureBody.contacts`).
    """

    q: np.ndarray
    joints: np.ndarray
    placed: geo.Placed
    body: FigureBody
    trail: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    contact_pos: np.ndarray = field(default_factory=lambda: np.zeros((2, 3), np.float32))
    contact_scale: np.ndarray = field(default_factory=lambda: np.full((2, 3), _HIDDEN, np.float32))

    @classmethod
    def at_rest(cls, body: FigureBody, floor_z_m: float, anchor, stage_q, stage: bool) -> Figure:
        """A figure of ``body`` in the N-pose at the origin (``anchor``, ``stage_q``, ``stage``: the
        hand stage, as :func:`backend.viewer.geometry.place` takes them)."""
        q, joints = body.rest_pose(floor_z_m)
        return cls(q, joints, geo.place(body.layout, q, joints, anchor, stage_q, stage=stage), body)

    def use_body(self, body: FigureBody, anchor, stage_q, stage: bool) -> None:
        """Draw the figure with ``body`` from now on, in its last pose (the root kept)."""
        self.body = body
        self.joints = body.fk.joints(self.q, self.joints[body.fk.root])
        self.placed = geo.place(body.layout, self.q, self.joints, anchor, stage_q, stage=stage)

    def show(
        self, q, joints, stance: tuple[str, ...], floor_z_m: float, anchor, stage_q, stage: bool
    ) -> None:
        """Take a pose (``q (S, 4)``, ``joints (S, 3)`` world m): raised onto the floor if a sole
        point is below it, the contact markers under the feet in ``stance``, the instances placed."""
        self.q = q
        soles = self.body.sole_points(q, joints)
        self.joints = joints + [0.0, 0.0, self.body.floor_lift(soles, floor_z_m)]
        self.contact_pos, self.contact_scale = self.body.contacts(soles, stance, floor_z_m)
        self.placed = geo.place(self.body.layout, q, self.joints, anchor, stage_q, stage=stage)

    def add_trail_point(self, root: np.ndarray, floor_z_m: float, step_m: float, max_points: int) -> bool:
        """A new trail point under ``root`` (just above the floor at ``floor_z_m``) when the root
        moved at least ``step_m`` horizontally since the last one; the trail keeps its last
        ``max_points``. True if a point was added."""
        p = np.array([root[0], root[1], floor_z_m + 0.003])
        if len(self.trail) and np.linalg.norm(p[:2] - self.trail[-1, :2]) < step_m:
            return False
        self.trail = np.vstack([self.trail, p])[-max_points:]
        return True


def checked_pose(n_segments: int, q_world_segment, p_world_joint=None, p_world_root=None):
    """A published pose as copies: ``(q (S, 4) normalised, joints (S, 3) or None, root (3,) or
    None)``; None if it holds NaN, infinite values or a zero quaternion; ``ValueError`` for a
    wrong shape."""
    S = n_segments
    q = np.array(q_world_segment, dtype=float)
    if q.shape != (S, 4):
        raise ValueError(f"q_world_segment must have shape ({S}, 4), got {q.shape}")
    joints = root = None
    if p_world_joint is not None:
        joints = np.array(p_world_joint, dtype=float)
        if joints.shape != (S, 3):
            raise ValueError(f"p_world_joint must have shape ({S}, 3), got {joints.shape}")
    if p_world_root is not None:
        root = np.array(p_world_root, dtype=float).reshape(-1)
        if root.shape != (3,):
            raise ValueError(f"p_world_root must have 3 values, got shape {np.shape(p_world_root)}")
    n = np.linalg.norm(q, axis=-1, keepdims=True)
    finite = all(x is None or np.all(np.isfinite(x)) for x in (q, joints, root))
    if not (finite and np.all(n > 1e-9)):
        return None
    return q / n, joints, root


def placed_all(figures: list[Figure]) -> geo.Placed:
    """Every figure's body instances, figure after figure; the hand stage of figure 0."""
    if len(figures) == 1:
        return figures[0].placed
    body = ("bone_wxyz", "bone_pos", "ball_pos", "palm_wxyz", "palm_pos")
    return dataclasses.replace(
        figures[0].placed, **{k: np.concatenate([getattr(f.placed, k) for f in figures]) for k in body}
    )


def stacked_contacts(figures: list[Figure]) -> tuple[np.ndarray, np.ndarray]:
    """Every figure's contact markers: positions and scales ``(F * 2, 3)``, figure after figure."""
    return np.concatenate([f.contact_pos for f in figures]), np.concatenate(
        [f.contact_scale for f in figures]
    )


def stacked_pose(figures: list[Figure]) -> tuple[np.ndarray, np.ndarray]:
    """Every figure's orientations ``(F * S, 4)`` and joints ``(F * S, 3)``, figure after figure."""
    return np.concatenate([f.q for f in figures]), np.concatenate([f.joints for f in figures])


def trail_segments(figures: list[Figure]) -> np.ndarray:
    """Every figure's trail as line segments ``(M, 2, 3)`` float32, figure after figure."""
    segs = [np.stack([f.trail[:-1], f.trail[1:]], axis=1) for f in figures if len(f.trail) >= 2]
    return np.concatenate(segs).astype(np.float32) if segs else np.zeros((0, 2, 3), np.float32)
