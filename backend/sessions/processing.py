"""Offline processing of a recorded session: raw file -> the same ingest -> per-node samples ->
batch fusion -> calibration -> skeleton frames on a common time grid (for CSV and BVH).

Fused poses are never stored; they are recomputed from the raw data, the calibrations saved
with the session and its fusion settings (a derived session may carry other ones).

A recording of several suits holds several actors (one per gateway, :mod:`backend.live.actor`):
each is processed on its own, on its own gateway's clock and with its own calibration when
the session holds one, else the default (:func:`process_nodes` with ``actor``).

Sample times are the ingest's session time base (:mod:`backend.ingest.clock_guard`): a gateway
that rebooted or whose clock jumped starts a new epoch aligned on receive time, so a take keeps
every epoch; a datagram whose clock receive times do not bear out is quarantined. Nothing here
allocates from a number a datagram claims: the frame grid spans at most the actor's receive-time
span (plus :data:`GRID_SLACK_S`), and what is left out is counted in ``Processed.skipped``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from backend.halves import MIN_ROWS, in_halves
from backend.heap import release_freed
from backend.ingest.hub import Ingest
from backend.ingest.raw_batch import RawBatch, read_batch
from backend.ingest.replay_source import replay_into
from backend.ingest.segment_assignments import effective
from backend.ingest.slimevr_actors import ActorTable
from backend.protocol.layout import Status
from backend.sessions.node_samples import CountSamples, NodeSamples, increasing
from fusion.calibration.result import CalibrationResult, NodeCalibration
from fusion.math import quaternion as qt
from fusion.math.kernel_io import run_batch
from fusion.orientation import estimate_orientation, method_module, streaming_method, time_steps
from fusion.skeleton.body_model import BodyProportions
from fusion.skeleton.joint_angles import ALL_JOINTS, joint_angles
from fusion.skeleton.kinematics import sites_from_root
from fusion.skeleton.rig import Rig
from fusion.skeleton.root_motion import FOOT_SITES, detect_stance, detect_support, root_from_feet
from fusion.skeleton.root_velocity import foot_motion, pelvis_motion

__all__ = [
    "NodeSamples",
    "CountSamples",
    "Processed",
    "UnknownActor",
    "read_samples",
    "align",
    "process_nodes",
    "actors_of",
    "increasing",
    "GRID_SLACK_S",
    "filter_state_before",
]

#: how far the frame grid may extend beyond an actor's receive-time span, s: the clock guard's
#: window (0.5 s) on each side
GRID_SLACK_S = 1.0
_FRAMES_PER_BLOCK = 4096  # frames of every segment made at once when processed without joints


class UnknownActor(ValueError):
    """The recording holds no actor of the id asked for; the message lists the ones it has."""


@dataclass
class Processed:
    """Skeleton frames of one actor of a session at ``rate_hz``: ``t (F,)`` s from the first frame;
    ``nodes``: the samples of every node of the recording (all actors)."""

    actor: int  # the actor's gateway id
    actors: tuple[int, ...]  # every actor of the recording
    rate_hz: float
    t0: float  # time of frame 0 on the actor's gateway clock
    t: np.ndarray
    segments: tuple[str, ...]
    parents: tuple[int, ...]
    p_parent_joint: np.ndarray  # (S, 3) m, N-pose offsets
    p_segment_end: np.ndarray
    q_world_segment: np.ndarray | None  # (F, S, 4); None without joints: q_world_segment_rows
    p_world_root: np.ndarray  # (F, 3)
    p_world_joint: np.ndarray | None  # (F, S, 3); None if processed without (``joints=False``)
    angles: dict[str, np.ndarray]  # joint -> (F, 3) rad; empty without joints (then pose_rows)
    angle_names: dict[str, tuple[str, str, str]]
    nodes: list[NodeSamples]
    skipped: dict = field(default_factory=dict)  # what was left out and why -> count
    #: processed without joints: ``(a, b)`` -> ``q_world_segment[a:b]``, made when asked for
    segment_rows: Callable[[int, int], np.ndarray] | None = None
    #: processed without joints: ``(q_world_segment (n, S, 4), p_world_root (n, 3))`` of some
    #: frames -> ``(p_world_joint (n, S, 3), angles {joint: (n, 3)})`` of them, in angle_names order
    pose_rows: Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, dict]] | None = None

    def q_world_segment_rows(self, a: int, b: int) -> np.ndarray:
        """``q_world_segment[a:b]`` ``(b - a, S, 4)``, made from the nodes' orientations when the
        take was processed without joints (it is not kept then)."""
        if self.q_world_segment is not None:
            return self.q_world_segment[a:b]
        return self.segment_rows(a, b)

    def with_joints(self) -> Processed:
        """These frames with the segments' orientations, the joint positions and the angles of
        the whole take (what ``joints=True`` keeps), made a block of frames at a time when the
        take was processed without joints: every value is a frame's own, so the same bits."""
        if self.q_world_segment is not None:
            return self
        F = len(self.t)
        q = p_joint = None
        angles: dict[str, np.ndarray] = {}
        for a in range(0, F, _FRAMES_PER_BLOCK):
            b = min(F, a + _FRAMES_PER_BLOCK)
            q_b = self.segment_rows(a, b)
            joints_b, angles_b = self.pose_rows(q_b, self.p_world_root[a:b])
            if q is None:
                q = np.empty((F,) + q_b.shape[1:])
                p_joint = np.empty((F,) + joints_b.shape[1:])
                angles = {j: np.empty((F,) + v.shape[1:]) for j, v in angles_b.items()}
            q[a:b], p_joint[a:b] = q_b, joints_b
            for j, v in angles_b.items():
                angles[j][a:b] = v
        return replace(
            self, q_world_segment=q, p_world_joint=p_joint, angles=angles, segment_rows=None, pose_rows=None
        )


