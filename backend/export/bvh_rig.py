"""The BVH's rig: joint naming schemes, the rest pose (N- or T-pose), the coupled joints no node
measures (neck, clavicles, toes), the frame rate, units and the frames of the take.

A BVH joint (a *bone*) is driven by one imucap segment. Its world orientation is
``q_world_bone = q_world_parent_segment * slerp(1, q_rel, share) * q_segment_bone`` with
``q_rel`` the segment's rotation relative to its parent segment, ``share`` in [0, 1] (1: the
segment's own world orientation) and ``q_segment_bone`` the rest offset: the identity for an
N-pose rest, and for a T-pose a quarter turn about the segment's forward axis on the arms, hands
and fingers (-90 deg left, +90 deg right), which takes an arm hanging down to one held out
sideways. Every bone's rest frame is parallel to the world's, so the local rotations the BVH
carries compose back to the same world orientations in both rest poses (tested).

Spine bones: with several bones on the chest segment (Spine/Chest, or Spine, Spine1, Spine2)
the bones take equal shares of its rotation relative to the pelvis, the last the whole (so it
has the measured world orientation).

Extra joints (``BvhOptions.extra``), which no node measures: the neck and the clavicles follow
the 3D view's coupling (:mod:`fusion.skeleton.coupled_joints`, the same functions): the neck is
halfway (slerp) between the chest and the head, each clavicle is the chest raised about its
forward axis by a fraction of its upper arm's elevation above the horizontal (the shoulder joint
goes up with it), and both have the 3D view's lengths. The bones they carry (Head, the upper
arms) keep their measured world orientations: their channels are relative to the new parent.
The toes stay at rest relative to the foot (no node measures them, and nothing in the body
moves them).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
from numba import njit

from fusion.math import quaternion as qt
from fusion.skeleton.coupled_joints import CoupledJointParams, clavicle_orientation, neck_orientation
from fusion.skeleton.segments import FINGERS

__all__ = [
    "NAMES",
    "RESTS",
    "UNITS",
    "FPS",
    "EXTRAS",
    "BvhOptions",
    "Bone",
    "rig_bones",
    "frame_times",
    "resample",
    "resample_rows",
    "bone_orientations",
    "segment_driven",
]

NAMES = ("imucap", "humanoid", "mixamo", "unreal")
RESTS = ("npose", "tpose")
UNITS = {"m": 1.0, "cm": 100.0}
FPS = (24, 25, 30, 50, 60, 100, 120)
EXTRAS = ("neck", "clavicle", "toe")

#: how the neck and the clavicles follow their neighbours (the 3D view's, the VMC stream's)
COUPLING = CoupledJointParams()
#: where the clavicle starts, as a fraction of the shoulder joint's distance from the chest's middle
CLAVICLE_FROM_MIDDLE = COUPLING.clavicle_from_middle
#: where the toe joint (ball of the foot) is, as a fraction of the ankle-to-toe-tip vector
TOE_ALONG_FOOT = 0.75
#: where the Head bone starts above the neck joint, as a fraction of the head segment
HEAD_ALONG = COUPLING.neck_length_fraction

_H = np.sqrt(0.5)
_TPOSE = {"l": (_H, -_H, 0.0, 0.0), "r": (_H, _H, 0.0, 0.0)}  # Rx(-90 deg), Rx(+90 deg), FLU


@dataclass(frozen=True)
class BvhOptions:
    """How a BVH is written (every default is the plain imucap BVH).

    Parameters
    ----------
    names : str
        Joint naming scheme, one of :data:`NAMES` (default ``imucap``: the segment names).
    rest : str
        Rest pose, ``npose`` (arms down, default) or ``tpose`` (arms out sideways).
    units : str
        ``m`` (default) or ``cm``: offsets and the root position.
    fps : int or None
        Frames per second, one of :data:`FPS`; None (default): the take's own rate.
    extra : tuple of str
        Coupled joints to add, any of :data:`EXTRAS` (default none).
    """

    names: str = "imucap"
    rest: str = "npose"
    units: str = "m"
    fps: int | None = None
    extra: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if self.names not in NAMES:
            raise ValueError(f"unknown names {self.names!r}; choose one of {', '.join(NAMES)}")
        if self.rest not in RESTS:
            raise ValueError(f"unknown rest {self.rest!r}; choose one of {', '.join(RESTS)}")
        if self.units not in UNITS:
            raise ValueError(f"unknown units {self.units!r}; choose one of {', '.join(UNITS)}")
        if self.fps is not None and self.fps not in FPS:
            raise ValueError(f"fps {self.fps!r} is not offered; choose one of {', '.join(map(str, FPS))}")
        bad = [e for e in self.extra if e not in EXTRAS]
        if bad:
            raise ValueError(f"unknown extra joint {bad[0]!r}; choose any of {', '.join(EXTRAS)}")

    @classmethod
    def parse_extra(cls, text: str | None) -> tuple[str, ...]:
        """``"neck,toe"`` -> ``("neck", "toe")`` (empty or None: none)."""
        return tuple(e.strip() for e in (text or "").split(",") if e.strip())


@dataclass(frozen=True)
class Bone:
    """One BVH joint: its name, parent bone (-1: root), driving segment (index), share of that
    segment's rotation relative to its parent segment, rest offset ``q_segment_bone`` (wxyz,
    FLU), its origin and end (FLU, m) in the rest N-pose of the whole figure, and ``coupling``:
    ``""`` for a bone its segment drives, ``"neck"`` (driven by the head and its parent segment,
    the chest) or ``"clavicle_l"``/``"clavicle_r"`` (driven by the upper arm and its parent
    segment, the chest) for the coupled joints of :mod:`fusion.skeleton.coupled_joints`."""

    name: str
    parent: int
    segment: int
    share: float
    q_segment_bone: tuple[float, float, float, float]
    origin: np.ndarray
    end: np.ndarray | None  # the End Site of a leaf (rest, world FLU), None when it has children
    coupling: str = ""


_SIDE = {"l": "Left", "r": "Right"}
_MIXAMO_FINGER = {"thumb": "Thumb", "index": "Index", "middle": "Middle", "ring": "Ring", "little": "Pinky"}
_UNREAL_FINGER = {"thumb": "thumb", "index": "index", "middle": "middle", "ring": "ring", "little": "pinky"}
_HUMANOID = {
    "pelvis": "Hips",
    "neck": "Neck",
    "head": "Head",
    "clavicle": "Shoulder",
    "upper_arm": "Arm",
    "forearm": "ForeArm",
    "hand": "Hand",
    "thigh": "UpLeg",
    "shank": "Leg",
    "foot": "Foot",
    "toe": "ToeBase",
}
_UNREAL = {"upper_arm": "upperarm", "forearm": "lowerarm", "shank": "calf", "toe": "ball", "neck": "neck_01"}
_SPINE = {
    "imucap": ("chest",),
    "humanoid": ("Spine", "Chest"),
    "mixamo": ("Spine", "Spine1", "Spine2"),
    "unreal": ("spine_01", "spine_02"),
}


def bone_name(scheme: str, key: str) -> str:
    """The name of imucap bone ``key`` (a segment name, or ``neck``, ``clavicle_l``, ``toe_r``)
    in ``scheme``."""
    base, side = (key[:-2], key[-1]) if key[-2:] in ("_l", "_r") else (key, "")
    if scheme == "imucap":
        return key
    finger = next((f for f in FINGERS if base.startswith(f) and base[len(f) :].isdigit()), None)
    if scheme == "unreal":
        if finger is not None:
            return f"{_UNREAL_FINGER[finger]}_0{base[len(finger) :]}_{side}"
        name = _UNREAL.get(base, base)
        return f"{name}_{side}" if side else name
    if finger is not None:
        name = f"{_SIDE[side]}Hand{_MIXAMO_FINGER[finger]}{base[len(finger) :]}"
    else:
        name = (_SIDE[side] if side else "") + _HUMANOID.get(base, base)
    return "mixamorig:" + name if scheme == "mixamo" else name


def _arm_like(seg: str) -> bool:
    base = seg[:-2]
    return seg[-2:] in ("_l", "_r") and (
        base in ("upper_arm", "forearm", "hand")
        or any(base.startswith(f) and base[len(f) :].isdigit() for f in FINGERS)
    )


def rig_bones(segments, parents, p_parent_joint, p_segment_end, opts: BvhOptions) -> list[Bone]:
    """The BVH's bones (parents first) for a skeleton and :class:`BvhOptions`."""
    S = len(segments)
    rest = np.zeros((S, 3))
    order = []

    def visit(i):
        order.append(i)
        for c in range(S):
            if parents[c] == i:
                rest[c] = rest[i] + p_parent_joint[c]
                visit(c)

    visit(list(parents).index(-1))
    ident = (1.0, 0.0, 0.0, 0.0)
    bones: list[Bone] = []
    top = {}  # segment -> index of its last (fully driven) bone
    for i in order:
        seg = segments[i]
        par = top.get(parents[i], -1) if parents[i] >= 0 else -1
        q_sb = _TPOSE[seg[-1]] if opts.rest == "tpose" and _arm_like(seg) else ident
        origin = rest[i]
        end = rest[i] + p_segment_end[i]
        if seg == "chest" and opts.names != "imucap":
            names = [("mixamorig:" if opts.names == "mixamo" else "") + n for n in _SPINE[opts.names]]
            for k, n in enumerate(names[:-1]):
                o = rest[i] + (k / len(names)) * p_segment_end[i]
                bones.append(Bone(n, par, i, (k + 1) / len(names), ident, o, None))
                par = len(bones) - 1
            origin = rest[i] + ((len(names) - 1) / len(names)) * p_segment_end[i]
            bones.append(Bone(names[-1], par, i, 1.0, q_sb, origin, None))
        elif seg == "head" and "neck" in opts.extra and parents[i] >= 0:
            bones.append(Bone(bone_name(opts.names, "neck"), par, i, 1.0, ident, origin, None, "neck"))
            par = len(bones) - 1
            origin = rest[i] + HEAD_ALONG * p_segment_end[i]
            bones.append(Bone(bone_name(opts.names, seg), par, i, 1.0, q_sb, origin, None))
        else:
            if "clavicle" in opts.extra and seg.startswith("upper_arm_") and par >= 0:
                shoulder = rest[i]
                o = shoulder.copy()
                o[1] = rest[parents[i]][1] + CLAVICLE_FROM_MIDDLE * (shoulder[1] - rest[parents[i]][1])
                clav = "clavicle" + seg[-2:]
                bones.append(Bone(bone_name(opts.names, clav), par, i, 1.0, ident, o, None, clav))
                par = len(bones) - 1
            bones.append(Bone(bone_name(opts.names, seg), par, i, 1.0, q_sb, origin, None))
        top[i] = len(bones) - 1
        has_children = any(parents[c] == i for c in range(S))
        if not has_children:
            if "toe" in opts.extra and seg.startswith("foot_"):
                o = rest[i] + TOE_ALONG_FOOT * p_segment_end[i]
                bones.append(
                    Bone(bone_name(opts.names, "toe" + seg[-2:]), len(bones) - 1, i, 1.0, q_sb, o, None)
                )
            bones[-1] = dataclasses.replace(bones[-1], end=end)
    return bones


