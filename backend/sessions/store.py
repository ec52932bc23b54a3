"""Session folders: ``<sessions>/<id>/meta.json`` (+ ``raw.imucraw``, ``calibration.json``, ...).

The folders are the source of truth; :class:`~backend.sessions.index.SessionIndex` is rebuilt
from them at :meth:`SessionStore.open`. A session found in state ``recording`` or
``calibrating`` at start-up was interrupted (the server was killed): it is listed as
``interrupted``, with what its raw file holds.

Ids are made here (:func:`~backend.sessions.names.new_session_id`) and checked against a strict
pattern before any path is built, so no request can name a file outside the folder.
"""

from __future__ import annotations

import json
import logging
import shutil
import time
from pathlib import Path

from backend.files import atomic_write
from backend.ingest.raw_file import read_raw
from backend.sessions.index import SessionIndex
from backend.sessions.names import check_name, is_valid_id, new_session_id

__all__ = [
    "SessionStore",
    "SessionNotFound",
    "KINDS",
    "STATES",
    "ACTIVE_STATES",
    "META_FORMAT",
    "raw_summary",
]

log = logging.getLogger("imucap.sessions")

META_FORMAT = "imucap-session"
KINDS = ("recording", "calibration", "derived")
STATES = ("recording", "calibrating", "complete", "interrupted", "error")
ACTIVE_STATES = ("recording", "calibrating")
RAW_NAME = "raw.imucraw"


class SessionNotFound(KeyError):
    """No session with this id (or the id is not a valid session id)."""


def write_json_atomic(path: Path, data: dict) -> None:
    """Write ``data`` as JSON (indent 1) to ``path``; the file appears only when complete."""
    with atomic_write(path) as f:
        json.dump(data, f, indent=1)


def raw_summary(path: Path) -> dict:
    """Records, first/last receive time, duration and whether the tail is torn."""
    info: dict = {}
    first = last = None
    n = 0
    try:
        for pkt in read_raw(path, stats=info):
            if first is None:
                first = pkt.recv_time
            last = pkt.recv_time
            n += 1
    except (OSError, ValueError) as exc:
        return {"records": 0, "truncated": True, "error": str(exc), "duration_s": 0.0}
    return {
        "records": n,
        "truncated": bool(info.get("truncated")),
        "first_recv_time": first,
        "last_recv_time": last,
        "duration_s": 0.0 if first is None else round(last - first, 3),
    }


class SessionStore:
    """Create, list, update and delete sessions under ``root``."""

    def __init__(self, root: str | Path):
        self.root = Path(root).resolve()
        self.index: SessionIndex | None = None

    # ---- opening and rebuilding --------------------------------------------------------------
    def open(self) -> None:
        """Create the folder if needed, mark interrupted sessions, rebuild the index from the folders."""
        self.root.mkdir(parents=True, exist_ok=True)
        self.index = SessionIndex(self.root / "index.sqlite3")
        self.rebuild()

    def close(self) -> None:
        if self.index is not None:
            self.index.close()
            self.index = None

    def rebuild(self) -> int:
        """Re-read every session folder into the index; returns the number of sessions."""
        seen = set()
        for d in sorted(self.root.iterdir()):
            if not (d.is_dir() and is_valid_id(d.name) and (d / "meta.json").is_file()):
                continue
            try:
                meta = json.loads((d / "meta.json").read_text())
            except (OSError, ValueError) as exc:
                log.warning("session folder %s has an unreadable meta.json (%s); skipped", d.name, exc)
                continue
            if meta.get("format") != META_FORMAT or meta.get("id") != d.name:
                continue
            if meta.get("state") in ACTIVE_STATES:
                meta = self._mark_interrupted(d, meta)
            self.index.upsert(meta, self._size(d))
            seen.add(d.name)
        for gone in self.index.ids() - seen:
            self.index.delete(gone)
        return len(seen)

    def _mark_interrupted(self, d: Path, meta: dict) -> dict:
        raw = raw_summary(d / RAW_NAME) if (d / RAW_NAME).exists() else {"records": 0, "duration_s": 0.0}
        meta = {
            **meta,
            "state": "interrupted",
            "duration_s": raw["duration_s"],
            "raw": raw,
            "error": "the server stopped during this session (killed or crashed); "
            "everything written until then is kept",
        }
        if raw.get("last_recv_time") is not None:
            meta["stopped"] = raw["last_recv_time"]
        try:
            write_json_atomic(d / "meta.json", meta)
        except OSError as exc:
            log.warning("cannot update %s/meta.json: %s", d.name, exc)
        return meta

    # ---- paths --------------------------------------------------------------------------------
    def folder(self, session_id: str) -> Path:
        """The session's folder; SessionNotFound for invalid ids or missing folders."""
        if not is_valid_id(session_id):
            raise SessionNotFound(session_id)
        d = self.root / session_id
        if d.resolve().parent != self.root or not (d / "meta.json").is_file():
            raise SessionNotFound(session_id)
        return d

    def raw_path(self, session_id: str) -> Path:
        return self.folder(session_id) / RAW_NAME

    @staticmethod
    def _size(d: Path) -> int:
        return sum(f.stat().st_size for f in d.rglob("*") if f.is_file())

    # ---- CRUD ---------------------------------------------------------------------------------
    def create(self, kind: str, name: str, **fields) -> dict:
        """A new session folder with its meta.json; returns the meta. OSError if the folder is unwritable."""
        if kind not in KINDS:
            raise ValueError(f"unknown session kind {kind!r}; choose one of {', '.join(KINDS)}")
        name = check_name(name)
        now = time.time()
        sid = new_session_id(now)
        while (self.root / sid).exists():
            sid = new_session_id(now)
        d = self.root / sid
        d.mkdir()
        try:
            from backend import __version__

            meta = {
                "format": META_FORMAT,
                "version": 1,
                "id": sid,
                "kind": kind,
                "name": name,
                "state": "complete",
                "created": now,
                "created_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(now)),
                "software": {"name": "imucap", "version": __version__},
                **fields,
            }
            write_json_atomic(d / "meta.json", meta)
        except BaseException:
            shutil.rmtree(d, ignore_errors=True)
            raise
        self.index.upsert(meta, self._size(d))
        return meta

    def get(self, session_id: str) -> dict:
        d = self.folder(session_id)
        return json.loads((d / "meta.json").read_text())

    def size(self, session_id: str) -> int:
        return self._size(self.folder(session_id))

    def update(self, session_id: str, **changes) -> dict:
        """Merge ``changes`` into meta.json (atomically) and the index."""
        d = self.folder(session_id)
        meta = {**json.loads((d / "meta.json").read_text()), **changes}
        write_json_atomic(d / "meta.json", meta)
        try:
            self.index.upsert(meta, self._size(d))
        except Exception as exc:  # noqa: BLE001 - the index is a cache; the folder is the truth
            log.warning("session index update failed: %s", exc)
        return meta

    def list(self) -> list[dict]:
        out = []
        for meta, size in self.index.list():
            out.append({**meta, "size_bytes": size})
        return out

    def delete(self, session_id: str) -> None:
        d = self.folder(session_id)
        shutil.rmtree(d)
        self.index.delete(session_id)

    def refresh_index(self, session_id: str) -> None:
        try:
            d = self.folder(session_id)
            self.index.upsert(json.loads((d / "meta.json").read_text()), self._size(d))
        except Exception as exc:  # noqa: BLE001
            log.warning("session index refresh failed for %s: %s", session_id, exc)