def read_samples(
    raw_path: str | Path,
    *,
    reference: bool = False,
    tracker_assignments: dict[str, dict[int, str]] | None = None,
    tracker_actors: dict | None = None,
    node_segments: dict[str, dict[int, str | None]] | None = None,
) -> tuple[list[NodeSamples], dict]:
    """The samples a replay of a raw file through a fresh :class:`Ingest` delivers: per-node
    sample arrays and read info (``records``, ``truncated``, and ``ingest``: the replay's
    counters -- clock epochs, restarts, quarantined datagrams, bad packets by reason, samples left
    out because their time went back).

    Decoded at once (:func:`backend.ingest.raw_batch.read_batch`); ``reference``: replayed packet
    by packet through the ingest instead (what a file with SlimeVR datagrams, or UDP and CAN mixed, always
    is), the same samples, slower. ``tracker_assignments``: the SlimeVR trackers' segments
    (``{MAC: {sensor: segment}}``, as saved with the session); their recorded datagrams go through
    the same codec and feed as live, their boards in the actors of ``tracker_actors`` (``meta.json``'s
    ``slimevr_actors``, :mod:`backend.ingest.slimevr_actors`). ``node_segments``: the other nodes' segments assigned in
    place of what they announce (``{gateway id text: {node: segment or None}}``, as saved with
    the session, :mod:`backend.ingest.segment_assignments`)."""
    batch = None if reference else read_batch(raw_path, counts=True)
    if batch is None:
        batch = _replay(raw_path, tracker_assignments, node_segments, tracker_actors)
    out = []
    not_increasing = 0
    for (gw, n), cat in sorted(batch.columns.items()):
        keep = increasing(cat["t"])
        if not keep.all():
            not_increasing += int((~keep).sum())
            cat = {k: v[keep] if len(v) == len(keep) else v for k, v in cat.items()}  # a (1, 3) lsb stays
        cfg = batch.configs.get((gw, n))
        cfg = None if cfg is None else effective(node_segments or {}, gw, cfg)  # the batch reader's too
        head = (gw, n, None if cfg is None else cfg.segment, 100.0 if cfg is None else float(cfg.rate_hz))
        mag_valid = (cat["status"] & int(Status.MAG_VALID)) != 0
        if "counts" in cat:  # the batch reader's: SI made on use
            ns = CountSamples(
                *head, cat["t"], cat["counter"], cat["counts"], cat["lsb"], mag_valid, cat["recv"]
            )
        else:
            ns = NodeSamples(
                *head,
                cat["t"],
                cat["counter"],
                cat["gyr"],
                cat["acc"],
                cat["mag"],
                mag_valid,
                cat["recv"],
                cat.get("q_world_sensor"),
            )
        out.append(ns)
    release_freed()  # the reader's temporaries (:mod:`backend.heap`)
    info = {
        "records": batch.records,
        "truncated": batch.truncated,
        "ingest": {
            "gateway_restarts": batch.gateway_restarts,
            "clock_jumps": batch.clock_jumps,
            "bad_by_reason": batch.bad_by_reason,
            "samples_not_increasing": not_increasing,
        },
    }
    return out, info


