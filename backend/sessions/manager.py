"""Starting and stopping the one capture that may run at a time (a recording, or the
calibration wizard's capture): a session folder, the calibrations in force (the default and
every actor's own, :mod:`backend.sessions.calibrations`), the recorder on the ingest's raw
packets, and the session's metadata."""

from __future__ import annotations

import asyncio
import dataclasses
import logging
import os
import time

import numpy as np

from backend.files import FILE_MODE, atomic_path, make_private_folder
from backend.ingest.hub import Ingest
from backend.ingest.raw_file import config_key
from backend.ingest.samples import RawPacket
from backend.ingest.segment_assignments import to_json as assignments_to_json
from backend.sessions.actors import bodies_to_json
from backend.sessions.calibrations import write_calibrations
from backend.sessions.errors import Conflict, StorageError, describe_storage_error
from backend.sessions.recorder import Recorder, RecorderError
from backend.sessions.store import RAW_NAME, SessionStore

__all__ = ["CaptureManager", "CaptureBusy", "FILTER_STATE_NAME", "CHECKPOINT_DIR", "save_npz"]

#: the live filters' state when a capture started (numpy .npz; see LivePipeline.filter_state)
FILTER_STATE_NAME = "filter_state.npz"
#: folder of filter-state checkpoints written while recording, ``<ms since the start>.npz``
CHECKPOINT_DIR = "checkpoints"
CHECKPOINT_EVERY_S = 5.0

log = logging.getLogger("imucap.sessions")


class CaptureBusy(Conflict):
    """Another recording (or calibration capture) is running."""


def save_npz(path, arrays: dict) -> None:
    """Save ``arrays`` as ``.npz`` at ``path`` atomically (0600): a full disk leaves the old
    file or none, never a truncated one. OSError if the disk refuses."""
    with atomic_path(path) as tmp:
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, FILE_MODE)
        with open(fd, "wb") as f:
            np.savez(f, **arrays)


