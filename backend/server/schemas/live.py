"""Answers about the running server: health, nodes, the capture, the playback, calibrations in force."""

from __future__ import annotations

from typing import Any

from backend.server.schemas.base import Answer, Real
from backend.server.schemas.ximu3 import Ximu3Status

__all__ = [
    "CaptureStatus",
    "PlaybackStatus",
    "CalibrationSummary",
    "LatencySummary",
    "PipelineStats",
    "IngestStats",
    "NodeHealthInfo",
    "NodeInfo",
    "ConnectionStats",
    "StorageStatus",
    "Health",
]


class CaptureError(Answer):
    """Why the last capture stopped by itself: its session, the reason, when (wall clock, s)."""

    session_id: str | None = None
    error: str
    time: Real


class CaptureStatus(Answer):
    """The capture (recording or calibration) that runs, if any."""

    active: bool
    session_id: str | None = None
    kind: str | None = None
    packets: int = 0
    duration_s: Real = 0.0
    last_error: CaptureError | None = None


class PlaybackStatus(Answer):
    """The running playback; ``{"active": false}`` alone when none runs."""

    active: bool
    session_id: str | None = None
    position_s: Real | None = None  # s from the start
    duration_s: Real | None = None
    speed: Real | None = None  # x real time
    paused: bool | None = None
    done: bool | None = None
    loop: bool | None = None
    method: str | None = None
    truncated: bool | None = None


class CalibrationSummary(Answer):
    """The calibrations in force: a default (``in_force``), its ``source``, the actors (gateway
    ids) with a calibration of their own and where each came from."""

    in_force: bool
    source: str | None = None
    actors: list[int] = []
    actor_sources: dict[str, str | None] = {}


class LatencySince(Answer):
    median_ms: Real | None = None
    p99_ms: Real | None = None
    max_ms: Real | None = None


class LatencySummary(Answer):
    """``count`` values; median, 99th percentile and maximum (ms) of the last ones and since the start."""

    count: int
    median_ms: Real | None = None
    p99_ms: Real | None = None
    max_ms: Real | None = None
    since_start: LatencySince | None = None


class ActorStats(Answer):
    actor: int  # gateway id
    poses: int
    segments: int


class PipelineStats(Answer):
    """The live pipeline: method, nodes, poses made, per actor, non-finite values replaced, timing."""

    method: str
    nodes: int
    poses: int
    actors: list[ActorStats] = []
    nan_replaced: int = 0
    latency: LatencySummary | None = None
    process: LatencySummary | None = None


class IngestStats(Answer):
    """Ingest counters (packets, samples, losses, datagram recovery)."""

    packets: int
    bytes: int
    samples: int
    lost: int
    bad_packets: int
    bad_by_reason: dict[str, int] = {}
    gateway_restarts: int = 0
    datagrams_lost: int = 0
    datagrams_reordered: int = 0
    datagrams_requested: int = 0
    datagrams_recovered: int = 0
    datagrams_too_late: int = 0
    nacks_sent: int = 0
    nack_errors: int = 0
    clock_jumps: int = 0
    incomplete: int = 0
    listener_errors: int = 0
    gateways: int = 0  # tracked now
    # forgotten or refused, by reason: expired_gateways, expired_nodes, over_node_cap, over_gateway_cap
    dropped: dict[str, int] = {}


class NodeStatus(Answer):
    """A node's last status report."""

    battery_mv: int | None = None
    temperature_c: Real | None = None
    flags: int | None = None
    battery_level: Real | None = None  # 0..1 (SlimeVR trackers)
    rssi_dbm: int | None = None  # WiFi signal (SlimeVR trackers)


class NodeHealthInfo(Answer):
    """What the orientation filter knows of a node's sensors now (``backend.live.node_health``;
    empty before the node fused, and only ``stance`` for a tracker's own orientation)."""

    rest: bool | None = None  # at rest now: its gyro bias is being measured
    mag_disturbed: bool | None = None  # the field differs from the reference: heading not corrected
    mag_reference: bool | None = None  # a reference field is known
    mag_norm_dev: Real | None = None  # field norm over the reference's, minus 1
    mag_dip_dev_deg: Real | None = None  # dip angle minus the reference's, deg
    mag_rejected_s: Real | None = None  # how long the heading correction has been rejected, s
    bias_deg_s: list[Real | None] | None = None  # gyro bias estimate, deg/s, sensor frame
    bias_sigma_deg_s: Real | None = None  # its uncertainty, deg/s
    no_rest_s: Real | None = None  # s since last at rest
    drift: bool | None = None  # bias uncertain or no rest for long: the heading may drift
    stance: bool | None = None  # foot nodes: the foot is on the ground


