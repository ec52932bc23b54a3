"""Fuzz the running ingest with a million random and mutated packets (``docs/reliability.md``).

    python benchmarks/fuzz_ingest.py [--count 1000000] [--udp] [--seed 1]

A mix of UDP datagrams (random bytes; a suit's valid datagrams with bytes set, cut or
extended, half of them with the CRC made right again and moved to a random other gateway
id) and CAN frames (random ids, lengths and flags, on a second bus), with a virtual suit's
valid traffic interleaved (one valid datagram and one valid classic CAN sample after every
``--every`` hostile packets). Prints the counts by reason, the time taken, whether every
valid sample arrived, and how many gateways the hostile traffic made the ingest create.

By default packets are fed to ``Ingest`` directly (the ingest's own cost); ``--udp`` sends
the datagrams over 127.0.0.1 to a running ``UdpSource`` instead (CAN frames still direct).
Not a test: nothing is asserted; the exit status is 1 if an exception escaped or valid
traffic went missing.
"""

from __future__ import annotations

import argparse
import asyncio
import logging
import resource
import socket
import sys
import time
import zlib

import numpy as np

from backend.ingest import Ingest, UdpSource
from backend.protocol import can_codec
from backend.protocol.layout import DecodeError
from backend.suit.virtual_suit import SuitParams, VirtualSuit


def hostile_datagram(rng: np.random.Generator, valid: list[bytes], n_gateways: int) -> bytes:
    r = rng.random()
    if r < 0.4:
        return rng.bytes(int(rng.integers(0, 1600)))
    b = bytearray(valid[int(rng.integers(len(valid)))])
    for _ in range(int(rng.integers(1, 7))):  # XOR: always a change, never a replay of the suit's
        b[int(rng.integers(len(b)))] ^= int(rng.integers(1, 256))
    r = rng.random()
    if r < 0.25:
        b = b[: int(rng.integers(0, len(b) + 1))]
    elif r < 0.4:
        b += rng.bytes(int(rng.integers(1, 64)))
    if len(b) >= 28 and rng.random() < 0.5:
        b[6:8] = int(rng.integers(2, 2 + n_gateways)).to_bytes(2, "little")  # not the suit's gateway 1
        body = bytes(b[:-4])
        b = bytearray(body + zlib.crc32(body).to_bytes(4, "little"))
    return bytes(b)


def hostile_frame(rng: np.random.Generator) -> tuple[int, bytes, dict]:
    arb = int(rng.integers(-5, 0x900)) if rng.random() < 0.9 else int(rng.integers(0, 1 << 29))
    data = rng.bytes(int(rng.choice([0, 1, 5, 7, 8, 8, 8, 12, 24, 24, 32, 64])))
    return (
        arb,
        data,
        {
            "is_fd": bool(rng.random() < 0.3),
            "is_extended_id": bool(rng.random() < 0.05),
            "is_remote_frame": bool(rng.random() < 0.05),
            "is_error_frame": bool(rng.random() < 0.02),
        },
    )


def valid_traffic(n_ticks: int, seed: int):
    """A suit's datagrams (gateway 1) and classic CAN frames (bus 256) for ``n_ticks`` ticks."""
    suit = VirtualSuit.from_bvh(params=SuitParams(rate_hz=100, loop=True, jitter_s=0.0, seed=seed))
    udp = [p.payload for p in suit.packets("udp", duration_s=n_ticks / 100)]
    suit2 = VirtualSuit.from_bvh(params=SuitParams(rate_hz=100, loop=True, jitter_s=0.0, seed=seed + 1))
    frames = [p.payload for p in suit2.packets("can", duration_s=n_ticks / 100)]
    return udp, frames, suit.n_nodes


def reference_counts(udp: list[bytes], frames) -> dict:
    """Samples per (gateway, node) when the valid traffic comes alone."""
    ref = Ingest()
    for i, d in enumerate(udp):
        ref.feed_datagram(d, 1000.0 + i * 1e-3)
    for f in frames:
        ref.feed_can(f.arbitration_id, f.data, recv_time=1000.0, is_fd=f.is_fd)
    ref.flush(force=True)
    return {k: s.received for k, s in ref.stats.nodes.items()}


