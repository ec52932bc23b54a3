"""Session folders: ``<sessions>/<id>/meta.json`` (+ ``raw.imucraw``, ``calibration.json``, ...).

The folders are the source of truth; :class:`~backend.sessions.index.SessionIndex` is rebuilt
from them at :meth:`SessionStore.open`. A session found in state ``recording`` or
``calibrating`` at start-up was interrupted (the server was killed): it is listed as
``interrupted``, with what its raw file holds.

Ids are made here (:func:`~backend.sessions.names.new_session_id`) and checked against a strict
pattern before any path is built, so no request can name a file outside the folder.

Storage errors. Everything is written private (files 0600, folders 0700) and atomically; a
failed write leaves no temporary file (and ones left by a killed process are removed at
:meth:`SessionStore.open`). A folder that cannot be written (read-only, not permitted, cannot be
made) opens *read-only*: :attr:`SessionStore.writable` is False, :attr:`SessionStore.read_only_reason`
says what to do, existing sessions are listed (an in-memory index) and read, every write raises
:class:`~backend.sessions.errors.StorageError`. A capture keeps a small reserve file
(:meth:`SessionStore.reserve`), so that on a full disk :meth:`SessionStore.mark_error` can still
put the session into state ``error`` with the reason, on disk and in the index; if even that
fails, the error state is kept in memory (listed, answered) and written when space is back.
"""

from __future__ import annotations

import errno
import json
import logging
import os
import shutil
import time
from pathlib import Path

from backend.files import FILE_MODE, atomic_write, json_text, make_private_folder, remove_temp_files
from backend.ingest.raw_file import read_raw
from backend.sessions.errors import StorageError, describe_storage_error, is_storage_error
from backend.sessions.index import SessionIndex
from backend.sessions.names import check_name, is_valid_id, new_session_id
from backend.sessions.processed_cache import CACHE_DIR

__all__ = [
    "SessionStore",
    "SessionNotFound",
    "KINDS",
    "STATES",
    "ACTIVE_STATES",
    "META_FORMAT",
    "RESERVE_NAME",
    "RESERVE_BYTES",
    "raw_summary",
    "write_json_atomic",
]

log = logging.getLogger("imucap.sessions")

META_FORMAT = "imucap-session"
KINDS = ("recording", "calibration", "derived")
STATES = ("recording", "calibrating", "complete", "interrupted", "error")
ACTIVE_STATES = ("recording", "calibrating")
RAW_NAME = "raw.imucraw"
#: the reserve a capture keeps in its folder, freed to write the session's error state on a full disk
RESERVE_NAME = ".reserve"
#: its size, bytes: room for meta.json (a few kB) and the index's journal (a few pages)
RESERVE_BYTES = 64 * 1024


class SessionNotFound(KeyError):
    """No session with this id (or the id is not a valid session id)."""


def write_json_atomic(path: Path, data: dict) -> None:
    """Write ``data`` as JSON (indent 1) to ``path`` (mode 0600); the file appears only when
    complete. Non-finite numbers are written as null (:func:`backend.files.json_text`)."""
    text = json_text(data, indent=1, what=str(path.name))
    with atomic_write(path) as f:
        f.write(text)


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


def _probe_writable(root: Path) -> OSError | None:
    """None if a file can be made in ``root``; else the error (a full disk still counts as writable)."""
    probe = root / f".imucap-write-test-{os.getpid()}"
    try:
        fd = os.open(probe, os.O_WRONLY | os.O_CREAT | os.O_EXCL, FILE_MODE)
        os.close(fd)
        probe.unlink()
    except FileExistsError:
        probe.unlink(missing_ok=True)
    except OSError as exc:
        if exc.errno in (errno.ENOSPC, errno.EDQUOT):
            return None
        return exc
    return None