class CaptureManager:
    def __init__(self, store: SessionStore, ingest: Ingest, pipeline, *, flush_s: float = 0.5):
        self.store, self.ingest, self.pipeline = store, ingest, pipeline
        self.flush_s = flush_s
        self.session_id: str | None = None
        self.kind: str | None = None
        self.recorder: Recorder | None = None
        self.last_error: dict | None = None
        self._config_packets: dict[tuple, RawPacket] = {}
        ingest.add_raw_listener(self._remember_config)

    def _remember_config(self, pkt: RawPacket) -> None:
        """Keep the newest hello (UDP) / config frame (CAN) per gateway or node, and SlimeVR
        handshake per sender: a recording starts with them, so its samples can be scaled (and its
        trackers' boards known) from the first packet on."""
        key = config_key(pkt)
        if key is None:
            return
        if key[0] == "slimevr":  # only the handshakes of the boards known now: bounded under a flood
            boards = self.ingest.slimevr.boards
            self._config_packets = {
                k: p for k, p in self._config_packets.items() if k[0] != "slimevr" or (k[1], k[2]) in boards
            }
        self._config_packets[key] = pkt

    @property
    def active(self) -> bool:
        return self.session_id is not None

    def nodes_meta(self) -> list[dict]:
        out = []
        for (gw, n), cfg in sorted(self.ingest.configs().items()):
            out.append(
                {
                    "gateway_id": gw,
                    "node": n,
                    "segment": cfg.segment,
                    "rate_hz": cfg.rate_hz,
                    "gyr_range_dps": cfg.gyr_range_dps,
                    "acc_range_g": cfg.acc_range_g,
                    "mag_ut_per_lsb": cfg.mag_ut_per_lsb,
                }
            )
        return out

    def fusion_meta(self) -> dict:
        p = self.pipeline.params
        return {
            "method": self.pipeline.method,
            "params": {k: v for k, v in dataclasses.asdict(p).items()} if dataclasses.is_dataclass(p) else {},
            "height_m": self.pipeline.height_m,
            "actors": bodies_to_json(self.pipeline.actor_bodies),
        }

    async def start(self, kind: str, name: str, extra: dict | None = None) -> dict:
        """Create the session and start recording into it.

        Raises CaptureBusy if a capture runs, :class:`~backend.sessions.errors.Invalid` for a bad
        name, RecorderError (``"cannot record: <why>"``) if the folder cannot be written.
        """
        if self.active:
            raise CaptureBusy(f"a {self.kind} ({self.session_id}) is running: stop it first")
        try:
            return await self._start(kind, name, extra)
        except StorageError as exc:
            raise RecorderError(exc.errno, f"cannot record: {exc.strerror or exc}") from exc

    async def _start(self, kind: str, name: str, extra: dict | None) -> dict:
        state = "recording" if kind == "recording" else "calibrating"
        try:
            meta = self.store.create(
                kind,
                name,
                nodes=self.nodes_meta(),
                fusion=self.fusion_meta(),
                slimevr_trackers=assignments_to_json(self.ingest.slimevr.assignments),
                slimevr_actors=self.ingest.slimevr.actors.to_json(),
                node_segments=assignments_to_json(self.ingest.node_segments),
                **(extra or {}),
            )
        except OSError as exc:
            raise RecorderError(exc.errno, describe_storage_error(exc)) from exc
        sid = meta["id"]
        folder = self.store.folder(sid)
        cal, own = self.pipeline.calibration, self.pipeline.actor_calibrations
        try:
            # room to write the session's error state if the disk fills up (released at the end)
            self.store.reserve(sid)
            write_calibrations(folder, cal, own)
            rec = Recorder(
                folder / RAW_NAME, flush_s=self.flush_s, on_error=lambda msg: self._on_error(sid, msg)
            )
            await rec.start()
            now = time.time()
            for pkt in self._config_packets.values():  # as received, stamped with the start time
                rec.write_prelude(RawPacket(pkt.kind, now, pkt.data, pkt.can_id, pkt.valid, pkt.channel))
        except OSError as exc:
            self.store.discard(sid)  # nothing was recorded: no empty session is left behind
            raise RecorderError(exc.errno, describe_storage_error(exc)) from exc
        try:  # the filters as they are now: playback from the start then matches the live poses
            save_npz(folder / FILTER_STATE_NAME, self.pipeline.filter_state())
        except OSError as exc:
            log.warning("cannot save the filter state with session %s: %s", sid, exc)
        self.ingest.add_raw_listener(rec.write)
        self.session_id, self.kind, self.recorder = sid, kind, rec
        self._ckpt_task = asyncio.get_running_loop().create_task(self._checkpoints(folder, rec, time.time()))
        try:
            return self.store.update(
                sid,
                state=state,
                started=time.time(),
                calibration_in_force=cal is not None,
                calibration_actors=sorted(own),
            )
        except StorageError:
            await self._abandon(sid, rec)
            raise

    async def _checkpoints(self, folder, rec, t_start: float) -> None:
        """Every few seconds, the live filters' state and the receive time it belongs to, so a
        playback can seek anywhere and still show the live poses."""
        d = folder / CHECKPOINT_DIR
        while True:
            await asyncio.sleep(CHECKPOINT_EVERY_S)
            if rec.state != "recording" or rec.last_recv_time is None:
                return
            try:
                make_private_folder(d)
                rel = rec.last_recv_time - t_start
                save_npz(
                    d / f"{int(round(rel * 1000)):09d}.npz",
                    {"position_s": rel, **self.pipeline.filter_state()},
                )
            except OSError as exc:
                log.warning("cannot write a filter checkpoint: %s", exc)

    def _cancel_checkpoints(self) -> None:
        task = getattr(self, "_ckpt_task", None)
        if task is not None:
            task.cancel()
            self._ckpt_task = None

    def _on_error(self, sid: str, message: str) -> None:
        """The recorder failed: detach it, mark the session (if the disk still takes it)."""
        rec = self.recorder
        if rec is not None:
            try:
                self.ingest.remove_raw_listener(rec.write)
            except ValueError:
                pass
        self.last_error = {"session_id": sid, "error": message, "time": time.time()}
        self._cancel_checkpoints()
        self.store.mark_error(
            sid,
            message,
            stopped=time.time(),
            duration_s=rec.duration_s if rec else None,
            packets=rec.packets if rec else None,
            bytes=rec.bytes_written if rec else None,
        )
        self.session_id, self.kind, self.recorder = None, None, None

    async def _detach(self, rec: Recorder) -> None:
        """No more checkpoints or packets for ``rec``; its file flushed and closed."""
        self._cancel_checkpoints()
        try:
            self.ingest.remove_raw_listener(rec.write)
        except ValueError:
            pass
        await rec.stop()

    async def _abandon(self, sid: str, rec: Recorder) -> None:
        """The capture could not be started after all: stop the recorder, remove the session."""
        await self._detach(rec)
        self.store.discard(sid)  # nothing but the start's config packets was recorded
        self.session_id, self.kind, self.recorder = None, None, None

    async def stop(self, session_id: str | None = None) -> dict:
        """Stop the running capture (``session_id`` must match if given)."""
        if not self.active or (session_id is not None and session_id != self.session_id):
            raise LookupError("that session is not running")
        sid, rec = self.session_id, self.recorder
        await self._detach(rec)
        self.session_id, self.kind, self.recorder = None, None, None
        changes = {
            "stopped": time.time(),
            "duration_s": rec.duration_s,
            "packets": rec.packets,
            "bytes": rec.bytes_written,
            "nodes": self.nodes_meta() or self.store.get(sid).get("nodes", []),
            "slimevr_trackers": assignments_to_json(self.ingest.slimevr.assignments),
            "slimevr_actors": self.ingest.slimevr.actors.to_json(),
            "node_segments": assignments_to_json(self.ingest.node_segments),
        }
        if rec.state == "error":
            return self.store.mark_error(sid, rec.error, **changes)
        changes["state"] = "complete"
        self.store.release_reserve(sid)
        try:
            return self.store.update(sid, **changes)
        except OSError as exc:
            reason = (
                f"the recording stopped but its metadata could not be written: {describe_storage_error(exc)}"
            )
            self.last_error = {"session_id": sid, "error": reason, "time": time.time()}
            self.store.mark_error(sid, reason, **changes)
            raise RecorderError(exc.errno, reason) from exc

    def status(self) -> dict:
        rec = self.recorder
        return {
            "active": self.active,
            "session_id": self.session_id,
            "kind": self.kind,
            "packets": rec.packets if rec else 0,
            "duration_s": rec.duration_s if rec else 0.0,
            "last_error": self.last_error,
        }