def _replay(
    raw_path: str | Path,
    tracker_assignments: dict | None,
    node_segments: dict | None,
    tracker_actors: dict | None,
) -> RawBatch:
    """The reference: the raw file replayed packet by packet through a fresh :class:`Ingest`."""
    ingest = Ingest()
    ingest.slimevr.assignments = dict(tracker_assignments or {})
    ingest.slimevr.actors = ActorTable.from_json(tracker_actors or {}, str(raw_path))
    ingest.node_segments = dict(node_segments or {})
    batches = []
    ingest.add_sample_listener(batches.append)
    info = replay_into(ingest, raw_path)
    columns = {}
    for gw, n in sorted({(b.gateway_id, int(n)) for b in batches for n in np.unique(b.node)}):
        sel = [b.select(b.node == n) for b in batches if b.gateway_id == gw]
        sel = [b for b in sel if len(b)]
        cat = {
            k: np.concatenate([getattr(b, k) for b in sel])
            for k in ("t", "counter", "gyr", "acc", "mag", "status")
        }
        cat["recv"] = np.concatenate([np.full(len(b), b.recv_time) for b in sel])
        if all(b.q_world_sensor is not None for b in sel):
            cat["q_world_sensor"] = np.concatenate([b.q_world_sensor for b in sel])
        columns[(gw, n)] = cat
    snap = ingest.stats.snapshot()
    return RawBatch(
        columns,
        ingest.configs(),
        info["records"],
        info["truncated"],
        snap["gateway_restarts"],
        snap["clock_jumps"],
        snap["bad_by_reason"],
    )


def align(t_node: np.ndarray, grid: np.ndarray) -> np.ndarray:
    """Index of the newest sample at or before each grid time (the first sample before it)."""
    return np.clip(np.searchsorted(t_node, grid + 1e-9, side="right") - 1, 0, len(t_node) - 1)


def _saved_row(ns: NodeSamples, method: str, state: dict | None) -> tuple[np.ndarray, float] | None:
    """``(row (1, R), last sample time)`` of node ``ns`` in a saved filter ``state``, if it holds
    the node for ``method`` and ends before the node's first sample; else None (a fresh filter)."""
    if state is None or str(state["method"]) != method:
        return None
    keys = np.asarray(state["keys"]).reshape(-1, 2)
    hit = np.flatnonzero((keys[:, 0] == ns.gateway_id) & (keys[:, 1] == ns.node))
    if len(hit) and np.isfinite(state["last_t"][hit[0]]) and state["last_t"][hit[0]] < ns.t[0]:
        return np.array(state["rows"][hit[0]][None], dtype=float), float(state["last_t"][hit[0]])
    return None


def _run_kernel(mod, rows: np.ndarray, ns: NodeSamples, n: int, gyr, mag, dt) -> np.ndarray:
    """The method's compiled filter over node ``ns``'s first ``n`` samples from ``rows`` (updated
    in place); ``(n, 4)`` q_world_sensor."""
    m = np.where(ns.mag_valid[:n, None], mag, np.nan)
    return run_batch(
        mod.kernel, rows, mod.Params().as_array(), gyr[:, None], ns.acc[:n, None], m[:, None], dt[:, None]
    )[:, 0]


