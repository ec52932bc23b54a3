"""Atomic file writes: a reader sees the old file or the new one, never a half-written one."""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator
from pathlib import Path
from typing import TextIO

__all__ = ["atomic_write"]


@contextlib.contextmanager
def atomic_write(path: str | os.PathLike, *, newline: str | None = None) -> Iterator[TextIO]:
    """Write text to ``path`` through a temporary file next to it.

    Yields the temporary file (``<name>.tmp`` in the same folder) opened for writing text; when
    the block ends without an exception the file is flushed, synced to disk and renamed onto
    ``path`` (``os.replace``: atomic on one file system). On an exception the temporary file is
    removed and ``path`` is left as it was.

    Parameters
    ----------
    path : str or os.PathLike
        The file to write (its folder must exist).
    newline : str or None
        As for :func:`open` (``""`` for the ``csv`` module).
    """
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    try:
        with open(tmp, "w", newline=newline) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
