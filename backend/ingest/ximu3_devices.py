"""x-IMU3 devices as the nodes of one gateway: their messages become imucap protocol datagrams.

:class:`Ximu3Gateway` is the loop-side half of :mod:`backend.ingest.ximu3_source`: it takes the
fields of x-IMU3 data messages (never the ``ximu3`` package's objects, so a test or a replay
can hand it the same fields) and feeds the :class:`~backend.ingest.hub.Ingest` hub the
datagrams a gateway of imucap's protocol would have sent (``docs/protocol.md``): a hello with
every device's node, segment and rate (on a new device, a renamed one, and every second),
samples, and status records with the battery and temperature. The hub times, counts, records
and fans them out as it does a suit's, so recording, playback, calibration and exports work
unchanged, and the raw file keeps what the hub saw.

Units (:mod:`backend.protocol.ximu3_units`, the importer's table): gyroscope deg/s -> rad/s,
accelerometer g -> m/s^2 (x 9.80665), magnetometer a.u. -> uT (x 50), battery V and %,
temperature degC. Full scales: the x-IMU3's own, 2000 deg/s and 16 g.

Clocks: each device stamps its messages with its own clock (``timestamp``, microseconds since
it powered up). A sample's counter is ``round((timestamp - first timestamp) * rate)``; the rate
is the device's inertial message rate, measured from its first :data:`RATE_SAMPLES` samples
(the median step, rounded to a whole Hz). A device's samples are stamped with the host's
receive time of the newest one (microseconds since the source started: the gateway clock is the
host's), or earlier where an older one arrived with less delay; so the hub's clock-offset
estimate (a minimum filter, :mod:`backend.ingest.timing`) aligns each device's clock to the
host's receive time with the least-delayed messages. The devices of one drain share datagrams
where their stamps are within :data:`STAMP_GROUP_S` (the datagram takes the latest), which costs
a device's offset at most that much. A timestamp that goes back by more than :data:`RESTART_S`
is a device restart: its counters start over (flagged ``RESET``).

Segments: the device name decides (:func:`fusion.skeleton.sensor_names.segment_from_name`:
"Left Upper Leg" -> ``thigh_l``, "Pelvis" -> ``pelvis``); a name that says none, or a segment
another device already has, leaves the node unassigned (its samples still flow).

Quaternions (the device's own fusion, in its own earth frame) are kept for the status report
only: protocol v1 carries no orientation, and imucap fuses the inertial and magnetometer data
itself. Bad values (not finite) are counted per reason and dropped.
"""

from __future__ import annotations

import math
import time
from collections import Counter
from dataclasses import dataclass, field

import numpy as np

from backend.ingest.hub import Ingest
from backend.protocol.layout import MAX_NODE_ID, UDP_MAX_SAMPLES, NodeConfig, Status
from backend.protocol.si_records import hold_mag, sample_records, status_record
from backend.protocol.udp_codec import encode_hello, encode_samples, encode_status
from backend.protocol.ximu3_units import inertial_to_si, magnetometer_to_si
from fusion.sensor import MAG_UT_PER_LSB
from fusion.skeleton.sensor_names import segment_from_name

__all__ = ["GATEWAY_ID", "RATE_SAMPLES", "RESTART_S", "DeviceState", "Ximu3Gateway"]

#: the gateway id of the x-IMU3 "suit" (one actor); outside the UDP gateways' usual ids and CAN's 256
GATEWAY_ID = 300
#: inertial samples whose median step sets a device's rate
RATE_SAMPLES = 16
#: a timestamp this far behind the last one is a device restart, s
RESTART_S = 0.5
SAMPLES_PER_DATAGRAM = 32
#: chunks of devices whose datagram stamps are this close share a datagram, s
STAMP_GROUP_S = 0.001
#: a device quaternion whose norm is further than this from 1 is counted (``bad_quaternion``), not kept
QUATERNION_NORM_TOLERANCE = 0.05
#: the x-IMU3's full scales (its gyroscope and accelerometer)
GYR_RANGE_DPS, ACC_RANGE_G = 2000, 16


