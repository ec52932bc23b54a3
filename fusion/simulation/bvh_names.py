"""Which BVH joint drives which imucap segment: naming conventions, detection, ``--map`` files.

Detection works on the hierarchy (names and topology), not on a fixed list of full names:

1. every joint name is split into a side (``l``/``r``/none) and a base name
   (:func:`split_name`): any ``prefix:`` or ``a|b|`` path (Mixamo's ``mixamorig:``), Rigify's
   ``DEF-``/``ORG-``/``MCH-``, case and separators are dropped; the side is a ``Left``/``Right``
   word, an ``L_``/``_L``/``.L``/`` L `` marker, or a Daz/CMU-style initial ``l``/``r``/``L``
   before a capital (``rShldr``, ``LHipJoint``);
2. the distal limb joints are found by base name (:data:`LIMB_NAMES`): forearm, hand, shank,
   foot; the upper arm and the thigh are then the nearest ancestor with an upper-arm/thigh name,
   else the forearm's/shank's parent (so CMU 131's ``LeftShoulder``, the upper arm there, and
   Mixamo's ``LeftShoulder``, a clavicle, both come out right);
3. the pelvis is the lowest common ancestor of the two thighs, the chest that of the two upper
   arms, the head the joint named ``head`` (or Rigify's top ``spine.NNN``) above the chest.

Conventions this covers (the label :attr:`SegmentMap.convention` reports): CMU (ASF-derived and
MotionBuilder-style exports), CMU Daz/Poser (``hip, abdomen, chest, rShldr, rThigh, rShin``),
Unity/VRM humanoid (``UpperArm_L``/``LeftUpperArm``, Bandai Namco's ``joint_Root`` above
``Hips``), Mixamo (with or without ``mixamorig:``), MotionBuilder/HumanIK (``Reference`` root),
Blender Rigify (``DEF-thigh.L``, ``spine.001``), 3ds Max Biped (``Bip01 L Thigh``).

Anything else: a ``--map FILE.json`` object ``{"pelvis": "MyHips", "thigh_l": "LeftThigh", ...}``
(imucap segment -> the file's joint name), checked by :func:`segments_from_map`.

Joints the body model does not have (clavicles, extra spine and neck joints, twist bones,
toes) are composed: a segment's orientation is its joint's world rotation, so every file joint
between two segments' joints is part of the joint angle between them; :func:`composition_notes`
says which.

Pure functions on a parsed BVH (anything with ``names``, ``parents``, ``offsets``).
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np

from fusion.skeleton.segments import BODY_SEGMENTS, HAND_SEGMENTS, PARENT

__all__ = [
    "LIMB_NAMES",
    "MAP_FORMAT",
    "SegmentMap",
    "split_name",
    "detect_segments",
    "segments_from_map",
    "composition_notes",
    "coupling_notes",
]

#: base names (lower case, no separators, side removed) per limb segment, in order of preference
LIMB_NAMES: dict[str, tuple[str, ...]] = {
    "upper_arm": ("upperarm", "arm", "uparm", "shldr", "humerus", "shoulder"),
    "forearm": ("forearm", "lowerarm", "lowarm", "elbow", "radius"),
    "hand": ("hand", "wrist"),
    "thigh": ("upleg", "upperleg", "thigh", "hip", "femur"),
    "shank": ("leg", "lowerleg", "lowleg", "shin", "knee", "calf", "tibia"),
    "foot": ("foot", "ankle"),
}

#: how a ``--map`` file looks (shown in errors and in docs/skeleton.md)
MAP_FORMAT = (
    '{"pelvis": "Hips", "chest": "Spine2", "head": "Head", '
    '"upper_arm_l": "LeftArm", "forearm_l": "LeftForeArm", "hand_l": "LeftHand", '
    '"thigh_l": "LeftUpLeg", "shank_l": "LeftLeg", "foot_l": "LeftFoot", ... the same for _r}'
    " (imucap segment -> the file's joint name; every body segment: "
    + ", ".join(BODY_SEGMENTS)
    + "; phalanges like index1_l are optional)"
)

_BASES = {b for names in LIMB_NAMES.values() for b in names} | {"collar", "clavicle", "toe", "toes"}
_PREFIX = re.compile(r"^(?:def|org|mch)[-_.]", re.IGNORECASE)


@dataclass(frozen=True)
class SegmentMap:
    """The result of mapping: which joint drives each segment and what was composed.

    Attributes
    ----------
    convention : str
        The naming convention recognised (``"cmu"``, ``"daz"``, ``"unity"``, ``"mixamo"``,
        ``"humanik"``, ``"rigify"``, ``"biped"``, ``"generic"``), or ``"map file"``.
    seg_joint : dict of str to int
        imucap segment -> joint index.
    notes : tuple of str
        One line per composition (file joints folded into a joint angle, joints left out).
    """

    convention: str
    seg_joint: dict
    notes: tuple[str, ...]

    def joint_names(self, names) -> dict[str, str]:
        """imucap segment -> the file's joint name."""
        return {s: names[j] for s, j in self.seg_joint.items()}


