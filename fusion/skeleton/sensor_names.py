"""A sensor's name to a body segment: "Right Upper Leg" -> ``thigh_r``, "Pelvis" -> ``pelvis``.

Used wherever a device names itself: recordings made elsewhere (the importers) and live devices
(an x-IMU3's device name).

The name is lower-cased and split into words; a side word (left/right, l/r) and a part
(one or two words) must be all it says, apart from words such as "sensor", "imu" or a number.
Anything else (an unknown part, a part that needs a side without one) gives None: the user
maps the sensor (``imucap import --map``, or assigns the live node).
"""

from __future__ import annotations

import re

from fusion.skeleton.segments import ALL_SEGMENTS

__all__ = ["PARTS", "segment_from_name"]

#: words of a part -> segment stem (``_l``/``_r`` added for sided parts)
PARTS: dict[tuple[str, ...], tuple[str, bool]] = {
    ("pelvis",): ("pelvis", False),
    ("hip",): ("pelvis", False),
    ("hips",): ("pelvis", False),
    ("waist",): ("pelvis", False),
    ("sacrum",): ("pelvis", False),
    ("chest",): ("chest", False),
    ("sternum",): ("chest", False),
    ("torso",): ("chest", False),
    ("upper", "back"): ("chest", False),
    ("head",): ("head", False),
    ("upper", "arm"): ("upper_arm", True),
    ("upperarm",): ("upper_arm", True),
    ("forearm",): ("forearm", True),
    ("fore", "arm"): ("forearm", True),
    ("lower", "arm"): ("forearm", True),
    ("hand",): ("hand", True),
    ("wrist",): ("hand", True),
    ("upper", "leg"): ("thigh", True),
    ("thigh",): ("thigh", True),
    ("lower", "leg"): ("shank", True),
    ("shank",): ("shank", True),
    ("shin",): ("shank", True),
    ("calf",): ("shank", True),
    ("foot",): ("foot", True),
    ("ankle",): ("foot", True),
}
SIDES = {"left": "l", "l": "l", "right": "r", "r": "r"}
IGNORED = {"sensor", "imu", "imu3", "ximu3", "x", "tracker", "node", "the"}


def segment_from_name(name: str) -> str | None:
    """The segment a sensor's name says, or None if it says none (or says it ambiguously)."""
    if name.strip() in ALL_SEGMENTS:
        return name.strip()
    words = [w for w in re.split(r"[^a-z0-9]+", name.lower()) if w and w not in IGNORED and not w.isdigit()]
    sides = {SIDES[w] for w in words if w in SIDES}
    rest = tuple(w for w in words if w not in SIDES)
    if len(sides) > 1 or rest not in PARTS:
        return None
    stem, sided = PARTS[rest]
    if sided != bool(sides):
        return None
    return f"{stem}_{sides.pop()}" if sided else stem
