"""Coupled joints: the neck and the clavicles, which no node measures, moved by the segments next to them.

The body model (:func:`fusion.skeleton.body_model.build_body`) has one chest segment from the lumbar
joint to the base of the neck, the shoulder joints fixed on it, and one head segment from the base
of the neck to the vertex. A real neck bends with the head and a real shoulder girdle rises when
the arm is raised above the horizontal (the scapulohumeral rhythm). :func:`coupled_skeleton` adds
three segments to a body skeleton:

- ``neck`` (parent ``chest``, the head's new parent): the first ``neck_length_fraction`` of the
  head segment; its orientation is ``neck_fraction`` of the way from the chest's to the head's
  (``slerp``: 0.5, halfway);
- ``clavicle_l`` and ``clavicle_r`` (parent ``chest``, each upper arm's new parent): from a point
  ``clavicle_from_middle`` of the way from the chest's midline to the shoulder joint, out to the
  shoulder joint; each rises, about the chest's forward (x) axis, by ``clavicle_elevation_fraction``
  of its upper arm's elevation above the chest's horizontal plane (0 while the arm is below it),
  at most ``clavicle_max_elevation_rad``.

:func:`coupled_orientations` fills their orientations from a pose of the body's segments, so
:func:`fusion.skeleton.kinematics.forward_kinematics` of the coupled skeleton places the raised
shoulders and the bent neck; :func:`coupled_pose` does both. The rules themselves are
:func:`neck_orientation`, :func:`clavicle_orientation` (with :func:`clavicle_elevation`) and
:func:`clavicle_points` (where a clavicle starts and where it puts the shoulder), the one
implementation the 3D view, the BVH export's extra joints and the VMC stream's Neck and
Shoulder bones share. In the N-pose (arms hanging) and the
T-pose (arms horizontal) every coupled joint is the chest's orientation and every point is where
the plain body puts it.

Frames and units: segment frames FLU in the N-pose, world ENU; quaternions ``wxyz``; m, rad.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fusion.math import quaternion as qt
from fusion.skeleton.body_model import Site, Skeleton
from fusion.skeleton.kinematics import Pose, forward_kinematics
from fusion.skeleton.segments import SIDES

__all__ = [
    "CoupledJointParams",
    "COUPLED_SEGMENTS",
    "coupled_skeleton",
    "coupled_orientations",
    "coupled_pose",
    "neck_orientation",
    "clavicle_elevation",
    "clavicle_orientation",
    "clavicle_start",
    "clavicle_points",
]

#: the segments :func:`coupled_skeleton` adds
COUPLED_SEGMENTS = ("neck", "clavicle_l", "clavicle_r")

_NEEDS = ("chest", "head", "upper_arm_l", "upper_arm_r")


@dataclass(frozen=True)
class CoupledJointParams:
    """How the coupled joints follow their neighbours (see the module docstring).

    Attributes
    ----------
    neck_fraction : float
        The neck's orientation this far from the chest's (0) to the head's (1): 0.5.
    neck_length_fraction : float
        The neck's length as a fraction of the head segment (base of the neck to the vertex): 0.25
        (where the BVH export's Head bone starts, ``backend.export.bvh_rig.HEAD_ALONG``).
    clavicle_from_middle : float
        The clavicle starts this fraction of the shoulder joint's lateral distance from the chest's
        midline: 0.2 (as the BVH export's clavicles).
    clavicle_elevation_fraction : float
        The clavicle rises by this fraction of its upper arm's elevation above the horizontal:
        0.3 (about a third of the arm's elevation comes from the shoulder girdle past the
        horizontal; a modelling choice).
    clavicle_max_elevation_rad : float
        At most this elevation of the clavicle, rad: 0.5 (about 29 deg).
    """

    neck_fraction: float = 0.5
    neck_length_fraction: float = 0.25
    clavicle_from_middle: float = 0.2
    clavicle_elevation_fraction: float = 0.3
    clavicle_max_elevation_rad: float = 0.5

    def __post_init__(self):
        for name in ("neck_fraction", "clavicle_from_middle", "clavicle_elevation_fraction"):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                raise ValueError(f"{name} must be between 0 and 1, got {v}")
        if not 0.0 < self.neck_length_fraction < 1.0:
            raise ValueError(
                f"neck_length_fraction must be between 0 and 1 (exclusive), got {self.neck_length_fraction}"
            )
        if not 0.0 <= self.clavicle_max_elevation_rad <= np.pi / 2:
            raise ValueError(
                f"clavicle_max_elevation_rad must be 0..pi/2, got {self.clavicle_max_elevation_rad}"
            )


def coupled_skeleton(skeleton: Skeleton, params: CoupledJointParams = CoupledJointParams()) -> Skeleton:
    """``skeleton`` with the neck and the clavicles (:data:`COUPLED_SEGMENTS`) added: each right
    before the segment it now carries (head, upper arms), the head and the ``head_top`` site moved
    up the neck; every other segment, offset and site as they were. ``ValueError`` if the skeleton
    lacks the chest, the head or an upper arm, or already has a coupled segment."""
    for name in _NEEDS:
        if name not in skeleton:
            raise ValueError(
                f"coupled joints need the segment {name!r}; the skeleton has {skeleton.segments}"
            )
    for name in COUPLED_SEGMENTS:
        if name in skeleton:
            raise ValueError(f"the skeleton already has the coupled segment {name!r}")
    segs, parents, joint, end = [], [], [], []
    head = skeleton.index("head")
    head_len = skeleton.p_segment_end[head]
    neck_end = params.neck_length_fraction * head_len
    for i, name in enumerate(skeleton.segments):
        pj, pe, parent = skeleton.p_parent_joint[i], skeleton.p_segment_end[i], skeleton.parents[i]
        if name == "head":
            segs.append("neck"), parents.append(parent), joint.append(pj), end.append(neck_end)
            parent, pj, pe = "neck", neck_end, head_len - neck_end
        elif name.startswith("upper_arm_") and name[-1] in SIDES:
            start = clavicle_start(pj, params)
            clav = f"clavicle_{name[-1]}"
            segs.append(clav), parents.append(parent), joint.append(start), end.append(pj - start)
            parent, pj = clav, pj - start
        segs.append(name), parents.append(parent), joint.append(pj), end.append(pe)
    sites = tuple(
        Site(s.name, s.segment, tuple(np.asarray(s.p_segment) - neck_end)) if s.segment == "head" else s
        for s in skeleton.sites
    )
    return Skeleton(tuple(segs), tuple(parents), np.array(joint), np.array(end), sites)


def coupled_orientations(
    coupled: Skeleton,
    segments: tuple[str, ...],
    q_world_segment,
    params: CoupledJointParams = CoupledJointParams(),
) -> np.ndarray:
    """Every segment's orientation of ``coupled`` (:func:`coupled_skeleton`) from a pose of the body.

    Parameters
    ----------
    coupled : Skeleton
        The skeleton with the coupled joints.
    segments : tuple of str
        The segments of ``q_world_segment``: every segment of ``coupled`` but the coupled ones.
    q_world_segment : (..., S, 4) array
        The body's segment orientations, wxyz, in ``segments`` order.

    Returns
    -------
    (..., S + 3, 4) array
        ``q_world_segment`` in ``coupled.segments`` order, the neck and the clavicles filled in.
    """
    q = np.asarray(q_world_segment, dtype=float)
    if q.ndim < 2 or q.shape[-2:] != (len(segments), 4):
        raise ValueError(f"q_world_segment must have shape (..., {len(segments)}, 4), got {q.shape}")
    pos = {s: i for i, s in enumerate(segments)}
    missing = [s for s in coupled.segments if s not in pos and s not in COUPLED_SEGMENTS]
    if missing:
        raise ValueError(f"q_world_segment lacks the segments {missing}")
    out = q[..., [pos.get(s, pos["chest"]) for s in coupled.segments], :]  # the coupled ones filled below
    q_chest = q[..., pos["chest"], :]
    out[..., coupled.index("neck"), :] = neck_orientation(q_chest, q[..., pos["head"], :], params)
    for side in SIDES:
        q_arm = q[..., pos[f"upper_arm_{side}"], :]
        out[..., coupled.index(f"clavicle_{side}"), :] = clavicle_orientation(q_chest, q_arm, side, params)
    return out


def neck_orientation(q_world_chest, q_world_head, params: CoupledJointParams = CoupledJointParams()):
    """``(..., 4)`` the coupled neck's world orientation, wxyz: ``params.neck_fraction`` of the way
    from the chest's to the head's (``slerp`` along the short arc); both ``(..., 4)`` wxyz."""
    return qt.slerp(q_world_chest, q_world_head, params.neck_fraction)


def clavicle_elevation(q_world_chest, q_world_upper_arm, params: CoupledJointParams = CoupledJointParams()):
    """``(...)`` rad: how far a clavicle rises about the chest's forward axis, from its upper arm's
    elevation above the chest's horizontal plane (0 while the arm is below it, at most
    ``params.clavicle_max_elevation_rad``); both orientations ``(..., 4)`` wxyz."""
    q_chest_arm = qt.mul(qt.conj(q_world_chest), q_world_upper_arm)
    # the arm's end height in the chest frame, for a unit arm: the z of q_chest_arm rotating
    # (0, 0, -1), that is 2 (x^2 + y^2) - 1
    up = 2.0 * (q_chest_arm[..., 1] ** 2 + q_chest_arm[..., 2] ** 2) - 1.0
    elevation = np.arcsin(np.clip(up, -1.0, 1.0))
    return np.clip(params.clavicle_elevation_fraction * elevation, 0.0, params.clavicle_max_elevation_rad)


def clavicle_orientation(
    q_world_chest, q_world_upper_arm, side: str, params: CoupledJointParams = CoupledJointParams()
) -> np.ndarray:
    """``(..., 4)`` the coupled clavicle's world orientation, wxyz: the chest's, raised by
    :func:`clavicle_elevation` about the chest's +x (``side`` ``"l"``) or -x (``"r"``), so the
    shoulder joint goes up. ``q_world_chest``, ``q_world_upper_arm``: ``(..., 4)`` wxyz."""
    if side not in SIDES:
        raise ValueError(f"side must be one of {SIDES}, got {side!r}")
    q_chest = np.asarray(q_world_chest, dtype=float)
    theta = clavicle_elevation(q_chest, np.asarray(q_world_upper_arm, dtype=float), params)
    q_chest_clav = np.zeros(np.shape(theta) + (4,))
    q_chest_clav[..., 0] = np.cos(0.5 * theta)
    q_chest_clav[..., 1] = np.sin(0.5 * theta) * (1.0 if side == "l" else -1.0)
    return qt.mul(q_chest, q_chest_clav)


def clavicle_start(p_chest_shoulder, params: CoupledJointParams = CoupledJointParams()) -> np.ndarray:
    """``(..., 3)`` m, chest frame: where a clavicle starts, from the shoulder joint's offset
    ``p_chest_shoulder (..., 3)`` from the chest's joint (m, chest frame): the same forward and
    up, ``params.clavicle_from_middle`` of its lateral (y) distance from the chest's midline."""
    p = np.array(p_chest_shoulder, dtype=float)
    p[..., 1] *= params.clavicle_from_middle
    return p


def clavicle_points(
    q_world_chest,
    q_world_clavicle,
    p_world_chest,
    p_world_shoulder,
    params: CoupledJointParams = CoupledJointParams(),
) -> tuple[np.ndarray, np.ndarray]:
    """Where a coupled clavicle starts and where it puts the shoulder joint, from a pose of the
    plain body: ``(p_world_clavicle (..., 3), p_world_shoulder_raised (..., 3))``, m, world.

    ``q_world_chest``, ``q_world_clavicle`` (:func:`clavicle_orientation`): ``(..., 4)`` wxyz;
    ``p_world_chest``, ``p_world_shoulder``: the chest's joint and the shoulder joint as the plain
    body places them, ``(..., 3)`` m. The upper arm and everything it carries move by
    ``p_world_shoulder_raised - p_world_shoulder``: what forward kinematics of
    :func:`coupled_skeleton` gives."""
    q_chest = np.asarray(q_world_chest, dtype=float)
    p_chest = np.asarray(p_world_chest, dtype=float)
    p_chest_shoulder = qt.rotate(qt.conj(q_chest), np.asarray(p_world_shoulder, dtype=float) - p_chest)
    start = clavicle_start(p_chest_shoulder, params)
    p_clavicle = p_chest + qt.rotate(q_chest, start)
    return p_clavicle, p_clavicle + qt.rotate(
        np.asarray(q_world_clavicle, dtype=float), p_chest_shoulder - start
    )


def coupled_pose(
    coupled: Skeleton,
    segments: tuple[str, ...],
    q_world_segment,
    p_world_root=None,
    params: CoupledJointParams = CoupledJointParams(),
) -> tuple[np.ndarray, Pose]:
    """:func:`coupled_orientations` and the :func:`~fusion.skeleton.kinematics.forward_kinematics`
    of ``coupled`` with them: ``(q_world_segment (..., S + 3, 4), Pose)``; ``p_world_root (..., 3)`` m."""
    q = coupled_orientations(coupled, segments, q_world_segment, params)
    return q, forward_kinematics(coupled, q, p_world_root)
