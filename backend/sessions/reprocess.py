"""A session's raw data run through the filters again: for exports and plots, or as a new
derived session with another method and/or calibration (the original is untouched)."""

from __future__ import annotations

import logging
import os
import shutil

from backend.ingest.segment_assignments import Assignments, from_json
from backend.sessions.actors import bodies_from_json, bodies_to_json
from backend.sessions.calibrations import read_calibrations, write_calibrations
from backend.sessions.errors import Conflict, Invalid
from backend.sessions.filter_state import load_filter_state
from backend.sessions.processing import Processed, UnknownActor, process_nodes, read_samples
from backend.sessions.store import RAW_NAME, SessionStore
from fusion.calibration.result import CalibrationResult
from fusion.skeleton.body_model import BodyProportions

__all__ = [
    "session_calibrations",
    "session_tracker_assignments",
    "session_tracker_actors",
    "session_node_segments",
    "process_session",
    "derive_session",
    "with_method",
    "skipped_of",
    "session_skipped",
]


log = logging.getLogger("imucap.sessions")


def skipped_of(info: dict) -> dict:
    """What a read of a raw file (:func:`read_samples`'s info) left out and why -> count (only
    non-zero entries): a torn end, bad packets by reason (``implausible_clock``: datagrams whose
    clock receive times do not bear out, quarantined), samples whose time went back."""
    ing = info.get("ingest", {})
    out = {f"packets_{k}": int(v) for k, v in ing.get("bad_by_reason", {}).items() if v}
    if ing.get("samples_not_increasing"):
        out["samples_not_increasing"] = int(ing["samples_not_increasing"])
    if info.get("truncated"):
        out["torn_last_record"] = 1
    return out


def session_skipped(store: SessionStore, sid: str) -> dict:
    """:func:`skipped_of` session ``sid``'s raw file ({} if it has none)."""
    raw = store.raw_path(sid)
    if not raw.is_file():
        return {}
    _, info = read_samples(raw)
    return skipped_of(info)


def session_calibrations(
    store: SessionStore, sid: str
) -> tuple[CalibrationResult | None, dict[int, CalibrationResult]]:
    """``(default or None, {gateway id: own calibration})`` saved with session ``sid``.

    Raises :class:`~backend.sessions.errors.Conflict` naming the file if one is unreadable.
    """
    try:
        return read_calibrations(store.folder(sid))
    except ValueError as exc:
        raise Conflict(
            f"{exc}: fix or delete the file, or reprocess the session with another calibration"
        ) from None


def _session_table(meta: dict, key: str) -> Assignments:
    try:
        return from_json(meta.get(key) or {}, f"session {meta.get('id')}")
    except (ValueError, TypeError, AttributeError) as exc:
        log.warning("session %s: ignoring its unreadable %s: %s", meta.get("id"), key, exc)
        return {}


def session_tracker_assignments(meta: dict) -> Assignments:
    """The SlimeVR trackers' segments saved with a session (``{MAC: {sensor: segment}}``; {} if
    none or unreadable, logged)."""
    return _session_table(meta, "slimevr_trackers")


def session_tracker_actors(meta: dict) -> dict:
    """The SlimeVR boards' actors and node ids when a session was recorded, as ``meta.json``
    keeps them (``slimevr_actors``, :mod:`backend.ingest.slimevr_actors`); {} if none (sessions
    recorded before boards were grouped: every board in the default actor on replay)."""
    table = meta.get("slimevr_actors")
    return table if isinstance(table, dict) else {}


def session_node_segments(meta: dict) -> Assignments:
    """The segments assigned to its other nodes when a session was recorded (``{gateway id text:
    {node: segment or None}}``, :mod:`backend.ingest.segment_assignments`; {} if none, as in
    sessions recorded before there were any, or unreadable, logged)."""
    return _session_table(meta, "node_segments")


