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

__all__ = ["ASSIGNMENTS_FILE", "load_assignments", "save_assignments"]

log = logging.getLogger("imucap.sessions")

ASSIGNMENTS_FILE = "slimevr_trackers.json"


def load_assignments(root: Path) -> dict[str, dict[int, str]]:
    """``{board MAC text: {sensor id: segment}}`` from ``root``; {} if missing or unreadable
    (logged); entries with an unknown segment are left out (logged)."""
    p = Path(root) / ASSIGNMENTS_FILE
    if not p.is_file():
        return {}
    try:
        boards = json.loads(p.read_text(encoding="utf-8"))["boards"]
        out = {}
        for mac, per in boards.items():
            out[str(mac)] = {int(s): seg for s, seg in per.items() if seg in ALL_SEGMENTS}
            if len(out[str(mac)]) != len(per):
                log.warning("%s: board %s has unknown segments, left out", p, mac)
        return out
    except (OSError, ValueError, KeyError, TypeError, AttributeError) as exc:
        log.warning("ignoring unreadable %s: %s", p, exc)
        return {}


def save_assignments(root: Path, assignments: dict[str, dict[int, str]]) -> None:
    """Write ``assignments`` (as :func:`load_assignments` returns them) atomically; OSError if
    the disk refuses."""
    data = {
        "boards": {mac: {str(s): seg for s, seg in sorted(per.items())} for mac, per in assignments.items()}
    }
    with atomic_write(Path(root) / ASSIGNMENTS_FILE) as f:
        f.write(json_text(data, indent=1, what=ASSIGNMENTS_FILE))