class SessionStore:
    """Create, list, update and delete sessions under ``root``."""

    def __init__(self, root: str | Path):
        self.root = Path(root).resolve()
        self.index: SessionIndex | None = None
        #: False when the folder cannot be written: recording is off (see read_only_reason)
        self.writable = True
        #: why the folder is read-only, and what to do (None when it is writable)
        self.read_only_reason: str | None = None
        self._pending: dict[str, dict] = {}  # meta not yet on disk or in the index (a full disk)

    # ---- opening and rebuilding --------------------------------------------------------------
    def open(self) -> None:
        """Create the folder if needed (0700), remove temporary files left by a killed process,
        mark interrupted sessions, rebuild the index from the folders.

        A folder that cannot be made or written opens read-only (never raises for it):
        :attr:`writable` False and :attr:`read_only_reason` say so.
        """
        problem = None
        try:
            make_private_folder(self.root, parents=True)
        except OSError as exc:
            problem = f"sessions folder {self.root} cannot be created ({exc.strerror or exc})"
        if problem is None:
            exc = _probe_writable(self.root)
            if exc is not None:
                problem = f"sessions folder {self.root} is read-only ({exc.strerror or exc})"
        if problem is not None:
            self.writable = False
            self.read_only_reason = (
                f"{problem}: recording is off; start with --sessions DIR on a writable disk"
            )
            log.error("%s", self.read_only_reason)
        if self.writable:
            remove_temp_files(self.root)
        self.index = SessionIndex(self.root / "index.sqlite3" if self.writable else None)
        self.rebuild()

    def close(self) -> None:
        if self.index is not None:
            self.index.close()
            self.index = None

    def rebuild(self) -> int:
        """Re-read every session folder into the index; returns the number of sessions."""
        seen = set()
        try:
            folders = sorted(self.root.iterdir())
        except OSError as exc:  # missing or unreadable: nothing to list
            log.warning("cannot list the sessions folder %s: %s", self.root, exc)
            folders = []
        for d in folders:
            try:
                if not (d.is_dir() and is_valid_id(d.name) and (d / "meta.json").is_file()):
                    continue
                meta = json.loads((d / "meta.json").read_text())
            except (OSError, ValueError) as exc:
                log.warning("session folder %s has an unreadable meta.json (%s); skipped", d.name, exc)
                continue
            if meta.get("format") != META_FORMAT or meta.get("id") != d.name:
                continue
            if self.writable:
                remove_temp_files(d)
                (d / RESERVE_NAME).unlink(missing_ok=True)
            if meta.get("state") in ACTIVE_STATES:
                meta = self._mark_interrupted(d, meta)
            self._index_upsert(meta, self._size(d))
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
        if self.writable:
            try:
                write_json_atomic(d / "meta.json", meta)
            except OSError as exc:
                log.warning("cannot update %s/meta.json: %s", d.name, exc)
        return meta

    def _index_upsert(self, meta: dict, size: int | None) -> bool:
        """Upsert into the index; False (logged) if the index refused (it is a cache)."""
        try:
            self.index.upsert(meta, size)
            return True
        except Exception as exc:  # noqa: BLE001 - sqlite3 errors (a full disk) and such
            log.warning("session index update failed for %s: %s", meta.get("id"), exc)
            return False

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
        """Bytes of a session's own files: not its space reserve, nor the processed downloads
        cached beside them (they come and go; the size must not change with a download)."""
        cache = d / CACHE_DIR
        try:
            return sum(
                f.stat().st_size
                for f in d.rglob("*")
                if f.is_file() and f.name != RESERVE_NAME and cache not in f.parents
            )
        except OSError:
            return 0

    def check_writable(self) -> None:
        """StorageError (507) with :attr:`read_only_reason` if the folder opened read-only."""
        if not self.writable:
            raise StorageError(errno.EROFS, self.read_only_reason)

    # ---- CRUD ---------------------------------------------------------------------------------
    def create(self, kind: str, name: str, **fields) -> dict:
        """A new session folder (0700) with its meta.json; returns the meta.

        StorageError if the folder cannot be written (read-only, full: the message says what to do).
        """
        if kind not in KINDS:
            raise ValueError(f"unknown session kind {kind!r}; choose one of {', '.join(KINDS)}")
        name = check_name(name)
        self.check_writable()
        self.flush_pending()
        now = time.time()
        sid = new_session_id(now)
        while (self.root / sid).exists():
            sid = new_session_id(now)
        d = self.root / sid
        try:
            make_private_folder(d)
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
        except BaseException as exc:
            shutil.rmtree(d, ignore_errors=True)
            if is_storage_error(exc):
                raise StorageError(exc.errno, describe_storage_error(exc)) from exc
            raise
        self._index_upsert(meta, self._size(d))
        return meta

    def get(self, session_id: str) -> dict:
        d = self.folder(session_id)
        if session_id in self._pending:
            return dict(self._pending[session_id])
        return json.loads((d / "meta.json").read_text())

    def size(self, session_id: str) -> int:
        return self._size(self.folder(session_id))

    def update(self, session_id: str, **changes) -> dict:
        """Merge ``changes`` into meta.json (atomically) and the index.

        StorageError (the meta on disk unchanged) if the disk refuses the write.
        """
        self.check_writable()
        d = self.folder(session_id)
        meta = {**self.get(session_id), **changes}
        try:
            write_json_atomic(d / "meta.json", meta)
        except OSError as exc:
            if is_storage_error(exc):
                raise StorageError(exc.errno, describe_storage_error(exc)) from exc
            raise
        if self._index_upsert(meta, self._size(d)):
            self._pending.pop(session_id, None)
        else:  # the listing reads the index: answer from memory until flush_pending gets it in
            self._pending[session_id] = meta
        return meta

    def mark_error(self, session_id: str, reason: str, **changes) -> dict:
        """Put the session into state ``error`` with ``reason`` (``storage_error``: True), on disk
        and in the index; never raises for the disk.

        The session's reserve is freed first, so a full disk still takes it; if the disk or the
        index still refuse, the state is kept in memory (listed and answered) and written by the
        next :meth:`flush_pending`.
        """
        self.release_reserve(session_id)
        d = self.folder(session_id)
        meta = {**self.get(session_id), **changes, "state": "error", "error": reason, "storage_error": True}
        on_disk = False
        if self.writable:
            try:
                write_json_atomic(d / "meta.json", meta)
                on_disk = True
            except OSError as exc:
                log.warning("cannot mark session %s as failed on disk (%s); kept in memory", session_id, exc)
        if on_disk and self._index_upsert(meta, self._size(d)):
            self._pending.pop(session_id, None)
        else:  # retried by flush_pending (the index is a cache, but the listing reads it)
            self._pending[session_id] = meta
        return meta

    def flush_pending(self) -> None:
        """Write the error states kept in memory (the disk was full) now that it may take them."""
        for sid, meta in list(self._pending.items()):
            try:
                d = self.folder(sid)
                write_json_atomic(d / "meta.json", meta)
            except SessionNotFound:
                self._pending.pop(sid, None)
                continue
            except OSError:
                continue
            if self._index_upsert(meta, self._size(d)):
                self._pending.pop(sid, None)

    def reserve(self, session_id: str, size: int = RESERVE_BYTES) -> bool:
        """Write the session's reserve file (``size`` bytes, 0600); False (logged) if the disk refuses."""
        p = self.folder(session_id) / RESERVE_NAME
        try:
            fd = os.open(p, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, FILE_MODE)
            try:
                os.write(fd, bytes(size))
                os.fsync(fd)
            finally:
                os.close(fd)
            return True
        except OSError as exc:
            p.unlink(missing_ok=True)
            log.warning("cannot write the reserve of session %s: %s", session_id, exc)
            return False

    def release_reserve(self, session_id: str) -> None:
        """Remove the session's reserve file (if any)."""
        try:
            (self.folder(session_id) / RESERVE_NAME).unlink(missing_ok=True)
        except (OSError, SessionNotFound):
            pass

    def list(self) -> list[dict]:
        out = []
        for meta, size in self.index.list():
            meta = self._pending.get(meta["id"], meta)
            out.append({**meta, "size_bytes": size})
        return out

    def delete(self, session_id: str) -> None:
        self.check_writable()
        d = self.folder(session_id)
        try:
            shutil.rmtree(d)
        except OSError as exc:
            if is_storage_error(exc):
                raise StorageError(
                    exc.errno, f"cannot delete the session: {describe_storage_error(exc)}"
                ) from exc
            raise
        self._pending.pop(session_id, None)
        self.index.delete(session_id)

    def discard(self, session_id: str) -> None:
        """Remove a session that never recorded anything (its start failed); a folder that cannot
        be removed is left (logged)."""
        self._pending.pop(session_id, None)
        try:
            shutil.rmtree(self.folder(session_id))
        except (OSError, SessionNotFound) as exc:
            log.warning("cannot remove the unstarted session %s: %s", session_id, exc)
            return
        try:
            self.index.delete(session_id)
        except Exception as exc:  # noqa: BLE001 - rebuilt from the folders at the next start
            log.warning("session index delete failed for %s: %s", session_id, exc)

    def refresh_index(self, session_id: str) -> None:
        try:
            d = self.folder(session_id)
            self.index.upsert(self.get(session_id), self._size(d))
        except Exception as exc:  # noqa: BLE001
            log.warning("session index refresh failed for %s: %s", session_id, exc)
