"""What x-IMU3 devices cost the server: messages through the live gateway into the ingest hub.

    python benchmarks/ximu3_feed.py [--seconds 10] [--devices 1 4 10] [--rate 400] [--udp]

Per number of devices: each sends inertial messages at ``--rate`` Hz and magnetometer messages at
a quarter of it, for ``--seconds`` of device time; the devices sample out of phase and their
messages arrive 1..6 ms late (in order per device). Without ``--udp`` the messages' fields go straight into
``Ximu3Gateway.feed`` in drains of ``--drain-ms`` (default the source's), so the table is the gateway's and
the hub's own cost: CPU ms per second of data and the share of one core. With ``--udp`` one played
device (``backend.testing.ximu3_device``) streams ASCII messages over 127.0.0.1 through the real
``ximu3`` package to a running ``Ximu3Source`` as fast as it can for ``--seconds``, and the table
says how many samples per second reached the hub. Prints tables; asserts nothing.
"""

from __future__ import annotations

import argparse
import asyncio
import time

import numpy as np

from backend.ingest import Ingest
from backend.ingest.ximu3_devices import Ximu3Gateway
from backend.ingest.ximu3_source import DRAIN_S, Ximu3Source, parse_ximu3_spec
from backend.testing.ximu3_device import Ximu3UdpDevice

NAMES = ["Pelvis", "Chest", "Head", "Left Upper Leg", "Right Upper Leg", "Left Lower Leg", "Right Lower Leg"]
NAMES += ["Left Foot", "Right Foot", "Left Upper Arm", "Right Upper Arm", "Left Forearm", "Right Forearm"]


def direct(devices: int, seconds: float, rate: int, drain_s: float) -> tuple[int, int, float, int]:
    ingest = Ingest()
    samples = [0]
    ingest.add_sample_listener(lambda b: samples.__setitem__(0, samples[0] + len(b)))
    gw = Ximu3Gateway(ingest, epoch=0.0)
    for d in range(devices):
        gw.add_device(str(d), NAMES[d % len(NAMES)])
    # devices sample out of phase with each other (their clocks started apart), and their
    # messages arrive 1..6 ms after they were taken, in order per device
    rng = np.random.default_rng(1)
    n = int(seconds * rate)
    items = []
    for d in range(devices):
        phase = rng.uniform(0, 1.0 / rate)
        arrived = 0.0
        for k in range(n):
            t_us = k * 1_000_000 // rate
            arrived = max(arrived, 100.0 + phase + t_us * 1e-6 + rng.uniform(0.001, 0.006))
            items.append((arrived, str(d), "inertial", (t_us, 1.0, -2.0, 3.0, 0.0, 0.0, 1.0)))
            if k % 4 == 0:
                items.append((arrived, str(d), "magnetometer", (t_us, 0.5, 0.1, -0.8)))
    items.sort(key=lambda i: i[0])
    drains = np.floor((np.array([i[0] for i in items]) - 100.0) / drain_s).astype(int)
    cuts = np.flatnonzero(np.diff(drains)) + 1
    cpu0 = time.process_time()
    for batch in np.split(np.arange(len(items)), cuts):  # what arrived within each drain
        gw.feed([(items[j][1], items[j][2], items[j][0], items[j][3]) for j in batch])
    cpu = time.process_time() - cpu0
    return len(items), samples[0], cpu, ingest.stats.packets


async def over_udp(seconds: float) -> tuple[int, float]:
    ingest = Ingest()
    samples = [0]
    ingest.add_sample_listener(lambda b: samples.__setitem__(0, samples[0] + len(b)))
    with Ximu3UdpDevice("Left Foot") as dev:
        src = Ximu3Source(ingest, [parse_ximu3_spec(f"udp://127.0.0.1:{dev.port}:0")])
        await src.start()
        while not dev.commanded.is_set():
            await asyncio.sleep(0.01)

        def stream():
            t_end, k = time.monotonic() + seconds, 0
            while time.monotonic() < t_end:
                dev.send(*(dev.inertial((k + j) * 2500, (1, 2, 3), (0, 0, 1)) for j in range(8)))
                k += 8

        t0 = time.monotonic()
        await asyncio.get_running_loop().run_in_executor(None, stream)
        await asyncio.sleep(0.5)
        wall = time.monotonic() - t0
        await src.stop()
    return samples[0], wall


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--devices", type=int, nargs="+", default=[1, 4, 10])
    ap.add_argument("--rate", type=int, default=400)
    ap.add_argument("--drain-ms", type=float, nargs="+", default=[DRAIN_S * 1000])
    ap.add_argument("--udp", action="store_true")
    a = ap.parse_args()
    if a.udp:
        n, wall = asyncio.run(over_udp(a.seconds))
        print("| played device over UDP, ASCII, as fast as it sends | samples reaching the hub | per s |")
        print("|---|---|---|")
        print(f"| {a.seconds:g} s | {n} | {n / wall:.0f} |")
        return
    print(
        f"| devices | drain, ms | messages ({a.seconds:g} s at {a.rate} Hz + mag) | samples | datagrams | "
        "CPU ms per s of data | share of a core |"
    )
    print("|---|---|---|---|---|---|---|")
    for d in a.devices:
        for ms in a.drain_ms:
            messages, samples, cpu, datagrams = direct(d, a.seconds, a.rate, ms / 1000)
            per_s = cpu / a.seconds
            print(
                f"| {d} | {ms:g} | {messages} | {samples} | {datagrams} | {1000 * per_s:.1f} | {100 * per_s:.1f} % |"
            )


if __name__ == "__main__":
    main()
