"""imucap segments as Unity ``HumanBodyBones``: the bones a pose drives, their local rotations
against a T-pose rest and their local positions, in Unity's frame.

What is sent (VMC's convention, that of a normalized VRM/Unity humanoid): in the T-pose every
bone's rotation is the identity and its axes are the avatar's (x right, y up, z forward); a
bone's rotation is local, relative to its parent bone. imucap's segments are at rest in the
N-pose (arms down), so the arms, hands and fingers carry the rest offset to a T-pose:
``q_world_bone = q_world_segment * q_segment_bone`` with ``q_segment_bone`` a quarter turn about
the segment's forward axis (-90 deg on the left, +90 deg on the right), which takes an arm that
hangs down in the N-pose to one held out sideways. Every other bone has ``q_segment_bone = 1``.

imucap measures one chest and one head segment; Unity has Spine + Chest and Neck + Head. The
chest's rotation relative to the pelvis is split in two equal halves (slerp) between Spine and
Chest, so Chest has the measured world orientation. Neck and LeftShoulder/RightShoulder (the
clavicles), which no node measures, are coupled as in the 3D view and the BVH export's extra
joints (:mod:`fusion.skeleton.coupled_joints`, the same functions): the neck halfway between the
chest and the head, each shoulder the chest raised about its forward axis by a fraction of its
upper arm's elevation above the horizontal. Head and the upper arms keep their measured world
orientations (their local rotations are relative to Neck and the Shoulders). Upper chest, toes
and eyes are not sent (nothing measures or moves them; receivers keep their rest).

The root (VMC's ``/VMC/Ext/Root/Pos``) is the pelvis projected on the floor with the identity
rotation; Hips is at the pelvis height above it, and every other bone is at its imucap joint,
in its parent bone's frame, m; a Shoulder starts where the coupled clavicle does and puts its
arm's joints where the coupled skeleton has them (raised with the clavicle). Composing the sent local rotations and positions along a chain
gives back the pose's world orientations and positions in Unity's frame (tested).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from backend.streams.unity import mirror_unity, to_unity
from fusion.math import quaternion as qm
from fusion.skeleton.coupled_joints import (
    CoupledJointParams,
    clavicle_orientation,
    clavicle_points,
    neck_orientation,
)
from fusion.skeleton.segments import FINGERS

__all__ = ["HumanBone", "HUMAN_BONES", "HumanPose", "humanoid_pose", "mirrored_name"]

_UNITY_FINGER = {"thumb": "Thumb", "index": "Index", "middle": "Middle", "ring": "Ring", "little": "Little"}
_PHALANX = {1: "Proximal", 2: "Intermediate", 3: "Distal"}


@dataclass(frozen=True)
class HumanBone:
    """One Unity humanoid bone: the imucap segment that drives it, its parent bone, the share
    (0..1] of its segment's rotation relative to the parent segment it takes (1: all of it),
    where along its segment it sits (0: the proximal joint, 1: the distal end), its T-pose
    rest offset ``q_segment_bone`` (wxyz), and ``coupling``: ``""`` for a bone its segment drives,
    ``"neck"`` or ``"clavicle_l"``/``"clavicle_r"`` for a coupled joint driven by its segment (the
    head, an upper arm) and the chest (:mod:`fusion.skeleton.coupled_joints`)."""

    name: str
    segment: str
    parent: str | None
    share: float = 1.0
    along: float = 0.0
    q_segment_bone: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    coupling: str = ""


_H = np.sqrt(0.5)
_TPOSE = {"l": (_H, -_H, 0.0, 0.0), "r": (_H, _H, 0.0, 0.0)}  # Rx(-90 deg), Rx(+90 deg)
_SIDE = {"l": "Left", "r": "Right"}
_COUPLING = CoupledJointParams()  # the 3D view's and the BVH export's


def _bones() -> tuple[HumanBone, ...]:
    b = [
        HumanBone("Hips", "pelvis", None),
        HumanBone("Spine", "chest", "Hips", share=0.5),
        HumanBone("Chest", "chest", "Spine", along=0.5),
        HumanBone("Neck", "head", "Chest", coupling="neck"),
        HumanBone("Head", "head", "Neck", along=_COUPLING.neck_length_fraction),
    ]
    for s, side in _SIDE.items():
        t = _TPOSE[s]
        b += [
            HumanBone(f"{side}UpperLeg", f"thigh_{s}", "Hips"),
            HumanBone(f"{side}LowerLeg", f"shank_{s}", f"{side}UpperLeg"),
            HumanBone(f"{side}Foot", f"foot_{s}", f"{side}LowerLeg"),
            HumanBone(f"{side}Shoulder", f"upper_arm_{s}", "Chest", coupling=f"clavicle_{s}"),
            HumanBone(f"{side}UpperArm", f"upper_arm_{s}", f"{side}Shoulder", q_segment_bone=t),
            HumanBone(f"{side}LowerArm", f"forearm_{s}", f"{side}UpperArm", q_segment_bone=t),
            HumanBone(f"{side}Hand", f"hand_{s}", f"{side}LowerArm", q_segment_bone=t),
        ]
        for f in FINGERS:
            parent = f"{side}Hand"
            for k in (1, 2, 3):
                name = f"{side}{_UNITY_FINGER[f]}{_PHALANX[k]}"
                b.append(HumanBone(name, f"{f}{k}_{s}", parent, q_segment_bone=t))
                parent = name
    return tuple(b)


#: every bone imucap can drive, parents first
HUMAN_BONES: tuple[HumanBone, ...] = _bones()


def mirrored_name(name: str) -> str:
    """``LeftHand`` <-> ``RightHand``; names without a side stay."""
    if name.startswith("Left"):
        return "Right" + name[4:]
    if name.startswith("Right"):
        return "Left" + name[5:]
    return name


@dataclass(frozen=True, eq=False)
class HumanPose:
    """One pose as Unity humanoid bones, Unity frame.

    Attributes
    ----------
    names : tuple of str
        ``HumanBodyBones`` names of the bones the pose drives, parents first.
    parents : tuple of int
        Index of each bone's parent bone (-1: the root, for Hips).
    p_local : (B, 3) array
        Each bone's position in its parent bone's frame (Hips: in the root's), m.
    q_local : (B, 4) array
        Each bone's rotation relative to its parent bone, wxyz (identity in the T-pose).
    q_world : (B, 4) array
        Each bone's world rotation (root rotation = identity), wxyz.
    p_world : (B, 3) array
        Each bone's world position, m.
    p_root : (3,) array
        The root: the pelvis projected on the floor, m.
    """

    names: tuple[str, ...]
    parents: tuple[int, ...]
    p_local: np.ndarray
    q_local: np.ndarray
    q_world: np.ndarray
    p_world: np.ndarray
    p_root: np.ndarray


def humanoid_pose(
    segments, q_world_segment, p_world_joint, p_world_end, *, mirror: bool = False
) -> HumanPose:
    """The Unity humanoid bones of one imucap pose (see the module docstring for the conventions).

    Parameters
    ----------
    segments : sequence of str
        The pose's segment names (``Pose.segments``).
    q_world_segment : (S, 4) array
        wxyz, imucap world (ENU).
    p_world_joint, p_world_end : (S, 3) array
        Proximal joint and distal end of each segment, m, imucap world.
    mirror : bool
        Mirror the avatar (left and right swapped, reflected across its middle plane), as a
        mirror shows the actor.

    Returns
    -------
    HumanPose
        Bones whose segment is missing from the pose are left out; a bone whose parent is left
        out hangs from the nearest ancestor that is sent.
    """
    plan = _plan(tuple(segments))
    qs = np.asarray(q_world_segment, dtype=float)
    pj = np.asarray(p_world_joint, dtype=float)
    pe = np.asarray(p_world_end, dtype=float)
    q_seg = qs[plan.seg]
    if plan.split.size:  # bones that take a share of their segment's rotation from its parent's
        q_par = qs[plan.split_parent_seg]
        rel = qm.positive_w(qm.mul(qm.conj(q_par), q_seg[plan.split]))
        q_seg[plan.split] = qm.mul(q_par, qm.from_rotvec(qm.to_rotvec(rel) * plan.share[:, None]))
    for k, kind, chest, seg, _ in plan.coupled:  # the neck and the shoulders, as the 3D view has them
        if kind == "neck":
            q_seg[k] = neck_orientation(qs[chest], qs[seg], _COUPLING)
        else:
            q_seg[k] = clavicle_orientation(qs[chest], qs[seg], kind[-1], _COUPLING)
    q_world = qm.normalize(qm.mul(q_seg, plan.q_segment_bone))
    p_world = pj[plan.seg] + plan.along[:, None] * (pe[plan.seg] - pj[plan.seg])
    for k, kind, chest, seg, below in plan.coupled:  # what they carry moves with them
        if kind == "neck" and below.size:  # Head: at the neck's end, which turns with the neck
            h = below[0]
            p_head = pj[seg] + qm.rotate(q_world[k], qm.rotate(qm.conj(qs[seg]), p_world[h] - pj[seg]))
            p_world[below] += p_head - p_world[h]
        elif kind != "neck":  # a shoulder: from the clavicle's start, its arm raised with it
            p_world[k], p_shoulder = clavicle_points(qs[chest], q_world[k], pj[chest], pj[seg], _COUPLING)
            p_world[below] += p_shoulder - pj[seg]
    p_root = p_world[0] * np.array([1.0, 1.0, 0.0])
    has = plan.parents >= 0
    q_par = np.where(has[:, None], q_world[np.maximum(plan.parents, 0)], np.array([1.0, 0, 0, 0]))
    p_par = np.where(has[:, None], p_world[np.maximum(plan.parents, 0)], p_root)
    q_local = qm.mul(qm.conj(q_par), q_world)
    p_local = qm.rotate(qm.conj(q_par), p_world - p_par)
    names, parents = plan.names, tuple(int(i) for i in plan.parents)
    # to Unity (a change of basis: conjugation by M is a homomorphism, so locals convert as they are)
    q_local, q_world = to_unity(q=q_local), to_unity(q=q_world)
    p_local, p_world, p_root = to_unity(p=p_local), to_unity(p=p_world), to_unity(p=p_root)
    if mirror:
        p_local, q_local = mirror_unity(p_local, q_local)
        p_world, q_world = mirror_unity(p_world, q_world)
        p_root = mirror_unity(p=p_root)
        names = plan.mirrored_names
    return HumanPose(names, parents, p_local, q_local, q_world, p_world, p_root)


@dataclass(frozen=True, eq=False)
class _Plan:
    """Which bones a set of segments drives, as index arrays (made once per set of segments)."""

    names: tuple[str, ...]
    mirrored_names: tuple[str, ...]
    seg: np.ndarray
    parents: np.ndarray
    along: np.ndarray
    q_segment_bone: np.ndarray
    split: np.ndarray
    split_parent_seg: np.ndarray
    share: np.ndarray
    #: per coupled bone: (its index, its coupling, the chest's segment, its segment, the bones below)
    coupled: tuple[tuple[int, str, int, int, np.ndarray], ...]


@functools.lru_cache(maxsize=16)
def _plan(segments: tuple[str, ...]) -> _Plan:
    idx = {n: i for i, n in enumerate(segments)}
    if "pelvis" not in idx:
        raise ValueError("a humanoid pose needs the pelvis segment")
    parent_of = {b.name: b.parent for b in HUMAN_BONES}
    by_name = {b.name: b for b in HUMAN_BONES}
    sent: dict[str, int] = {}
    bones, parents = [], []
    for b in HUMAN_BONES:
        if b.segment not in idx or (b.coupling and "chest" not in idx):
            continue
        parent = b.parent
        while parent is not None and parent not in sent:
            parent = parent_of[parent]
        sent[b.name] = len(bones)
        bones.append(b)
        parents.append(-1 if parent is None else sent[parent])
    split = [k for k, b in enumerate(bones) if b.share < 1.0 and by_name[b.parent].segment in idx]
    coupled = []
    for k, b in enumerate(bones):
        if b.coupling:
            below: set[int] = set()
            for j in range(k + 1, len(bones)):  # parents first: a bone below k follows it
                if parents[j] == k or parents[j] in below:
                    below.add(j)
            coupled.append((k, b.coupling, idx["chest"], idx[b.segment], np.array(sorted(below), dtype=int)))
    return _Plan(
        names=tuple(b.name for b in bones),
        mirrored_names=tuple(mirrored_name(b.name) for b in bones),
        seg=np.array([idx[b.segment] for b in bones]),
        parents=np.array(parents),
        along=np.array([b.along for b in bones]),
        q_segment_bone=np.array([b.q_segment_bone for b in bones]),
        split=np.array(split, dtype=int),
        split_parent_seg=np.array([idx[by_name[bones[k].parent].segment] for k in split], dtype=int),
        share=np.array([bones[k].share for k in split]),
        coupled=tuple(coupled),
    )
