"""The virtual suit: a transmitter that sends what the real hardware would send.

The kinematics are :func:`fusion.simulation.motion_imu.suit_motion` (BVH -> true signals); this module
adds the sensor errors (paper eq. 1-4, :func:`fusion.simulation.signal_model.apply_errors`), int16
quantisation, the gathering node's batching into UDP datagrams (or the nodes' CAN frames),
hello/config messages every second, WiFi-like jitter and loss bursts, and real-time pacing.

Use in-process::

    suit = VirtualSuit.from_bvh(DEMO_MOTION, SuitParams(rate_hz=100, hands=True, seed=1))
    runner = suit.start_udp("127.0.0.1", 9870)   # a daemon thread, real time
    ...
    runner.stop()

or iterate :meth:`VirtualSuit.packets` yourself (as fast as possible, for tests). The senders and
the runner thread are in :mod:`backend.suit.senders`.

This module is long because the packet schedule (batching, hellos, loss, jitter and the gateway
faults ``restart_at_s`` / ``clock_jump``) is one generator over one suit's state; splitting it
would pass that state across modules.
"""

from __future__ import annotations

import asyncio
import heapq
import math
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from backend.protocol import can_codec, udp_codec
from backend.protocol.layout import SAMPLE_DTYPE, STATUS_DTYPE, UDP_MAX_SAMPLES, NodeConfig, Status
from backend.suit.senders import CanSender, SuitRunner, UdpSender
from fusion.math import quaternion as qt
from fusion.sensor import MAG_UT_PER_LSB, accel_lsb_m_s2, gyro_lsb_rad_s
from fusion.simulation.bvh import parse_bvh, with_map
from fusion.simulation.motion_imu import MagDisturbance, MotionImuParams, SuitMotion, suit_motion
from fusion.simulation.scripted_motion import ACTIONS, MotionTimeline
from fusion.simulation.signal_model import SensorParams, apply_errors, init_error_state, to_counts

_MEAS = ("gyr", "acc", "mag", "gyr_bias", "acc_bias")

__all__ = ["DEMO_MOTION", "SuitParams", "Packet", "VirtualSuit", "start_suit_udp"]

#: a strap slip (``SuitParams.strap_slip``) takes this long, s
SLIP_S = 0.25

#: the captured motion that ships with imucap (CMU 131_01, start-walk-stop; see its README)
DEMO_MOTION = Path(__file__).resolve().parents[1] / "data" / "motion" / "cmu_131_01_start_walk_stop.bvh"