def frame_times(n_frames: int, rate_hz: float, duration_s: float | None, fps: float | None) -> np.ndarray:
    """Times (s, from the first frame of the processed take) of the exported frames.

    The processed frames span the samples' times, which start up to a datagram batch before the
    recording started (the first datagram carries samples measured before it arrived) and count
    one frame more than the span (both ends). The export keeps ``floor(duration_s * fps) + 1``
    frames ending at the last sample (``duration_s``: the session's, None: the frames' span), so
    the frame count is the take's duration times the rate (+1).
    """
    span = (n_frames - 1) / rate_hz
    fps = rate_hz if fps is None else float(fps)
    d = span if duration_s is None or not np.isfinite(duration_s) else min(float(duration_s), span)
    n = max(1, int(np.floor(max(d, 0.0) * fps + 1e-6)) + 1)
    t_first = span - (n - 1) / fps
    if fps == rate_hz:  # on the processed grid itself: no interpolation
        t_first = round(t_first * rate_hz) / rate_hz
    return np.clip(t_first + np.arange(n) / fps, 0.0, span)


def resample(x: np.ndarray, rate_hz: float, t: np.ndarray, *, rotation: bool) -> np.ndarray:
    """Frames ``x`` (F, ...) on the grid ``k / rate_hz`` at times ``t``: slerp for quaternions
    (``rotation``, last axis wxyz), linear otherwise."""
    i0, i1, w = _between(len(x), rate_hz, t)
    w = w.reshape((-1,) + (1,) * (x.ndim - 1))
    if not rotation:
        return x[i0] * (1 - w) + x[i1] * w
    return qt.normalize(qt.slerp(x[i0], x[i1], w[..., 0]))