@dataclass
class DeviceState:
    """One x-IMU3: who it is, its node, its clock and what it said last (times host s)."""

    key: str
    node: int
    name: str = ""
    serial: str = ""
    address: str = ""
    segment: str | None = None
    cfg: NodeConfig | None = None
    state: str = "connecting"  # connecting, connected, silent, failed
    t0_us: int | None = None
    last_t_us: int | None = None
    last_u: int = -1
    pending: list = field(default_factory=list)  # (t_us, recv, gyr dps (3), acc g (3))
    mag_t_us: list = field(default_factory=list)
    mag_ut: list = field(default_factory=list)
    held_mag: tuple | None = None  # (t_us, uT (3)) the reading last sent
    quaternion: tuple | None = None  # wxyz, the device's own fusion
    battery_percent: float | None = None
    battery_v: float | None = None
    charging: float | None = None
    temperature_c: float | None = None
    status_due: float | None = None  # receive time of a battery/temperature not sent yet
    messages: int = 0
    messages_per_s: float = 0.0
    last_recv: float | None = None
    receive_errors: int = 0
    last_error: str = ""
    count_at_tick: int = 0

    def as_dict(self, now: float) -> dict:
        age = None if self.last_recv is None else round(now - self.last_recv, 3)
        return {
            "key": self.key,
            "name": self.name,
            "serial": self.serial,
            "address": self.address,
            "node": self.node,
            "segment": self.segment,
            "rate_hz": None if self.cfg is None else self.cfg.rate_hz,
            "state": self.state,
            "messages": self.messages,
            "messages_per_s": round(self.messages_per_s, 1),
            "last_message_age_s": age,
            "battery_percent": self.battery_percent,
            "battery_v": self.battery_v,
            "charging_status": self.charging,
            "temperature_c": self.temperature_c,
            "quaternion_wxyz": None if self.quaternion is None else list(self.quaternion),
            "receive_errors": self.receive_errors,
            "last_error": self.last_error,
        }


def _finite(values) -> bool:
    return all(math.isfinite(v) for v in values)


