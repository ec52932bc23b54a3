"""Body and hand skeletons (paper Fig. 2a and 2b): segments, joint offsets, lengths.

A :class:`Skeleton` is a tree of rigid segments. Every segment has its own frame, FLU in
the neutral N-pose (x forward, y left, z up; see ``docs/conventions.md``), so in the
N-pose every ``q_world_segment`` equals the actor's facing rotation and every relative
rotation ``q_parent_child`` is the identity. Geometry is stored in that pose:

- ``p_parent_joint[i]``: position (m) of segment ``i``'s proximal joint (its origin) in
  its parent's frame, measured from the parent's origin;
- ``p_segment_end[i]``: the segment's distal end (m) in its own frame (the tip of a leaf
  segment such as a foot or a fingertip; used for drawing and for lengths);
- ``sites``: named points fixed to a segment (heel, ball and toe of each foot, the front
  of each knee, top of the head, fingertips): heel, ball and knee are the floor contact
  points of :mod:`fusion.skeleton.root_motion`.

The root (pelvis) origin is the midpoint of the two hip joint centres.

Lengths come either from the actor's height through anthropometric ratios
(:class:`AnthropometricRatios`, after Winter 2009, Fig. 4.1, which follows Drillis &
Contini 1966) or per segment (``lengths=`` of :func:`build_body`), or from explicit
offsets (:func:`skeleton_from_offsets`, e.g. read from a BVH file).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from fusion.skeleton.segments import BODY_SEGMENTS, FINGERS, PARENT, SIDES, finger_segment

__all__ = [
    "Site",
    "Skeleton",
    "AnthropometricRatios",
    "HandRatios",
    "BODY_LENGTH_NAMES",
    "PLAUSIBLE_LENGTH_FACTOR",
    "BodyLengthError",
    "body_lengths",
    "check_body_lengths",
    "BodyProportions",
    "build_body",
    "skeleton_from_offsets",
]


@dataclass(frozen=True)
class Site:
    """A named point fixed to a segment: ``p_segment`` (m) in the segment's frame."""

    name: str
    segment: str
    p_segment: tuple[float, float, float]


