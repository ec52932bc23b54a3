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
removed when the new one is written). A cache that cannot be written (a full or read-only disk) is
skipped and the result served all the same. Deleting the session deletes its cache.

Files are private (0600) and written under a temporary name, then renamed, so a reader never
sees a half-written one; a cached file is derived and can always be made again, so it is not
synced to disk (a long take's CSV is hundreds of MB: its ``fsync`` waited for the disk). What a
crash of the machine can leave instead (a file renamed before its data reached the disk:
zeros, or shorter) is never served: the side file next to it (its file name and media type) holds
its length, its CRC-32 and the boot it was written in (Linux's ``boot_id``). A cached file is
served when its length is the side file's and, written in another boot, when its CRC-32 is too
(read once, then marked checked); else it is made again. A file written out of order (a zip,
which writes its members' sizes back) and every file where the boot cannot be told are synced
to disk before they are renamed, as before.
"""

from __future__ import annotations

import functools
import hashlib
import json
import logging
import os
import zlib
from collections.abc import Callable
from pathlib import Path
from typing import BinaryIO

from backend.files import FILE_MODE, TMP_SUFFIX, atomic_path, make_private_folder, temp_path

__all__ = [
    "CACHE_DIR",
    "cached_file",
    "cached_path",
    "input_fingerprint",
    "code_fingerprint",
    "clear_cache",
    "boot_id",
]

log = logging.getLogger("imucap.processed_cache")

#: the cache's sub-folder of a session folder
CACHE_DIR = "processed"

_INPUT_GLOBS = ("raw.imucraw", "meta.json", "calibration*.json", "filter_state*.npz")
#: the side file's keys that describe the cached file itself (the rest is the caller's info)
_CHECK_KEYS = ("_bytes", "_crc32", "_boot")
_BOOT_ID = Path("/proc/sys/kernel/random/boot_id")


@functools.lru_cache(maxsize=1)
def boot_id() -> str | None:
    """This boot of the machine (Linux's random ``boot_id``), None where it cannot be read."""
    try:
        return _BOOT_ID.read_text().strip() or None
    except OSError:
        return None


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
        if path.is_file() and _intact(path, side, info):
            return path, {k: v for k, v in info.items() if k not in _CHECK_KEYS}
    except FileNotFoundError:
        pass
    except (OSError, ValueError, TypeError, AttributeError) as exc:
        log.warning("cannot read the cached %s (computing it again): %s", path, exc)
    try:
        make_private_folder(path.parent)
        boot = boot_id()
        tmp = temp_path(path)
        try:  # the data first: a side file is only ever next to a complete file
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, FILE_MODE)
            with open(fd, "wb") as f:
                os.fchmod(f.fileno(), FILE_MODE)  # the umask masks O_CREAT's mode
                checked = _Checked(f)
                info = write(checked)
                f.flush()
                size = os.fstat(f.fileno()).st_size
                synced = boot is None or checked.crc is None  # no way to tell a cut file: sync it
                if synced:
                    os.fsync(f.fileno())
            os.replace(tmp, path)
        except BaseException:
            tmp.unlink(missing_ok=True)
            raise
        _write(side, _side_text(info, size, checked.crc, None if synced else boot), sync=synced)
        for old in path.parent.glob(f"{label}-*"):  # made from older inputs
            if old.stem != path.stem and not old.name.endswith(TMP_SUFFIX):  # not another's, being written
                old.unlink(missing_ok=True)
    except OSError as exc:
        log.warning("cannot cache %s (served uncached): %s", path.name, exc)
        return None, {}
    return path, info


class _Checked:
    """A binary stream over the file ``out`` that takes the CRC-32 of what is written to it
    in order; ``crc`` None once it was sought (a zip writes its members' sizes back)."""

    def __init__(self, out: BinaryIO):
        self.out = out
        self.crc: int | None = 0

    def write(self, data) -> int:
        if self.crc is not None:
            self.crc = zlib.crc32(data, self.crc)  # releases the interpreter for large buffers
        return self.out.write(data)

    def seek(self, offset: int, whence: int = os.SEEK_SET) -> int:
        self.crc = None
        return self.out.seek(offset, whence)

    def tell(self) -> int:
        return self.out.tell()

    def seekable(self) -> bool:
        return self.out.seekable()

    def flush(self) -> None:
        self.out.flush()


def _side_text(info: dict, size: int, crc: int | None, boot: str | None) -> bytes:
    """The side file: the caller's ``info``, the cached file's length, CRC-32 and boot (None:
    synced to disk, or checked after a reboot: a crash cannot have cut it any more)."""
    return json.dumps({**info, "_bytes": size, "_crc32": crc, "_boot": boot}).encode()


def _intact(path: Path, side: Path, info: dict) -> bool:
    """Whether the cached ``path`` is what was written: its length is the side file's and, if it
    was written in another boot of the machine without being synced, its CRC-32 too (then the
    side file is marked checked, so that it is read whole once)."""
    if any(k not in info for k in _CHECK_KEYS):
        return False  # not a side file of this code's
    size = path.stat().st_size
    if size != info["_bytes"]:
        log.warning("the cached %s is %d bytes, not %d (computing it again)", path, size, info["_bytes"])
        return False
    if info["_boot"] is None or info["_boot"] == boot_id():
        return True
    crc = 0
    with open(path, "rb") as f:
        while chunk := f.read(1 << 22):
            crc = zlib.crc32(chunk, crc)
    if crc != info["_crc32"]:
        log.warning("the cached %s does not match its CRC-32 (computing it again)", path)
        return False
    keep = {k: v for k, v in info.items() if k not in _CHECK_KEYS}
    _write(side, _side_text(keep, size, crc, None), sync=True)
    return True


def _write(path: Path, data: bytes, *, sync: bool) -> None:
    """``data`` into ``path`` through a temporary file renamed onto it; ``sync``: on the disk
    first (:func:`backend.files.atomic_path`)."""
    if sync:
        with atomic_path(path) as tmp:
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, FILE_MODE)
            with open(fd, "wb") as f:
                f.write(data)
        return
    tmp = temp_path(path)
    try:
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, FILE_MODE)
        with open(fd, "wb") as f:
            os.fchmod(f.fileno(), FILE_MODE)
            f.write(data)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def clear_cache(folder: Path) -> int:
    """Remove the session's cached files; returns how many."""
    n = 0
    for f in (folder / CACHE_DIR).glob("*.*"):
        f.unlink(missing_ok=True)
        n += 1
    return n
