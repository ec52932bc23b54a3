"""A sensor's name to a body segment: "Right Upper Leg" -> ``thigh_r``, "Pelvis" -> ``pelvis``.

The name is lower-cased and split into words; a side word (left/right, l/r) and a part
(one or two words) must be all it says, apart from words such as "sensor", "imu" or a number.
Anything else (an unknown part, a part that needs a side without one) gives None: the user
maps it with ``--map``.
"""

from __future__ import annotations

import re

from fusion.skeleton.segments import ALL_SEGMENTS

__all__ = ["PARTS", "segment_from_name", "read_segment_map"]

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


def read_segment_map(path) -> dict[str, str]:
    """A ``{sensor name or file name: segment}`` JSON object (``--map``, ``segments.json``).

    Raises :class:`~backend.sessions.importers.recording.ImportFailed` naming the file and the
    entry for anything else."""
    import json
    from pathlib import Path

    from backend.sessions.importers.recording import ImportFailed

    path = Path(path)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ImportFailed(f"cannot read the segment map {path}: {exc.strerror or exc}") from None
    except ValueError as exc:
        raise ImportFailed(f'{path}: not JSON ({exc}); write {{"sensor name": "segment", ...}}') from None
    if not isinstance(data, dict):
        raise ImportFailed(f'{path}: expected a JSON object {{"sensor name": "segment", ...}}')
    for key, seg in data.items():
        if seg not in ALL_SEGMENTS:
            raise ImportFailed(
                f"{path}: {key!r} maps to {seg!r}, not a segment; use one of {', '.join(ALL_SEGMENTS[:15])}, "
                "or a phalanx such as index2_l"
            )
    return {str(k): str(v) for k, v in data.items()}
