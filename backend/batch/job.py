"""One session of a batch: what to make of it (:class:`Job`), the file it becomes
(:func:`output_name`) and the task a Dask worker runs for it (:func:`run_session`).

The task goes through the single-session path of ``imucap export``
(:func:`backend.export.session_files.session_file`, with its processed cache, so a later download
is a file read): a batch writes the same bytes as ``imucap export`` of the same session. A
reprocess makes its file the same way with the method replaced
(:func:`~backend.export.session_files.make_session_file`, past the cache: it leaves the sessions'
folders as they were).

The task writes the output file itself (on a cluster, ``--out`` is a shared path or a URL),
through a temporary file renamed into place, so a file named after a session is always complete: a
batch that is killed leaves only ``*.tmp`` files, and the next run skips exactly the sessions whose
file is there. Sessions at a URL are read from a copy of the one session the task is for
(:mod:`backend.batch.location`).
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass

from backend.batch.location import LocationError, Output, is_url, staged_session
from backend.export.bvh_rig import BvhOptions
from backend.export.session_files import FORMATS, TABLES, file_stem, make_session_file, session_file
from backend.sessions.errors import Conflict
from backend.sessions.processing import UnknownActor
from backend.sessions.store import SessionNotFound, SessionStore

__all__ = ["ACTIONS", "Job", "Outcome", "output_name", "run_session"]

#: what a batch does to each session: export it as recorded, or process it again with another method
ACTIONS = ("export", "reprocess")

#: what follows a session's file stem, per format (the names of the sessions page's downloads)
_SUFFIXES = {
    "raw": ".imucraw",
    "csv": ".csv",
    "bvh": ".bvh",
    "json": ".json",
    "zip": ".zip",
    "glb": ".glb",
    "c3d": ".c3d",
    "opensim": "_opensim.zip",
}


@dataclass(frozen=True)
class Job:
    """What a batch makes of every session (sent to the workers, so plain and picklable).

    Parameters
    ----------
    action : str
        ``export`` (with the method saved with the session) or ``reprocess`` (with ``method``).
    fmt : str
        One of :data:`backend.export.session_files.FORMATS`.
    out_dir : str
        The folder or fsspec URL the files are written to (shared by the workers on a cluster).
    method : str or None
        ``reprocess``: the orientation method (a name of :data:`fusion.orientation.BATCH_METHODS`).
    table, actor, bvh
        As for ``imucap export``: the csv table, which actor (None: the lowest), the BVH options.
    """

    action: str
    fmt: str
    out_dir: str
    method: str | None = None
    table: str = "frames"
    actor: int | None = None
    bvh: BvhOptions = BvhOptions()

    def __post_init__(self) -> None:
        if self.action not in ACTIONS:
            raise ValueError(f"unknown action {self.action!r}; choose one of {', '.join(ACTIONS)}")
        if self.fmt not in FORMATS:
            raise ValueError(f"unknown format {self.fmt!r}; choose one of {', '.join(FORMATS)}")
        if self.table not in TABLES:
            raise ValueError(f"unknown table {self.table!r}; choose one of {', '.join(TABLES)}")
        if self.action == "reprocess":
            from fusion.orientation import BATCH_METHODS

            if self.method not in BATCH_METHODS:
                raise ValueError(f"reprocess needs --method, one of {', '.join(BATCH_METHODS)}")
            if self.fmt == "raw":
                raise ValueError("the raw data does not depend on the method: use batch export --format raw")
        elif self.method is not None:
            raise ValueError("export uses the method saved with each session; use reprocess for another")


@dataclass(frozen=True)
class Outcome:
    """What became of one session: ``status`` ``written``, ``skipped`` (its file was there) or
    ``failed`` (``reason`` says why); ``file`` its output's name (None if it failed before the name
    was known), ``bytes`` its size, ``seconds`` the wall time the worker spent on it."""

    sid: str
    status: str
    file: str | None = None
    bytes: int = 0
    seconds: float = 0.0
    reason: str = ""


def output_name(meta: dict, job: Job) -> str:
    """The file session ``meta`` becomes: the download's name (``<name>_<id>.bvh``), with
    ``_<method>`` for a reprocess, ``_actor<id>`` for an ``actor`` asked for and ``_samples`` for
    the csv samples table."""
    stem = file_stem(meta)
    if job.action == "reprocess":
        stem += f"_{job.method}"
    if job.actor is not None and job.fmt in ("csv", "bvh", "glb", "c3d", "opensim"):
        stem += f"_actor{job.actor}"
    if job.fmt == "csv" and job.table == "samples":
        stem += "_samples"
    return stem + _SUFFIXES[job.fmt]


def run_session(sessions: str, sid: str, job: Job) -> Outcome:
    """Make ``job``'s file of session ``sid`` of the sessions folder (or fsspec URL) ``sessions``
    (a Dask task).

    Returns an :class:`Outcome`; the errors of a session that cannot be exported (no raw data, a
    raw file that is not one, unreadable metadata, still recording, a URL that cannot be read or
    written) come back as ``failed`` with the reason. Anything else is raised, for the batch to
    report with its type.
    """
    t0 = time.monotonic()
    name = None
    out = Output(job.out_dir)
    try:
        with staged_session(sessions, sid) as folder:
            # not opened: no index is built or written (many tasks read one folder at once)
            store = SessionStore(folder)
            try:
                meta = store.get(sid)
            except json.JSONDecodeError as exc:
                raise ValueError(
                    f"its meta.json is not valid JSON ({exc}): restore it from a backup"
                ) from None
            if meta.get("state") in ("recording", "calibrating"):
                raise Conflict("still recording: stop it first")
            name = output_name(meta, job)
            there, size = out.exists(name)
            if there:
                return Outcome(sid, "skipped", name, size)
            meta["size_bytes"] = store.size(sid)
            # a copy of a session at a URL is gone after the task: no processed cache written into it
            make = make_session_file if is_url(sessions) else session_file
            if job.action == "reprocess":
                # made without the cache: the session's own downloads never ask for another method, so
                # the archive is left as it was (and a shared one may be read-only)
                meta = {**meta, "fusion": {**meta.get("fusion", {}), "method": job.method}}
                make = make_session_file
            f = make(store, sid, meta, job.fmt, table=job.table, actor=job.actor, bvh=job.bvh)
            out.write(name, f.data)
    except SessionNotFound:
        return _failed(sid, name, t0, "no session folder with a meta.json of that id")
    except (Conflict, UnknownActor, LocationError, ValueError) as exc:
        return _failed(sid, name, t0, str(exc))
    except OSError as exc:
        return _failed(sid, name, t0, f"{exc.strerror or exc}: {exc.filename or ''}".rstrip(": "))
    return Outcome(sid, "written", name, len(f.data), time.monotonic() - t0)


def _failed(sid: str, name: str | None, t0: float, reason: str) -> Outcome:
    return Outcome(sid, "failed", name, 0, time.monotonic() - t0, reason)
