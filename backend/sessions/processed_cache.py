"""Processed results cached per session and settings: a second download is a file read.

A file a download produces (a BVH, a CSV, a zip) is kept in the session's folder under
``processed/``, named by what was asked (format, table, method, actor, options) and a
fingerprint of everything it was computed from:

- the raw file (size and modification time, ns), ``meta.json`` (its bytes: the fusion settings,
  markers, name), the calibrations (``calibration*.json``) and the saved filter state (size and
  modification time of each);
- the code: the imucap version and the size and modification time of the source files of the
  ``backend`` and ``fusion`` packages (taken once per process).

A change to any of them gives another fingerprint, so the old file is never served again (it is
removed when the new one is written). Files are written atomically and private
(:func:`backend.files.atomic_path`); a cache that cannot be written (a full or read-only disk) is
skipped and the result served all the same. Deleting the session deletes its cache.
"""

from __future__ import annotations

import functools
import hashlib
import json
import logging
import os
from collections.abc import Callable
from pathlib import Path
from typing import BinaryIO

from backend.files import FILE_MODE, atomic_path, make_private_folder

__all__ = ["CACHE_DIR", "cached_file", "cached_path", "input_fingerprint", "code_fingerprint", "clear_cache"]

log = logging.getLogger("imucap.processed_cache")

#: the cache's sub-folder of a session folder
CACHE_DIR = "processed"

_INPUT_GLOBS = ("raw.imucraw", "meta.json", "calibration*.json", "filter_state*.npz")


@functools.lru_cache(maxsize=1)
def code_fingerprint() -> str:
    """The imucap version and the size and modification time of every source file of
    ``backend`` and ``fusion`` (hex digest; computed once per process)."""
    from backend import __version__

    root = Path(__file__).resolve().parents[2]
    h = hashlib.sha256(__version__.encode())
    for pkg in ("backend", "fusion"):
        for f in sorted((root / pkg).rglob("*.py")):
            st = f.stat()
            h.update(f"{f.relative_to(root)}:{st.st_size}:{st.st_mtime_ns};".encode())
    return h.hexdigest()


def input_fingerprint(folder: Path) -> str:
    """A hex digest of the session's inputs in ``folder`` (see the module docstring)."""
    h = hashlib.sha256(code_fingerprint().encode())
    for pattern in _INPUT_GLOBS:
        for f in sorted(folder.glob(pattern)):
            try:
                st = f.stat()
            except FileNotFoundError:
                continue
            h.update(f"{f.name}:{st.st_size}:{st.st_mtime_ns};".encode())
            if f.name == "meta.json":
                h.update(f.read_bytes())
    return h.hexdigest()


def _label(what: dict) -> str:
    """A short file-name-safe digest of the request ``what``."""
    text = json.dumps(what, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:20]


def cached_file(folder: Path, what: dict, produce: Callable[[], tuple[bytes, dict]]) -> tuple[bytes, dict]:
    """``(data, info)`` of the file ``what`` describes (format, table, method, actor, options:
    any JSON-able dict) for the session in ``folder``: read from the cache when the session's
    inputs have not changed since it was made, else ``produce()`` (then cached). ``info`` is a
    small JSON-able dict kept with the file (its name, media type)."""
    made: list[tuple[bytes, dict]] = []

    def write(f) -> dict:
        made.append(produce())
        f.write(made[0][0])
        return made[0][1]

    path, info = cached_path(folder, what, write)
    if path is None:
        return made[0] if made else produce()
    if made:
        return made[0]
    return path.read_bytes(), info


def cached_path(folder: Path, what: dict, write: Callable[[BinaryIO], dict]) -> tuple[Path | None, dict]:
    """``(path, info)`` of the cached file ``what`` describes (as :func:`cached_file`), made by
    ``write(f)`` (it writes the file to the binary stream ``f`` and returns its ``info``) when
    missing, straight into the cache so that it is never held in memory whole. ``path`` is None
    if the cache cannot be written (a full or read-only disk): make the file another way.

    A file whose inputs changed while it was made is served all the same, never again (its name
    holds the old fingerprint; the next one made for ``what`` removes it)."""
    label = _label(what)
    fp = input_fingerprint(folder)[:24]
    path = folder / CACHE_DIR / f"{label}-{fp}.bin"
    side = path.with_suffix(".json")
    try:
        info = json.loads(side.read_text())
        if path.is_file():
            return path, info
    except FileNotFoundError:
        pass
    except (OSError, ValueError) as exc:
        log.warning("cannot read the cached %s (computing it again): %s", path, exc)
    try:
        make_private_folder(path.parent)
        with atomic_path(path) as tmp:  # the data first: a side file is only ever next to a complete file
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, FILE_MODE)
            with open(fd, "wb") as f:
                info = write(f)
        _write(side, json.dumps(info).encode())
        for old in path.parent.glob(f"{label}-*"):
            if old.stem != path.stem:
                old.unlink(missing_ok=True)
    except OSError as exc:
        log.warning("cannot cache %s (served uncached): %s", path.name, exc)
        return None, {}
    return path, info


def _write(path: Path, data: bytes) -> None:
    with atomic_path(path) as tmp:
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, FILE_MODE)
        with open(fd, "wb") as f:
            f.write(data)


def clear_cache(folder: Path) -> int:
    """Remove the session's cached files; returns how many."""
    n = 0
    for f in (folder / CACHE_DIR).glob("*.*"):
        f.unlink(missing_ok=True)
        n += 1
    return n