class Ximu3Gateway:
    """The x-IMU3 devices of one source as the nodes of gateway ``gateway_id``, fed into ``ingest``.

    Not thread-safe: call it on the thread that feeds the hub (the asyncio loop).
    ``epoch`` (host s) is the gateway clock's zero (default: now).
    """

    def __init__(self, ingest: Ingest, gateway_id: int = GATEWAY_ID, epoch: float | None = None):
        self.ingest = ingest
        self.gateway_id = gateway_id
        self.epoch = time.time() if epoch is None else epoch
        self.devices: dict[str, DeviceState] = {}
        self.errors: Counter = Counter()
        self._seq = 0
        self._last_tick: float | None = None

    # ---- devices ---------------------------------------------------------------------------
    def add_device(self, key: str, name: str = "", serial: str = "", address: str = "") -> DeviceState | None:
        """The device ``key`` (its node is the next free id); None, counted, beyond 64 devices."""
        dev = self.devices.get(key)
        if dev is not None:
            return dev
        if len(self.devices) > MAX_NODE_ID:
            self.errors["too_many_devices"] += 1
            return None
        dev = self.devices[key] = DeviceState(key, len(self.devices), address=address)
        self.rename(key, name, serial)
        return dev

    def rename(self, key: str, name: str, serial: str = "") -> None:
        """The device's name (a ping response, an announcement) decides its segment."""
        dev = self.devices[key]
        dev.name, dev.serial = name or dev.name, serial or dev.serial
        seg = segment_from_name(dev.name) if dev.name else None
        if seg is not None and any(d.segment == seg for d in self.devices.values() if d is not dev):
            self.errors["duplicate_segment"] += 1
            dev.last_error = f"another device is on {seg}; rename one of them"
            seg = None
        if seg != dev.segment:
            dev.segment = seg
            if dev.cfg is not None:
                dev.cfg = NodeConfig(
                    dev.node, seg, dev.cfg.rate_hz, GYR_RANGE_DPS, ACC_RANGE_G, MAG_UT_PER_LSB
                )
                self.hello()

    # ---- messages --------------------------------------------------------------------------
    def feed(self, items) -> None:
        """Messages as ``(device key, kind, host receive time s, fields)``, in arrival order.

        Kinds and fields (the ``ximu3`` message attributes, in the device's units):
        ``inertial``: timestamp us, gyroscope x/y/z deg/s, accelerometer x/y/z g;
        ``magnetometer``: timestamp, x/y/z a.u.; ``quaternion``: timestamp, w/x/y/z;
        ``battery``: timestamp, percentage, voltage V, charging status;
        ``temperature``: timestamp, degC; ``receive_error``: the error's text.
        """
        touched: dict[str, DeviceState] = {}
        for key, kind, recv, fields in items:
            dev = self.devices.get(key)
            if dev is None:
                self.errors["unknown_device"] += 1
                continue
            dev.messages += 1
            dev.last_recv = recv
            if dev.state != "connected":
                dev.state = "connected"
            if kind == "receive_error":
                dev.receive_errors += 1
                dev.last_error = str(fields[0])
                self.errors["receive_error"] += 1
                continue
            if not _finite(fields):
                self.errors["not_finite"] += 1
                continue
            if kind == "inertial":
                dev.pending.append((int(fields[0]), recv, fields[1:4], fields[4:7]))
                touched[key] = dev
            elif kind == "magnetometer":
                dev.mag_t_us.append(int(fields[0]))
                dev.mag_ut.append(magnetometer_to_si(fields[1:4]))
            elif kind == "quaternion":
                if abs(math.hypot(*fields[1:5]) - 1.0) > QUATERNION_NORM_TOLERANCE:
                    self.errors["bad_quaternion"] += 1
                else:
                    dev.quaternion = tuple(round(float(v), 6) for v in fields[1:5])
            elif kind in ("battery", "temperature"):
                if kind == "battery":
                    dev.battery_percent, dev.battery_v, dev.charging = map(float, fields[1:4])
                else:
                    dev.temperature_c = float(fields[1])
                dev.status_due = recv
                touched[key] = dev
            else:
                self.errors["unknown_message"] += 1
        self._send_samples([c for dev in touched.values() if dev.pending for c in self._samples(dev)])
        for dev in touched.values():
            if dev.status_due is not None and dev.cfg is not None:  # after its samples: it has a config
                self._status(dev, dev.status_due)
                dev.status_due = None

    def _send(self, data: bytes, recv: float) -> None:
        self._seq = (self._seq + 1) & 0xFFFFFFFF
        self.ingest.feed_datagram(data, recv_time=recv, source="ximu3")

    def _gateway_us(self, recv: float) -> int:
        return max(0, int(round((recv - self.epoch) * 1e6)))

    def hello(self, now: float | None = None) -> None:
        """Announce every configured device (node, segment, rate, full scales)."""
        configs = [d.cfg for d in self.devices.values() if d.cfg is not None]
        if configs:
            now = time.time() if now is None else now
            self._send(encode_hello(self.gateway_id, self._seq, self._gateway_us(now), configs), now)

    def _status(self, dev: DeviceState, recv: float) -> None:
        st = status_record(dev.node, max(dev.last_u, 0), dev.battery_v, dev.temperature_c)
        self._send(encode_status(self.gateway_id, self._seq, self._gateway_us(recv), st), recv)

    def _configure(self, dev: DeviceState) -> bool:
        """Measure the device's rate from its first samples; True once it has a config."""
        if dev.cfg is not None:
            return True
        if len(dev.pending) < RATE_SAMPLES:
            return False
        steps = np.diff([p[0] for p in dev.pending])
        steps = steps[steps > 0]
        rate = int(round(1e6 / float(np.median(steps)))) if len(steps) else 0
        if not 1 <= rate <= 8000:
            self.errors["bad_rate"] += 1
            dev.last_error = f"timestamps give a rate of {rate} Hz, outside 1..8000 Hz"
            dev.pending.clear()
            return False
        dev.cfg = NodeConfig(dev.node, dev.segment, rate, GYR_RANGE_DPS, ACC_RANGE_G, MAG_UT_PER_LSB)
        self.hello(dev.pending[0][1])
        return True

    def _send_samples(self, chunks: list[dict]) -> None:
        """The devices' samples of one drain: converted in one go (all devices have the same full
        scales) and sent in few datagrams, as a suit's gateway sends its nodes together (the hub's
        cost is per datagram: ten devices at 400 Hz cost a third of the core per-device datagrams
        cost, ``benchmarks/ximu3_feed.py``). A datagram is stamped with the latest of its chunks'
        stamps, so it is no earlier than any of its samples; chunks whose stamps differ by more
        than :data:`STAMP_GROUP_S` go in separate datagrams, so a device's clock offset is
        measured at most that much late."""
        if not chunks:
            return
        chunks = sorted(chunks, key=lambda c: c["stamp"])  # stable: a device's chunks keep their order
        cat = {
            k: np.concatenate([c[k] for c in chunks])
            for k in ("node", "u", "gyr", "acc", "mag", "fresh", "flags")
        }
        gyr, acc = inertial_to_si(cat["gyr"], cat["acc"])
        cfg = self.devices[chunks[0]["key"]].cfg
        rec, clipped = sample_records(
            cfg, cat["u"], gyr, acc, cat["mag"], cat["fresh"], cat["flags"], node=cat["node"]
        )
        if clipped:
            self.errors["clipped"] += clipped
        group, begin, end = 0, 0, 0  # the datagram being filled: its first chunk, its records
        for i, c in enumerate(chunks):
            end += len(c["u"])
            nxt = chunks[i + 1] if i + 1 < len(chunks) else None
            if (
                nxt is None
                or nxt["stamp"] - chunks[group]["stamp"] > STAMP_GROUP_S
                or end - begin + len(nxt["u"]) > UDP_MAX_SAMPLES
            ):
                recv = max(x["recv"] for x in chunks[group : i + 1])
                stamp_us = self._gateway_us(c["stamp"])  # sorted: the group's latest
                self._send(encode_samples(self.gateway_id, self._seq, stamp_us, rec[begin:end]), recv)
                group, begin = i + 1, end

    def _samples(self, dev: DeviceState) -> list[dict]:
        """The device's pending samples on its counters (device units; the magnetometer held in
        uT), in chunks of at most :data:`SAMPLES_PER_DATAGRAM`, each with the datagram stamp it
        allows and its latest receive time (host s)."""
        if not self._configure(dev):
            return []
        pending, dev.pending = dev.pending, []
        t_us = np.array([p[0] for p in pending], np.int64)
        recv = np.array([p[1] for p in pending], float)
        n = len(t_us)
        flags, t0, keep = np.zeros(n, np.int64), np.empty(n, np.int64), np.zeros(n, bool)
        u = np.empty(n, np.int64)
        rate = dev.cfg.rate_hz
        for k, tk in enumerate(t_us.tolist()):
            if dev.t0_us is None:
                dev.t0_us = tk
            elif tk < dev.last_t_us - RESTART_S * 1e6:  # a restart puts the device's clock back
                flags[k] = int(Status.RESET)
                self.errors["device_restart"] += 1
                dev.t0_us, dev.last_t_us, dev.last_u, dev.held_mag = tk, tk, -1, None
                dev.mag_t_us, dev.mag_ut = [], []
            dev.last_t_us = tk if dev.last_t_us is None else max(dev.last_t_us, tk)
            t0[k] = dev.t0_us
            u[k] = round((tk - dev.t0_us) * 1e-6 * rate)  # = counters(t, rate) for one sample
            keep[k] = u[k] > dev.last_u  # a repeated or late sample (same or earlier counter) is dropped
            dev.last_u = max(dev.last_u, int(u[k]))
        if not keep.all():
            self.errors["not_increasing"] += int((~keep).sum())
            if not keep.any():
                return []
            pending = [p for p, k in zip(pending, keep) if k]
            u, recv, flags, t_us, t0 = u[keep], recv[keep], flags[keep], t_us[keep], t0[keep]
        mag, fresh = self._held_mag(dev, t_us - t0)
        # the stamp: the receive time the newest sample has at the least delay any sample shows
        # (each sample's receive time bounds when it was taken)
        late = recv - (t_us - t0) * 1e-6
        gyr = np.array([p[2] for p in pending], float)
        acc = np.array([p[3] for p in pending], float)
        mag = np.zeros((len(u), 3)) if mag is None else mag
        fresh = np.zeros(len(u), bool) if fresh is None else fresh
        chunks = []
        for a in range(0, len(u), SAMPLES_PER_DATAGRAM):
            b = min(a + SAMPLES_PER_DATAGRAM, len(u))
            chunks.append(
                {
                    "key": dev.key,
                    "node": np.full(b - a, dev.node, np.int64),
                    "u": u[a:b],
                    "flags": flags[a:b],
                    "gyr": gyr[a:b],
                    "acc": acc[a:b],
                    "mag": mag[a:b],
                    "fresh": fresh[a:b],
                    "stamp": (t_us[b - 1] - t0[b - 1]) * 1e-6 + float(late[a:b].min()),
                    "recv": float(recv[b - 1]),
                }
            )
        return chunks

    def _held_mag(self, dev: DeviceState, dt_us: np.ndarray) -> tuple[np.ndarray | None, np.ndarray | None]:
        """The magnetometer reading each sample carries (uT) and where it is fresh; the readings
        after the last sample wait for the next ones. ``dt_us``: the samples' times from t0."""
        held = [dev.held_mag] if dev.held_mag is not None else []
        if not held and not dev.mag_t_us:
            return None, None
        tm = np.array([h[0] for h in held] + [t - dev.t0_us for t in dev.mag_t_us], float)
        mm = np.array([h[1] for h in held] + dev.mag_ut, float).reshape(-1, 3)
        mag, _, fresh = hold_mag(dt_us, tm, mm, used=0 if held else -1)
        j = int(np.searchsorted(tm, dt_us[-1] + 1e-9, side="right")) - 1
        if j >= 0:
            dev.held_mag = (tm[j], mm[j])
            dev.mag_t_us = [int(t) + dev.t0_us for t in tm[j + 1 :]]
            dev.mag_ut = list(mm[j + 1 :])
        return mag, fresh

    # ---- bookkeeping -----------------------------------------------------------------------
    def tick(self, now: float, silent_s: float) -> list[DeviceState]:
        """Once a second: messages per second, the hello; returns the devices to connect again:
        silent for ``silent_s`` (marked ``silent``), failed, or never heard since connecting."""
        dt = None if self._last_tick is None else now - self._last_tick
        self._last_tick = now
        silent = []
        for dev in self.devices.values():
            if dt:
                dev.messages_per_s = (dev.messages - dev.count_at_tick) / dt
            dev.count_at_tick = dev.messages
            quiet = dev.last_recv is None or now - dev.last_recv > silent_s
            if dev.state == "connected" and quiet:
                dev.state = "silent"
                self.errors["silent"] += 1
            if dev.state in ("silent", "failed") or (dev.state == "connecting" and not dev.messages):
                silent.append(dev)  # the source connects these again
        self.hello(now)
        return silent

    def status(self, now: float | None = None) -> list[dict]:
        now = time.time() if now is None else now
        return [d.as_dict(now) for d in self.devices.values()]
