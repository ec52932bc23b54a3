"""Playing a recorded session back through the live pipeline, as it was recorded."""

from __future__ import annotations

from pathlib import Path

from backend.live.poses import PoseHub
from backend.sessions.actors import bodies_from_json
from backend.sessions.errors import Conflict
from backend.sessions.filter_state import load_checkpoints, load_filter_state
from backend.sessions.playback import Playback
from backend.sessions.reprocess import (
    session_calibrations,
    session_node_segments,
    session_tracker_actors,
    session_tracker_assignments,
)
from backend.sessions.store import SessionStore
from fusion.orientation import streaming_method

__all__ = ["playable_raw", "open_playback"]


def playable_raw(store: SessionStore, sid: str) -> Path:
    """Session ``sid``'s raw file; :class:`~backend.sessions.errors.Conflict` if it has none."""
    raw = store.raw_path(sid)
    if not raw.is_file():
        raise Conflict("this session has no raw data to play")
    return raw


def open_playback(
    poses: PoseHub,
    store: SessionStore,
    sid: str,
    meta: dict,
    raw: Path,
    *,
    speed: float,
    position_s: float,
    loop: bool,
) -> Playback:
    """A (not yet started) playback of session ``sid`` (its ``meta``, its ``raw`` file) into
    ``poses``, with the method, height, calibrations, filter state and checkpoints it was
    recorded with; ``speed`` x real time from ``position_s`` (s from the start).

    Raises :class:`~backend.sessions.errors.Conflict` if the recording cannot be played.
    """
    fusion = meta.get("fusion", {})
    folder = store.folder(sid)
    filter_state = load_filter_state(folder)
    default, own = session_calibrations(store, sid)
    try:
        return Playback(
            poses,
            sid,
            raw,
            method=streaming_method(fusion.get("method", "imucap")),  # offline plays as imucap
            calibration=default,
            actor_calibrations=own,
            height_m=float(fusion.get("height_m", 1.75)),
            actor_bodies=bodies_from_json(fusion.get("actors"), f"session {sid}"),
            speed=speed,
            position_s=position_s,
            loop=loop,
            filter_state=filter_state,
            checkpoints=load_checkpoints(folder),
            tracker_assignments=session_tracker_assignments(meta),
            tracker_actors=session_tracker_actors(meta),
            node_segments=session_node_segments(meta),
        )
    except ValueError as exc:
        raise Conflict(str(exc)) from None