def _orientation(ns: NodeSamples, gyr, mag, method: str, state: dict | None) -> np.ndarray:
    """Batch filter of one node, continuing from the live state saved at the start if there is one
    (then the export equals the live poses from the first sample), else from a fresh filter; a
    node that fused on board (its own ``q_world_sensor``) is taken as it is."""
    if ns.q_world_sensor is not None:
        return ns.q_world_sensor
    saved = _saved_row(ns, method, state)
    if saved is not None:
        rows, last_t = saved
        return _run_kernel(
            method_module(method), rows, ns, len(ns.t), gyr, mag, np.diff(ns.t, prepend=last_t)
        )
    return estimate_orientation(gyr, ns.acc, mag, t=ns.t, method=method)


def filter_state_before(
    nodes: list[NodeSamples],
    recv_before: float,
    *,
    method: str,
    calibration: CalibrationResult | None,
    actor_calibrations: dict[int, CalibrationResult] | None = None,
    filter_state: dict | None = None,
) -> dict | None:
    """The filters' state after every sample of ``nodes`` received before ``recv_before`` (host
    time, s), computed as :func:`process_nodes` computes them (the same calibrations, the saved
    ``filter_state`` to start from), in :meth:`backend.live.pipeline.LivePipeline.filter_state`'s
    layout. A recording cut there continues from it, so its frames equal the whole one's over
    the same span. None if no node has such samples. A batch-only ``method`` (``offline``) has
    no state of its own: the state is that of the method it smooths (its playback's)."""
    method = streaming_method(method)
    mod = method_module(method)
    out: dict[str, list] = {k: [] for k in ("keys", "segments", "rates", "rows", "last_t", "q_world_sensor")}
    for ns in nodes:
        if ns.segment is None or ns.recv is None:
            continue
        before = np.flatnonzero(ns.recv < recv_before)
        if not len(before):
            continue
        n = int(before[-1]) + 1
        cal = (actor_calibrations or {}).get(ns.gateway_id, calibration)
        node = NodeCalibration.identity() if cal is None else cal.for_segment(ns.segment)
        gyr, mag = ns.gyr[:n], ns.mag[:n]
        if node.calibrated:
            gyr, mag = node.correct_gyr(gyr), node.correct_mag(mag)
        saved = _saved_row(ns, method, filter_state)
        if saved is None:
            rows, dt = np.array(mod.init_state(1).rows, dtype=float), time_steps(n, ns.rate_hz, ns.t[:n])
        else:
            rows, dt = saved[0], np.diff(ns.t[:n], prepend=saved[1])
        q = _run_kernel(mod, rows, ns, n, gyr, mag, dt)
        for k, v in (
            ("keys", (ns.gateway_id, ns.node)),
            ("segments", ns.segment),
            ("rates", ns.rate_hz),
            ("rows", rows[0]),
            ("last_t", ns.t[n - 1]),
            ("q_world_sensor", q[-1]),
        ):
            out[k].append(v)
    if not out["keys"]:
        return None
    return {
        "method": method,
        "keys": np.array(out["keys"], np.int64).reshape(-1, 2),
        "segments": np.array(out["segments"]),
        "rates": np.array(out["rates"], float),
        "rows": np.array(out["rows"], float),
        "last_t": np.array(out["last_t"], float),
        "q_world_sensor": np.array(out["q_world_sensor"], float),
    }


def actors_of(nodes: list[NodeSamples]) -> tuple[int, ...]:
    """The actors (gateway ids) whose nodes can drive a figure: a known segment, two samples."""
    return tuple(sorted({ns.gateway_id for ns in nodes if ns.segment is not None and len(ns.t) >= 2}))


