"""The live pipeline: ingest samples -> streaming fusion of every node -> calibration -> skeleton
(forward kinematics, root motion) -> :class:`~backend.live.poses.Pose` published to a :class:`PoseHub`.

Runs synchronously in the ingest's sample listener (on the event loop). Every node has its own
row in one vectorised filter state; nodes are keyed by ``(gateway_id, node)`` and get a row the
first time they deliver. Each gateway is one suit and one actor (:class:`~backend.live.actor.Actor`):
its own figure, root and pose sequence on its own clock. A sample batch (one datagram: one tick
of one suit) gives one pose of that actor. Poses never contain NaN: a non-finite result is
replaced by the last good pose and counted (``nan_replaced``).

Nodes that fused on board (SlimeVR trackers: batches with ``q_world_sensor``) skip imucap's
filter: their quaternion is their orientation; their angular rate and specific force still
feed the root and the stance; :meth:`LivePipeline.nodes` says ``orientation: "tracker"``.

Playback builds a second pipeline on a second :class:`~backend.ingest.Ingest` (``source="playback"``).
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from backend.ingest.samples import SampleBatch
from backend.live.actor import Actor
from backend.live.latency import LatencyMeter
from backend.live.node_health import NodeHealth
from backend.live.poses import PoseHub
from backend.protocol.layout import Status
from fusion.calibration.result import CalibrationResult, NodeCalibration, correct_gyr, correct_mag
from fusion.math import quaternion as qt
from fusion.math.kernel_io import run_batch
from fusion.orientation import method_module
from fusion.skeleton.body_model import BodyProportions
from fusion.skeleton.live_root_kernel import gather_feet
from fusion.skeleton.live_root_state import FEET_COLS

__all__ = ["LivePipeline", "LatencyMeter", "warm_up"]


def warm_up(method: str = "imucap") -> None:
    """Load the compiled filter, the pose maths and ingest's count of delivered samples once
    (seconds on a cold process), so the first live packets are not held up; run it in a worker
    thread at start-up."""
    from backend.ingest.stats import NodeCounters
    from backend.live.poses import PoseHub
    from backend.protocol.layout import NodeConfig

    z = np.zeros((1, 3))
    NodeCounters(0).delivered(
        np.zeros(1, np.int64), np.zeros(1), z, z, z, np.zeros(1, bool), 1.0
    )  # ingest's count
    cfg = {(0, 0): NodeConfig(0, "pelvis", 100)}
    pipe = LivePipeline(PoseHub(), lambda: cfg, method=method)
    for k in range(3):
        pipe.on_samples(
            SampleBatch(
                "warm-up",
                0,
                time.time(),
                np.zeros(1, np.uint8),
                np.full(1, k, np.int64),
                np.full(1, k / 100),
                np.zeros((1, 3)),
                np.array([[0, 0, 9.81]]),
                np.array([[20.0, 0, -40.0]]),
                np.ones(1, np.uint8),
                np.zeros(1, bool),
            )
        )


def _rank_in_slot(slots: np.ndarray) -> np.ndarray | None:
    """Each sample's rank among the batch's samples of its slot (0 for the first), or None when
    no slot is there twice."""
    if len(slots) < 2 or np.bincount(slots).max() <= 1:
        return None
    order = np.argsort(slots, kind="stable")
    s_sorted = slots[order]
    first = np.r_[True, s_sorted[1:] != s_sorted[:-1]]
    rank = np.empty(len(slots), np.int64)
    rank[order] = np.arange(len(slots)) - np.flatnonzero(first)[np.cumsum(first) - 1]
    return rank


def _gateway_id(actor) -> int:
    """``actor`` as a gateway id (0..65535); ValueError otherwise."""
    if isinstance(actor, bool) or not isinstance(actor, (int, np.integer)) or not 0 <= actor <= 0xFFFF:
        raise ValueError(f"an actor is its suit's gateway id, an integer 0..65535; got {actor!r}")
    return int(actor)


class _Slot:
    __slots__ = ("gateway_id", "node", "segment", "rate_hz", "own_orientation")

    def __init__(self, gateway_id: int, node: int, segment: str | None, rate_hz: float):
        self.gateway_id, self.node, self.segment, self.rate_hz = gateway_id, node, segment, rate_hz
        self.own_orientation = False  # its orientation comes from the node (it fused on board)


class LivePipeline:
    """Fuse, calibrate and pose the samples of any number of nodes, one actor per gateway
    (``actors``: :class:`~backend.live.actor.Actor` by gateway id, in the order they first delivered).

    Parameters
    ----------
    hub : PoseHub
        Where poses go.
    configs : callable
        Returns the ingest's node configs ``{(gateway_id, node): NodeConfig}`` (segment, rate).
    method : str
        Orientation method (``fusion.orientation.METHODS``).
    calibration : CalibrationResult, optional
        The default calibration: applied per node by segment name to the nodes of every actor
        that has no calibration of its own; nodes it does not cover are used uncorrected.
    actor_calibrations : dict, optional
        ``{gateway id: CalibrationResult}``: an actor's own calibration (its suit's mountings),
        applied to that actor's nodes instead of the default (see :meth:`set_calibration`).
    height_m : float
        The default actor's height, m, for every actor without proportions of its own.
    actor_bodies : dict, optional
        ``{gateway id: BodyProportions}``: an actor's own height and segment lengths (see
        :meth:`set_body`).
    """

    def __init__(
        self,
        hub: PoseHub,
        configs: Callable[[], dict],
        *,
        method: str = "imucap",
        height_m: float = 1.75,
        calibration: CalibrationResult | None = None,
        actor_calibrations: dict[int, CalibrationResult] | None = None,
        actor_bodies: dict[int, BodyProportions] | None = None,
        source: str = "live",
    ):
        self.hub = hub
        self.configs = configs
        self.method = method
        self.height_m = height_m
        self._bodies = {_gateway_id(a): b for a, b in (actor_bodies or {}).items()}
        self.source = source
        self._mod = method_module(method)
        self._params = self._mod.Params()
        self._p_arr = self._params.as_array()
        self._slots: list[_Slot] = []
        self._slot_of: dict[int, np.ndarray] = {}
        self._rows = self._mod.init_state(0, self._params).rows
        self._last_t = np.zeros(0)
        self._q_ws = np.zeros((0, 4))  # q_world_sensor per slot
        self._gyr = np.zeros((0, 3))
        self._acc = np.zeros((0, 3))
        self._bias = np.zeros((0, 3))
        self._hard = np.zeros((0, 3))
        self._soft = np.zeros((0, 3, 3))
        # per slot, q_world_segment = q_world_ref * q_world_sensor * conj(q_segment_sensor) as one
        # linear map of q_world_sensor: _segment_map @ q_world_sensor (4 x 4)
        self._segment_map = np.zeros((0, 4, 4))
        self._sensor_map = np.zeros((0, 4, 4))  # q_world_ref * q_world_sensor, the same way (4 x 4)
        self._rate_hz = np.zeros(0)
        self.calibration = calibration  # the default
        self._actor_calibrations: dict[int, CalibrationResult] = {}
        for actor, cal in (actor_calibrations or {}).items():
            self._actor_calibrations[_gateway_id(actor)] = cal
        self.actors: dict[int, Actor] = {}  # by gateway id, in order of first delivery
        self.poses = 0
        self._nan_samples = 0
        self.latency = LatencyMeter()
        self.process_time = LatencyMeter()
        self.playback_position_s: float | None = None
        self._batches = 0
        self.health = NodeHealth(self)  # each node's health, at most every 0.5 s
        self._fresh: dict[bytes, tuple[str, ...]] = {}  # a batch's slots -> their segments, in slot order

    @property
    def params(self):
        """The orientation method's ``Params`` in use."""
        return self._params

    # ---- calibration -----------------------------------------------------------------------
    def set_calibration(self, calibration: CalibrationResult | None, actor: int | None = None) -> None:
        """Apply ``calibration`` from the next sample on.

        ``actor=None``: the default, for every actor without a calibration of its own (None:
        uncorrected). ``actor=k`` (a gateway id): actor ``k``'s own, whatever the default says
        (None: drop it, so that actor falls back to the default). Suits whose sensors are mounted
        differently need one calibration each, as in Xsens MVN or Rokoko Studio.
        """
        if actor is None:
            self.calibration = calibration
        else:
            actor = _gateway_id(actor)
            if calibration is None:
                self._actor_calibrations.pop(actor, None)
            else:
                self._actor_calibrations[actor] = calibration
        for i, s in enumerate(self._slots):
            if actor is None or s.gateway_id == actor:
                self._apply_calibration(i)

    @property
    def actor_calibrations(self) -> dict[int, CalibrationResult]:
        """The actors' own calibrations, ``{gateway id: CalibrationResult}`` (a copy)."""
        return dict(self._actor_calibrations)

    def calibration_of(self, actor: int) -> CalibrationResult | None:
        """The calibration in force for ``actor``'s nodes: its own, else the default."""
        return self._actor_calibrations.get(actor, self.calibration)

    def calibrated_segments(self, actor: int | None = None) -> set[str]:
        """The segments the calibration of ``actor`` (None: the default) covers."""
        cal = self.calibration if actor is None else self.calibration_of(actor)
        return set() if cal is None else set(cal.segments)

    def _apply_calibration(self, i: int) -> None:
        seg = self._slots[i].segment
        cal = self.calibration_of(self._slots[i].gateway_id)
        node = NodeCalibration.identity() if cal is None else cal.for_segment(seg)
        self._bias[i], self._hard[i], self._soft[i] = node.gyro_bias, node.mag_hard_iron, node.mag_soft_iron
        self._segment_map[i] = node.segment_map()
        self._sensor_map[i] = node.sensor_map()

    # ---- proportions ------------------------------------------------------------------------
    def body_of(self, actor: int) -> BodyProportions:
        """``actor``'s proportions: its own, else the default height's."""
        return self._bodies.get(actor) or BodyProportions(self.height_m)

    @property
    def actor_bodies(self) -> dict[int, BodyProportions]:
        """The actors' own proportions, ``{gateway id: BodyProportions}`` (a copy)."""
        return dict(self._bodies)

    def set_body(self, actor: int, body: BodyProportions | None) -> None:
        """Actor ``actor``'s own proportions (None: the default height's): its figure is rebuilt
        with them at once."""
        actor = _gateway_id(actor)
        if body is None:
            self._bodies.pop(actor, None)
        else:
            self._bodies[actor] = body
        if actor in self.actors:
            self._rebuild_actor(actor)

    # ---- slots -----------------------------------------------------------------------------
    def _slot_index(self, gateway_id: int, nodes: np.ndarray) -> np.ndarray:
        table = self._slot_of.get(gateway_id)
        if table is None:
            table = self._slot_of[gateway_id] = np.full(64, -1, np.int64)
        idx = table[nodes]
        if (idx < 0).any():
            cfgs = self.configs()
            for n in np.unique(nodes[idx < 0]):
                cfg = cfgs.get((gateway_id, int(n)))
                self._add_slot(
                    gateway_id,
                    int(n),
                    None if cfg is None else cfg.segment,
                    100.0 if cfg is None else float(cfg.rate_hz),
                )
                table[n] = len(self._slots) - 1
            idx = table[nodes]
        return idx

    def _add_slot(self, gateway_id: int, node: int, segment: str | None, rate_hz: float) -> None:
        self._slots.append(_Slot(gateway_id, node, segment, rate_hz))
        self._rows = np.vstack([self._rows, self._mod.init_state(1, self._params).rows])
        self._last_t = np.append(self._last_t, np.nan)
        self._q_ws = np.vstack([self._q_ws, qt.IDENTITY])
        for name in ("_gyr", "_acc", "_bias", "_hard"):
            setattr(self, name, np.vstack([getattr(self, name), np.zeros(3)]))
        self._soft = np.concatenate([self._soft, np.eye(3)[None]])
        self._segment_map = np.concatenate([self._segment_map, np.eye(4)[None]])
        self._sensor_map = np.concatenate([self._sensor_map, np.eye(4)[None]])
        self._rate_hz = np.append(self._rate_hz, rate_hz)
        self._apply_calibration(len(self._slots) - 1)
        self._rebuild_actor(gateway_id)

    def forget(self, gateway_id: int, nodes=None) -> None:
        """Drop the rows of ``gateway_id``'s ``nodes`` (ids; None: all, and its actor): ingest forgot
        them after their silence (:meth:`backend.ingest.hub.Ingest.add_expiry_listener`). The
        other actors keep their state (their rows are renumbered, their figures not rebuilt)."""
        drop = np.array(
            [s.gateway_id == gateway_id and (nodes is None or s.node in nodes) for s in self._slots], bool
        )
        if not drop.any() and (nodes is not None or gateway_id not in self.actors):
            return
        keep = ~drop
        new_index = np.cumsum(keep) - 1  # old slot -> new slot (where kept)
        self._fresh.clear()
        self._slots = [s for s, k in zip(self._slots, keep) if k]
        for name in (
            "_rows", "_last_t", "_q_ws", "_gyr", "_acc", "_bias", "_hard", "_soft",
            "_segment_map", "_sensor_map", "_rate_hz",
        ):  # fmt: skip
            setattr(self, name, getattr(self, name)[keep])
        for table in self._slot_of.values():
            mapped = table >= 0
            table[mapped] = np.where(keep[table[mapped]], new_index[table[mapped]], -1)
        remaining = {s.gateway_id for s in self._slots}
        for gw in list(self.actors):
            if gw not in remaining:
                del self.actors[gw]
                self._slot_of.pop(gw, None)
                self.hub.latest.pop((self.source, gw), None)
            elif gw == gateway_id:
                self._rebuild_actor(gw)
            else:
                self.actors[gw].renumber(new_index)

    def check_segments(self) -> None:
        """A node re-announced with another segment (re-strapped, or a tracker assigned): follow it
        (every 200 batches; call it to follow at once)."""
        cfgs = self.configs()
        changed = set()
        for i, s in enumerate(self._slots):
            cfg = cfgs.get((s.gateway_id, s.node))
            if cfg is not None and (cfg.segment != s.segment or float(cfg.rate_hz) != s.rate_hz):
                s.segment, s.rate_hz = cfg.segment, float(cfg.rate_hz)
                self._rate_hz[i] = s.rate_hz
                self._apply_calibration(i)
                changed.add(s.gateway_id)
        for gw in changed:
            self._rebuild_actor(gw)

    def _rebuild_actor(self, gateway_id: int) -> None:
        """The figure of ``gateway_id``'s nodes (made on the gateway's first delivery)."""
        self._fresh.clear()  # slots renumbered or segments changed
        actor = self.actors.get(gateway_id)
        if actor is None:
            actor = self.actors[gateway_id] = Actor(gateway_id, self.body_of(gateway_id), self.source)
        actor.body = self.body_of(gateway_id)
        actor.rebuild([(i, s.segment) for i, s in enumerate(self._slots) if s.gateway_id == gateway_id])

    # ---- filter state (saved with a recording, so its playback starts where live was) -----------
    def filter_state(self) -> dict:
        """The streaming filters' state: per node key, segment, rate, filter row, last sample time."""
        return {
            "method": self.method,
            "keys": np.array([[s.gateway_id, s.node] for s in self._slots], np.int64).reshape(-1, 2),
            "segments": np.array([s.segment or "" for s in self._slots]),
            "rates": np.array([s.rate_hz for s in self._slots]),
            "rows": self._rows.copy(),
            "last_t": self._last_t.copy(),
            "q_world_sensor": self._q_ws.copy(),
        }

    def load_filter_state(self, d) -> None:
        """Continue from :meth:`filter_state` (same method; nodes not seen yet get these rows)."""
        if str(d["method"]) != self.method or len(self._slots):
            raise ValueError("a filter state loads into a fresh pipeline of the same method")
        rows = np.asarray(d["rows"])
        if rows.ndim != 2 or rows.shape[1] != self._rows.shape[1]:
            raise ValueError("the saved filter state does not fit this method")
        for i, ((gw, n), seg, rate) in enumerate(zip(d["keys"], d["segments"], d["rates"])):
            table = self._slot_of.setdefault(int(gw), np.full(64, -1, np.int64))
            self._add_slot(int(gw), int(n), str(seg) or None, float(rate))
            table[int(n)] = len(self._slots) - 1
            self._rows[-1] = rows[i]
            self._last_t[-1] = float(d["last_t"][i])
            self._q_ws[-1] = d["q_world_sensor"][i]

    def nodes(self) -> list[dict]:
        """Per node: gateway (its actor), node id, segment, whether it drives its actor's figure and
        is calibrated, and where its orientation comes from (``"imucap"``: imucap's fusion;
        ``"tracker"``: the node's own, it fused on board)."""
        cal = {gw: self.calibrated_segments(gw) for gw in self._slot_of}
        used = {int(i) for a in self.actors.values() for i in a.rig_slots}
        return [
            {
                "gateway_id": s.gateway_id,
                "node": s.node,
                "segment": s.segment,
                "in_skeleton": i in used,
                "calibrated": s.segment in cal[s.gateway_id],
                "orientation": "tracker" if s.own_orientation else "imucap",
            }
            for i, s in enumerate(self._slots)
        ]

    def q_world_sensor(self, actor: int | None = None) -> dict[str, np.ndarray]:
        """Current filter output by segment name (copies); of ``actor``'s nodes only if given (its
        gateway id; the first node of each segment, as its figure uses)."""
        if actor is None:
            return {s.segment: self._q_ws[i].copy() for i, s in enumerate(self._slots) if s.segment}
        out: dict[str, np.ndarray] = {}
        for i, s in enumerate(self._slots):
            if s.segment and s.gateway_id == actor and s.segment not in out:
                out[s.segment] = self._q_ws[i].copy()
        return out

    # ---- samples ---------------------------------------------------------------------------
    def on_samples(self, batch: SampleBatch) -> None:
        """Ingest sample listener: fuse the batch and publish one pose."""
        if not len(batch):
            return
        t0 = time.perf_counter()
        self._batches += 1
        if self._batches % 200 == 0:
            self.check_segments()
        slots = self._slot_index(batch.gateway_id, batch.node.astype(np.int64))
        if batch.q_world_sensor is not None:
            self._take_orientation(batch, slots)
        else:
            self._fuse(batch, slots)
        pose = self._actor_pose(self.actors[batch.gateway_id], float(batch.t.max()), batch.recv_time, slots)
        if pose is not None:
            self.poses += 1
            self.hub.publish(pose)
        self.process_time.add(time.perf_counter() - t0)
        self.latency.add(time.time() - batch.recv_time)

    def _take_orientation(self, batch: SampleBatch, slots: np.ndarray) -> None:
        """Nodes that fused on board: their ``q_world_sensor`` is taken (a non-finite one is
        counted and the last good one kept); imucap's filter rows stay untouched."""
        ok = np.all(np.isfinite(batch.q_world_sensor), axis=1)
        self._nan_samples += int((~ok).sum())
        idx = slots[ok]
        self._q_ws[idx] = batch.q_world_sensor[ok]
        self._gyr[idx], self._acc[idx] = batch.gyr[ok], batch.acc[ok]
        self._last_t[idx] = batch.t[ok]
        for i in idx.tolist():
            self._slots[i].own_orientation = True

    def _fuse(self, batch: SampleBatch, slots: np.ndarray) -> None:
        """imucap's streaming filter over the batch, one sample of each node at a time (a node's
        second sample in the batch in a second round, and so on)."""
        gyr = correct_gyr(batch.gyr, self._bias[slots])
        mag = correct_mag(batch.mag, self._soft[slots], self._hard[slots])
        mag[(batch.status & int(Status.MAG_VALID)) == 0] = np.nan
        rank = _rank_in_slot(slots)  # None: every slot once (the usual batch)
        for r in range(1 if rank is None else int(rank.max()) + 1):
            sel_i = slice(None) if rank is None else np.flatnonzero(rank == r)  # a slice: views
            idx = slots[sel_i]
            t = batch.t[sel_i]
            prev = self._last_t[idx]
            dt = np.where(np.isfinite(prev), t - prev, 1.0 / self._rate_hz[idx])
            good = np.isfinite(dt) & (dt > 0) & (dt < 60.0)
            if not good.all():
                sel_i = np.flatnonzero(good) if rank is None else sel_i[good]
                idx, t, dt = idx[good], t[good], dt[good]
                if not len(idx):
                    continue
            rows = self._rows[idx]
            q = run_batch(
                self._mod.kernel,
                rows,
                self._p_arr,
                gyr[sel_i][None],
                batch.acc[sel_i][None],
                mag[sel_i][None],
                dt[None],
            )[0]
            self._rows[idx] = rows
            self._last_t[idx] = t
            ok = np.all(np.isfinite(q), axis=1)
            self._q_ws[idx[ok]] = q[ok]
            self._gyr[idx], self._acc[idx] = gyr[sel_i], batch.acc[sel_i]
            if not ok.all():
                self._nan_samples += int((~ok).sum())
                self._rows[idx[~ok]] = self._mod.init_state(int((~ok).sum()), self._params).rows

    def _actor_pose(self, actor: Actor, t: float, recv_time: float, slots: np.ndarray):
        """``actor``'s pose at ``t`` (its clock) from its nodes' newest orientations; ``slots``:
        the slots of the batch's samples."""
        s = actor.rig_slots
        q_nodes = np.einsum("kij,kj->ki", self._segment_map[s], self._q_ws[s])
        # the feet's and the pelvis node's newest sample, with each node's orientation in the
        # calibrated world (for the root's velocity filter)
        feet = np.empty((3, FEET_COLS))
        gather_feet(actor.feet_slots, self._gyr, self._acc, self._sensor_map, self._q_ws, feet)
        key = slots.tobytes()  # the same nodes in every datagram of a suit: their segments once
        fresh = self._fresh.get(key)
        if fresh is None:
            if len(self._fresh) > 64:
                self._fresh.clear()
            fresh = self._fresh[key] = tuple(
                s for s in (self._slots[i].segment for i in np.unique(slots)) if s
            )
        return actor.pose(t, recv_time, q_nodes, feet, fresh, self.playback_position_s)

    @property
    def nan_replaced(self) -> int:
        """Non-finite filter outputs (per node sample) and poses replaced, since the start."""
        return self._nan_samples + sum(a.nan_replaced for a in self.actors.values())

    def stats(self) -> dict:
        return {
            "method": self.method,
            "nodes": len(self._slots),
            "poses": self.poses,
            "actors": [
                {"actor": a.gateway_id, "poses": a.seq, "segments": len(a.rig_slots)}
                for a in self.actors.values()
            ],
            "nan_replaced": self.nan_replaced,
            "latency": self.latency.summary(),
            "process": self.process_time.summary(),
        }
