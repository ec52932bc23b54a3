"""Private, atomic file writes and JSON that is always valid.

Every file imucap writes under the sessions folder is private to the user the server runs as:
files ``0600``, folders ``0700``, set explicitly (whatever the process's umask). A reader sees the
old file or the new one, never a half-written one; a failed write leaves no temporary file.
JSON is written with ``allow_nan=False``: a non-finite number is never written as ``NaN`` or
``Infinity`` (which is not JSON); :func:`json_text` writes it as ``null`` and logs where it was.
"""

from __future__ import annotations

import contextlib
import json
import logging
import math
import os
import secrets
from collections.abc import Iterator
from pathlib import Path
from typing import TextIO

__all__ = [
    "FILE_MODE",
    "FOLDER_MODE",
    "atomic_write",
    "atomic_path",
    "temp_path",
    "make_private_folder",
    "finite_only",
    "json_text",
    "remove_temp_files",
]

log = logging.getLogger("imucap.files")

#: mode of every file written under the sessions folder (owner read/write)
FILE_MODE = 0o600
#: mode of every folder made under it (owner only)
FOLDER_MODE = 0o700
#: the suffix of temporary files (``<name>.tmp`` next to the file they become)
TMP_SUFFIX = ".tmp"


def make_private_folder(path: str | os.PathLike, *, parents: bool = False) -> Path:
    """Make the folder ``path`` (mode 0700) if it is missing; OSError if it cannot be made.

    A folder that exists already keeps its mode (it may be the user's own choice).
    """
    path = Path(path)
    if path.is_dir():
        return path
    if parents:
        path.parent.mkdir(parents=True, exist_ok=True)
    try:
        path.mkdir(mode=FOLDER_MODE)
    except FileExistsError:
        if not path.is_dir():
            raise
        return path
    os.chmod(path, FOLDER_MODE)  # mkdir's mode is masked by the umask
    return path


def temp_path(path: str | os.PathLike) -> Path:
    """A temporary file's path next to ``path``, ``<name>.<random>.tmp``: a name of its own for
    each writer, so two processes (or threads) making the same file never write into one
    temporary file; each renames a complete file onto ``path``, the last one stays."""
    path = Path(path)
    return path.with_name(f"{path.name}.{secrets.token_hex(6)}{TMP_SUFFIX}")


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """A temporary path (:func:`temp_path`, next to ``path``) to write with any library.

    When the block ends without an exception the temporary file is made private (0600), synced
    to disk and renamed onto ``path``; on an exception it is removed and ``path`` is left as it
    was. For text, :func:`atomic_write` is simpler.
    """
    path = Path(path)
    tmp = temp_path(path)
    try:
        yield tmp
        fd = os.open(tmp, os.O_RDONLY)
        try:
            os.fchmod(fd, FILE_MODE)
            os.fsync(fd)
        finally:
            os.close(fd)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


@contextlib.contextmanager
def atomic_write(path: str | os.PathLike, *, newline: str | None = None) -> Iterator[TextIO]:
    """Write text to ``path`` through a temporary file next to it.

    Yields the temporary file (:func:`temp_path`, in the same folder, mode 0600) opened for writing
    text; when the block ends without an exception the file is flushed, synced to disk and
    renamed onto ``path`` (``os.replace``: atomic on one file system). On an exception (a full
    disk included) the temporary file is removed and ``path`` is left as it was.

    Parameters
    ----------
    path : str or os.PathLike
        The file to write (its folder must exist).
    newline : str or None
        As for :func:`open` (``""`` for the ``csv`` module).
    """
    path = Path(path)
    tmp = temp_path(path)
    try:
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, FILE_MODE)
        os.fchmod(fd, FILE_MODE)  # the umask masks O_CREAT's mode
        with open(fd, "w", newline=newline, encoding="utf-8") as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def remove_temp_files(folder: str | os.PathLike) -> int:
    """Remove the ``*.tmp`` files left in ``folder`` by a process that was killed mid-write;
    returns how many were removed (the ones that cannot be are logged and left)."""
    n = 0
    for f in Path(folder).glob("*" + TMP_SUFFIX):
        try:
            if f.is_file():
                f.unlink()
                n += 1
        except OSError as exc:
            log.warning("cannot remove the temporary file %s: %s", f, exc)
    return n


def finite_only(x, where: str = "", found: list[str] | None = None):
    """A copy of ``x`` (dicts, lists, tuples, numbers) with every non-finite float (NaN, +-inf)
    replaced by ``None``; the places replaced are appended to ``found`` (``"a.b[2]"``)."""
    if isinstance(x, float):
        if math.isfinite(x):
            return x
        if found is not None:
            found.append(where or "(top)")
        return None
    if isinstance(x, dict):
        return {k: finite_only(v, f"{where}.{k}" if where else str(k), found) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [finite_only(v, f"{where}[{i}]", found) for i, v in enumerate(x)]
    return x


def json_text(data, *, indent: int | None = None, what: str = "JSON", default=None) -> str:
    """``data`` as JSON text that every parser reads: non-finite numbers become ``null`` (logged
    with their places, naming ``what``), then ``json.dumps(..., allow_nan=False)``."""
    if default is not None:  # numpy arrays and such first become plain lists and floats
        data = json.loads(json.dumps(data, default=default, allow_nan=True))
    found: list[str] = []
    clean = finite_only(data, "", found)
    if found:
        log.warning("%s: non-finite numbers written as null at %s", what, ", ".join(found[:10]))
    return json.dumps(clean, indent=indent, allow_nan=False)
