"""The SQLite index of sessions: a cache of the folders' ``meta.json``, rebuilt from them at
start-up (delete the database, restart: every session is listed again).

The database file is private (0600; SQLite gives its journal the same mode). Without a path (a
read-only sessions folder), or when the file cannot be opened, the index lives in memory.
"""

from __future__ import annotations

import json
import logging
import os
import sqlite3
import threading
from pathlib import Path

from backend.files import json_text

__all__ = ["SessionIndex"]

log = logging.getLogger("imucap.sessions")

_SCHEMA = """
CREATE TABLE IF NOT EXISTS sessions (
    id TEXT PRIMARY KEY,
    kind TEXT NOT NULL,
    name TEXT NOT NULL,
    state TEXT NOT NULL,
    created REAL NOT NULL,
    duration_s REAL,
    parent TEXT,
    size_bytes INTEGER,
    meta TEXT NOT NULL
)
"""


class SessionIndex:
    """``sessions/index.sqlite3`` (``path`` None: in memory); safe to use from the loop and
    from worker threads."""

    def __init__(self, path: Path | None):
        self.path = None if path is None else Path(path)
        self._lock = threading.Lock()
        self._db = self._connect()

    def _open(self, where) -> sqlite3.Connection:
        db = sqlite3.connect(where, check_same_thread=False)
        try:
            db.execute(_SCHEMA)
            db.commit()
        except BaseException:
            db.close()
            raise
        return db

    def _connect(self) -> sqlite3.Connection:
        if self.path is None:
            return self._open(":memory:")
        try:
            try:
                db = self._open(self.path)
            except sqlite3.DatabaseError:  # a corrupt index is only a cache: start it again
                self.path.unlink(missing_ok=True)
                db = self._open(self.path)
            os.chmod(self.path, 0o600)
            return db
        except (sqlite3.Error, OSError) as exc:  # a full or unwritable disk: keep it in memory
            log.warning("the session index %s cannot be written (%s); keeping it in memory", self.path, exc)
            self.path = None
            return self._open(":memory:")

    def close(self) -> None:
        with self._lock:
            self._db.close()

    def upsert(self, meta: dict, size_bytes: int | None = None) -> None:
        with self._lock:
            self._db.execute(
                "INSERT OR REPLACE INTO sessions (id, kind, name, state, created, duration_s, parent, size_bytes, meta)"
                " VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)",
                (
                    meta["id"],
                    meta["kind"],
                    meta["name"],
                    meta["state"],
                    float(meta["created"]),
                    meta.get("duration_s"),
                    meta.get("parent"),
                    size_bytes,
                    json_text(meta, what="the session index"),
                ),
            )
            self._db.commit()

    def delete(self, session_id: str) -> None:
        with self._lock:
            self._db.execute("DELETE FROM sessions WHERE id = ?", (session_id,))
            self._db.commit()

    def ids(self) -> set[str]:
        with self._lock:
            return {r[0] for r in self._db.execute("SELECT id FROM sessions")}

    def list(self) -> list[tuple[dict, int | None]]:
        """``(meta, size_bytes)`` of every session, newest first."""
        with self._lock:
            rows = self._db.execute("SELECT meta, size_bytes FROM sessions ORDER BY created DESC").fetchall()
        return [(json.loads(m), s) for m, s in rows]

    def get(self, session_id: str) -> tuple[dict, int | None] | None:
        with self._lock:
            r = self._db.execute(
                "SELECT meta, size_bytes FROM sessions WHERE id = ?", (session_id,)
            ).fetchone()
        return None if r is None else (json.loads(r[0]), r[1])
