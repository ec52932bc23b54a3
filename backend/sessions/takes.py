"""Take editing: rename a session, replace its markers (add, move, delete), trim it into a new
derived session that holds the raw data between two take times (the original is untouched).

Take time is what playback and markers use: s from the take's first packet (its receive time).
Refusals are :class:`~backend.sessions.errors.Invalid` with a list detail in the shape of a
request validation error (``[{"loc": ["body", field, ...], "msg": ..., "type": "value_error"}]``),
so a page shows ``field: reason`` for either.
"""

from __future__ import annotations

import math
import unicodedata
from dataclasses import replace

from backend.files import atomic_path
from backend.ingest.raw_file import RawWriter, config_key, read_raw
from backend.sessions.calibrations import write_calibrations
from backend.sessions.errors import Conflict, Invalid
from backend.sessions.filter_state import load_filter_state
from backend.sessions.manager import FILTER_STATE_NAME, save_npz
from backend.sessions.names import check_name
from backend.sessions.processing import filter_state_before, read_samples
from backend.sessions.reprocess import (
    session_calibrations,
    session_node_segments,
    session_tracker_actors,
    session_tracker_assignments,
)
from backend.sessions.store import RAW_NAME, SessionStore

__all__ = ["refusal", "check_label", "check_markers", "edit_take", "trim_session", "take_times"]


def refusal(loc: tuple, msg: str) -> Invalid:
    """An :class:`Invalid` naming the body field at ``loc`` (e.g. ``("markers", 0, "t_s")``)."""
    return Invalid([{"loc": ["body", *loc], "msg": msg, "type": "value_error"}])


def check_label(label: str) -> str:
    """A marker's label, stripped; ValueError for control characters."""
    if any(unicodedata.category(c).startswith("C") for c in label):
        raise ValueError("the label contains control characters")
    return label.strip()


def _field_name(name: str) -> str:
    """:func:`check_name`, refusing with the ``name`` field named."""
    try:
        return check_name(name)
    except Invalid as exc:
        raise refusal(("name",), str(exc.detail)) from None


def check_markers(markers: list[dict], duration_s: float | None) -> list[dict]:
    """``markers`` (``[{"t_s": s from the start, "label": str}]``) checked against the take's
    ``duration_s`` (None: not checked), rounded to ms and sorted by time."""
    out = []
    for i, m in enumerate(markers):
        t = float(m["t_s"])
        if not math.isfinite(t) or t < 0.0:
            raise refusal(("markers", i, "t_s"), f"the marker's time must be 0 s or more, got {t}")
        if duration_s is not None and t > float(duration_s) + 1e-3:
            raise refusal(
                ("markers", i, "t_s"), f"{t} s is after the end of the take ({float(duration_s):.3f} s)"
            )
        try:
            label = check_label(str(m.get("label", "")))
        except ValueError as exc:
            raise refusal(("markers", i, "label"), str(exc)) from None
        out.append({"t_s": round(t, 3), "label": label})
    return sorted(out, key=lambda m: m["t_s"])


def edit_take(
    store: SessionStore, sid: str, meta: dict, *, name: str | None, markers: list[dict] | None
) -> dict:
    """Rename session ``sid`` and/or replace its markers (None: keep); returns its new meta."""
    changes: dict = {}
    if name is not None:
        changes["name"] = _field_name(name)
    if markers is not None:
        changes["markers"] = check_markers(markers, meta.get("duration_s"))
    if not changes:
        return meta
    return store.update(sid, **changes)


def take_times(packets: list) -> list[float]:
    """Each packet's take time: s from the first packet's receive time."""
    return [p.recv_time - packets[0].recv_time for p in packets] if packets else []


def _span(packets: list, start_s: float, end_s: float) -> list:
    """The packets of take times ``start_s``..``end_s``, after the newest node configurations
    received before ``start_s`` (stamped with the first kept packet's receive time, as a
    recording starts with them)."""
    rel = take_times(packets)
    kept = [p for p, t in zip(packets, rel, strict=True) if start_s <= t <= end_s]
    if not kept:
        return []
    configs: dict = {}
    for p, t in zip(packets, rel, strict=True):
        if t >= start_s:
            break
        key = config_key(p)
        if key is not None:
            configs[key] = p
    t0 = kept[0].recv_time
    return [replace(p, recv_time=t0) for p in configs.values()] + kept


