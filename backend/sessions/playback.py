"""Playback: a recorded session through the same pipeline as live data, at 0.25x to 4x, with
seek and pause. Packets go into a fresh :class:`~backend.ingest.Ingest` feeding a
:class:`~backend.live.pipeline.LivePipeline` with ``source="playback"`` that publishes to the app's
:class:`~backend.live.poses.PoseHub`. From the start the filters continue from the state saved when
the recording started; after a seek from the newest checkpoint before the position (saved
while recording), fed up to it without publishing, so the poses equal the live ones.
"""

from __future__ import annotations

import asyncio
import time
from pathlib import Path

import numpy as np

from backend.aio import cancel_and_wait
from backend.ingest.hub import Ingest
from backend.ingest.raw_file import read_raw
from backend.ingest.samples import is_slimevr_handshake
from backend.ingest.slimevr_actors import ActorTable
from backend.live.pipeline import LivePipeline
from backend.live.poses import PoseHub

__all__ = ["Playback", "MIN_SPEED", "MAX_SPEED"]

MIN_SPEED, MAX_SPEED = 0.25, 4.0
WARMUP_S = 3.0


class Playback:
    def __init__(
        self,
        hub: PoseHub,
        session_id: str,
        raw_path: Path,
        *,
        method: str,
        calibration,
        height_m: float,
        speed: float = 1.0,
        position_s: float = 0.0,
        loop: bool = False,
        filter_state: dict | None = None,
        checkpoints: list | None = None,
        actor_calibrations: dict | None = None,
        tracker_assignments: dict | None = None,
        tracker_actors: dict | None = None,
        actor_bodies: dict | None = None,
        node_segments: dict | None = None,
    ):
        """``calibration``: the recording's default; ``actor_calibrations``: ``{gateway id:
        CalibrationResult}``, the actors' own (as live, :class:`~backend.live.pipeline.LivePipeline`);
        ``tracker_assignments``: the SlimeVR trackers' segments when it was recorded
        (``{MAC: {sensor: segment}}``) and ``tracker_actors`` their boards' actors (``meta.json``'s
        ``slimevr_actors``), ``node_segments`` the other nodes' assigned in place of
        what they announce (``{gateway id text: {node: segment or None}}``); ``actor_bodies``: ``{gateway id: BodyProportions}``, the
        actors' own proportions when it was recorded."""
        self.tracker_assignments = dict(tracker_assignments or {})
        self.tracker_actors = dict(tracker_actors or {})
        self.node_segments = dict(node_segments or {})
        self.hub, self.session_id = hub, session_id
        self.actor_calibrations = dict(actor_calibrations or {})
        self.actor_bodies = dict(actor_bodies or {})
        self.filter_state = filter_state
        self.checkpoints = sorted(checkpoints or [], key=lambda c: c[0])  # [(position_s, filter state)]
        self.method, self.calibration, self.height_m = method, calibration, height_m
        info: dict = {}
        self.packets = list(read_raw(raw_path, stats=info))
        self.truncated = bool(info.get("truncated"))
        if not self.packets:
            raise ValueError("the recording holds no packets to play")
        times = np.array([p.recv_time for p in self.packets])
        self.rel = times - times[0]
        self.duration_s = float(self.rel[-1])
        self.loop = loop
        self.speed = self._check_speed(speed)
        self.paused = False
        self.done = False
        self._i = 0
        self._anchor_wall = time.monotonic()
        self._anchor_pos = 0.0
        self._wake = asyncio.Event()
        self._task: asyncio.Task | None = None
        self.pipeline: LivePipeline | None = None
        self.ingest: Ingest | None = None
        self.seek(position_s)

    @staticmethod
    def _check_speed(speed: float) -> float:
        speed = float(speed)
        if not MIN_SPEED <= speed <= MAX_SPEED:
            raise ValueError(f"speed must be between {MIN_SPEED} and {MAX_SPEED}, got {speed}")
        return speed

    # ---- control ----------------------------------------------------------------------------------
    @property
    def position_s(self) -> float:
        if self.paused or self.done:
            return self._anchor_pos
        return min(self.duration_s, self._anchor_pos + (time.monotonic() - self._anchor_wall) * self.speed)

    def _reanchor(self, pos: float) -> None:
        self._anchor_pos = pos
        self._anchor_wall = time.monotonic()
        self._wake.set()

    def set_speed(self, speed: float) -> None:
        speed = self._check_speed(speed)
        pos = self.position_s
        self.speed = speed
        self._reanchor(pos)

    def set_paused(self, paused: bool) -> None:
        pos = self.position_s
        self.paused = bool(paused)
        self._reanchor(pos)

    def _prepare(self, pos: float):
        """A fresh ingest + pipeline warmed up to ``pos`` (thread-safe: touches nothing shared).

        From the start: the filter state saved with the recording. Elsewhere: the newest
        checkpoint (saved every few seconds while recording) before ``pos``, then the packets
        from it to ``pos``; without checkpoints, the last ``WARMUP_S`` seconds before ``pos``.
        """
        ingest = Ingest()
        ingest.slimevr.assignments = dict(self.tracker_assignments)
        ingest.slimevr.actors = ActorTable.from_json(self.tracker_actors)
        ingest.node_segments = dict(self.node_segments)
        pipeline = LivePipeline(
            PoseHub(),
            ingest.configs,
            method=self.method,
            height_m=self.height_m,
            calibration=self.calibration,
            actor_calibrations=self.actor_calibrations,
            actor_bodies=self.actor_bodies,
            source="playback",
        )
        ingest.add_sample_listener(pipeline.on_samples)
        i = int(np.searchsorted(self.rel, pos, side="left"))
        j = int(np.searchsorted(self.rel, pos - WARMUP_S, side="left"))
        state = None
        if i == 0:
            state = self.filter_state
        else:
            before = [(t, st) for t, st in self.checkpoints if t <= pos]
            if before:
                t_ck, state = before[-1]
                j = int(np.searchsorted(self.rel, t_ck, side="right"))
        if state is not None:
            try:
                pipeline.load_filter_state(state)
            except (ValueError, KeyError):
                pass  # another method (a derived session): start fresh
        now = time.time()
        for k, pkt in enumerate(self.packets[:i]):
            hello = pkt.kind == 1 and len(pkt.data) > 8 and pkt.data[5] == 2
            if k < j and not (hello or is_slimevr_handshake(pkt)):
                continue  # before the warm-up only the hellos (node configs) and handshakes matter
            ingest.feed_raw(pkt, now + float(self.rel[k] - self.rel[max(i - 1, 0)]))  # receive times
        ingest.flush(force=True)  # as recorded, ending now: the clock guard checks datagrams against them
        pipeline.hub = self.hub
        return ingest, pipeline, i

    def _install(self, prepared, pos: float) -> None:
        self.ingest, self.pipeline, self._i = prepared
        self.done = False
        self._reanchor(pos)

    def seek(self, position_s: float) -> None:
        """Jump to ``position_s`` (s from the start; clipped to the recording), on the caller's thread."""
        pos = float(np.clip(position_s, 0.0, self.duration_s))
        self._install(self._prepare(pos), pos)

    async def seek_async(self, position_s: float) -> None:
        """:meth:`seek` with the warm-up in a worker thread, so live ingest is never held up."""
        pos = float(np.clip(position_s, 0.0, self.duration_s))
        prepared = await asyncio.get_running_loop().run_in_executor(None, self._prepare, pos)
        self._install(prepared, pos)

    # ---- running ----------------------------------------------------------------------------------
    async def start(self) -> None:
        self._task = asyncio.get_running_loop().create_task(self._run())

    async def stop(self) -> None:
        await cancel_and_wait(self._task)
        self._task = None

    async def _run(self) -> None:
        while True:
            if self.paused or self.done:
                self._wake.clear()
                await self._wake.wait()
                continue
            if self._i >= len(self.packets):
                if self.loop:
                    self.seek(0.0)
                    continue
                self.ingest.flush(force=True)
                self._anchor_pos = self.duration_s
                self.done = True
                continue
            target = self.rel[self._i]
            wait = (target - self.position_s) / self.speed
            if wait > 0.0005:
                self._wake.clear()
                try:
                    await asyncio.wait_for(self._wake.wait(), timeout=wait)
                except asyncio.TimeoutError:
                    pass
                continue
            # feed every packet that is due
            pos = self.position_s
            n = 0
            while (
                self._i < len(self.packets) and self.rel[self._i] <= pos and n < 8
            ):  # yield often: clients see poses
                self.pipeline.playback_position_s = float(self.rel[self._i])
                self.ingest.feed_raw(self.packets[self._i], time.time())
                self._i += 1
                n += 1
            self.ingest.flush()
            await asyncio.sleep(0)

    def status(self) -> dict:
        return {
            "active": True,
            "session_id": self.session_id,
            "position_s": round(self.position_s, 3),
            "duration_s": round(self.duration_s, 3),
            "speed": self.speed,
            "paused": self.paused,
            "done": self.done,
            "loop": self.loop,
            "method": self.method,
            "truncated": self.truncated,
        }