def process_session(
    store: SessionStore,
    sid: str,
    meta: dict,
    actor: int | None,
    *,
    every_actor: bool = False,
    joints: bool = True,
) -> list[Processed]:
    """Session ``sid`` (its ``meta``) processed for ``actor`` (None: its first), or for every
    actor, the first first; with the method, height, calibrations and filter state it was
    recorded with. ``joints``: False leaves out the joint positions and angles (what the BVH
    does not need; :func:`~backend.sessions.processing.process_nodes`).

    Raises :class:`~backend.sessions.errors.Conflict` if it has no raw data or nothing to
    export, :class:`~backend.sessions.processing.UnknownActor` if ``actor`` is not in it.
    """
    raw = store.raw_path(sid)
    if not raw.is_file():
        raise Conflict("this session has no raw data")
    fusion = meta.get("fusion", {})
    default, own = session_calibrations(store, sid)
    settings = {
        "method": fusion.get("method", "imucap"),
        "calibration": default,
        "actor_calibrations": own,
        "height_m": float(fusion.get("height_m", 1.75)),
        "actor_bodies": bodies_from_json(fusion.get("actors"), f"session {sid}"),
        "filter_state": load_filter_state(store.folder(sid)),
        "joints": joints,
    }
    nodes, info = read_samples(
        raw,
        tracker_assignments=session_tracker_assignments(meta),
        tracker_actors=session_tracker_actors(meta),
        node_segments=session_node_segments(meta),
    )
    try:
        first = process_nodes(nodes, actor=actor, **settings)
        others = (
            [process_nodes(nodes, actor=a, **settings) for a in first.actors if a != first.actor]
            if every_actor
            else []
        )
    except UnknownActor:
        raise
    except ValueError as exc:
        raise Conflict(f"nothing to export: {exc}") from None
    for p in (first, *others):
        p.skipped = {**skipped_of(info), **p.skipped}
    return [first, *others]


def with_method(meta: dict, method: str | None) -> dict:
    """Session metadata ``meta`` to process with ``method`` (a name of
    :data:`fusion.orientation.BATCH_METHODS`) in place of the one saved with it: a copy with its
    ``fusion.method`` replaced (the processed cache keys its files by it); ``meta`` itself for
    None. Raises :class:`~backend.sessions.errors.Invalid` for an unknown method."""
    from fusion.orientation import BATCH_METHODS

    if method is None:
        return meta
    if method not in BATCH_METHODS:
        raise Invalid(f"unknown method {method!r}; choose one of {', '.join(BATCH_METHODS)}")
    return {**meta, "fusion": {**meta.get("fusion", {}), "method": method}}


def derive_session(
    store: SessionStore,
    sid: str,
    meta: dict,
    *,
    method: str,
    name: str | None,
    calibration_session: str | None,
    recording: bool,
    proportions: dict[int, BodyProportions] | None = None,
) -> dict:
    """A new ``derived`` session: session ``sid``'s raw data (hard-linked, else copied) with
    ``method`` (a name of :data:`fusion.orientation.BATCH_METHODS`; ``offline``: imucap HD, its
    playback runs imucap) and the calibrations of ``sid``, or of ``calibration_session`` for the actor it
    calibrated, and the proportions ``sid`` was recorded with, those in ``proportions``
    (``{gateway id: BodyProportions}``) in place of theirs; returns the new session's meta.

    Raises :class:`~backend.sessions.errors.Invalid` for an unknown method,
    :class:`~backend.sessions.errors.Conflict` if ``sid`` is ``recording`` or the calibration
    session holds no calibration, :class:`~backend.sessions.store.SessionNotFound` if it does not
    exist.
    """
    from fusion.orientation import BATCH_METHODS

    if method not in BATCH_METHODS:
        raise Invalid(f"unknown method {method!r}; choose one of {', '.join(BATCH_METHODS)}")
    if recording:
        raise Conflict("the session is still recording: stop it first")
    cal_src = sid
    default, own = session_calibrations(store, sid)
    if calibration_session is not None:
        cmeta = store.get(calibration_session)
        result, _ = session_calibrations(store, calibration_session)
        if result is None:
            raise Conflict(
                f"session {calibration_session} holds no calibration "
                f"(kind {cmeta['kind']}); accept a calibration first"
            )
        cal_src = calibration_session
        # the result is the calibrated actor's own (a calibration session from before calibrations
        # were per actor names none: the default); the default too if the session has none, as accept
        if cmeta.get("actor") is not None:
            own[int(cmeta["actor"])] = result
        if cmeta.get("actor") is None or default is None:
            default = result
    fusion = {**meta.get("fusion", {}), "method": method}
    if proportions:
        bodies = bodies_from_json(fusion.get("actors"), f"session {sid}") | proportions
        fusion["actors"] = bodies_to_json(bodies)
    new = store.create(
        "derived",
        name or f"{meta['name']} ({method})",
        parent=sid,
        nodes=meta.get("nodes", []),
        slimevr_trackers=meta.get("slimevr_trackers") or {},
        slimevr_actors=session_tracker_actors(meta),
        node_segments=meta.get("node_segments") or {},
        fusion=fusion,
        duration_s=meta.get("duration_s"),
        calibration_from=cal_src,
        started=meta.get("started"),
        stopped=meta.get("stopped"),
        calibration_in_force=default is not None,
        calibration_actors=sorted(own),
    )
    dst = store.folder(new["id"])
    src_raw = store.raw_path(sid)
    try:
        os.link(src_raw, dst / RAW_NAME)
    except OSError:
        shutil.copyfile(src_raw, dst / RAW_NAME)
    write_calibrations(dst, default, own)
    store.refresh_index(new["id"])
    return new