@dataclass(frozen=True, eq=False)
class Skeleton:
    """A tree of rigid segments in the N-pose; see the module docstring.

    Attributes
    ----------
    segments : tuple of str
        Segment names, parents before children (index ``i`` is used in every array).
    parents : tuple of (str or None)
        Parent of each segment; ``None`` for the single root.
    p_parent_joint : (S, 3) array
        Proximal joint of each segment in its parent's frame, m (zeros for the root).
    p_segment_end : (S, 3) array
        Distal end of each segment in its own frame, m.
    sites : tuple of Site
        Named points (foot contact points, head top, fingertips).
    """

    segments: tuple[str, ...]
    parents: tuple[str | None, ...]
    p_parent_joint: np.ndarray
    p_segment_end: np.ndarray
    sites: tuple[Site, ...] = field(default=())

    def __post_init__(self):
        S = len(self.segments)
        if len(set(self.segments)) != S:
            raise ValueError("segment names must be unique")
        if len(self.parents) != S:
            raise ValueError(f"parents has {len(self.parents)} entries for {S} segments")
        pj = np.asarray(self.p_parent_joint, dtype=float)
        pe = np.asarray(self.p_segment_end, dtype=float)
        if pj.shape != (S, 3) or pe.shape != (S, 3):
            raise ValueError(
                f"p_parent_joint and p_segment_end must have shape ({S}, 3), got {pj.shape}, {pe.shape}"
            )
        if not (np.all(np.isfinite(pj)) and np.all(np.isfinite(pe))):
            raise ValueError("skeleton offsets must be finite")
        seen: set[str] = set()
        roots = 0
        for name, parent in zip(self.segments, self.parents):
            if parent is None:
                roots += 1
            elif parent not in seen:
                raise ValueError(f"segment {name!r}: parent {parent!r} must come before it in segments")
            seen.add(name)
        if roots != 1:
            raise ValueError(f"a skeleton needs exactly one root, got {roots}")
        for s in self.sites:
            if s.segment not in seen:
                raise ValueError(f"site {s.name!r} is on unknown segment {s.segment!r}")
        object.__setattr__(self, "p_parent_joint", pj)
        object.__setattr__(self, "p_segment_end", pe)
        idx = {n: i for i, n in enumerate(self.segments)}
        object.__setattr__(self, "_index", idx)
        object.__setattr__(
            self,
            "parent_index",
            np.array([-1 if p is None else idx[p] for p in self.parents], dtype=int),
        )

    # -- lookup -----------------------------------------------------------------
    def index(self, name: str) -> int:
        """Index of segment ``name``; ``ValueError`` if it is not in this skeleton."""
        try:
            return self._index[name]  # type: ignore[attr-defined]
        except KeyError:
            raise ValueError(f"segment {name!r} is not in this skeleton") from None

    def __contains__(self, name: str) -> bool:
        return name in self._index  # type: ignore[attr-defined]

    def site(self, name: str) -> Site:
        for s in self.sites:
            if s.name == name:
                return s
        raise ValueError(f"no site {name!r}; sites are {[s.name for s in self.sites]}")

    def length(self, name: str) -> float:
        """Length (m) of a segment: distance from its origin to its distal end."""
        return float(np.linalg.norm(self.p_segment_end[self.index(name)]))

    def children(self, name: str) -> tuple[str, ...]:
        return tuple(c for c, p in zip(self.segments, self.parents) if p == name)

    # -- serialisation ----------------------------------------------------------
    def to_dict(self) -> dict:
        """A JSON-able dict (lists and floats only)."""
        return {
            "segments": list(self.segments),
            "parents": list(self.parents),
            "p_parent_joint_m": self.p_parent_joint.tolist(),
            "p_segment_end_m": self.p_segment_end.tolist(),
            "sites": [
                {"name": s.name, "segment": s.segment, "p_segment_m": list(s.p_segment)} for s in self.sites
            ],
        }

    @classmethod
    def from_dict(cls, d: Mapping) -> Skeleton:
        try:
            return cls(
                segments=tuple(d["segments"]),
                parents=tuple(d["parents"]),
                p_parent_joint=np.asarray(d["p_parent_joint_m"], dtype=float),
                p_segment_end=np.asarray(d["p_segment_end_m"], dtype=float),
                sites=tuple(
                    Site(s["name"], s["segment"], tuple(float(x) for x in s["p_segment_m"]))
                    for s in d.get("sites", ())
                ),
            )
        except KeyError as e:
            raise ValueError(f"skeleton dict is missing the key {e.args[0]!r}") from None


@dataclass(frozen=True)
class AnthropometricRatios:
    """Segment dimensions as fractions of body height (unitless).

    After Winter, *Biomechanics and Motor Control of Human Movement*, 4th ed. (2009),
    Fig. 4.1 (segment lengths as fractions of height H, from Drillis & Contini 1966):
    hip (greater trochanter) 0.530 H, knee 0.285 H, ankle 0.039 H, shoulder 0.818 H,
    elbow 0.630 H, wrist 0.485 H, biacromial width 0.259 H, foot length 0.152 H, hand
    length 0.108 H. Values that Winter does not give are modelling choices (marked).
    """

    thigh: float = 0.245  # hip joint to knee (0.530 - 0.285)
    shank: float = 0.246  # knee to ankle (0.285 - 0.039)
    ankle_height: float = 0.039  # ankle above the sole
    foot_length: float = 0.152  # heel to toe tip
    heel_fraction: float = 0.25  # part of the foot length behind the ankle (modelling choice)
    ball_fraction: float = 0.73  # heel to metatarsal heads, fraction of foot length (choice)
    knee_front: float = 0.03  # tibial tuberosity ahead of and below the knee joint (choice)
    hip_width: float = 0.100  # between the hip joint centres (choice; bitrochanteric 0.191 is wider)
    pelvis: float = 0.050  # hip joint centres up to the lumbar joint (choice)
    chest: float = 0.238  # lumbar joint to the base of the neck (0.818 - 0.530 - pelvis)
    head: float = 0.182  # base of the neck to the vertex (1 - 0.818)
    shoulder_width: float = 0.230  # between the shoulder joint centres (choice; biacromial 0.259)
    shoulder_drop: float = 0.0  # shoulder joints below the base of the neck
    upper_arm: float = 0.186  # shoulder to elbow (0.818 - 0.630)
    forearm: float = 0.146  # elbow to wrist (0.630 - 0.485)
    hand: float = 0.108  # wrist to the tip of the middle finger


