"""Replay a raw file (:mod:`backend.ingest.raw_file`) into an ingest, in real time or as fast
as possible; packets go through exactly the path live packets take."""

from __future__ import annotations

import asyncio
import time
from pathlib import Path

from backend.aio import cancel_and_wait
from backend.ingest.hub import Ingest
from backend.ingest.raw_file import read_raw

__all__ = ["ReplaySource", "replay_into"]


def replay_into(ingest: Ingest, path: str | Path) -> dict:
    """Feed a whole raw file at once, keeping the recorded receive times. Returns read stats."""
    info: dict = {}
    last = None
    for pkt in read_raw(path, stats=info):
        ingest.feed_raw(pkt, pkt.recv_time)
        last = pkt.recv_time
    ingest.flush(last, force=True)  # on the file's clock: the same replay gives the same samples
    return info


class ReplaySource:
    """Play a raw file on the running loop.

    ``speed`` 1.0 is real time, 2.0 twice as fast, None as fast as possible. ``restamp`` gives
    packets the current time as receive time (as if live) instead of the recorded one.
    ``done`` is set when the file has been played.
    """

    name = "replay"

    def __init__(self, ingest: Ingest, path: str | Path, *, speed: float | None = 1.0, restamp: bool = False):
        if speed is not None and speed <= 0:
            raise ValueError(f"speed must be positive or None, got {speed}")
        self.ingest, self.path = ingest, Path(path)
        self.speed, self.restamp = speed, restamp
        self.done = asyncio.Event()
        self.info: dict = {}
        self._task: asyncio.Task | None = None

    @property
    def running(self) -> bool:
        return self._task is not None and not self._task.done()

    async def start(self) -> None:
        self._task = asyncio.get_running_loop().create_task(self._run())

    async def _run(self) -> None:
        t0_file = t0_wall = None
        n = 0
        try:
            for pkt in read_raw(self.path, stats=self.info):
                if self.speed is not None:
                    if t0_file is None:
                        t0_file, t0_wall = pkt.recv_time, time.monotonic()
                    wait = t0_wall + (pkt.recv_time - t0_file) / self.speed - time.monotonic()
                    if wait > 0:
                        await asyncio.sleep(wait)
                elif n % 256 == 0:
                    await asyncio.sleep(0)
                self.ingest.feed_raw(pkt, time.time() if self.restamp else pkt.recv_time)
                n += 1
            self.ingest.flush(force=True)
        finally:
            self.done.set()

    async def stop(self) -> None:
        await cancel_and_wait(self._task)
        self._task = None
