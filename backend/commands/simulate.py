"""``imucap simulate``: the virtual suit, sending captured motion as the hardware would."""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from backend.commands.errors import CliError
from backend.commands.evaluate import add_map_option, read_map
from backend.commands.options import add_can_bus_options, add_motion_option, add_seconds_option


def parse_host_port(spec: str) -> tuple[str, int]:
    """``HOST:PORT`` (``[::1]:PORT`` for IPv6) -> ``(host, port)``; ValueError if malformed."""
    host, sep, port = spec.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ValueError(f"expected HOST:PORT, e.g. 127.0.0.1:9870, got {spec!r}")
    return host.strip("[]"), int(port)


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "simulate",
        help="run the virtual suit: captured motion (BVH) sent as UDP datagrams or CAN frames",
        description=(
            "Play a BVH motion through a virtual suit of IMU nodes (MPU9250-like noise, bias drift, "
            "quantisation, saturation, random mounting) and send what the hardware would send, in "
            "real time. Without --motion, the CMU walk that ships with imucap."
        ),
    )
    add_motion_option(p)
    add_map_option(p)
    dest = p.add_mutually_exclusive_group(required=True)
    dest.add_argument("--udp", metavar="HOST:PORT", help="send UDP datagrams to HOST:PORT")
    dest.add_argument(
        "--can",
        metavar="INTERFACE[:CHANNEL]",
        help="send CAN frames through python-can, e.g. socketcan:can0, slcan:/dev/ttyACM0, virtual:x",
    )
    p.add_argument("--fd", action="store_true", help="CAN FD: one 24-byte frame per sample instead of three")
    add_can_bus_options(p)
    p.add_argument("--rate", type=int, default=100, help="node sample rate, Hz (default 100)")
    p.add_argument(
        "--hands", action="store_true", help="nodes on the fingers too (procedural if the BVH has none)"
    )
    p.add_argument("--loop", action="store_true", help="play the motion forever")
    p.add_argument(
        "--still",
        type=float,
        default=0.0,
        metavar="S",
        help="stand still in the N-pose for S seconds before the motion (every loop), for calibration",
    )
    p.add_argument("--loss", type=float, default=0.0, help="mean packet loss fraction, 0..1 (bursty)")
    p.add_argument("--jitter", type=float, default=0.002, help="mean WiFi delay jitter, s (default 0.002)")
    p.add_argument("--gateway-id", type=int, default=1, help="gateway id in the UDP header (default 1)")
    p.add_argument("--seed", type=int, default=None, help="random seed (mounting, noise, loss)")
    add_seconds_option(p)
    p.add_argument("--fast", action="store_true", help="do not pace in real time: send as fast as possible")
    p.add_argument(
        "--truth", type=Path, default=None, help="save true orientations/positions/mounting to OUT.npz"
    )
    p.add_argument(
        "--restart-at",
        type=float,
        default=None,
        metavar="S",
        help="fault: the gateway reboots S seconds after the start (sequence numbers and clock from zero)",
    )
    p.add_argument(
        "--clock-jump",
        type=parse_clock_jump,
        default=None,
        metavar="SECONDS@AT",
        help="fault: at AT seconds the gateway clock jumps by SECONDS, e.g. 300@5 or -2@4",
    )
    p.set_defaults(func=run)


def parse_clock_jump(spec: str) -> tuple[float, float]:
    """``SECONDS@AT`` (e.g. ``300@5``, ``-2@4``) -> ``(seconds, at_s)``; ArgumentTypeError if malformed."""
    jump, sep, at = spec.partition("@")
    try:
        out = (float(jump), float(at))
    except ValueError:
        out = None
    if not sep or out is None or not all(map(math.isfinite, out)) or out[1] < 0:
        raise argparse.ArgumentTypeError(
            f"expected SECONDS@AT with AT >= 0, e.g. 300@5 or -2@4, got {spec!r}"
        )
    return out


def run(args: argparse.Namespace) -> int:
    from backend.suit.senders import CanSender, UdpSender
    from backend.suit.virtual_suit import DEMO_MOTION, SuitParams, VirtualSuit

    motion = args.motion or DEMO_MOTION
    if not motion.is_file():
        raise CliError(f"motion file {motion} not found")
    if args.truth is not None and not args.truth.parent.is_dir():
        raise CliError(f"folder of --truth {args.truth.parent} does not exist")
    joint_map = read_map(args.map)
    try:
        params = SuitParams(
            rate_hz=args.rate,
            hands=args.hands,
            loop=args.loop,
            loss=args.loss,
            still_s=args.still,
            jitter_s=args.jitter,
            gateway_id=args.gateway_id,
            seed=args.seed,
            record_truth=args.truth is not None,
            restart_at_s=args.restart_at,
            clock_jump=args.clock_jump,
        )
        suit = VirtualSuit.from_bvh(motion, params, joint_map=joint_map)
    except ValueError as exc:
        raise CliError(str(exc)) from None
    bus = None
    if args.udp:
        try:
            host, port = parse_host_port(args.udp)
        except ValueError as exc:
            raise CliError(str(exc)) from None
        sender, transport, where = UdpSender(host, port), "udp", f"udp {host}:{port}"
    else:
        import can

        from backend.ingest.can_source import parse_can_options, parse_can_spec

        try:
            iface, channel = parse_can_spec(args.can)
            kw = parse_can_options(args.can_option)
            if iface != "virtual":
                kw.setdefault("bitrate", args.bitrate)
            if args.fd:
                kw["fd"] = True
            bus = can.Bus(interface=iface, channel=channel, **kw)
        except (ValueError, can.CanError, OSError, ImportError) as exc:
            raise CliError(f"cannot open CAN {args.can}: {exc}") from None
        sender, transport, where = CanSender(bus), "can", f"can {args.can}{' (FD)' if args.fd else ''}"
    print(
        f"virtual suit: {suit.n_nodes} nodes at {args.rate} Hz -> {where}"
        f"{' (looping)' if args.loop else f', {suit.duration_s:.1f} s'}; Ctrl-C to stop",
        file=sys.stderr,
    )
    try:
        n = suit.run(sender, transport=transport, fd=args.fd, realtime=not args.fast, duration_s=args.seconds)
    except KeyboardInterrupt:
        n = -1
    finally:
        sender.close()
        if bus is not None:
            bus.shutdown()
        if args.truth is not None:
            suit.save_truth(args.truth)
    if n >= 0:
        print(f"sent {n} packets", file=sys.stderr)
    return 0 if n >= 0 else 130