@dataclass(frozen=True)
class SuitParams:
    """Settings of the virtual suit.

    Attributes
    ----------
    rate_hz : int
        Node sample rate, Hz (default 100).
    hands : bool
        Nodes on the 30 phalanges too (45 nodes instead of 15).
    loop : bool
        Play the motion forever (made periodic, see :mod:`fusion.simulation.motion_imu`).
    gateway_id : int
        The gathering node's id in the UDP header (default 1).
    loss : float
        Mean fraction of datagrams (UDP) or frames (CAN) lost, 0..1 (default 0).
    loss_burst : float
        Mean length of a loss burst, packets (Gilbert-Elliott model; default 3).
    jitter_s : float
        Mean extra WiFi delay per datagram, s (exponential; default 0.002). Larger than the
        sample period, it reorders datagrams as WiFi does.
    batch_samples : int
        Samples of every node per datagram: the gathering node sends every this many ticks.
    hello_interval_s : float
        Hello (UDP) / config frames (CAN) are re-sent this often, s (default 1).
    gyr_range_dps, acc_range_g : int
        Announced full-scale ranges.
    sensor : SensorParams
        Error model.
    mag_offset_std_ut : float
        Hard-iron offset per node, uT standard deviation (default 0).
    still_s : float
        Stand still in the N-pose (the skeleton's rest pose) this long before the motion, every
        loop (for calibration), s; default 0.
    heading_rad : float
        Facing direction of the capture (see :class:`fusion.simulation.motion_imu.MotionImuParams`).
    disturbances : tuple of MagDisturbance
    seed : int or None
        Seed of all randomness (mounting, noise, loss, jitter); None: fresh.
    record_truth : bool
        Keep what :meth:`VirtualSuit.truth` returns (about 0.5 MB per second for 45 nodes at
        100 Hz). Off by default so a looping demo runs for days in constant memory.
    restart_at_s : float or None
        The gateway reboots this many seconds after the start (UDP): its datagram sequence
        number and its clock restart from zero, as a real gateway's after a power cycle, and it
        says hello again at once; the nodes' counters go on. None (default): never.
    clock_jump : tuple of (float, float) or None
        ``(seconds, at_s)``: from ``at_s`` seconds after the start on, the gateway clock reads
        ``seconds`` more (negative: it went back; never below zero). None (default): never.
    yaw_drift_deg_s : float
        Every node's heading reference drifts about the vertical at this rate, deg/s (from the
        start; default 0): the magnetic field the nodes see turns about the vertical (a slowly
        changing disturbance, gravity and gyro unchanged), so the fused heading follows it (behind it:
        a filter also trusts its gyro). The
        quick heading reset removes it. :meth:`VirtualSuit.truth` keeps the true field.
    strap_slip : tuple of (str, float, float) or None
        ``(segment, deg, at_s)``: at ``at_s`` s after the start the node on ``segment`` slips on
        its strap, turning by ``deg`` about the segment's long (z) axis; its mounting is then
        ``Rz(deg) * q_segment_sensor`` (:meth:`VirtualSuit.q_segment_sensor_at`). None
        (default): never. The quick mounting reset recovers it.
    mag_disturbance : tuple of (str, float, float, float) or None
        ``(segment, uT, at_s, dur_s)``: from ``at_s`` s after the start, for ``dur_s`` s, the node
        on ``segment`` is near iron (a steel cabinet, a magnet): it measures an extra field of
        ``uT`` uT, fixed in the world and pointing east, on top of the Earth's. The other nodes
        do not. None (default): never. The dashboard shows that node's magnetometer disturbed.
    """

    rate_hz: int = 100
    hands: bool = False
    loop: bool = True
    gateway_id: int = 1
    loss: float = 0.0
    loss_burst: float = 3.0
    jitter_s: float = 0.002
    batch_samples: int = 1
    hello_interval_s: float = 1.0
    gyr_range_dps: int = 2000
    acc_range_g: int = 16
    sensor: SensorParams = SensorParams()
    mag_offset_std_ut: float = 0.0
    still_s: float = 0.0
    heading_rad: float = 0.0
    disturbances: tuple[MagDisturbance, ...] = ()
    seed: int | None = None
    record_truth: bool = False
    restart_at_s: float | None = None
    clock_jump: tuple[float, float] | None = None
    yaw_drift_deg_s: float = 0.0
    strap_slip: tuple[str, float, float] | None = None
    mag_disturbance: tuple[str, float, float, float] | None = None

    def __post_init__(self):
        if not 0 <= self.loss < 1:
            raise ValueError(f"loss must be in [0, 1), got {self.loss}")
        if self.loss_burst < 1:
            raise ValueError(f"loss_burst must be >= 1 packet, got {self.loss_burst}")
        if self.jitter_s < 0 or self.batch_samples < 1 or self.hello_interval_s <= 0:
            raise ValueError("jitter_s must be >= 0, batch_samples >= 1, hello_interval_s > 0")
        if self.restart_at_s is not None and not (self.restart_at_s >= 0 and np.isfinite(self.restart_at_s)):
            raise ValueError(f"restart_at_s must be a time >= 0 s, got {self.restart_at_s}")
        if self.clock_jump is not None:
            jump, at = self.clock_jump
            if not (np.isfinite(jump) and np.isfinite(at) and at >= 0):
                raise ValueError(f"clock_jump must be (seconds, at_s >= 0), finite, got {self.clock_jump}")
        if not np.isfinite(self.yaw_drift_deg_s):
            raise ValueError(f"yaw_drift_deg_s must be finite, got {self.yaw_drift_deg_s}")
        if self.strap_slip is not None:
            seg, deg, at = self.strap_slip
            if not (isinstance(seg, str) and np.isfinite(deg) and np.isfinite(at) and at >= 0):
                raise ValueError(f"strap_slip must be (segment, deg, at_s >= 0), got {self.strap_slip}")
        if self.mag_disturbance is not None:
            seg, ut, at, dur = self.mag_disturbance
            if not (
                isinstance(seg, str) and all(np.isfinite(x) for x in (ut, at, dur)) and at >= 0 and dur > 0
            ):
                raise ValueError(
                    f"mag_disturbance must be (segment, uT, at_s >= 0, dur_s > 0), got {self.mag_disturbance}"
                )