def trim_session(
    store: SessionStore, sid: str, meta: dict, *, start_s: float, end_s: float, name: str | None
) -> dict:
    """A new ``derived`` session holding session ``sid``'s raw data of take times ``start_s`` to
    ``end_s`` (s), its calibrations and its markers in the span (shifted to the new start);
    returns the new session's meta. It starts with the filters' state at ``start_s`` (computed
    from the raw data before it, as the exports compute it), so its exports and playback equal
    the original's over the span.

    Raises :class:`~backend.sessions.errors.Invalid` naming the field for a span that is empty
    or outside the take, or a refused name; :class:`~backend.sessions.errors.Conflict` if the
    session has no raw data.
    """
    new_name = _field_name(name) if name is not None else None
    for field, v in (("start_s", start_s), ("end_s", end_s)):
        if not math.isfinite(v) or v < 0.0:
            raise refusal((field,), f"{field} must be a time in the take, 0 s or more; got {v}")
    if not end_s > start_s:
        raise refusal(("end_s",), f"end_s ({end_s} s) must be after start_s ({start_s} s)")
    raw = store.raw_path(sid)
    if not raw.is_file():
        raise Conflict("this session has no raw data to trim")
    packets = list(read_raw(raw))
    duration = take_times(packets)[-1] if packets else 0.0
    if start_s >= duration:
        raise refusal(("start_s",), f"start_s ({start_s} s) is at or after the take's end ({duration:.3f} s)")
    if end_s > duration + 1e-3:
        raise refusal(("end_s",), f"end_s ({end_s} s) is after the take's end ({duration:.3f} s)")
    part = _span(packets, start_s, end_s)
    if not part:
        raise refusal(("end_s",), f"the take holds no data between {start_s} s and {end_s} s")
    default, own = session_calibrations(store, sid)
    markers = [
        {"t_s": round(m["t_s"] - start_s, 3), "label": m.get("label", "")}
        for m in meta.get("markers", [])
        if start_s <= float(m["t_s"]) <= end_s
    ]
    span_s = round(part[-1].recv_time - part[0].recv_time, 3)
    started = meta.get("started")
    new = store.create(
        "derived",
        new_name or check_name(f"{meta['name'][:90]} ({start_s:.2f}-{end_s:.2f} s)"),
        parent=sid,
        trim={"session": sid, "start_s": start_s, "end_s": end_s},
        nodes=meta.get("nodes", []),
        slimevr_trackers=meta.get("slimevr_trackers") or {},
        slimevr_actors=session_tracker_actors(meta),
        node_segments=meta.get("node_segments") or {},
        fusion=meta.get("fusion", {}),
        duration_s=span_s,
        packets=len(part),
        markers=markers,
        calibration_from=meta.get("calibration_from", sid),
        started=None if started is None else started + start_s,
        stopped=None if started is None else started + start_s + span_s,
        calibration_in_force=default is not None,
        calibration_actors=sorted(own),
    )
    dst = store.folder(new["id"])
    try:
        with atomic_path(dst / RAW_NAME) as tmp, RawWriter(tmp) as w:
            for p in part:
                w.write(p)
        write_calibrations(dst, default, own)
        state = filter_state_before(
            read_samples(
                raw,
                tracker_assignments=session_tracker_assignments(meta),
                tracker_actors=session_tracker_actors(meta),
                node_segments=session_node_segments(meta),
            )[0],
            part[0].recv_time,
            method=meta.get("fusion", {}).get("method", "imucap"),
            calibration=default,
            actor_calibrations=own,
            filter_state=load_filter_state(store.folder(sid)),
        )
        if state is not None:
            save_npz(dst / FILTER_STATE_NAME, state)
    except BaseException:
        store.discard(new["id"])
        raise
    store.refresh_index(new["id"])
    return store.get(new["id"])
