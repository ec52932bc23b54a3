"""Canonical segment names of the body (paper Fig. 2a) and the hands (paper Fig. 2b).

A node is strapped to one segment. These names are the vocabulary shared by the wire
protocol's hello message, the virtual suit, the skeleton and the exports.

Body: 15 segments, the paper's 15-node layout, pelvis as the root.
Hands: per side a palm (the body's ``hand_<side>`` segment) and three phalanges per
finger, numbered 1 (proximal, nearest the palm) to 3 (distal); for the thumb 1 is the
metacarpal, 2 the proximal and 3 the distal phalanx.
"""

from __future__ import annotations

__all__ = [
    "SIDES",
    "FINGERS",
    "BODY_SEGMENTS",
    "HAND_SEGMENTS",
    "ALL_SEGMENTS",
    "PARENT",
    "finger_segment",
    "segment_index",
]

SIDES = ("l", "r")
FINGERS = ("thumb", "index", "middle", "ring", "little")

BODY_SEGMENTS: tuple[str, ...] = (
    "pelvis",
    "chest",
    "head",
    "upper_arm_l",
    "forearm_l",
    "hand_l",
    "upper_arm_r",
    "forearm_r",
    "hand_r",
    "thigh_l",
    "shank_l",
    "foot_l",
    "thigh_r",
    "shank_r",
    "foot_r",
)


def finger_segment(finger: str, phalanx: int, side: str) -> str:
    """Name of one phalanx, e.g. ``finger_segment("index", 2, "l") == "index2_l"``."""
    if finger not in FINGERS:
        raise ValueError(f"unknown finger {finger!r}; expected one of {FINGERS}")
    if phalanx not in (1, 2, 3):
        raise ValueError(f"phalanx must be 1, 2 or 3, got {phalanx!r}")
    if side not in SIDES:
        raise ValueError(f"side must be 'l' or 'r', got {side!r}")
    return f"{finger}{phalanx}_{side}"


HAND_SEGMENTS: tuple[str, ...] = tuple(
    finger_segment(f, k, s) for s in SIDES for f in FINGERS for k in (1, 2, 3)
)

ALL_SEGMENTS: tuple[str, ...] = BODY_SEGMENTS + HAND_SEGMENTS


def _parents() -> dict[str, str | None]:
    p: dict[str, str | None] = {"pelvis": None, "chest": "pelvis", "head": "chest"}
    for s in SIDES:
        p[f"upper_arm_{s}"] = "chest"
        p[f"forearm_{s}"] = f"upper_arm_{s}"
        p[f"hand_{s}"] = f"forearm_{s}"
        p[f"thigh_{s}"] = "pelvis"
        p[f"shank_{s}"] = f"thigh_{s}"
        p[f"foot_{s}"] = f"shank_{s}"
        for f in FINGERS:
            p[finger_segment(f, 1, s)] = f"hand_{s}"
            p[finger_segment(f, 2, s)] = finger_segment(f, 1, s)
            p[finger_segment(f, 3, s)] = finger_segment(f, 2, s)
    return p


#: parent segment of every segment (``None`` for the root, the pelvis)
PARENT: dict[str, str | None] = _parents()

_INDEX = {name: i for i, name in enumerate(ALL_SEGMENTS)}


def segment_index(name: str) -> int:
    """Index of a segment in :data:`ALL_SEGMENTS` (stable across versions; used on the wire)."""
    try:
        return _INDEX[name]
    except KeyError:
        raise ValueError(f"unknown segment {name!r}; see fusion.skeleton.segments.ALL_SEGMENTS") from None
