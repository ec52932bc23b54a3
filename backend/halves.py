"""Row-wise work in two halves at once, for compiled kernels that release the interpreter
(numba ``nogil``): the second half on one helper thread, the first on the caller's.

The exports' formatter and Euler angles use it; every row is its own work, so the halves give
the bits one pass over all the rows gives. On a machine with one CPU, or for few rows, it is
one call on the caller's thread.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor, wait
from typing import TypeVar

__all__ = ["in_halves", "MIN_ROWS"]

#: fewer rows than this are done in one call
MIN_ROWS = 256
T = TypeVar("T")
_POOL: list[ThreadPoolExecutor] = []


def _helper() -> ThreadPoolExecutor | None:
    """The helper thread (made on first use); None on a machine with one CPU."""
    if not _POOL:
        cpus = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
        if cpus < 2:
            return None
        _POOL.append(ThreadPoolExecutor(1, thread_name_prefix="imucap-halves"))
    return _POOL[0]


def in_halves(work: Callable[[int, int], T], rows: int, *, min_rows: int = MIN_ROWS) -> list[T]:
    """``[work(0, h), work(h, rows)]`` with ``h = rows // 2``, the second on the helper thread
    while the first runs here (what ``work(h, rows)`` raises is raised here); ``[work(0, rows)]``
    when ``rows < min_rows`` or the machine has one CPU."""
    pool = _helper() if rows >= min_rows else None
    if pool is None:
        return [work(0, rows)]
    h = rows // 2
    second = pool.submit(work, h, rows)
    try:
        first = work(0, h)
    except BaseException:
        wait([second])  # the helper is done with the rows before they are let go
        raise
    return [first, second.result()]
