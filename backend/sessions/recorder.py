"""The recorder: raw packets as received, appended to a session's ``raw.imucraw``.

Each packet is one checksummed record (:mod:`backend.ingest.raw_file`); records are buffered in
memory and written as a chunk at least every ``flush_s`` (<= 1 s) with an fsync about every
second, so a crash loses at most about a second and everything before stays readable (a torn
last record is detected by its CRC and skipped by the reader).

A write error (disk full, folder unwritable, device gone) stops the recording with
``state == "error"`` and a message; what was written before stays readable.
"""

from __future__ import annotations

import asyncio
import errno
import logging
import os
import threading
import time
from dataclasses import replace
from pathlib import Path

from backend.aio import cancel_and_wait
from backend.files import FILE_MODE
from backend.ingest.raw_file import RAW_MAGIC, encode_record
from backend.ingest.samples import RawPacket
from backend.sessions.errors import StorageError, describe_storage_error

__all__ = ["Recorder", "RecorderError", "describe_os_error"]

log = logging.getLogger("imucap.recorder")

MAX_BUFFER_BYTES = 64 * 1024 * 1024


class RecorderError(StorageError):
    """The recording could not be written (answered with 507, like every storage error)."""


def describe_os_error(exc: OSError) -> str:
    """What the disk refused and what to do (:func:`~backend.sessions.errors.describe_storage_error`)."""
    return describe_storage_error(exc)


class Recorder:
    """Append raw packets to ``path``; use :meth:`write` as an ingest raw listener.

    ``start()`` opens the file (raises :class:`RecorderError` if it cannot) and starts the
    flush task on the running loop; ``stop()`` flushes and closes.
    """

    def __init__(self, path: str | Path, *, flush_s: float = 0.5, fsync_s: float = 1.0, on_error=None):
        self.path = Path(path)
        self.flush_s, self.fsync_s = flush_s, fsync_s
        self.on_error = on_error
        self.packets = 0
        self.bytes_written = 0
        self.first_recv_time: float | None = None
        self.last_recv_time: float | None = None
        self.state = "idle"  # idle, recording, stopped, error
        self.error: str | None = None
        self._buf = bytearray()
        self._prelude: list[RawPacket] = []  # write_prelude(): written before the first packet
        self._fd: int | None = None
        self._task: asyncio.Task | None = None
        self._last_sync = 0.0
        self._fd_lock = threading.Lock()  # fsync runs in a worker thread; never close the fd under it
        self._sync_error: OSError | None = None

    # ---- lifecycle ----------------------------------------------------------------------------
    async def start(self) -> None:
        try:
            new = not self.path.exists() or self.path.stat().st_size == 0
            self._fd = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, FILE_MODE)
            os.fchmod(self._fd, FILE_MODE)  # private, whatever the umask
            if new:
                self._write(RAW_MAGIC)
        except OSError as exc:
            if self._fd is not None:
                os.close(self._fd)
                self._fd = None
            raise RecorderError(exc.errno, describe_os_error(exc)) from exc
        self.state = "recording"
        self._last_sync = time.monotonic()
        self._task = asyncio.get_running_loop().create_task(self._flush_loop())

    async def stop(self) -> None:
        await cancel_and_wait(self._task)
        self._task = None
        if self.state == "recording":
            self._write_prelude(None)
            self.flush(sync=True)
            if self.state == "recording":
                self.state = "stopped"
        self._close()

    def _close(self) -> None:
        with self._fd_lock:
            if self._fd is not None:
                try:
                    os.close(self._fd)
                except OSError:
                    pass
                self._fd = None

    def _fsync(self) -> None:
        """fsync in a worker thread (it can take tens of ms; the event loop must not wait for it)."""
        with self._fd_lock:
            if self._fd is None:
                return
            try:
                os.fsync(self._fd)
            except OSError as exc:
                self._sync_error = exc

    # ---- writing ------------------------------------------------------------------------------
    def write(self, pkt: RawPacket) -> None:
        """Buffer one packet (called for every packet ingest receives)."""
        if self.state != "recording":
            return
        if self._prelude:
            self._write_prelude(pkt.recv_time)
        rec = encode_record(pkt)
        self._buf += rec
        self.packets += 1
        if self.first_recv_time is None:
            self.first_recv_time = pkt.recv_time
        self.last_recv_time = pkt.recv_time
        if len(self._buf) > MAX_BUFFER_BYTES:
            self._fail(OSError(errno.ENOBUFS, "the recording cannot keep up with the data"))

    __call__ = write

    def write_prelude(self, pkt: RawPacket) -> None:
        """A packet received before the start that the take begins with (a node configuration):
        held back and written just before the first packet received while recording, with that
        packet's receive time (or at the stop with its own, if none came). A suit that starts
        sending seconds after the take began does not make the take seconds longer than its data."""
        if self.state == "recording":
            self._prelude.append(pkt)

    def _write_prelude(self, recv_time: float | None) -> None:
        for p in self._prelude:
            stamped = p if recv_time is None else replace(p, recv_time=recv_time)
            self._buf += encode_record(stamped)
            self.packets += 1
        self._prelude = []

    def _write(self, data: bytes) -> None:
        """Write all of ``data`` (the seam tests use to inject ENOSPC)."""
        view = memoryview(data)
        while view:
            n = os.write(self._fd, view)
            view = view[n:]
            self.bytes_written += n

    def flush(self, sync: bool = False, allow_sync: bool = True) -> None:
        """Write the buffered records now (fsync if ``sync``, or if due and ``allow_sync``)."""
        if self.state != "recording" or self._fd is None:
            return
        chunk, self._buf = bytes(self._buf), bytearray()
        try:
            if chunk:
                self._write(chunk)
            now = time.monotonic()
            if sync or (allow_sync and now - self._last_sync >= self.fsync_s):
                os.fsync(self._fd)
                self._last_sync = now
        except OSError as exc:
            self._fail(exc)

    def _fail(self, exc: OSError) -> None:
        self.state = "error"
        self.error = describe_os_error(exc)
        self._buf = bytearray()
        log.error("recording to %s stopped: %s", self.path, self.error)
        self._close()
        if self.on_error is not None:
            try:
                self.on_error(self.error)
            except Exception:  # noqa: BLE001
                log.exception("recorder error callback failed")

    async def _flush_loop(self) -> None:
        loop = asyncio.get_running_loop()
        while self.state == "recording":
            await asyncio.sleep(self.flush_s)
            if self._sync_error is not None:
                self._fail(self._sync_error)
                break
            self.flush(sync=False, allow_sync=False)
            if self.state == "recording" and time.monotonic() - self._last_sync >= self.fsync_s:
                self._last_sync = time.monotonic()
                await loop.run_in_executor(None, self._fsync)

    @property
    def duration_s(self) -> float:
        if self.first_recv_time is None:
            return 0.0
        return round(self.last_recv_time - self.first_recv_time, 3)