@dataclass(frozen=True)
class HandRatios:
    """Hand geometry as fractions of hand length L (wrist to middle fingertip, unitless).

    Phalanx lengths after Buryanov & Kotiuk, "Proportions of hand segments", Int. J.
    Morphol. 28(3):755-758 (2010), rounded; metacarpophalangeal (MCP) joint positions
    and the finger spread are modelling choices. In the N-pose the palm faces the thigh
    (medially), fingers point down (-z) and the thumb points forward (+x).
    """

    #: (proximal, intermediate, distal) phalanx; for the thumb (metacarpal, proximal, distal)
    phalanges: Mapping[str, tuple[float, float, float]] = field(
        default_factory=lambda: {
            "thumb": (0.25, 0.20, 0.16),
            "index": (0.245, 0.143, 0.097),
            "middle": (0.266, 0.170, 0.108),
            "ring": (0.244, 0.165, 0.107),
            "little": (0.204, 0.117, 0.093),
        }
    )
    #: joint of the first listed bone in the palm frame as (forward, palmar, down) x L
    base: Mapping[str, tuple[float, float, float]] = field(
        default_factory=lambda: {
            "thumb": (0.12, 0.04, 0.10),
            "index": (0.15, 0.0, 0.46),
            "middle": (0.05, 0.0, 0.456),
            "ring": (-0.05, 0.0, 0.44),
            "little": (-0.14, 0.0, 0.40),
        }
    )
    #: direction of the thumb's bones in the N-pose as (forward, palmar, down), normalised
    thumb_direction: tuple[float, float, float] = (0.5, 0.3, 0.81)


#: the per-segment lengths :func:`build_body` accepts in ``lengths=`` (m)
BODY_LENGTH_NAMES = (
    "pelvis", "chest", "head", "upper_arm", "forearm", "hand", "thigh", "shank",
    "foot", "ankle_height", "hip_width", "shoulder_width",
)  # fmt: skip


#: a length given for a segment is plausible between these factors of the model's length for the
#: actor's height (the 1st to 99th percentile of adults differ by far less; a modelling choice)
PLAUSIBLE_LENGTH_FACTOR = (0.5, 2.0)


class BodyLengthError(ValueError):
    """A height or segment length the body model refuses; ``name`` says which
    (``"height_m"`` or one of :data:`BODY_LENGTH_NAMES`)."""

    def __init__(self, name: str, message: str):
        super().__init__(message)
        self.name = name


def body_lengths(
    height_m: float,
    lengths: Mapping[str, float] | None = None,
    ratios: AnthropometricRatios = AnthropometricRatios(),
) -> dict[str, float]:
    """Every length of :data:`BODY_LENGTH_NAMES` (m): the ratios scaled by ``height_m`` (m), with
    ``lengths`` (m, some of those names) in place of the model's. :class:`BodyLengthError` for
    an unknown name or a length not in (0, 2] m."""
    out = {
        "pelvis": ratios.pelvis, "chest": ratios.chest, "head": ratios.head,
        "upper_arm": ratios.upper_arm, "forearm": ratios.forearm, "hand": ratios.hand,
        "thigh": ratios.thigh, "shank": ratios.shank, "foot": ratios.foot_length,
        "ankle_height": ratios.ankle_height, "hip_width": ratios.hip_width,
        "shoulder_width": ratios.shoulder_width,
    }  # fmt: skip
    out = {k: v * height_m for k, v in out.items()}
    for k, v in (lengths or {}).items():
        if k not in out:
            raise BodyLengthError(k, f"unknown length {k!r}; expected some of {BODY_LENGTH_NAMES}")
        v = float(v)
        if not np.isfinite(v) or v <= 0 or v > 2.0:
            raise BodyLengthError(k, f"length {k!r} must be between 0 and 2 m, got {v}")
        out[k] = v
    return out