def resample_rows(
    rows, n_frames: int, rate_hz: float, t: np.ndarray, *, reference: bool = False
) -> np.ndarray:
    """:func:`resample` of quaternion frames ``(n_frames, ..., 4)`` given as ``rows(a, b)`` ->
    frames ``a..b-1`` (only the span ``t`` needs is asked for); the same bits.

    A time on a frame (weight 0) whose quaternion has no zero component takes that quaternion
    without the slerp, when it and the next are finite and near unit norm (squared norm in
    (0.25, 4), so the slerp's rotation vector ``delta`` is finite): the slerp's product with
    ``from_rotvec(0 * delta)`` = ``(1, +-0, +-0, +-0)`` multiplies each component by 1 and adds
    signed zeros to it, which leaves a non-zero value's bits as they are. Frames ``(n, S, 4)``:
    which ones those are, and their ``qt.normalize``, in one compiled loop (the sums of
    ``np.einsum`` and ``np.linalg.norm`` in their orders: the same bits); ``reference``: numpy."""
    i0, i1, w = _between(n_frames, rate_hz, t)
    lo = int(i0.min()) if len(i0) else 0
    x = rows(lo, int(i1.max()) + 1 if len(i1) else 0)
    if not reference and x.ndim == 3 and len(i0):
        x = np.ascontiguousarray(x, dtype=float)
        out = np.empty((len(i0),) + x.shape[1:])
        off = np.empty(out.shape[:2], np.bool_)
        if _on_frames(x, i0 - lo, i1 - lo, w, out, off):
            p = qt.slerp(x[i0 - lo][off], x[i1 - lo][off], np.broadcast_to(w[:, None], off.shape)[off])
            out[off] = qt.normalize(p)
        return out
    p, q = x[i0 - lo], x[i1 - lo]
    lead = (-1,) + (1,) * (x.ndim - 2)
    on = (w.reshape(lead) == 0.0) & _near_unit(p) & _near_unit(q) & (p != 0.0).all(axis=-1)
    if not on.all():
        off = ~on
        w_off = np.broadcast_to(w.reshape(lead), on.shape)[off]
        p[off] = qt.slerp(p[off], q[off], w_off)
    return qt.normalize(p)