@dataclass(frozen=True, order=True)
class Packet:
    """One packet on its way: ``send_time`` s after the suit's start; ``udp`` bytes or a
    :class:`backend.protocol.can_codec.CanFrame`."""

    send_time: float
    order: int
    payload: object = field(compare=False)


class VirtualSuit:
    """A suit of nodes playing :class:`fusion.simulation.motion_imu.SuitMotion` with sensor errors."""

    def __init__(self, motion: SuitMotion, params: SuitParams = SuitParams()):
        if motion.rate_hz != params.rate_hz:
            raise ValueError(f"motion is at {motion.rate_hz} Hz, params say {params.rate_hz} Hz")
        if len(motion.segments) > 64:
            raise ValueError(f"{len(motion.segments)} nodes; the protocol has 64 node ids")
        for what, fault in (
            ("strap slip", params.strap_slip),
            ("magnetic disturbance", params.mag_disturbance),
        ):
            if fault is not None and fault[0] not in motion.segments:
                raise ValueError(
                    f"the {what} names {fault[0]!r}, which carries no node; the nodes are on "
                    f"{', '.join(motion.segments)}"
                )
        self.motion = motion
        self.params = params
        self.rng = np.random.default_rng(params.seed)
        n = len(motion.segments)
        self.n_nodes = n
        self.configs = [
            NodeConfig(i, seg, params.rate_hz, params.gyr_range_dps, params.acc_range_g)
            for i, seg in enumerate(motion.segments)
        ]
        self.counter0 = self.rng.integers(0, 65536, n)
        self.gateway_t0_us = int(self.rng.integers(0, 10**9))
        self._err = init_error_state(n, params.sensor, self.rng, params.mag_offset_std_ut)
        self._lsb = (gyro_lsb_rad_s(params.gyr_range_dps), accel_lsb_m_s2(params.acc_range_g), MAG_UT_PER_LSB)
        self._mag_every = max(1, int(np.ceil(params.rate_hz / 100.0)))  # AK8963: 100 Hz at most
        self._last_mag: np.ndarray | None = None  # (N, 3) uT, the reading held at the last tick
        self._generated = 0
        self._chunks: list[dict] = []
        self._lost_state = False  # Gilbert-Elliott: currently in a loss burst
        self.sent_mask: list[np.ndarray] = []  # per generated sample, which nodes' samples went out

    @classmethod
    def from_bvh(
        cls,
        path: str | Path = DEMO_MOTION,
        params: SuitParams = SuitParams(),
        segments: tuple[str, ...] | None = None,
        joint_map: dict | None = None,
    ) -> VirtualSuit:
        """Build a suit from a BVH file (the shipped demo motion by default); ``segments``: the
        segments that carry a node, in node order (None: the body, and the phalanges with
        ``params.hands``; see :class:`fusion.simulation.motion_imu.MotionImuParams`);
        ``joint_map``: imucap segment -> joint name (``--map``), None to detect them."""
        bvh = parse_bvh(Path(path).read_text())
        bvh = with_map(bvh, joint_map) if joint_map is not None else bvh
        rng = np.random.default_rng(params.seed)
        mp = MotionImuParams(
            rate_hz=params.rate_hz,
            segments=segments,
            hands=params.hands,
            loop=params.loop,
            still_s=params.still_s,
            heading_rad=params.heading_rad,
            disturbances=params.disturbances,
        )
        return cls(suit_motion(bvh, mp, rng=rng), params)

    # ---- samples ---------------------------------------------------------------------------
    @property
    def duration_s(self) -> float | None:
        """Length of the motion, s; None when looping forever."""
        return None if self.params.loop else self.motion.n_samples / self.params.rate_hz

    def generate(self, n: int) -> np.ndarray:
        """The next ``n`` ticks of all nodes as :data:`SAMPLE_DTYPE` records ``(n, N)``.

        Also keeps what is needed for :meth:`truth`. Past the end of a non-looping motion,
        fewer ticks come back."""
        m, p = self.motion, self.params
        T = m.n_samples
        k = np.arange(self._generated, self._generated + n)
        if not p.loop:
            k = k[k < T]
        if len(k) == 0:
            return np.zeros((0, self.n_nodes), SAMPLE_DTYPE)
        i = k % T
        gyr, acc, mag = self._faults(k, i, m.gyr[i], m.acc[i], m.mag[i])
        sim = apply_errors(gyr, acc, mag, self._err, rate_hz=p.rate_hz, params=p.sensor, rng=self.rng)
        mag = sim.mag
        fresh = (k % self._mag_every) == 0
        if self._mag_every > 1:  # hold the last fresh magnetometer reading (across chunks too)
            ext = mag if self._last_mag is None else np.concatenate([self._last_mag[None], mag])
            k_ext = k if self._last_mag is None else np.r_[k[0] - 1, k]
            last_fresh = k - (k % self._mag_every)
            mag = ext[np.searchsorted(k_ext, np.maximum(last_fresh, k_ext[0]))]
            self._last_mag = mag[-1].copy()
        rec = np.zeros((len(k), self.n_nodes), SAMPLE_DTYPE)
        rec["node"] = np.arange(self.n_nodes)
        rec["counter"] = ((self.counter0 + k[:, None]) & 0xFFFF).astype(np.uint16)
        rec["gyr"] = to_counts(sim.gyr, self._lsb[0])
        rec["acc"] = to_counts(sim.acc, self._lsb[1])
        rec["mag"] = to_counts(mag, self._lsb[2])
        status = np.where(fresh, int(Status.MAG_VALID), 0)[:, None] * np.ones(self.n_nodes, int)
        sat_a = (np.abs(rec["acc"].astype(int)) >= 32767).any(-1)
        sat_g = (np.abs(rec["gyr"].astype(int)) >= 32767).any(-1)
        status = (
            status
            | np.where(sat_a, int(Status.ACC_SATURATED), 0)
            | np.where(sat_g, int(Status.GYR_SATURATED), 0)
        )
        rec["status"] = status
        if self.params.record_truth:
            self._chunks.append(
                {
                    "k": k,
                    "gyr": sim.gyr,
                    "acc": sim.acc,
                    "mag": mag,
                    "gyr_bias": sim.gyr_bias,
                    "acc_bias": sim.acc_bias,
                }
            )
        self._generated += len(k)
        return rec

    def _slip(self) -> tuple[int, np.ndarray, int] | None:
        """The strap slip as ``(node, q_sensor_slipped (4,), first tick)``, or None."""
        sp = self.params.strap_slip
        if sp is None:
            return None
        seg, deg, at = sp
        j = self.motion.segments.index(seg)
        q_ss = self.motion.q_segment_sensor[j]
        # the sensor turns by deg about the segment's z: q_world_sensor' = q_world_sensor * delta
        delta = qt.mul(qt.mul(qt.conj(q_ss), qt.from_heading(np.deg2rad(deg))), q_ss)
        return j, delta, int(round(at * self.params.rate_hz))

    def q_segment_sensor_at(self, t_s: float) -> np.ndarray:
        """The true mountings ``q_segment_sensor (N, 4)`` ``t_s`` s after the start (with the
        strap slip, if it has happened)."""
        q = np.array(self.motion.q_segment_sensor, dtype=float)
        sp = self.params.strap_slip
        if sp is not None and t_s >= sp[2]:
            j = self.motion.segments.index(sp[0])
            q[j] = qt.mul(qt.from_heading(np.deg2rad(sp[1])), q[j])
        return q

    def _faults(self, k: np.ndarray, i: np.ndarray, gyr, acc, mag):
        """True signals ``(K, N, 3)`` with the heading drift, the strap slip and the magnetic
        disturbance applied."""
        p = self.params
        if p.yaw_drift_deg_s:
            rate = np.deg2rad(p.yaw_drift_deg_s)
            q_ws = np.asarray(self.motion.q_world_sensor[i])
            psi = rate * k / p.rate_hz
            # the field every node sees turns by -psi about the vertical (gravity and the gyro
            # are unchanged), so the fused heading turns by +psi
            m_turned = qt.rotate(qt.from_heading(-psi)[:, None], qt.rotate(q_ws, mag))
            mag = qt.rotate(qt.conj(q_ws), m_turned)
        slip = self._slip()
        if slip is not None:
            j, delta, k0 = slip
            after = k >= k0
            if after.any():  # the sensor turns on its segment over SLIP_S, and its gyro sees it
                n = max(1, int(round(SLIP_S * p.rate_hz)))
                rv = qt.to_rotvec(delta)
                f = np.clip((k[after] - k0 + 1) / n, 0.0, 1.0)
                f_prev = np.clip((k[after] - k0) / n, 0.0, 1.0)
                d_k = qt.from_rotvec(f[:, None] * rv)
                gyr, acc, mag = (np.array(x, dtype=float) for x in (gyr, acc, mag))
                for x in (gyr, acc, mag):
                    x[after, j] = qt.rotate(qt.conj(d_k), x[after, j])
                gyr[after, j] += (f - f_prev)[:, None] * rv * p.rate_hz
        if p.mag_disturbance is not None:
            seg, ut, at, dur = p.mag_disturbance
            during = (k >= at * p.rate_hz) & (k < (at + dur) * p.rate_hz)
            if during.any():
                j = self.motion.segments.index(seg)
                mag = np.array(mag, dtype=float)
                q_ws = np.asarray(self.motion.q_world_sensor[i[during], j])
                mag[during, j] += qt.rotate(qt.conj(q_ws), np.array([ut, 0.0, 0.0]))
        return gyr, acc, mag

    def truth(self) -> dict[str, np.ndarray]:
        """True motion and the measured SI values (before quantisation) of all generated ticks.

        Keys: ``t`` (K,) s; ``segments``; ``node`` (N,); ``counter`` (K, N) unwrapped (``counter0 +
        k``); ``q_world_segment``, ``q_world_sensor`` (K, N, 4); ``p_world_sensor``,
        ``p_world_joint`` (K, N, 3) m; ``q_segment_sensor`` (N, 4); ``p_segment_sensor`` (N, 3);
        ``gyr_true``, ``acc_true``, ``mag_true`` and ``gyr``, ``acc``, ``mag`` (K, N, 3) SI;
        ``gyr_bias`` rad/s, ``acc_bias`` m/s^2 (K, N, 3), ``gyr_scale``, ``acc_scale`` (N, 3),
        ``mag_offset`` (N, 3) uT: the hidden error model (eq. 1-4);
        ``sent`` (K, N) bool (False where the sample was lost on the way); ``rate_hz``."""
        if not self.params.record_truth:
            raise ValueError(
                "this suit does not record its truth: build it with SuitParams(record_truth=True)"
            )
        m = self.motion
        if not self._chunks:
            k = np.zeros(0, int)
            meas = {a: np.zeros((0, self.n_nodes, 3)) for a in _MEAS}
        else:
            k = np.concatenate([c["k"] for c in self._chunks])
            meas = {a: np.concatenate([c[a] for c in self._chunks]) for a in _MEAS}
        if self.sent_mask:  # packets() was used: only the ticks that went through it
            K = min(len(k), len(self.sent_mask))
            k = k[:K]
            meas = {a: v[:K] for a, v in meas.items()}
        T = m.n_samples
        i, cycle = k % T, k // T
        shift = cycle[:, None, None] * m.loop_shift
        sent = np.stack(self.sent_mask[: len(k)]) if self.sent_mask else np.ones((len(k), self.n_nodes), bool)
        return {
            "t": k / self.params.rate_hz,
            "rate_hz": np.float64(self.params.rate_hz),
            "segments": np.array(m.segments),
            "node": np.arange(self.n_nodes),
            "counter": self.counter0 + k[:, None],
            "q_world_segment": m.q_world_segment[i],
            "q_world_sensor": m.q_world_sensor[i],
            "p_world_sensor": m.p_world_sensor[i] + shift,
            "p_world_joint": m.p_world_joint[i] + shift,
            "q_segment_sensor": m.q_segment_sensor,
            "p_segment_sensor": m.p_segment_sensor,
            "gyr_true": m.gyr[i],
            "acc_true": m.acc[i],
            "mag_true": m.mag[i],
            **meas,
            "gyr_scale": self._err.gyr_scale,
            "acc_scale": self._err.acc_scale,
            "mag_offset": self._err.mag_offset,
            "sent": sent,
        }

    def save_truth(self, path: str | Path) -> None:
        """Write :meth:`truth` to an ``.npz`` file."""
        np.savez_compressed(path, **self.truth())

    def _status(self, tick: int) -> np.ndarray:
        """Battery (draining from 4.1 V by 0.1 V per hour) and temperature of every node."""
        st = np.zeros(self.n_nodes, STATUS_DTYPE)
        st["node"] = np.arange(self.n_nodes)
        hours = tick / self.params.rate_hz / 3600.0
        st["battery_mv"] = max(3300, int(4100 - 100 * hours))
        st["temperature_cc"] = 3100 + (np.arange(self.n_nodes) * 7) % 200
        st["counter"] = (self.counter0 + tick) & 0xFFFF
        return st

    # ---- scripted actions (fusion.simulation.scripted_motion): the calibration wizard without hardware ----
    def perform(self, action: str, after_s: float = 0.0, facing_rad: float | None = None) -> int:
        """Make the actor perform ``action`` (one of :data:`fusion.simulation.scripted_motion.ACTIONS`:
        still, npose, tpose, rotate, walk, squat, captured: the captured motion again) from the
        next tick not generated yet (``after_s`` s later: scheduled, and cancelled by any action
        asked for before it starts), blending into it from the current pose; returns that tick.
        The first call turns the suit endless (it then runs forever). Safe to call while the
        suit runs; it takes effect with the next generated chunk (``packets`` generates
        ``chunk_s`` ahead). ``facing_rad``: the world heading the actor turns to for the action
        (a wizard step with the facing given; None: the heading it has)."""
        if action not in ACTIONS:
            raise ValueError(f"unknown action {action!r}; expected one of {ACTIONS}")
        if not after_s >= 0.0 or math.isinf(after_s):
            raise ValueError(f"after_s must be a finite number of seconds >= 0, got {after_s!r}")
        if not isinstance(self.motion, MotionTimeline):
            self.motion = MotionTimeline(self.motion)
        k0 = self._generated + int(round(after_s * self.params.rate_hz))
        return self.motion.perform(action, k0, facing_rad)

    def action_time_s(self, tick: int) -> float:
        """When an action started at ``tick`` (:meth:`perform`) is under way, on the gateway's
        clock in s (the sample times a server gives this suit's samples): after the blend into
        it (``ScriptParams.transition_s``)."""
        blend = self.motion.params.transition_s if isinstance(self.motion, MotionTimeline) else 0.0
        return self.gateway_t0_us * 1e-6 + tick / self.params.rate_hz + blend

    @property
    def action(self) -> str | None:
        """The scripted action being performed, None while the captured motion plays."""
        return self.motion.action if isinstance(self.motion, MotionTimeline) else None

    # ---- packets ---------------------------------------------------------------------------
    def gateway_us(self, t: float) -> int:
        """The gateway clock at ``t`` s after the start, us: a random origin, then from zero
        after a reboot (``restart_at_s``), plus a clock jump (``clock_jump``), never below 0."""
        p = self.params
        if p.restart_at_s is not None and t >= p.restart_at_s:
            us = (t - p.restart_at_s) * 1e6
        else:
            us = self.gateway_t0_us + t * 1e6
        if p.clock_jump is not None and t >= p.clock_jump[1]:
            us += p.clock_jump[0] * 1e6
        return max(0, int(round(us)))

    def _lose(self) -> bool:
        """Gilbert-Elliott loss: bursts of mean length ``loss_burst``, mean rate ``loss``."""
        p = self.params
        if p.loss <= 0:
            return False
        r = 1.0 / p.loss_burst  # leave a burst
        q = p.loss * r / (1.0 - p.loss)  # enter a burst
        self._lost_state = (self.rng.random() >= r) if self._lost_state else (self.rng.random() < q)
        return self._lost_state

    def packets(
        self,
        transport: str = "udp",
        *,
        fd: bool = False,
        chunk_s: float = 1.0,
        duration_s: float | None = None,
    ) -> Iterator[Packet]:
        """All packets in send order, for the ticks before ``duration_s`` (all of the motion, or
        forever when looping, if None). ``transport``: ``"udp"`` (datagram bytes) or ``"can"``
        (:class:`~backend.protocol.can_codec.CanFrame`, classic or ``fd``)."""
        if transport not in ("udp", "can"):
            raise ValueError(f"transport must be 'udp' or 'can', got {transport!r}")
        p = self.params
        dt = 1.0 / p.rate_hz
        heap: list[Packet] = []
        order = 0
        seq = 0
        next_hello = 0.0
        tick = 0
        rebooted = p.restart_at_s is None
        pending: list[np.ndarray] = []
        chunk = max(p.batch_samples, int(round(chunk_s * p.rate_hz)))
        n_ticks = None if duration_s is None else int(np.ceil(duration_s * p.rate_hz - 1e-9))
        while True:
            n = chunk if n_ticks is None else min(chunk, n_ticks - tick)
            rec = self.generate(n) if n > 0 else np.zeros((0, self.n_nodes), SAMPLE_DTYPE)
            if len(rec) == 0:
                break
            for row in rec:
                t = tick * dt
                mask = np.ones(self.n_nodes, bool)
                if not rebooted and t >= p.restart_at_s and transport == "udp":
                    rebooted = True  # power cycle: sequence numbers from 0, hello at once
                    seq, next_hello = 0, t
                if t >= next_hello:
                    next_hello += p.hello_interval_s
                    status = self._status(tick)
                    if transport == "udp":
                        gw_us = self.gateway_us(t)
                        heapq.heappush(
                            heap,
                            Packet(t, order, udp_codec.encode_hello(p.gateway_id, seq, gw_us, self.configs)),
                        )
                        heapq.heappush(
                            heap,
                            Packet(
                                t, order + 1, udp_codec.encode_status(p.gateway_id, seq + 1, gw_us, status)
                            ),
                        )
                        order += 2
                        seq += 2
                    else:
                        for c, st in zip(self.configs, status):
                            heapq.heappush(heap, Packet(t, order, can_codec.encode_config(c)))
                            heapq.heappush(
                                heap,
                                Packet(
                                    t,
                                    order + 1,
                                    can_codec.encode_status(
                                        c.node,
                                        int(st["battery_mv"]),
                                        int(st["temperature_cc"]),
                                        0,
                                        int(st["counter"]),
                                    ),
                                ),
                            )
                            order += 2
                        gw_us = self.gateway_us(t)
                        heapq.heappush(
                            heap, Packet(t, order, can_codec.encode_sync(p.gateway_id, tick, gw_us))
                        )
                        order += 1
                if transport == "udp":
                    pending.append(row)
                    if len(pending) == p.batch_samples:
                        recs = np.concatenate(pending)  # node-major within each tick
                        pending = []
                        gw_us = self.gateway_us(t)
                        for s in range(0, len(recs), UDP_MAX_SAMPLES):
                            part = recs[s : s + UDP_MAX_SAMPLES]
                            delay = 0.0005 + (self.rng.exponential(p.jitter_s) if p.jitter_s > 0 else 0.0)
                            lost = self._lose()
                            if lost:
                                mask[part["node"]] = False
                            else:
                                data = udp_codec.encode_samples(p.gateway_id, seq, gw_us, part)
                                heapq.heappush(heap, Packet(t + delay, order, data))
                                order += 1
                            seq += 1
                else:
                    frames = can_codec.encode_fd_samples(row) if fd else can_codec.encode_classic_samples(row)
                    per = 1 if fd else 3
                    for j, f in enumerate(frames):
                        if self._lose():
                            mask[j // per] = False
                            continue
                        heapq.heappush(heap, Packet(t + 0.0001 * (j // per), order, f))
                        order += 1
                if p.record_truth:
                    self.sent_mask.append(mask)
                tick += 1
                while heap and heap[0].send_time <= t:
                    yield heapq.heappop(heap)
        while heap:
            yield heapq.heappop(heap)

    # ---- running ---------------------------------------------------------------------------
    def run(
        self,
        send: Callable[[object], None],
        *,
        transport: str = "udp",
        fd: bool = False,
        realtime: bool = True,
        duration_s: float | None = None,
        stop: threading.Event | None = None,
    ) -> int:
        """Send packets through ``send(payload)`` until the motion ends, ``duration_s`` passes or
        ``stop`` is set; paced in real time unless ``realtime`` is False. Returns packets sent.

        The clock starts with the first packet made (making it can take a while: the motion's
        signals, compiled kernels), so the suit starts at its rate as hardware does, without a
        burst of the packets it would have sent meanwhile."""
        t0 = None
        n = 0
        serve = getattr(send, "wait", None)  # a sender that answers requests while it waits
        for pkt in self.packets(transport, fd=fd, duration_s=duration_s):
            if stop is not None and stop.is_set():
                break
            if t0 is None:
                t0 = time.monotonic() - pkt.send_time
            if realtime:
                wait = t0 + pkt.send_time - time.monotonic()
                if wait > 0.0005:
                    if serve is not None:
                        if serve(wait, stop):
                            break
                    elif stop is not None:
                        if stop.wait(wait):
                            break
                    else:
                        time.sleep(wait)
            send(pkt.payload)
            n += 1
        return n

    def start_udp(self, host: str, port: int, **run_kwargs) -> SuitRunner:
        """Run over UDP to ``host:port`` in a daemon thread (real time); returns its handle."""
        return SuitRunner(self, UdpSender(host, port), transport="udp", **run_kwargs)

    def start_can(self, bus, *, fd: bool = False, **run_kwargs) -> SuitRunner:
        """Run on an open python-can ``bus`` in a daemon thread."""
        return SuitRunner(self, CanSender(bus), transport="can", fd=fd, **run_kwargs)


async def start_suit_udp(
    host: str, port: int, params: SuitParams = SuitParams(), motion: str | Path = DEMO_MOTION
) -> SuitRunner:
    """From a running asyncio loop (a FastAPI lifespan): build the suit off the loop (it takes
    ~0.5 s) and start it sending to ``host:port`` in its daemon thread, in real time.
    Stop it with ``runner.stop()`` (blocking up to its timeout; a few ms in practice)."""
    loop = asyncio.get_running_loop()
    suit = await loop.run_in_executor(None, VirtualSuit.from_bvh, motion, params)
    return suit.start_udp(host, port)