def check_body_lengths(
    height_m: float,
    lengths: Mapping[str, float] | None = None,
    ratios: AnthropometricRatios = AnthropometricRatios(),
) -> dict[str, float]:
    """``lengths`` (m) as floats if they are plausible for an actor of ``height_m`` (m): the
    height between 0.5 and 2.5 m, each length within :data:`PLAUSIBLE_LENGTH_FACTOR` of the
    model's for that height. :class:`BodyLengthError` naming the first that is not."""
    height_m = float(height_m)
    if not np.isfinite(height_m) or not 0.5 <= height_m <= 2.5:
        raise BodyLengthError("height_m", f"height_m must be between 0.5 and 2.5 m, got {height_m}")
    model = body_lengths(height_m, ratios=ratios)
    given = body_lengths(height_m, lengths, ratios)
    lo, hi = PLAUSIBLE_LENGTH_FACTOR
    out = {}
    for k in lengths or {}:
        if not lo * model[k] <= given[k] <= hi * model[k]:
            raise BodyLengthError(
                k,
                f"length {k!r} of {given[k]:.3f} m is implausible for a height of {height_m} m: "
                f"expected {lo * model[k]:.3f} to {hi * model[k]:.3f} m (the model says {model[k]:.3f} m)",
            )
        out[k] = given[k]
    return out


@dataclass(frozen=True, eq=False)
class BodyProportions:
    """One actor's proportions: height (m) and the lengths measured on them (m, some of
    :data:`BODY_LENGTH_NAMES`; the others come from the height). Checked on creation
    (:func:`check_body_lengths`: :class:`BodyLengthError` naming what is implausible)."""

    height_m: float = 1.75
    lengths_m: Mapping[str, float] = field(default_factory=dict)

    def __post_init__(self):
        lengths = check_body_lengths(self.height_m, self.lengths_m)
        object.__setattr__(self, "height_m", float(self.height_m))
        object.__setattr__(self, "lengths_m", dict(sorted(lengths.items())))

    def __eq__(self, other) -> bool:
        if not isinstance(other, BodyProportions):
            return NotImplemented
        return self.height_m == other.height_m and self.lengths_m == other.lengths_m

    def all_lengths_m(self) -> dict[str, float]:
        """Every length of :data:`BODY_LENGTH_NAMES`, m: the given ones, the others from the height."""
        return body_lengths(self.height_m, self.lengths_m)

    def build(self, hands: bool = False) -> Skeleton:
        """The body (:func:`build_body`) with these proportions."""
        return build_body(self.height_m, lengths=self.lengths_m, hands=hands)


