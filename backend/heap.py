"""The C heap of a process that makes long exports: large blocks go back to the system when freed.

glibc's allocator serves a block below its mmap threshold from its heap, and it raises that
threshold to the size of every large block freed (up to 32 MB). An export of a long take makes
and frees many arrays of a node's or a block's size (a few MB to 30 MB): after the first, they
come from the heap, whose freed space is kept by the process, so the resident size grows by
hundreds of MB beyond what the arrays in use hold. :func:`release_large_blocks` pins the
threshold at 128 KiB (glibc's default start), so every such array is its own mapping, returned
when freed. Elsewhere than on glibc it does nothing.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import functools

__all__ = ["release_large_blocks", "MMAP_THRESHOLD_BYTES"]

#: blocks at least this large are mapped on their own (and returned when freed), bytes
MMAP_THRESHOLD_BYTES = 128 * 1024
_M_MMAP_THRESHOLD = -3  # glibc's mallopt parameter


@functools.lru_cache(maxsize=1)
def release_large_blocks() -> bool:
    """Pin the allocator's mmap threshold at :data:`MMAP_THRESHOLD_BYTES` (once per process);
    True if the C library took it (glibc), False where there is no ``mallopt``."""
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes = (ctypes.c_int, ctypes.c_int)
    mallopt.restype = ctypes.c_int
    return bool(mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD_BYTES))