def split_name(raw: str) -> tuple[str | None, str, str]:
    """``(side, base, index)`` of a joint name: side ``"l"``/``"r"``/None, the base name (lower
    case, letters and digits only, no side, no trailing index) and a trailing index such as
    Rigify's ``.001`` or ``""``.

    >>> split_name("mixamorig:LeftForeArm"), split_name("DEF-upper_arm.L.001"), split_name("rShldr")
    (('l', 'forearm', ''), ('l', 'upperarm', '001'), ('r', 'shldr', ''))
    """
    name = re.split(r"[:|]", raw)[-1].strip()
    name = _PREFIX.sub("", name)
    side = None
    index = ""
    m = re.search(r"[._ ](\d{3})$", name)  # Rigify's spine.001, thigh.L.001
    if m:
        index, name = m.group(1), name[: m.start()]
    low = name.lower()
    for word, s in (("left", "l"), ("right", "r")):
        if low.startswith(word) and len(low) > len(word):
            side, name = s, name[len(word) :]
            break
        if low.endswith(word) and len(low) > len(word) and not low[-len(word) - 1].isalpha():
            side, name = s, name[: -len(word)]
            break
    if side is None:
        m = re.match(r"^([LlRr])[_. ]", name) or re.search(r"[_. ]([LlRr])$", name)
        if m:
            side = m.group(1).lower()
            name = name[: m.start()] + name[m.end() :] if m.start() == 0 else name[: m.start()]
        elif re.match(r"^[lrLR][A-Z]", name) or (
            name[:1] in ("l", "r") and re.sub(r"[^a-z0-9]", "", name[1:].lower()) in _BASES
        ):  # Daz rShldr, CMU LHipJoint and lhand
            side, name = name[0].lower(), name[1:]
        else:
            m = re.search(r"(?:^|[ _.])([LR])(?:[ _.])", name)  # Bip01 L Thigh
            if m:
                side = m.group(1).lower()
                name = name[: m.start()] + " " + name[m.end() :]
    base = re.sub(r"[^a-z0-9]", "", name.lower())
    if base.startswith("bip01") and len(base) > 5:
        base = base[5:]
    return side, base, index


def _ancestors(parents, j: int) -> list[int]:
    out = []
    j = int(parents[j])
    while j >= 0:
        out.append(j)
        j = int(parents[j])
    return out


def _lca(parents, a: int, b: int) -> int:
    anc_a = [a] + _ancestors(parents, a)
    for k in [b] + _ancestors(parents, b):
        if k in anc_a:
            return k
    return -1


def _find(split, side, bases, among=None) -> int | None:
    """The joint of ``side`` whose base is the earliest in ``bases`` (ties: no index first, then
    file order), optionally only among the joint indices ``among``."""
    best = None
    for j, (s, b, idx) in enumerate(split):
        if s != side or b not in bases or (among is not None and j not in among):
            continue
        key = (bases.index(b), idx != "", idx, j)
        if best is None or key < best[0]:
            best = (key, j)
    return None if best is None else best[1]


def _descendants(parents, j: int) -> set[int]:
    out = set()
    for k in range(len(parents)):
        if j in _ancestors(parents, k):
            out.add(k)
    return out


def _label(names, split) -> str:
    raw = " ".join(names)
    if re.search(r"(?:^|\s)(?:DEF|ORG|MCH)[-_.]", raw) or re.search(r"upper_arm[._]L", raw):
        return "rigify"
    if "mixamorig" in raw.lower():
        return "mixamo"
    bases = {b for _, b, _ in split}
    if {"abdomen", "shldr"} & bases or "buttock" in bases:
        return "daz"
    if re.search(r"Bip\d\d", raw):
        return "biped"
    if {"upperarm", "lowerleg", "upperleg"} & bases:
        return "unity"
    if "hipjoint" in bases or ({"hip", "knee"} <= bases):
        return "cmu"
    if {"upleg", "forearm"} <= bases:
        return "mixamo" if any(":" in n for n in names) else "humanik/mixamo without prefix"
    return "generic"