def build_body(
    height_m: float = 1.75,
    *,
    lengths: Mapping[str, float] | None = None,
    ratios: AnthropometricRatios = AnthropometricRatios(),
    hands: bool = False,
    hand_ratios: HandRatios = HandRatios(),
) -> Skeleton:
    """The body of paper Fig. 2a (15 segments, :data:`fusion.skeleton.segments.BODY_SEGMENTS`).

    Parameters
    ----------
    height_m : float
        Actor's standing height, m (0.5 to 2.5).
    lengths : mapping, optional
        Measured lengths that override the ratios, m; keys from :data:`BODY_LENGTH_NAMES`
        (``"upper_arm"`` sets both sides, ``"foot"`` is heel to toe tip).
    hands : bool
        Add the 15 phalanges per hand of paper Fig. 2b
        (:data:`fusion.skeleton.segments.HAND_SEGMENTS`).
    """
    height_m = float(height_m)
    if not np.isfinite(height_m) or not 0.5 <= height_m <= 2.5:
        raise BodyLengthError("height_m", f"height_m must be between 0.5 and 2.5 m, got {height_m}")
    L = body_lengths(height_m, lengths, ratios)
    sign = {"l": 1.0, "r": -1.0}
    foot_len = L["foot"]
    heel = ratios.heel_fraction * foot_len
    ah = L["ankle_height"]
    joint: dict[str, tuple] = {"pelvis": (0.0, 0.0, 0.0)}
    end: dict[str, tuple] = {}
    sites: list[Site] = [Site("head_top", "head", (0.0, 0.0, L["head"]))]
    joint["chest"] = (0.0, 0.0, L["pelvis"])
    end["pelvis"] = joint["chest"]
    joint["head"] = (0.0, 0.0, L["chest"])
    end["chest"] = joint["head"]
    end["head"] = (0.0, 0.0, L["head"])
    for s in SIDES:
        k = sign[s]
        joint[f"upper_arm_{s}"] = (
            0.0,
            k * L["shoulder_width"] / 2,
            L["chest"] - ratios.shoulder_drop * height_m,
        )
        joint[f"forearm_{s}"] = end[f"upper_arm_{s}"] = (0.0, 0.0, -L["upper_arm"])
        joint[f"hand_{s}"] = end[f"forearm_{s}"] = (0.0, 0.0, -L["forearm"])
        end[f"hand_{s}"] = (0.0, 0.0, -L["hand"])
        joint[f"thigh_{s}"] = (0.0, k * L["hip_width"] / 2, 0.0)
        joint[f"shank_{s}"] = end[f"thigh_{s}"] = (0.0, 0.0, -L["thigh"])
        joint[f"foot_{s}"] = end[f"shank_{s}"] = (0.0, 0.0, -L["shank"])
        end[f"foot_{s}"] = (foot_len - heel, 0.0, -ah)
        sites += [
            Site(f"heel_{s}", f"foot_{s}", (-heel, 0.0, -ah)),
            Site(f"ball_{s}", f"foot_{s}", (ratios.ball_fraction * foot_len - heel, 0.0, -ah)),
            Site(f"toe_{s}", f"foot_{s}", (foot_len - heel, 0.0, -ah)),
            # front of the shank just below the kneecap: the contact point when kneeling
            Site(
                f"knee_{s}", f"shank_{s}", (ratios.knee_front * height_m, 0.0, -ratios.knee_front * height_m)
            ),
        ]
    segments = list(BODY_SEGMENTS)
    if hands:
        for s in SIDES:
            _add_hand(s, L["hand"], hand_ratios, joint, end, sites)
            segments += [finger_segment(f, k, s) for f in FINGERS for k in (1, 2, 3)]
    return Skeleton(
        segments=tuple(segments),
        parents=tuple(PARENT[n] for n in segments),
        p_parent_joint=np.array([joint[n] for n in segments]),
        p_segment_end=np.array([end[n] for n in segments]),
        sites=tuple(sites),
    )


def _add_hand(side, hand_len, hr: HandRatios, joint, end, sites) -> None:
    palmar = -1.0 if side == "l" else 1.0  # the palm faces -y (left) or +y (right)

    def flu(v):  # (forward, palmar, down) -> FLU
        return np.array([v[0], palmar * v[1], -v[2]])

    for f in FINGERS:
        bones = hr.phalanges[f]
        d = flu(hr.thumb_direction) if f == "thumb" else np.array([0.0, 0.0, -1.0])
        d = d / np.linalg.norm(d)
        joint[finger_segment(f, 1, side)] = tuple(flu(hr.base[f]) * hand_len)
        for k in (1, 2, 3):
            name = finger_segment(f, k, side)
            e = tuple(d * bones[k - 1] * hand_len)
            end[name] = e
            if k < 3:
                joint[finger_segment(f, k + 1, side)] = e
        sites.append(Site(f"{f}_tip_{side}", finger_segment(f, 3, side), end[finger_segment(f, 3, side)]))


def skeleton_from_offsets(
    segments,
    parents,
    p_parent_joint,
    p_segment_end,
    sites=(),
) -> Skeleton:
    """A skeleton from explicit N-pose offsets (m), e.g. taken from a BVH hierarchy.

    Thin wrapper over :class:`Skeleton` that accepts any sequences.
    """
    return Skeleton(
        segments=tuple(segments),
        parents=tuple(parents),
        p_parent_joint=np.asarray(p_parent_joint, dtype=float),
        p_segment_end=np.asarray(p_segment_end, dtype=float),
        sites=tuple(sites),
    )
