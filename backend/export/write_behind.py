"""A binary stream written from a thread of its own: the exports make a table's next block of
rows while the last one goes to the file (a write to the page cache is, for a long take's
tables, as long as making them; it leaves the interpreter free while it runs)."""

from __future__ import annotations

import queue
import threading
from typing import BinaryIO

__all__ = ["WriteBehind"]


class WriteBehind:
    """Write-only binary stream over ``out``: :meth:`write` hands the bytes to a writer thread
    (at most ``depth`` chunks waiting, so memory stays a few blocks) and returns. Use it as a
    context manager: leaving it waits until every chunk is written, and raises what a write
    raised (a write after a failed one raises it at once)."""

    def __init__(self, out: BinaryIO, depth: int = 2):
        self.out = out
        self._chunks: queue.Queue = queue.Queue(depth)
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name="imucap-write-behind", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while (chunk := self._chunks.get()) is not None:
            if self._error is None:
                try:
                    self.out.write(chunk)
                except BaseException as exc:  # noqa: BLE001 - handed to the caller's thread
                    self._error = exc

    def write(self, data) -> int:
        if self._error is not None:
            raise self._error
        self._chunks.put(bytes(data))
        return len(data)

    def close(self) -> None:
        """Wait until every chunk is written; raise what a write raised."""
        if self._thread.is_alive():
            self._chunks.put(None)
            self._thread.join()
        if self._error is not None:
            raise self._error

    def __enter__(self) -> WriteBehind:
        return self

    def __exit__(self, kind, exc, tb) -> None:
        if kind is None:
            self.close()
            return
        try:
            self.close()
        except Exception:  # noqa: BLE001 - the caller's exception is the one to see
            pass
