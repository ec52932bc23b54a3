"""The actors' names and proportions: ``actors.json`` in the sessions folder, and in each recording.

An actor is a suit (its gateway id). ``actors.json``, next to ``calibration_current.json``, holds
every actor given a name or proportions: ``{"actors": {"<gateway id>": {"name", "height_m",
"segment_lengths_m"}}}`` (lengths in m, by :data:`fusion.skeleton.body_model.BODY_LENGTH_NAMES`;
the others come from the height). A recording keeps the proportions it was recorded with in its
``fusion.actors`` (same entries), so its exports use them whatever the actors are now.
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass
from pathlib import Path

from backend.sessions.store import write_json_atomic
from fusion.skeleton.body_model import BodyProportions

__all__ = [
    "ACTORS_FILE",
    "ActorSettings",
    "actor_entry",
    "load_actors",
    "save_actors",
    "bodies_from_json",
    "bodies_to_json",
]

log = logging.getLogger("imucap.server")

ACTORS_FILE = "actors.json"


@dataclass(frozen=True)
class ActorSettings:
    """One actor's name (None: none given) and proportions."""

    name: str | None
    body: BodyProportions


def actor_entry(actor: int, settings: ActorSettings) -> dict:
    """The JSON of one actor: ``id`` (gateway id), ``name``, ``height_m`` and the lengths given
    (``segment_lengths_m``, m) and all of them (``all_segment_lengths_m``: the others from the height)."""
    return {
        "id": int(actor),
        "name": settings.name,
        "height_m": settings.body.height_m,
        "segment_lengths_m": dict(settings.body.lengths_m),
        "all_segment_lengths_m": settings.body.all_lengths_m(),
    }


def _body(entry: dict) -> BodyProportions:
    return BodyProportions(float(entry["height_m"]), dict(entry.get("segment_lengths_m") or {}))


def load_actors(root: Path) -> dict[int, ActorSettings]:
    """``{gateway id: ActorSettings}`` from ``root / actors.json``; {} if it is missing or
    unreadable (logged; an unreadable entry is skipped)."""
    p = root / ACTORS_FILE
    if not p.is_file():
        return {}
    try:
        entries = json.loads(p.read_text())["actors"].items()
    except (OSError, ValueError, KeyError, TypeError, AttributeError) as exc:
        log.warning("ignoring unreadable %s: %s", p, exc)
        return {}
    out = {}
    for a, e in entries:
        try:
            out[int(a)] = ActorSettings(e.get("name"), _body(e))
        except (ValueError, KeyError, TypeError, AttributeError) as exc:
            log.warning("%s: ignoring actor %s: %s", p, a, exc)
    return out


def save_actors(root: Path, actors: dict[int, ActorSettings]) -> None:
    """Write ``actors`` to ``root / actors.json`` (atomically)."""
    write_json_atomic(
        root / ACTORS_FILE,
        {
            "actors": {
                str(a): {
                    "name": s.name,
                    "height_m": s.body.height_m,
                    "segment_lengths_m": dict(s.body.lengths_m),
                }
                for a, s in sorted(actors.items())
            }
        },
    )


def bodies_to_json(bodies: dict[int, BodyProportions]) -> dict:
    """A recording's ``fusion.actors``: ``{"<gateway id>": {"height_m", "segment_lengths_m"}}``."""
    return {
        str(a): {"height_m": b.height_m, "segment_lengths_m": dict(b.lengths_m)}
        for a, b in sorted(bodies.items())
    }


def bodies_from_json(d, what: str) -> dict[int, BodyProportions]:
    """:func:`bodies_to_json` read back ({} for None; an unreadable entry is skipped, logged, with
    ``what`` saying whose it is)."""
    out = {}
    for a, e in d.items() if isinstance(d, dict) else ():
        try:
            out[int(a)] = _body(e)
        except (ValueError, KeyError, TypeError, AttributeError) as exc:
            log.warning("%s: ignoring the proportions of actor %s: %s", what, a, exc)
    return out