def _no_match_error(bvh, missing) -> ValueError:
    return ValueError(
        f"cannot tell which BVH joints are the segments {missing}: the file's joints are "
        f"{list(bvh.names)}. Write a --map FILE.json that names them, e.g. {MAP_FORMAT}"
    )


def detect_segments(bvh) -> SegmentMap:
    """Map the body segments (and phalanges, when the file has all three of a finger) from the
    hierarchy; raises ValueError listing the joints and the ``--map`` format if it cannot."""
    names = list(bvh.names)
    parents = np.asarray(bvh.parents)
    split = [split_name(n) for n in names]
    out: dict[str, int] = {}
    for side in ("l", "r"):
        for upper, mid, distal in (("upper_arm", "forearm", "hand"), ("thigh", "shank", "foot")):
            m = _find(split, side, LIMB_NAMES[mid])
            if m is None:
                continue
            anc = _ancestors(parents, m)
            # the nearest same-side ancestor with an upper-limb name other than "shoulder" (a
            # clavicle in most files), the topmost of a run of that name (Rigify's twist
            # bones); else the parent (CMU 131's "LeftShoulder" is the upper arm)
            u = None
            for k in anc:
                s, b, _ = split[k]
                if s != side:
                    break
                if u is not None:
                    if b != split[u][1]:
                        break
                    u = k
                elif b in LIMB_NAMES[upper] and b != "shoulder":
                    u = k
            if u is None and anc:
                u = anc[0]
            d = _find(split, side, LIMB_NAMES[distal], among=_descendants(parents, m))
            out[f"{mid}_{side}"] = m
            if u is not None:
                out[f"{upper}_{side}"] = u
            if d is not None:
                out[f"{distal}_{side}"] = d
    if "thigh_l" in out and "thigh_r" in out:
        p = _lca(parents, out["thigh_l"], out["thigh_r"])
        if p >= 0:
            out["pelvis"] = p
    if "upper_arm_l" in out and "upper_arm_r" in out:
        c = _lca(parents, out["upper_arm_l"], out["upper_arm_r"])
        if c >= 0 and c != out.get("pelvis"):
            out["chest"] = c
    if "chest" in out:
        above = _descendants(parents, out["chest"])
        h = _find(split, None, ("head",), among=above)
        if h is None:  # Rigify: the last spine.NNN above the chest
            spines = [k for k in above if split[k][1] == "spine" and split[k][0] is None]
            if spines:
                h = max(spines, key=lambda k: (split[k][2], k))
        if h is not None:
            out["head"] = h
    _add_fingers(split, out)
    missing = [s for s in BODY_SEGMENTS if s not in out]
    if missing:
        raise _no_match_error(bvh, missing)
    seg_joint = {s: out[s] for s in BODY_SEGMENTS} | {s: out[s] for s in HAND_SEGMENTS if s in out}
    return SegmentMap(_label(names, split), seg_joint, composition_notes(bvh, seg_joint))


_FINGER_BASES = {
    "thumb": ("thumb",),
    "index": ("index", "handindex", "finger1"),
    "middle": ("middle", "mid", "handmiddle", "finger2"),
    "ring": ("ring", "handring", "finger3"),
    "little": ("pinky", "little", "handpinky", "finger4"),
}


def _add_fingers(split, out: dict) -> None:
    """Phalanges ``<finger>1..3``, only when all three of a finger are there."""
    for side in ("l", "r"):
        for finger, bases in _FINGER_BASES.items():
            found = []
            for k in (1, 2, 3):
                want = tuple(f"{b}{k}" for b in bases) + tuple(f"{b}0{k}" for b in bases)
                found.append(_find(split, side, want))
            if all(j is not None for j in found):
                for k, j in zip((1, 2, 3), found):
                    out[f"{finger}{k}_{side}"] = j


