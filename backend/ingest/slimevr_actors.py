"""Which actor each SlimeVR board is in, and which node id each of its trackers is there.

SlimeVR-Server treats every tracker it sees as one body, and so does imucap: by default every
board (an ESP with one or two IMUs, an owoTrack phone) is in one actor, the gateway
:data:`DEFAULT_ACTOR`. The user can move a board to another actor: another SlimeVR actor
(:data:`DEFAULT_ACTOR` + 1, + 2, ... : a second person) or any other gateway's actor (an imucap
suit, the x-IMU3 devices' suit: a mixed actor whose other nodes imucap fuses).

Within its actor a tracker ``(MAC, sensor id)`` is a node: its id is allocated once (its sensor
id if that is free, else the lowest free id; in a gateway that is not a SlimeVR actor the highest
free one, away from the ids a suit numbers from 0) and kept in the table, so it stays the same
across reconnects from another address, restarts (the table is saved with the segments in
``<sessions>/slimevr_trackers.json`` under ``"actors"``) and in recordings (``meta.json``:
``slimevr_actors``). An actor holds at most 64 nodes (node ids are 6 bits).

The table is plain data: ``{MAC: Place(actor, {sensor: node})}``; its JSON form is
``{"aa:bb:cc:dd:ee:ff": {"actor": 61440, "nodes": {"0": 0, "1": 1}}}``.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

from backend.protocol.layout import MAX_NODE_ID

__all__ = [
    "Place",
    "ActorTable",
    "DEFAULT_ACTOR",
    "SLIMEVR_ACTORS",
    "is_slimevr_actor",
    "check_actor",
    "ActorFull",
]

log = logging.getLogger("imucap.ingest")

#: the actor (gateway id) every SlimeVR board is in until the user moves it
DEFAULT_ACTOR = 0xF000
#: SlimeVR actors are gateways DEFAULT_ACTOR .. DEFAULT_ACTOR + SLIMEVR_ACTORS - 1
SLIMEVR_ACTORS = 4096


def is_slimevr_actor(actor: int) -> bool:
    """True for the gateway ids of SlimeVR actors (no other source uses them)."""
    return DEFAULT_ACTOR <= int(actor) < DEFAULT_ACTOR + SLIMEVR_ACTORS


def check_actor(actor) -> int:
    """``actor`` as a gateway id; ValueError (what is expected) if it is not 0..65535."""
    if isinstance(actor, bool) or not isinstance(actor, int) or not 0 <= actor <= 0xFFFF:
        raise ValueError(
            f"an actor is a gateway id 0..65535 (SlimeVR actors {DEFAULT_ACTOR}.."
            f"{DEFAULT_ACTOR + SLIMEVR_ACTORS - 1}), got {actor!r}"
        )
    return int(actor)


class ActorFull(ValueError):
    """Every node id (64) of an actor is taken."""


@dataclass
class Place:
    """One board's actor (gateway id) and its trackers' node ids there (sensor id -> node id)."""

    actor: int = DEFAULT_ACTOR
    nodes: dict[int, int] = field(default_factory=dict)


class ActorTable:
    """Every board's :class:`Place`, by MAC text (also of boards not connected now)."""

    def __init__(self, places: dict[str, Place] | None = None):
        self.places: dict[str, Place] = dict(places or {})

    def actor_of(self, mac: str) -> int:
        """The actor board ``mac`` is in (:data:`DEFAULT_ACTOR` if the table does not name it)."""
        p = self.places.get(mac)
        return DEFAULT_ACTOR if p is None else p.actor

    def used(self, actor: int, but: str | None = None) -> dict[int, tuple[str, int]]:
        """Node ids of ``actor`` taken by trackers: ``{node: (MAC, sensor)}`` (not ``but``'s)."""
        return {
            n: (mac, s)
            for mac, p in self.places.items()
            if p.actor == actor and mac != but
            for s, n in p.nodes.items()
        }

    def node_of(self, mac: str, sensor: int) -> int | None:
        """The node id of tracker ``sensor`` of board ``mac`` in its actor, if it has one."""
        p = self.places.get(mac)
        return None if p is None else p.nodes.get(int(sensor))

    def allocate(self, mac: str, sensor: int, reserved=()) -> int:
        """The node id of tracker ``sensor`` of ``mac``, allocated now if it has none (not one
        of ``reserved``: the actor's own nodes in a gateway that is not a SlimeVR actor).
        ActorFull if its actor has no free id."""
        p = self.places.setdefault(mac, Place())
        if int(sensor) in p.nodes:
            return p.nodes[int(sensor)]
        taken = set(self.used(p.actor, mac)) | set(p.nodes.values()) | {int(r) for r in reserved}
        if is_slimevr_actor(p.actor):
            order = [int(sensor)] + list(range(MAX_NODE_ID + 1))
        else:
            order = list(range(MAX_NODE_ID, -1, -1))
        free = next((n for n in order if 0 <= n <= MAX_NODE_ID and n not in taken), None)
        if free is None:
            raise ActorFull(f"actor {p.actor} has no free node id: all 64 are taken")
        p.nodes[int(sensor)] = free
        return free

    def move(self, mac: str, actor: int, sensors, reserved=()) -> dict[int, int]:
        """Put board ``mac`` (its trackers ``sensors``, and any it had ids for) in ``actor``,
        with new node ids there; returns ``{sensor: node}``. ValueError for a bad actor,
        ActorFull (the table unchanged) if the actor has too few free ids."""
        actor = check_actor(actor)
        old = self.places.get(mac)
        if old is not None and old.actor == actor:
            return dict(old.nodes)
        keep = sorted(set(int(s) for s in sensors) | set(() if old is None else old.nodes))
        self.places[mac] = Place(actor)
        try:
            for s in keep:
                self.allocate(mac, s, reserved)
        except ActorFull:
            if old is None:
                del self.places[mac]
            else:
                self.places[mac] = old
            raise
        return dict(self.places[mac].nodes)

    def tracker_at(self, actor: int, node: int) -> tuple[str, int] | None:
        """``(MAC, sensor)`` of the tracker that is node ``node`` of ``actor``; None if none."""
        return self.used(actor).get(int(node))

    def boards_in(self, actor: int) -> list[str]:
        """The MACs of the boards in ``actor``."""
        return sorted(mac for mac, p in self.places.items() if p.actor == actor)

    def actors(self) -> set[int]:
        """Every actor the table puts a board in."""
        return {p.actor for p in self.places.values()}

    def to_json(self) -> dict:
        """As ``meta.json`` and ``slimevr_trackers.json`` keep it (ids as text, sorted)."""
        return {
            mac: {"actor": p.actor, "nodes": {str(s): n for s, n in sorted(p.nodes.items())}}
            for mac, p in sorted(self.places.items())
        }

    @classmethod
    def from_json(cls, data, where: str = "session") -> ActorTable:
        """The inverse of :meth:`to_json`; a board with a bad entry, or a node id used twice in
        one actor, is left out (logged naming ``where``)."""
        table = cls()
        for mac, e in (data or {}).items():
            try:
                actor = check_actor(e["actor"])
                nodes = {int(s): int(n) for s, n in (e.get("nodes") or {}).items()}
                if not all(0 <= s <= MAX_NODE_ID and 0 <= n <= MAX_NODE_ID for s, n in nodes.items()):
                    raise ValueError("a sensor or node id beyond 0..63")
                clash = set(nodes.values()) & set(table.used(actor))
                if clash or len(set(nodes.values())) != len(nodes):
                    raise ValueError(f"node ids {sorted(clash)} taken twice in actor {actor}")
            except (KeyError, TypeError, ValueError, AttributeError) as exc:
                log.warning("%s: the actor of SlimeVR board %s is unreadable, left out: %s", where, mac, exc)
                continue
            table.places[str(mac)] = Place(actor, nodes)
        return table
