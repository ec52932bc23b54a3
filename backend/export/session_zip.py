"""The session's zip of every file, written member by member straight into its stream (the
processed cache's file): each member is compressed as it is written, so a long take's tables
are never held in memory, whole or as text.

Members are deflated at level :data:`ZIP_LEVEL` (1): on the exports' text tables zlib's level 1
is about three times as fast as its default 6 for a member about 15 % larger (a 10-minute take's
BVH: 64 MB/s and 21.5 % of its size at level 6, 181 MB/s and 24.9 % at level 1; the raw file
deflates to 78-80 % at either; the whole zip comes out about 10 % larger). Any level is
standard deflate: every unzip reads it. Entries carry the session's creation time (UTC), so the
same session always zips to the same bytes.
"""

from __future__ import annotations

import shutil
import time
import zipfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import BinaryIO

__all__ = ["ZIP_LEVEL", "SessionZip", "member_info"]

#: the deflate level of the session's zip (module docstring)
ZIP_LEVEL = 1


class SessionZip:
    """A zip of one session's files under ``<stem>/`` written to the binary stream ``out``
    (seekable: each member's sizes are written back into its header), dated ``created`` (s
    since the epoch, the session's creation time; None: the earliest date a zip holds). Use it
    as a context manager; closing it writes the zip's directory."""

    def __init__(self, out: BinaryIO, stem: str, created: float | None):
        stamp = time.gmtime(float(created or 0.0))[:6]
        self.stamp = max(stamp, (1980, 1, 1, 0, 0, 0))  # the earliest time a zip can hold
        self.stem = stem
        self.zip = zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED)

    def __enter__(self) -> SessionZip:
        return self

    def __exit__(self, *exc) -> None:
        self.zip.close()

    def _info(self, name: str, size: int) -> zipfile.ZipInfo:
        info = member_info(f"{self.stem}/{name}", self.stamp)
        info.file_size = size  # decides, as writestr does, whether the entry needs zip64
        return info

    def put(self, name: str, data: str | bytes) -> None:
        """A member of these bytes (text as UTF-8)."""
        data = data.encode() if isinstance(data, str) else data
        with self.zip.open(self._info(name, len(data)), "w") as f:
            f.write(data)

    def copy(self, name: str, path: Path) -> None:
        """A member holding the file ``path`` (copied a block at a time)."""
        with open(path, "rb") as src, self.zip.open(self._info(name, path.stat().st_size), "w") as f:
            shutil.copyfileobj(src, f, 1 << 20)

    @contextmanager
    def member(self, name: str, max_bytes: int) -> Iterator[BinaryIO]:
        """A member written to the binary stream this yields; ``max_bytes``: at most how many it
        will hold (the entry gets zip64 sizes when that may be beyond the plain zip's 2 GB)."""
        info = self._info(name, 0)
        with self.zip.open(info, "w", force_zip64=max_bytes * 1.05 > zipfile.ZIP64_LIMIT) as f:
            yield f


def member_info(name: str, date_time: tuple) -> zipfile.ZipInfo:
    """A zip member ``name`` dated ``date_time`` (``time.gmtime()[:6]``, 1980 or later), private
    to its owner (mode 0600), deflated at :data:`ZIP_LEVEL` when written through
    ``ZipFile.open(info, "w")`` (which, unlike ``writestr``, takes the level from the member)."""
    info = zipfile.ZipInfo(name, date_time=date_time)
    info.compress_type = zipfile.ZIP_DEFLATED
    info.external_attr = 0o600 << 16
    if hasattr(info, "compress_level"):  # Python 3.13 on
        info.compress_level = ZIP_LEVEL
    else:  # before, ZipInfo held the level only in this attribute (ZipFile.writestr sets it)
        info._compresslevel = ZIP_LEVEL
    return info
