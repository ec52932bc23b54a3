"""The C heap of a process that makes long exports: the memory of freed arrays goes back to the
system between the stages.

glibc's allocator serves a block below its mmap threshold from its heap, and it raises that
threshold to the size of every large block freed (up to 32 MB). An export of a long take makes
and frees many arrays of a node's size (a few MB to 30 MB at an hour): after the first, they come
from the heap, whose freed space the process keeps, so its resident size grows by hundreds of MB
beyond what the arrays in use hold. :func:`release_freed` (``malloc_trim``) hands the freed
pages back; the stages call it when a stage's temporaries are gone. (Pinning the threshold low
instead maps every block of its own: the same effect, but 50-70 % more CPU time in page faults.)
Elsewhere than on glibc it does nothing.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import functools

__all__ = ["release_freed"]


@functools.lru_cache(maxsize=1)
def _malloc_trim():
    try:
        trim = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6").malloc_trim
    except (OSError, AttributeError):
        return None
    trim.argtypes = (ctypes.c_size_t,)
    trim.restype = ctypes.c_int
    return trim


def release_freed() -> bool:
    """Give the C heap's free pages back to the system; True if the C library has
    ``malloc_trim`` (glibc)."""
    trim = _malloc_trim()
    if trim is None:
        return False
    trim(0)
    return True
