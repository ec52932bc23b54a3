"""The segments SlimeVR trackers are assigned to, kept per board (its MAC) across restarts.

``<sessions>/slimevr_trackers.json``: ``{"boards": {"aa:bb:cc:dd:ee:ff": {"0": "pelvis", ...}}}``
(sensor id -> segment). A board that reconnects, today or after a restart, finds its trackers
on their segments again (:meth:`backend.ingest.slimevr_feed.SlimeVRFeed.assign`).
"""

from __future__ import annotations

import json
import logging
from pathlib import Path

from backend.files import atomic_write, json_text
from fusion.skeleton.segments import ALL_SEGMENTS

__all__ = [
    "ASSIGNMENTS_FILE",
    "load_assignments",
    "save_assignments",
    "assignments_to_json",
    "assignments_from_json",
]

log = logging.getLogger("imucap.sessions")

ASSIGNMENTS_FILE = "slimevr_trackers.json"


def load_assignments(root: Path) -> dict[str, dict[int, str]]:
    """``{board MAC text: {sensor id: segment}}`` from ``root``; {} if missing or unreadable
    (logged); entries with an unknown segment are left out (logged)."""
    p = Path(root) / ASSIGNMENTS_FILE
    if not p.is_file():
        return {}
    try:
        return assignments_from_json(json.loads(p.read_text(encoding="utf-8"))["boards"], str(p))
    except (OSError, ValueError, KeyError, TypeError, AttributeError) as exc:
        log.warning("ignoring unreadable %s: %s", p, exc)
        return {}


def assignments_to_json(assignments: dict[str, dict[int, str]]) -> dict[str, dict[str, str]]:
    """As JSON keeps them (a session's ``slimevr_trackers``, the file's ``boards``)."""
    return {mac: {str(s): seg for s, seg in sorted(per.items())} for mac, per in assignments.items()}


def assignments_from_json(boards: dict, where: str = "session") -> dict[str, dict[int, str]]:
    """The inverse of :func:`assignments_to_json`; unknown segments are left out (logged naming
    ``where``). ValueError/TypeError/AttributeError for a wrong shape."""
    out = {}
    for mac, per in boards.items():
        out[str(mac)] = {int(s): seg for s, seg in per.items() if seg in ALL_SEGMENTS}
        if len(out[str(mac)]) != len(per):
            log.warning("%s: board %s has unknown segments, left out", where, mac)
    return out


def save_assignments(root: Path, assignments: dict[str, dict[int, str]]) -> None:
    """Write ``assignments`` (as :func:`load_assignments` returns them) atomically; OSError if
    the disk refuses."""
    data = {"boards": assignments_to_json(assignments)}
    with atomic_write(Path(root) / ASSIGNMENTS_FILE) as f:
        f.write(json_text(data, indent=1, what=ASSIGNMENTS_FILE))