def segments_from_map(bvh, mapping: dict) -> SegmentMap:
    """A :class:`SegmentMap` from a ``--map`` object (imucap segment -> joint name).

    Raises ValueError naming an unknown segment, a joint the file does not have (with the
    file's joints), or the body segments the map leaves out.
    """
    if not isinstance(mapping, dict) or not all(
        isinstance(k, str) and isinstance(v, str) for k, v in mapping.items()
    ):
        raise ValueError(f"the map must be a JSON object of segment -> joint name, e.g. {MAP_FORMAT}")
    known = set(BODY_SEGMENTS) | set(HAND_SEGMENTS)
    bad = [k for k in mapping if k not in known]
    if bad:
        raise ValueError(f"unknown segment(s) {bad} in the map; segments are {', '.join(BODY_SEGMENTS)}")
    names = list(bvh.names)
    absent = [v for v in mapping.values() if v not in names]
    if absent:
        raise ValueError(
            f"the map names joint(s) {absent} that the BVH does not have; its joints are {names}"
        )
    missing = [s for s in BODY_SEGMENTS if s not in mapping]
    if missing:
        raise ValueError(f"the map leaves out the segment(s) {missing}; the format is {MAP_FORMAT}")
    seg_joint = {s: names.index(mapping[s]) for s in BODY_SEGMENTS}
    seg_joint |= {s: names.index(mapping[s]) for s in HAND_SEGMENTS if s in mapping}
    parents = np.asarray(bvh.parents)
    for s, j in seg_joint.items():
        p = PARENT[s]
        if p is not None and seg_joint[p] not in _ancestors(parents, j):
            raise ValueError(
                f"the map puts {s} on {names[j]!r}, which is not below {p}'s joint "
                f"{names[seg_joint[p]]!r} in the hierarchy"
            )
    return SegmentMap("map file", seg_joint, composition_notes(bvh, seg_joint))


def composition_notes(bvh, seg_joint: dict) -> tuple[str, ...]:
    """One line per file joint the body model does not have: the joints between a segment's
    joint and its parent segment's (composed into that joint angle), and the joints below the
    distal segments (toes, end joints: left out, the segment is rigid)."""
    names = list(bvh.names)
    parents = np.asarray(bvh.parents)
    notes = []
    for s, j in seg_joint.items():
        p = PARENT[s]
        if p is None or p not in seg_joint:
            continue
        between = []
        for k in _ancestors(parents, j):
            if k == seg_joint[p]:
                break
            between.append(names[k])
        if between:
            notes.append(
                f"{s} ({names[j]}): composes {', '.join(reversed(between))} into the {p}-{s} joint angle"
            )
    used = set(seg_joint.values())
    for s in ("head", "hand_l", "hand_r", "foot_l", "foot_r"):
        if s not in seg_joint:
            continue
        below = [names[k] for k in sorted(_descendants(parents, seg_joint[s])) if k not in used]
        if below:
            more = f" and {len(below) - 6} more" if len(below) > 6 else ""
            notes.append(
                f"{s} ({names[seg_joint[s]]}): {', '.join(below[:6])}{more} not modelled, "
                "the segment is rigid"
            )
    return tuple(notes)


def coupling_notes(bvh, seg_joint: dict) -> tuple[str, ...]:
    """One line per joint the body model couples rather than measures (no node on it): the neck
    and the clavicles (:mod:`fusion.skeleton.coupled_joints`: the 3D view's, the BVH export's,
    the VMC stream's), and the toes, at rest on the foot; with what the file has there. Not
    scored: the measured joint angles span them (chest-head, chest-upper arm, the rigid foot)."""
    names = list(bvh.names)
    parents = np.asarray(bvh.parents)

    def between(s: str) -> list[str]:
        p = PARENT[s]
        if s not in seg_joint or p not in seg_joint:
            return []
        out = []
        for k in _ancestors(parents, seg_joint[s]):
            if k == seg_joint[p]:
                break
            out.append(names[k])
        return out[::-1]

    def has(found: list[str]) -> str:
        return f"the file's {', '.join(found)} composed into it" if found else "the file has none"

    notes = [f"neck: coupled, halfway from the chest to the head ({has(between('head'))})"]
    for side in "lr":
        found = between(f"upper_arm_{side}")
        notes.append(
            f"clavicle_{side}: coupled, rises with the upper arm above the chest's horizontal plane "
            f"({has(found)}, in the chest-upper_arm_{side} angle)"
        )
    used = set(seg_joint.values())
    for side in "lr":
        s = f"foot_{side}"
        below = (
            [names[k] for k in sorted(_descendants(parents, seg_joint[s])) if k not in used]
            if s in seg_joint
            else []
        )
        notes.append(
            f"toes_{side}: at rest on the foot ({has(below[:1]).replace('composed into it', 'not measured')})"
        )
    return tuple(notes)
