"""Where a batch reads its sessions and writes its files: a folder, or an fsspec URL.

A folder (``/mnt/archive``) is read in place, as ``imucap export`` reads a session. A URL
(``s3://bucket/archive``, ``sftp://host/archive``, ``file:///mnt/archive``, or an archive of
sessions zipped: ``zip://sessions::file:///data/study.zip``) is read through
`fsspec <https://filesystem-spec.readthedocs.io>`_ (installed with Dask): each worker copies one
session's folder into a temporary folder of its own (:func:`staged_session`), processes it there
and writes the file to ``--out`` (a folder or a URL) under a temporary name first, moved into
place when whole (:class:`Output`). The protocols other than ``file``, ``zip`` and ``tar`` need
their fsspec package on every worker (``s3fs`` for ``s3://``, ``gcsfs``, ``adlfs``,
``paramiko`` for ``sftp://``); a missing one is named in the error.

Everything here is plain and picklable (strings), so it travels to the workers with the task.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path

from backend.files import TMP_SUFFIX, atomic_path, make_private_folder
from backend.sessions.names import is_valid_id

__all__ = ["LocationError", "is_url", "absolute", "list_sessions", "staged_session", "Output"]


class LocationError(ValueError):
    """A URL that cannot be used (unknown protocol, its fsspec package missing, or a read-only
    file system to write to); the message says what to do."""


def is_url(location: str | os.PathLike) -> bool:
    """True if ``location`` is an fsspec URL (``proto://...`` or a chained ``a::b``), False for
    a path of this machine."""
    text = os.fspath(location)
    return "://" in text or "::" in text


def absolute(location: str | os.PathLike) -> str:
    """``location`` as the workers must see it: a path made absolute (not resolved: a shared
    mount may be a link here and not there), a URL as it is."""
    return os.fspath(location) if is_url(location) else os.path.abspath(location)


def _fs(url: str):
    """``(file system, path in it)`` for ``url``; :class:`LocationError` with what to install."""
    import fsspec

    try:
        fs, root = fsspec.core.url_to_fs(url)
    except ImportError as exc:  # fsspec's own words name the package: "Install s3fs to access S3"
        raise LocationError(f"cannot open {url}: {exc} (on this machine and on every worker)") from None
    except ValueError as exc:
        raise LocationError(
            f"cannot open {url}: {exc}; give a folder or an fsspec URL (s3://, gs://, sftp://, "
            "file://, zip://PATH::file:///ARCHIVE.zip)"
        ) from None
    return fs, root.rstrip("/")


def _join(root: str, *parts: str) -> str:
    return "/".join([root, *parts]) if root else "/".join(parts)


def list_sessions(location: str | os.PathLike) -> list[str]:
    """The ids of the session folders at ``location`` (sorted; a folder named like a session id
    with a ``meta.json``, readable or not: an unreadable one is a failure to report, not a session
    to pass over silently). FileNotFoundError if the folder is missing."""
    if not is_url(location):
        folder = Path(location)
        return sorted(d.name for d in folder.iterdir() if is_valid_id(d.name) and (d / "meta.json").exists())
    fs, root = _fs(os.fspath(location))
    if not fs.isdir(root):
        raise FileNotFoundError(2, "no such folder", os.fspath(location))
    names = [p.rstrip("/").rsplit("/", 1)[-1] for p in fs.ls(root, detail=False)]
    return sorted(n for n in names if is_valid_id(n) and fs.exists(_join(root, n, "meta.json")))


@contextlib.contextmanager
def staged_session(location: str, sid: str) -> Iterator[str]:
    """A sessions folder holding session ``sid`` of ``location``, for the block: ``location``
    itself for a folder; for a URL, a temporary folder with a copy of that one session, removed
    afterwards (OSError if it cannot be read; empty if there is no such session)."""
    if not is_url(location):
        yield location
        return
    fs, root = _fs(location)
    with tempfile.TemporaryDirectory(prefix="imucap-batch-") as tmp:
        here = os.path.join(tmp, sid)
        os.mkdir(here)
        for remote in fs.find(_join(root, sid)):
            rel = remote[len(_join(root, sid)) + 1 :]
            if not rel or rel.endswith(TMP_SUFFIX):  # a file still being written there
                continue
            local = os.path.join(here, *rel.split("/"))
            os.makedirs(os.path.dirname(local), exist_ok=True)
            fs.get_file(remote, local)
        yield tmp


class Output:
    """The folder or URL a batch writes its files to: :meth:`exists` (a finished file, for
    resuming) and :meth:`write` (under ``<name>.tmp``, moved onto ``<name>`` when whole, so a file
    named after a session is always complete)."""

    def __init__(self, location: str) -> None:
        self.location = location

    def make(self) -> None:
        """Make the folder (0700 on this machine) if it is missing and, for a URL, write and remove
        a probe file there; OSError or :class:`LocationError` if it cannot be written to."""
        if not is_url(self.location):
            make_private_folder(self.location, parents=True)
            return
        fs, root = _fs(self.location)
        probe = _join(root, ".imucap-probe" + TMP_SUFFIX)
        try:
            fs.makedirs(root, exist_ok=True)
            fs.pipe_file(probe, b"")
            fs.rm_file(probe)
        except (NotImplementedError, ValueError) as exc:  # how read-only file systems refuse
            raise LocationError(
                f"cannot write to {self.location}: that file system is read-only ({exc})"
            ) from None

    def exists(self, name: str) -> tuple[bool, int]:
        """``(is there, size in bytes)`` of the file ``name``."""
        if not is_url(self.location):
            path = Path(self.location) / name
            return (True, path.stat().st_size) if path.is_file() else (False, 0)
        fs, root = _fs(self.location)
        path = _join(root, name)
        return (True, int(fs.size(path))) if fs.isfile(path) else (False, 0)

    def write(self, name: str, data: bytes) -> None:
        """Write ``data`` as the file ``name``, complete or not at all."""
        if not is_url(self.location):
            with atomic_path(Path(self.location) / name) as tmp:
                tmp.write_bytes(data)
            return
        fs, root = _fs(self.location)
        path = _join(root, name)
        try:
            fs.pipe_file(path + TMP_SUFFIX, data)
        except (NotImplementedError, ValueError) as exc:
            raise LocationError(
                f"cannot write to {self.location}: that file system is read-only ({exc})"
            ) from None
        try:
            fs.mv(path + TMP_SUFFIX, path)
        except BaseException:
            with contextlib.suppress(OSError):
                fs.rm_file(path + TMP_SUFFIX)
            raise