class NodeInfo(Answer):
    """One node seen: its counters (samples, losses; times host wall clock s), last sample (SI),
    whether it drives its actor's figure and is calibrated, its status report, how long it is quiet."""

    gateway_id: int
    node: int
    segment: str | None = None
    rate_hz_announced: Real | None = None
    rate_hz: Real | None = None  # measured
    received: int | None = None
    lost: int | None = None
    duplicates: int | None = None
    late: int | None = None
    resyncs: int | None = None
    saturated: int | None = None
    no_config: int | None = None
    bad: int | None = None
    first_seen: Real | None = None
    last_seen: Real | None = None
    last_t: Real | None = None
    last_gyr: list[Real] | None = None  # rad/s
    last_acc: list[Real] | None = None  # m/s^2
    last_mag: list[Real] | None = None  # uT
    loss: Real | None = None  # 0..1
    in_skeleton: bool = False
    calibrated: bool = False
    orientation: str = "imucap"  # "tracker": the node fused on board, imucap's fusion is skipped
    status: NodeStatus | None = None
    quiet: bool = False
    silent_s: Real | None = None
    health: NodeHealthInfo | None = None
    calibration_age_s: Real | None = None  # since the actor's calibration in force was made
    segment_announced: str | None = None  # what the node says (a SlimeVR tracker: none)
    segment_assigned: bool = False  # ``segment`` was assigned from the studio (PUT /api/nodes/...)
    mac: str | None = None  # a SlimeVR tracker's board (its assignment is kept per MAC)
    sensor: int | None = None  # a SlimeVR tracker's sensor id on its board (``node``: its id in the actor)
    rate_rad_s: Real = 0.0  # peak angular rate magnitude of the last half second (shaken: largest)


class StorageStatus(Answer):
    """The sessions folder: writable, whether recordings can start, and if not why and what to do."""

    folder: str
    writable: bool
    recording: bool
    message: str | None = None


class UdpAddress(Answer):
    host: str
    port: int


class ConnectionStats(Answer):
    """Connections (``backend.server.connections``): open now, refused and closed by the guard
    (since the start), live WebSocket clients and the ones refused over the cap or dropped as slow."""

    guarded: bool = False  # False when the app runs without ``imucap serve``'s guard (counts 0)
    open: int = 0
    accepted: int = 0
    refused: int = 0
    evicted: int = 0
    header_timeouts: int = 0
    aborted: int = 0
    requests: int = 0  # plain HTTP requests being answered now (this one included)
    upgrades_held: int = 0  # times queued WebSocket handshakes waited for new connections or requests
    ws_left_queued: int = 0  # WebSocket clients gone before their queued handshake was taken
    ws_clients: int = 0
    ws_refused: int = 0
    ws_slow_dropped: int = 0
    refused_host: int = 0  # ``backend.server.origin``: a name not allowed (421 / 4403)
    refused_origin: int = 0  # another site's or port's page (403 / 4403)
    max_connections: int
    ws_max_clients: int


class SlimeVRStatus(Answer):
    """The SlimeVR listener: where it listens (None: off or failed, then ``error`` says why and what
    to do), boards and trackers known, handshakes taken, rotations delivered, raw IMU and unused
    packets seen. Bad SlimeVR packets are counted in ``ingest.bad_by_reason`` (``slimevr_*``)."""

    host: str | None = None
    port: int | None = None
    error: str | None = None
    boards: int = 0
    trackers: int = 0
    handshakes: int = 0
    rotations: int = 0
    raw_imu: int = 0
    unused: int = 0


class Health(Answer):
    """``GET /api/health``: is it running, ingest counters, pose latency, capture and playback state."""

    status: str
    version: str
    uptime_s: Real
    udp: UdpAddress | None = None
    slimevr: SlimeVRStatus | None = None
    demo: bool
    auth: bool
    ingest: IngestStats
    pipeline: PipelineStats
    pose_subscribers: int
    calibration: CalibrationSummary
    capture: CaptureStatus
    storage: StorageStatus | None = None
    playback: PlaybackStatus | None = None
    view: dict[str, Any] | None = None
    connections: ConnectionStats | None = None
    ximu3: Ximu3Status | None = None
