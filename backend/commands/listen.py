"""``imucap listen``: a diagnostics tool for the protocol, like candump: per node rate, loss,
last values and errors; ``--json`` prints one JSON summary at the end."""

from __future__ import annotations

import argparse
import asyncio
import json
import sys
import time
from pathlib import Path

from backend.commands.errors import CliError
from backend.commands.options import add_can_bus_options, add_seconds_option


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "listen",
        help="receive imucap UDP datagrams or CAN frames and print per-node statistics",
        description="Listen for the imucap protocol and print per node the rate, loss, last values and errors.",
    )
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--udp", metavar="PORT", type=int, help="UDP port to listen on")
    src.add_argument("--can", metavar="INTERFACE[:CHANNEL]", help="python-can interface and channel")
    p.add_argument("--host", default="0.0.0.0", help="UDP address to bind (default 0.0.0.0)")
    add_can_bus_options(p)
    p.add_argument("--fd", action="store_true", help="open the CAN bus in FD mode")
    add_seconds_option(p)
    p.add_argument("--json", action="store_true", help="print one JSON summary at the end instead of tables")
    p.add_argument(
        "--record",
        type=Path,
        metavar="FILE.imuraw",
        default=None,
        help="also record every packet as received (imucap raw file, re-playable)",
    )
    p.set_defaults(func=run)


def format_table(snap: dict) -> str:
    """The per-node table printed every second."""
    lines = [
        f"{'gw':>4} {'node':>4} {'segment':<12} {'Hz':>7} {'loss%':>6} {'dup':>4} {'late':>4} {'sat':>5} "
        f"{'gyr rad/s':>22} {'acc m/s^2':>22} {'mag uT':>22}"
    ]
    for n in snap["nodes"]:
        v = lambda a: " ".join(f"{x:6.2f}" for x in a)  # noqa: E731
        lines.append(
            f"{n['gateway_id']:>4} {n['node']:>4} {str(n['segment'] or '-'):<12} {n['rate_hz']:>7.1f} "
            f"{100 * n['loss']:>6.2f} {n['duplicates']:>4} {n['late']:>4} {n['saturated']:>5} "
            f"{v(n['last_gyr']):>22} {v(n['last_acc']):>22} {v(n['last_mag']):>22}"
        )
    bad = ", ".join(f"{k} {v}" for k, v in snap["bad_by_reason"].items()) or "none"
    lines.append(f"packets {snap['packets']}  samples {snap['samples']}  lost {snap['lost']}  bad: {bad}")
    return "\n".join(lines)


async def _listen(args) -> dict:
    from backend.ingest import CanSource, Ingest, UdpSource, parse_can_spec
    from backend.ingest.can_source import parse_can_options

    ingest = Ingest()
    writer = None
    if args.record is not None:
        from backend.ingest import RawWriter

        writer = RawWriter(args.record)
        ingest.add_raw_listener(writer)
    if args.udp is not None:
        source = UdpSource(ingest, args.host, args.udp)
    else:
        iface, channel = parse_can_spec(args.can)
        source = CanSource(
            ingest,
            iface,
            channel,
            bitrate=None if iface == "virtual" else args.bitrate,
            fd=args.fd,
            bus_options=parse_can_options(args.can_option),
        )
    await source.start()
    t_end = None if args.seconds is None else time.monotonic() + args.seconds
    try:
        while t_end is None or time.monotonic() < t_end:
            await asyncio.sleep(1.0 if t_end is None else max(0.0, min(1.0, t_end - time.monotonic())))
            if not args.json:
                print(format_table(ingest.stats.snapshot()), end="\n\n", flush=True)
            if writer is not None:
                writer.flush()
    finally:
        await source.stop()
        if writer is not None:
            writer.close()
    return ingest.stats.snapshot()


def run(args: argparse.Namespace) -> int:
    if args.seconds is not None and args.seconds <= 0:
        raise CliError("--seconds must be positive")
    if args.record is not None and not args.record.parent.is_dir():
        raise CliError(f"folder of --record {args.record.parent} does not exist")
    try:
        snap = asyncio.run(_listen(args))
    except (OSError, ValueError) as exc:
        raise CliError(str(exc)) from None
    except Exception as exc:  # python-can interface errors
        if type(exc).__module__.startswith("can"):
            raise CliError(f"CAN: {exc}") from None
        raise
    if args.json:
        json.dump(snap, sys.stdout, indent=1)
        print()
    return 0
