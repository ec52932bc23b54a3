"""Segments assigned from the studio, in place of what a node says: one table shape for every kind.

A table is ``{identity: {node id: segment or None}}``: ``identity`` names what the node ids
belong to, and a stored None means "no segment" (the node stays out of the figure), while a
node that is not in the table keeps the segment it announces. Two tables use this shape:

- the SlimeVR trackers' (``SlimeVRFeed.assignments``): identity the board's MAC text, since a
  board can be put in any actor (:mod:`backend.ingest.slimevr_actors`); trackers announce no
  segment at all;
- every other node's (``Ingest.node_segments``: imucap suits over UDP or CAN, x-IMU3 devices):
  identity the gateway id as text (:func:`gateway_key`), applied by the hub to every hello or
  config the node sends (:func:`effective`), so it holds when the node announces itself again.

Sessions record both tables in their metadata (``slimevr_trackers``, ``node_segments``) and
replay, reprocessing, exports and playback apply them again; the server keeps them in
``<sessions>/slimevr_trackers.json`` and ``<sessions>/node_segments.json``
(:mod:`backend.sessions.tracker_assignments`).
"""

from __future__ import annotations

import dataclasses
import logging

from backend.protocol.layout import MAX_NODE_ID, NodeConfig
from fusion.skeleton.segments import ALL_SEGMENTS

__all__ = [
    "Assignments",
    "gateway_key",
    "check_assignment",
    "assign",
    "unassign",
    "assigned",
    "effective",
    "to_json",
    "from_json",
]

log = logging.getLogger("imucap.ingest")

#: ``{identity: {node id: segment or None}}``
Assignments = dict[str, dict[int, str | None]]

_UNSET = object()


def gateway_key(gateway_id: int) -> str:
    """The identity of a gateway's nodes in a table: its id as decimal text."""
    return str(int(gateway_id))


def check_assignment(node: int, segment: str | None) -> None:
    """ValueError (what is wrong, what is expected) for a node id beyond 0..63 or an unknown
    segment (:data:`fusion.skeleton.segments.ALL_SEGMENTS`; None is allowed)."""
    if not 0 <= int(node) <= MAX_NODE_ID:
        raise ValueError(f"node id must be 0..{MAX_NODE_ID}, got {node}")
    if segment is not None and segment not in ALL_SEGMENTS:
        raise ValueError(
            f"unknown segment {segment!r}; choose one of {', '.join(ALL_SEGMENTS)}, or null for none"
        )


def assign(table: Assignments, identity: str, node: int, segment: str | None) -> None:
    """Put ``node`` of ``identity`` on ``segment`` (None: on none). ValueError as
    :func:`check_assignment`."""
    check_assignment(node, segment)
    table.setdefault(str(identity), {})[int(node)] = segment


def unassign(table: Assignments, identity: str, node: int) -> bool:
    """Drop ``node`` of ``identity`` from the table (it keeps what it announces again); True if
    it was there."""
    per = table.get(str(identity))
    if per is None or int(node) not in per:
        return False
    del per[int(node)]
    if not per:
        del table[str(identity)]
    return True


def assigned(table: Assignments, identity: str, node: int, default=_UNSET):
    """The segment ``node`` of ``identity`` is assigned (a name or None); ``default`` (None if
    not given) if the table does not name it."""
    per = table.get(str(identity), {})
    if int(node) in per:
        return per[int(node)]
    return None if default is _UNSET else default


def effective(table: Assignments, gateway_id: int, cfg: NodeConfig) -> NodeConfig:
    """``cfg`` as announced by node ``cfg.node`` of ``gateway_id``, with the table's segment in
    place of the announced one if the table names the node."""
    seg = assigned(table, gateway_key(gateway_id), cfg.node, cfg.segment)
    return cfg if seg == cfg.segment else dataclasses.replace(cfg, segment=seg)


def to_json(table: Assignments) -> dict[str, dict[str, str | None]]:
    """As JSON keeps it (a session's metadata, the saved files): node ids as text, sorted."""
    return {key: {str(n): seg for n, seg in sorted(per.items())} for key, per in sorted(table.items())}


def from_json(data: dict, where: str = "session") -> Assignments:
    """The inverse of :func:`to_json`; entries with an unknown segment or node id are left out
    (logged naming ``where``). ValueError/TypeError/AttributeError for a wrong shape."""
    out: Assignments = {}
    for key, per in data.items():
        kept = {}
        for n, seg in per.items():
            try:
                check_assignment(int(n), seg)
            except (ValueError, TypeError):
                continue
            kept[int(n)] = seg
        if len(kept) != len(per):
            log.warning("%s: %s has unknown segments or node ids, left out", where, key)
        out[str(key)] = kept
    return out