async def _udp_run(ingest: Ingest, datagrams) -> float:
    src = UdpSource(ingest, "127.0.0.1", 0, rcvbuf_bytes=32 * 1024 * 1024)
    await src.start()
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    tx.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 4 * 1024 * 1024)
    p0 = ingest.stats.packets  # the CAN frames already fed
    t0 = time.perf_counter()
    for i, d in enumerate(datagrams):
        tx.sendto(d, src.address)
        if i % 200 == 199:  # let the loop read, so the socket buffer never overflows
            await asyncio.sleep(0)
            while ingest.stats.packets - p0 < i - 2000:
                await asyncio.sleep(0.001)
    deadline = time.monotonic() + 10
    while ingest.stats.packets - p0 < len(datagrams) and time.monotonic() < deadline:
        await asyncio.sleep(0.01)
    dt = time.perf_counter() - t0
    tx.close()
    await src.stop()
    return dt


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--count", type=int, default=1_000_000, help="hostile packets (default 1e6)")
    ap.add_argument("--can-share", type=float, default=0.3, help="fraction of them that are CAN frames")
    ap.add_argument("--every", type=int, default=50, help="one valid datagram + CAN sample per this many")
    ap.add_argument("--udp", action="store_true", help="send the datagrams over loopback UDP")
    ap.add_argument(
        "--gateways",
        type=int,
        default=16,
        help="distinct gateway ids of the well-formed hostile datagrams (default 16; up to 65534)",
    )
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args(argv)

    logging.getLogger("imucap.ingest").setLevel(logging.ERROR)  # rate-limited warnings: not timed here
    rng = np.random.default_rng(args.seed)
    n_valid = args.count // args.every + 1
    print(f"building {n_valid} ticks of valid traffic ...", flush=True)
    udp_valid, can_valid, n_nodes = valid_traffic(n_valid, args.seed)
    can_per_slot = max(1, len(can_valid) // n_valid)

    print(f"generating {args.count} hostile packets ...", flush=True)
    t0 = time.perf_counter()
    plan = []  # ("u", bytes) or ("c", (arb, data, flags, bus))
    vi = ci = 0
    for i in range(args.count):
        if rng.random() < args.can_share:
            arb, data, flags = hostile_frame(rng)
            try:  # frames that break the protocol go on the suit's bus, the others on a second bus:
                can_codec.decode_frame(
                    arb,
                    data,
                    is_extended_id=flags["is_extended_id"],
                    is_remote_frame=flags["is_remote_frame"],
                    is_error_frame=flags["is_error_frame"],
                )
                bus = 257  # a well-formed frame would be a legitimate sample on the suit's bus
            except DecodeError:
                bus = 256
            plan.append(("c", (arb, data, flags, bus)))
        else:
            plan.append(("u", hostile_datagram(rng, udp_valid[:50], args.gateways)))
        if i % args.every == args.every - 1:
            if vi < len(udp_valid):
                plan.append(("u", udp_valid[vi]))
                vi += 1
            for f in can_valid[ci : ci + can_per_slot]:
                plan.append(("c", (f.arbitration_id, f.data, {"is_fd": f.is_fd}, 256)))
            ci = min(len(can_valid), ci + can_per_slot)
    print(f"  {time.perf_counter() - t0:.1f} s", flush=True)
    expected = reference_counts(udp_valid[:vi], can_valid[:ci])

    ingest = Ingest()
    escaped = 0
    t0 = time.perf_counter()
    t_udp = None
    now = 1000.0
    for kind, item in plan:
        try:
            if kind == "c":
                arb, data, flags, bus = item
                ingest.feed_can(arb, data, recv_time=now, gateway_id=bus, **flags)
            elif not args.udp:
                ingest.feed_datagram(item, now)
                now += 1e-4
        except Exception:  # noqa: BLE001 - counted: the point of the benchmark
            escaped += 1
    if args.udp:
        t_udp = asyncio.run(_udp_run(ingest, [item for kind, item in plan if kind == "u"]))
    ingest.flush(time.time() + 1e6 if args.udp else now + 1, force=True)
    dt = time.perf_counter() - t0

    st = ingest.stats
    n_packets = len(plan)
    print(
        f"\n{n_packets} packets ({args.count} hostile, {vi} valid datagrams, {ci} valid CAN frames) "
        f"in {dt:.1f} s: {n_packets / dt:,.0f} packets/s"
        + (f" (UDP part over loopback: {t_udp:.1f} s)" if t_udp else "")
    )
    print(f"exceptions escaped: {escaped}   listener errors: {st.listener_errors}")
    print(f"packets counted by ingest: {st.packets}   bad: {st.bad_total}")
    print("bad packets by reason:")
    for reason, n in sorted(st.bad.items(), key=lambda kv: -kv[1]):
        print(f"  {reason:<14} {n:>9}")
    print(f"incomplete classic CAN samples: {st.incomplete}   gateway restarts: {st.gateway_restarts}")
    gateways = len(ingest._gateways)
    print(
        f"gateways created: {gateways} (the suit's 1 and CAN bus 256; the rest by well-formed hostile datagrams)"
    )
    print(f"max RSS {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e3:.0f} MB")
    ok = escaped == 0
    got = {k: s.received for k, s in st.nodes.items() if k in expected}
    missing = {k: (expected[k], got.get(k, 0)) for k in expected if got.get(k, 0) != expected[k]}
    ok &= not missing
    for gw in (1, 256):
        n = sum(v for (g, _), v in expected.items() if g == gw)
        m = sum(got.get(k, 0) for k in expected if k[0] == gw)
        print(f"valid traffic on gateway {gw}: {m} of {n} samples arrived")
    print("valid traffic complete" if not missing else f"valid traffic INCOMPLETE: {missing}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