def process_nodes(
    nodes: list[NodeSamples],
    *,
    actor: int | None = None,
    method: str = "imucap",
    calibration: CalibrationResult | None = None,
    actor_calibrations: dict[int, CalibrationResult] | None = None,
    height_m: float = 1.75,
    actor_bodies: dict[int, BodyProportions] | None = None,
    filter_state: dict | None = None,
    joints: bool = True,
) -> Processed:
    """Everything the exports need, for one actor of a recording's nodes (:func:`read_samples`).
    ValueError if the recording holds no samples, :class:`UnknownActor` if it holds no actor
    ``actor``.

    ``actor``: the actor's gateway id; None, the lowest. ``calibration``: the default, for an
    actor without one of its own in ``actor_calibrations`` (``{gateway id: CalibrationResult}``).
    ``height_m`` (m): the body of an actor without its own proportions in ``actor_bodies``
    (``{gateway id: BodyProportions}``). ``filter_state``: the live filters' state when the recording started
    (:meth:`backend.live.pipeline.LivePipeline.filter_state`), to continue from. ``joints``:
    False leaves out the joint positions and angles (``p_world_joint`` None, ``angles`` empty;
    ``angle_names`` as ever) and the segments' orientations of the whole take: the frames make
    them a block at a time (``q_world_segment_rows``, ``pose_rows``), in the memory of the nodes'
    orientations alone.
    """
    actors = actors_of(nodes)
    if not actors:
        raise ValueError("the recording holds no samples from nodes with a known segment")
    if actor is None:
        actor = actors[0]
    elif actor not in actors:
        raise UnknownActor(
            f"the recording has no actor {actor}; its actors (gateway ids): {', '.join(map(str, actors))}"
        )
    calibration = (actor_calibrations or {}).get(actor, calibration)
    used = {}
    for ns in nodes:
        if ns.gateway_id == actor and ns.segment is not None and ns.segment not in used and len(ns.t) >= 2:
            used[ns.segment] = ns
    rate = max(ns.rate_hz for ns in used.values())
    t_start = max(ns.t[0] for ns in used.values())
    t_end = max(ns.t[-1] for ns in used.values())
    skipped = {}
    span = _receive_span(used.values())
    if span is not None and t_end - t_start > span + GRID_SLACK_S:  # never size from claimed times
        claimed = t_end
        t_end = t_start + span + GRID_SLACK_S
        skipped["frames_beyond_receive_span"] = int(min((claimed - t_end) * rate, 2**62))
    F = max(1, int(np.floor((t_end - t_start) * rate + 1e-6)) + 1)
    grid = t_start + np.arange(F) / rate
    body = (actor_bodies or {}).get(actor) or BodyProportions(height_m)
    rig = Rig(list(used), body.height_m, body.lengths_m)
    q_nodes = np.empty((F, len(rig.node_segments), 4))
    foot, foot_q, acc_pelvis, pelvis_node = {}, {}, None, None
    for j, seg in enumerate(rig.node_segments):
        ns = used[seg]
        node = NodeCalibration.identity() if calibration is None else calibration.for_segment(seg)
        gyr, mag = ns.gyr, ns.mag
        if node.calibrated:
            gyr, mag = node.correct_gyr(gyr), node.correct_mag(mag)
        q = _orientation(ns, gyr, mag, method, filter_state)
        i = align(ns.t, grid)
        q_ws = q[i]
        if node.calibrated:
            q_nodes[:, j] = node.world_segment(q_ws)
            q_ws = node.world_sensor(q_ws)  # still the sensor's, in the calibrated world
        else:
            q_nodes[:, j] = q_ws
        if seg in ("foot_l", "foot_r"):
            foot[seg[-1]] = (gyr[i], ns.acc[i])
            foot_q[seg[-1]] = q_ws  # its horizontal acceleration doubts its pin
        elif seg == "pelvis":
            acc_pelvis = ns.acc[i]  # flight: no foot carries the body
            pelvis_node = (q_ws, gyr[i], ns.acc[i])  # and its acceleration helps the pinned root

    def segment_rows(a: int, b: int) -> np.ndarray:
        """``q_world_segment`` of frames ``a..b-1``, the identity's values where not finite."""
        q = rig.segment_orientations(q_nodes[a:b])
        if not np.isfinite(q).all():  # np.where(np.isfinite(q), q, qt.IDENTITY), in place
            for k in range(4):
                c = q[..., k]
                c[~np.isfinite(c)] = qt.IDENTITY[k]
        return q

    release_freed()  # the filters' temporaries
    pelvis_at = rig.segments.index("pelvis") if "pelvis" in rig.segments else None
    contacts = None
    if joints:
        q_seg = segment_rows(0, F)
        q_pelvis = None if pelvis_at is None else q_seg[:, pelvis_at]
        q_nodes = None  # noqa: F841 - segment_rows is not kept: the nodes' orientations go
    else:  # the segments a block of frames at a time: what the root needs of them
        q_seg, contacts, q_pelvis = None, np.empty((F, 6, 3)), np.empty((F, 4))
        for a in range(0, F, _FRAMES_PER_BLOCK):
            q = segment_rows(a, a + _FRAMES_PER_BLOCK)
            contacts[a : a + len(q)] = sites_from_root(rig.skeleton, q, FOOT_SITES["l"] + FOOT_SITES["r"])
            if pelvis_at is not None:
                q_pelvis[a : a + len(q)] = q[:, pelvis_at]
    sure = None
    if "l" in foot and "r" in foot:  # both feet: the calmer one carries the figure between stances
        sl, sr = detect_support(*foot["l"], *foot["r"], rate_hz=rate, acc_pelvis=acc_pelvis)
        stance = {"l": sl, "r": sr}
        sure = tuple(detect_stance(*foot[s], rate_hz=rate) for s in "lr")  # the flight test keeps these
    else:
        stance = {s: detect_stance(*foot[s], rate_hz=rate) if s in foot else np.ones(F, bool) for s in "lr"}
    pelvis = foot_rate = foot_accel = None
    if pelvis_node is not None and "l" in foot and "r" in foot and pelvis_at is not None:
        pelvis = pelvis_motion(q_pelvis, *pelvis_node)
        motion = [foot_motion(foot_q[s], *foot[s]) for s in "lr"]
        foot_rate, foot_accel = (np.stack([m[k] for m in motion], axis=1) for k in (0, 1))
    del foot, foot_q, acc_pelvis, pelvis_node, q_pelvis  # the root needs only what came of them
    release_freed()
    root = root_from_feet(
        rig.skeleton,
        q_seg,
        stance["l"],
        stance["r"],
        rate_hz=rate,
        pelvis=pelvis,
        foot_rate=foot_rate,
        foot_accel=foot_accel,
        contacts=contacts,
        stance_sure=sure,
    )
    del contacts

    def pose_rows(q: np.ndarray, p_root: np.ndarray) -> tuple[np.ndarray, dict]:  # a block's angles: halves
        least = MIN_ROWS if len(q) <= _FRAMES_PER_BLOCK else len(q) + 1  # a whole take's: no copies
        h = in_halves(lambda a, b: joint_angles(rig.segments, q[a:b]), len(q), min_rows=least)
        angles = h[0] if len(h) == 1 else {j: np.concatenate([h[0][j], h[1][j]]) for j in h[0]}
        return rig.forward_kinematics(q, p_root).joints, angles

    p_world_joint, angles = pose_rows(q_seg, root) if joints else (None, {})
    present = set(rig.segments)
    names = {j.name: j.names for j in ALL_JOINTS if j.parent in present and j.child in present}
    return Processed(
        actor,
        actors,
        rate,
        float(t_start),
        grid - t_start,
        rig.segments,
        rig.parents,
        rig.skeleton.p_parent_joint,
        rig.skeleton.p_segment_end,
        q_seg,
        root,
        p_world_joint,
        angles,
        names,
        nodes,
        skipped,
        None if joints else segment_rows,
        None if joints else pose_rows,
    )


def _receive_span(nodes) -> float | None:
    """Receive-time span of some nodes' samples, s (None if a node has no receive times)."""
    recv = [ns.recv for ns in nodes]
    if any(r is None or not len(r) for r in recv):
        return None
    return float(max(r.max() for r in recv) - min(r.min() for r in recv))
