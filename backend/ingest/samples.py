"""What ingest hands on: timestamped, scaled samples, and the raw packets as received."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = [
    "SampleBatch",
    "RawPacket",
    "RAW_UDP",
    "RAW_CAN",
    "RAW_CAN_FD",
    "RAW_SLIMEVR",
    "is_slimevr_handshake",
]

#: ``RawPacket.kind`` values
RAW_UDP = 1
RAW_CAN = 2
RAW_CAN_FD = 3
#: a SlimeVR tracker datagram (:mod:`backend.protocol.slimevr`), keyed by its sender's address
RAW_SLIMEVR = 4


@dataclass(frozen=True)
class SampleBatch:
    """Samples of one gateway (or CAN bus) decoded from one packet, in SI units.

    All arrays share the first axis ``K`` (one entry per node sample, in arrival order; the
    samples of one node are in increasing counter order, never duplicated).

    Attributes
    ----------
    source : str
        ``"udp"``, ``"can"`` or ``"replay"``.
    gateway_id : int
        UDP gateway id, or the CAN source's ``gateway_id`` setting.
    recv_time : float
        Host wall-clock time (``time.time()``, s) when the packet arrived (the recorded time on replay).
    node : (K,) uint8
        Node ids.
    counter : (K,) int64
        Unwrapped sample counter of each node (monotonic per node).
    t : (K,) float64
        Sample time, s, on the gateway clock: ``offset_node + counter / rate_node``.
    gyr : (K, 3) float64
        Angular rate, rad/s, sensor frame.
    acc : (K, 3) float64
        Specific force, m/s^2, sensor frame (reads +9.81 on the up axis at rest).
    mag : (K, 3) float64
        Magnetic field, uT, sensor frame.
    status : (K,) uint8
        Node status bits (:class:`backend.protocol.layout.Status`).
    saturated : (K,) bool
        Any accel or gyro axis at the int16 limits (or flagged saturated by the node).
    q_world_sensor : (K, 4) float64 or None
        The node's own orientation, ``wxyz``, when it fused on board (SlimeVR trackers): the
        live pipeline and session processing then use it instead of imucap's fusion. None for
        nodes that send raw IMU data only.
    """

    source: str
    gateway_id: int
    recv_time: float
    node: np.ndarray
    counter: np.ndarray
    t: np.ndarray
    gyr: np.ndarray
    acc: np.ndarray
    mag: np.ndarray
    status: np.ndarray
    saturated: np.ndarray
    q_world_sensor: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.node)

    def select(self, mask: np.ndarray) -> SampleBatch:
        """The samples where ``mask`` is true (e.g. ``batch.node == 3``)."""
        return SampleBatch(
            self.source,
            self.gateway_id,
            self.recv_time,
            self.node[mask],
            self.counter[mask],
            self.t[mask],
            self.gyr[mask],
            self.acc[mask],
            self.mag[mask],
            self.status[mask],
            self.saturated[mask],
            None if self.q_world_sensor is None else self.q_world_sensor[mask],
        )


def is_slimevr_handshake(pkt: RawPacket) -> bool:
    """True for a recorded SlimeVR handshake: it names the board its sender's later packets
    belong to, so a recording or a playback's warm-up must hold it like a hello."""
    return pkt.kind == RAW_SLIMEVR and pkt.valid and pkt.data[:4] == b"\x00\x00\x00\x03"


@dataclass(frozen=True)
class RawPacket:
    """One packet exactly as received, for recording (:mod:`backend.ingest.raw_file`).

    ``kind`` is :data:`RAW_UDP`, :data:`RAW_CAN`, :data:`RAW_CAN_FD` or :data:`RAW_SLIMEVR`;
    ``can_id`` is the 11-bit id (0 for UDP; for SlimeVR the sender's IPv4 address as a u32);
    ``valid`` says whether it decoded (raw listeners see bad packets too); ``channel`` is the CAN
    source's gateway id (0 for UDP, whose datagrams carry their own; the sender's UDP port for
    SlimeVR, whose later packets are known by their address only).
    """

    kind: int
    recv_time: float
    data: bytes
    can_id: int = 0
    valid: bool = True
    channel: int = 0
