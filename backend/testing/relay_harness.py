"""virtual suit -> FaultRelay -> UdpSource -> Ingest, all on 127.0.0.1, bounded in time.

Used by the fault-injection tests and ``benchmarks/fault_fusion.py``.
"""

from __future__ import annotations

import asyncio
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from backend.ingest import Ingest, IngestParams, TimingParams, UdpSource
from backend.suit.senders import UdpSender
from backend.suit.virtual_suit import DEMO_MOTION, VirtualSuit
from backend.testing.fault_relay import FaultParams, FaultRelay

#: a longer jitter buffer than the default (50 ms), so a loaded CI machine's scheduling never
#: turns a 3 ms reordering into a loss: the faults' counting is what is measured, not the buffer
LONG_JITTER_BUFFER = IngestParams(timing=TimingParams(jitter_buffer_s=0.05))


def demo_suit_motion(seed: int = 2):
    """The shipped demo walk (``DEMO_MOTION``) as a looping 100-Hz suit motion
    (:func:`fusion.simulation.motion_imu.suit_motion`, its noise seeded by ``seed``)."""
    from fusion.simulation.bvh import parse_bvh
    from fusion.simulation.motion_imu import MotionImuParams, suit_motion

    return suit_motion(
        parse_bvh(DEMO_MOTION.read_text()),
        MotionImuParams(rate_hz=100, loop=True),
        rng=np.random.default_rng(seed),
    )


@dataclass
class RelayRun:
    """What one run produced: delivered batches with their arrival (monotonic) time."""

    ingest: Ingest
    relay: FaultRelay
    batches: list = field(default_factory=list)  # (time.monotonic(), SampleBatch)
    sent: int = 0
    wall_s: float = 0.0

    def per_node(self, n_nodes: int) -> dict[int, dict[str, np.ndarray]]:
        """Per node: counter, t, gyr, acc, mag, arrival (monotonic s), concatenated."""
        out = {}
        for n in range(n_nodes):
            parts = []
            for when, b in self.batches:
                s = b.select(b.node == n)
                if len(s):
                    parts.append((when, s))
            if not parts:
                continue
            out[n] = {
                k: np.concatenate([getattr(s, k) for _, s in parts])
                for k in ("counter", "t", "gyr", "acc", "mag")
            }
            out[n]["arrival"] = np.concatenate([np.full(len(s), w) for w, s in parts])
        return out


def _send_paced(suit: VirtualSuit, sender: UdpSender, duration_s: float, speed: float) -> int:
    """Send the suit's packets ``speed`` times faster than real time, answering the server's
    NACKs meanwhile; returns the count."""
    t0 = time.monotonic()
    n = 0
    for pkt in suit.packets("udp", duration_s=duration_s):
        wait = t0 + pkt.send_time / speed - time.monotonic()
        if wait > 0.0005:
            sender.wait(wait)
        sender(pkt.payload)
        n += 1
    sender.wait(0.05)  # the last requests
    return n


async def _run(suit, params, transform, duration_s, speed, ingest_params, settle_s, nack) -> RelayRun:
    ingest = Ingest(ingest_params)
    src = UdpSource(ingest, "127.0.0.1", 0, nack=nack)
    await src.start()
    relay = FaultRelay(src.address, params, transform=transform, record=True)
    await relay.start()
    run = RelayRun(ingest, relay)
    ingest.add_sample_listener(lambda b: run.batches.append((time.monotonic(), b)))
    sender = UdpSender(*relay.address)
    box = {}
    th = threading.Thread(target=lambda: box.setdefault("n", _send_paced(suit, sender, duration_s, speed)))
    t0 = time.monotonic()
    th.start()
    loop = asyncio.get_running_loop()
    await loop.run_in_executor(None, th.join)
    # until nothing more arrives (bounded)
    deadline = time.monotonic() + 5.0
    n0 = -1
    while ingest.stats.packets != n0 and time.monotonic() < deadline:
        n0 = ingest.stats.packets
        await asyncio.sleep(settle_s)
    await relay.stop()
    await src.stop()
    sender.close()
    run.sent = box.get("n", 0)
    run.wall_s = time.monotonic() - t0
    return run


def run_through_relay(
    suit: VirtualSuit,
    params: FaultParams = FaultParams(),
    *,
    transform=None,
    duration_s: float = 3.0,
    speed: float = 5.0,
    ingest_params: IngestParams = IngestParams(),
    settle_s: float = 0.1,
    nack: bool = True,
) -> RelayRun:
    """Play ``duration_s`` of the suit through a fault relay into a fresh ingest (``nack``: the
    ingest asks for lost datagrams again)."""
    return asyncio.run(_run(suit, params, transform, duration_s, speed, ingest_params, settle_s, nack))


def fuse_delivered(per_node: dict, n_nodes: int, rate_hz: float, method: str = "imucap") -> dict:
    """Stream every node's delivered samples through one ``OrientationFilter(n_nodes, method)``.

    Row ``r`` of the stream holds the ``r``-th delivered sample of each node (the filter's
    nodes are independent, so they need not share a tick); ``dt`` comes from the samples'
    timestamps (gaps included). A non-positive ``dt`` (a gateway restart puts the clock back)
    is replaced by one sample period. Nodes that ran out of samples are fed their last one
    and the outputs dropped. Returns ``{node: q_world_sensor (K_n, 4)}``.
    """
    from fusion import OrientationFilter

    nodes = sorted(per_node)
    if len(nodes) != n_nodes:
        raise ValueError(f"need samples from all {n_nodes} nodes, got {len(nodes)}")
    lengths = np.array([len(per_node[n]["t"]) for n in nodes])
    L = int(lengths.max())
    j = np.minimum(np.arange(L)[:, None], lengths[None] - 1)  # (L, N): sample of each node per row
    pad = {
        k: np.stack([per_node[n][k][j[:, i]] for i, n in enumerate(nodes)], axis=1)
        for k in ("gyr", "acc", "mag", "t")
    }
    dt = np.diff(pad["t"], axis=0, prepend=np.nan)
    dt = np.where(np.isfinite(dt) & (dt > 0) & (np.arange(L)[:, None] < lengths), dt, 1.0 / rate_hz)
    f = OrientationFilter(n_nodes, method)
    q = np.empty((L, n_nodes, 4))
    for r in range(L):
        q[r] = f.update(pad["gyr"][r], pad["acc"][r], pad["mag"][r], dt[r])
    return {n: q[: lengths[i], i] for i, n in enumerate(nodes)}


def orientation_rmse_deg(q_by_node: dict, per_node: dict, suit, warmup_s: float = 5.0) -> dict:
    """RMS total, heading and inclination error (deg) against the suit's truth, over the
    delivered samples after ``warmup_s``, all nodes pooled."""
    from fusion.evaluation.orientation_metrics import error_angles_deg

    truth = suit.truth()
    q_true = truth["q_world_sensor"]
    parts = [[], [], []]
    for n, q in q_by_node.items():
        k = per_node[n]["counter"] - int(suit.counter0[n])
        ok = (k >= warmup_s * suit.params.rate_hz) & (k < len(q_true))
        for p, e in zip(parts, error_angles_deg(q[ok], q_true[k[ok], n])):
            p.append(e)
    return {
        name: float(np.sqrt(np.mean(np.concatenate(p) ** 2)))
        for name, p in zip(("total", "heading", "inclination"), parts)
    }
