"""The calibrations saved in a session folder: the default and every actor's own.

``calibration.json`` is the default calibration (in force for every actor without one of its
own); ``calibration_actor_<gateway id>.json`` is one actor's own (its suit's mountings). Both are
``imucap-calibration`` v1 (:meth:`fusion.calibration.result.CalibrationResult.to_dict`). Sessions
recorded before calibrations were per actor hold ``calibration.json`` only: every actor gets it.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

from backend.files import json_text
from backend.sessions.store import SessionStore, write_json_atomic
from fusion.calibration.result import CalibrationResult, jsonable

__all__ = [
    "DEFAULT_NAME",
    "actor_file_name",
    "write_calibrations",
    "read_calibrations",
    "save_accepted_calibration",
    "last_walk",
    "json_ready",
]

DEFAULT_NAME = "calibration.json"
_ACTOR_FILE = re.compile(r"calibration_actor_(\d{1,5})\.json")


def actor_file_name(actor: int) -> str:
    """The file name of actor ``actor``'s own calibration (``actor``: its gateway id)."""
    return f"calibration_actor_{int(actor)}.json"


def write_calibrations(
    folder: Path, default: CalibrationResult | None, actors: dict[int, CalibrationResult]
) -> None:
    """Write the default (if any) and each actor's own calibration into ``folder``."""
    if default is not None:
        write_json_atomic(folder / DEFAULT_NAME, default.to_dict())
    for actor, cal in actors.items():
        write_json_atomic(folder / actor_file_name(actor), cal.to_dict())


def _read(path: Path) -> CalibrationResult:
    try:
        return CalibrationResult.from_dict(json.loads(path.read_text()))
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise ValueError(
            f"the calibration {path.name} of session {path.parent.name} is unreadable: {exc}"
        ) from None


def read_calibrations(folder: Path) -> tuple[CalibrationResult | None, dict[int, CalibrationResult]]:
    """``(default or None, {gateway id: own calibration})`` saved in ``folder``. ValueError (naming
    the file) if one is unreadable."""
    p = folder / DEFAULT_NAME
    default = _read(p) if p.is_file() else None
    actors = {}
    for f in sorted(folder.glob("calibration_actor_*.json")):
        m = _ACTOR_FILE.fullmatch(f.name)
        if m is not None:
            actors[int(m.group(1))] = _read(f)
    return default, actors


def json_ready(x):
    """A copy of ``x`` (dicts, lists, numbers, numpy arrays and scalars) as plain JSON types."""
    return json.loads(json_text(x, default=jsonable, what="calibration figures"))


def save_accepted_calibration(
    store: SessionStore,
    sid: str,
    cal: CalibrationResult,
    *,
    actor: int | None,
    as_default: bool,
    steps: dict,
) -> None:
    """Save an accepted wizard result with its calibration session ``sid``.

    ``calibration.json`` is the session's result; with an ``actor`` (its gateway id) also
    ``calibration_actor_<id>.json``, so the session's exports and playback use it for that actor.
    The session's meta records the quality, the actor, whether it became the default
    (``accepted_as_default``) and the wizard's ``steps``.
    """
    folder = store.folder(sid)
    d = cal.to_dict()
    write_json_atomic(folder / DEFAULT_NAME, d)
    if actor is not None:
        write_json_atomic(folder / actor_file_name(actor), d)
    store.update(
        sid,
        result_quality=d["quality"],
        accepted=True,
        actor=actor,
        accepted_as_default=as_default,
        steps=json_ready(steps),
    )


def last_walk(store: SessionStore, actor: int) -> tuple[str, dict] | None:
    """``(session id, the walk step's quality)`` of the newest accepted calibration of ``actor``
    (its gateway id) that had a walk step (``quality.legs``: what it measured of the legs, or
    ``{"unavailable": why}``); None when there is none."""
    for meta in store.list():  # newest first
        if meta.get("kind") != "calibration" or not meta.get("accepted") or meta.get("actor") != actor:
            continue
        walk = (meta.get("steps") or {}).get("walk")
        if isinstance(walk, dict):
            return meta["id"], walk.get("quality") or {}
    return None