@njit(cache=True, nogil=True, error_model="numpy")
def _on_frames(x, i0, i1, w, out, off):  # pragma: no cover - compiled
    """``out[f, s] = qt.normalize(x[i0[f], s])`` where the frame is on the grid and the slerp
    would return it (:func:`resample_rows`), ``off[f, s]`` True elsewhere (``out`` left to the
    slerp there); returns how many are off."""
    n_off = 0
    for f in range(len(i0)):
        for s in range(x.shape[1]):
            a, b = x[i0[f], s], x[i1[f], s]
            na = (a[0] * a[0] + a[2] * a[2]) + (a[1] * a[1] + a[3] * a[3])  # np.einsum's order
            nb = (b[0] * b[0] + b[2] * b[2]) + (b[1] * b[1] + b[3] * b[3])
            on = w[f] == 0.0 and na > 0.25 and na < 4.0 and nb > 0.25 and nb < 4.0
            on = on and a[0] != 0.0 and a[1] != 0.0 and a[2] != 0.0 and a[3] != 0.0
            off[f, s] = not on
            if not on:
                n_off += 1
                continue
            n = np.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2] + a[3] * a[3])  # np.linalg.norm's order
            for k in range(4):
                out[f, s, k] = a[k] / n
    return n_off


def _near_unit(q: np.ndarray) -> np.ndarray:
    """Where the quaternions' squared norm is in (0.25, 4) (False for NaN and infinities)."""
    n = np.einsum("...i,...i->...", q, q)
    return (n > 0.25) & (n < 4.0)


def _between(n_frames: int, rate_hz: float, t) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The frames before and after each time ``t`` (s) on the grid ``k / rate_hz`` and the weight
    of the later one."""
    u = np.clip(np.asarray(t) * rate_hz, 0.0, n_frames - 1)
    i0 = np.minimum(np.floor(u + 1e-9).astype(int), n_frames - 1)
    i1 = np.minimum(i0 + 1, n_frames - 1)
    return i0, i1, np.clip(u - i0, 0.0, 1.0)


def segment_driven(bones: list[Bone], parents) -> list[bool]:
    """Per bone, whether it takes its segment's whole world rotation (``q_world_segment *
    q_segment_bone``, normalised): not a coupled joint, not a share of a rotation."""
    return [not (bool(b.coupling) or (b.share < 1.0 and parents[b.segment] >= 0)) for b in bones]


def bone_orientations(bones: list[Bone], parents, q_world_segment: np.ndarray) -> np.ndarray:
    """(F, B, 4) world orientation of every bone (FLU, wxyz), from the segments' (F, S, 4)."""
    F = q_world_segment.shape[0]
    out = np.empty((F, len(bones), 4))
    special = [not own for own in segment_driven(bones, parents)]
    own = [k for k, s in enumerate(special) if not s]
    if own:  # the bones with their segment's whole rotation at once: each value is a frame's own
        q_sb = np.array([bones[k].q_segment_bone for k in own], dtype=float)
        out[:, own] = qt.normalize(qt.mul(q_world_segment[:, [bones[k].segment for k in own]], q_sb))
    for k in (k for k, s in enumerate(special) if s):  # coupled, or a share of the parent's rotation
        b = bones[k]
        q_seg = q_world_segment[:, b.segment]
        ps = parents[b.segment]
        if b.coupling == "neck":
            q_seg = neck_orientation(q_world_segment[:, ps], q_seg, COUPLING)
        elif b.coupling:
            q_seg = clavicle_orientation(q_world_segment[:, ps], q_seg, b.coupling[-1], COUPLING)
        else:
            q_par = q_world_segment[:, ps]
            rel = qt.positive_w(qt.mul(qt.conj(q_par), q_seg))
            q_seg = qt.mul(q_par, qt.from_rotvec(qt.to_rotvec(rel) * b.share))
        out[:, k] = qt.normalize(qt.mul(q_seg, np.asarray(b.q_segment_bone)))
    return out
