"""The segments assigned from the studio, kept across restarts: the SlimeVR trackers' per board
(its MAC) and every other node's per gateway.

Both files hold one table (:mod:`backend.ingest.segment_assignments`) under one key:

- ``<sessions>/slimevr_trackers.json``: ``{"boards": {"aa:bb:cc:dd:ee:ff": {"0": "pelvis", ...}}}``
  (sensor id -> segment). A board that reconnects, today or after a restart, finds its trackers
  on their segments again (:meth:`backend.ingest.slimevr_feed.SlimeVRFeed.assign`). The same file
  keeps, under ``"actors"``, the actor each board is in and its trackers' node ids there
  (:mod:`backend.ingest.slimevr_actors`; :func:`load_tracker_actors`, :func:`save_tracker_actors`);
- ``<sessions>/node_segments.json``: ``{"gateways": {"1": {"3": "thigh_l", "4": null}}}``
  (gateway id -> node id -> segment, null: none), in place of what the nodes announce
  (``Ingest.node_segments``); a node keeps it when it says hello again, today or after a restart.
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass
from pathlib import Path

from backend.files import atomic_write, json_text
from backend.ingest.segment_assignments import Assignments, from_json, to_json
from backend.ingest.slimevr_actors import ActorTable

__all__ = [
    "AssignmentFile",
    "TRACKERS",
    "NODES",
    "load_assignments",
    "save_assignments",
    "load_tracker_actors",
    "save_tracker_actors",
]

log = logging.getLogger("imucap.sessions")


@dataclass(frozen=True)
class AssignmentFile:
    """Where one table is kept: the file's name in the sessions folder, the key it is under."""

    name: str
    key: str


#: the SlimeVR trackers' segments, by board MAC
TRACKERS = AssignmentFile("slimevr_trackers.json", "boards")
#: every other node's segment, by gateway id
NODES = AssignmentFile("node_segments.json", "gateways")


def load_assignments(root: Path, file: AssignmentFile = TRACKERS) -> Assignments:
    """The table kept in ``file`` under ``root``; {} if missing or unreadable (logged); entries
    with an unknown segment are left out (logged)."""
    p = Path(root) / file.name
    if not p.is_file():
        return {}
    try:
        return from_json(json.loads(p.read_text(encoding="utf-8"))[file.key], str(p))
    except (OSError, ValueError, KeyError, TypeError, AttributeError) as exc:
        log.warning("ignoring unreadable %s: %s", p, exc)
        return {}


def save_assignments(root: Path, assignments: Assignments, file: AssignmentFile = TRACKERS) -> None:
    """Write ``assignments`` (as :func:`load_assignments` returns them) to ``file`` atomically,
    keeping what else the file holds; OSError if the disk refuses."""
    _write(Path(root) / file.name, file.key, to_json(assignments))


def load_tracker_actors(root: Path) -> ActorTable:
    """The SlimeVR boards' actors and node ids kept in ``slimevr_trackers.json`` (``"actors"``);
    empty if missing or unreadable (logged; a bad entry is left out, logged)."""
    p = Path(root) / TRACKERS.name
    try:
        return ActorTable.from_json(_read(p).get("actors") or {}, str(p))
    except AttributeError as exc:
        log.warning("ignoring the unreadable actors of %s: %s", p, exc)
        return ActorTable()


def save_tracker_actors(root: Path, table: ActorTable) -> None:
    """Write ``table`` into ``slimevr_trackers.json`` (the segments kept) atomically; OSError if
    the disk refuses."""
    _write(Path(root) / TRACKERS.name, "actors", table.to_json())


def _read(p: Path) -> dict:
    """A kept file's JSON object; {} if it is missing or unreadable (logged)."""
    if not p.is_file():
        return {}
    try:
        data = json.loads(p.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        log.warning("ignoring unreadable %s: %s", p, exc)
        return {}
    return data if isinstance(data, dict) else {}


def _write(p: Path, key: str, value) -> None:
    data = {**_read(p), key: value}
    with atomic_write(p) as f:
        f.write(json_text(data, indent=1, what=p.name))
