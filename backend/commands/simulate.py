"""``imucap simulate``: the virtual suit, sending captured motion as the hardware would."""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

from backend.commands.errors import CliError
from backend.commands.evaluate import add_map_option, read_map
from backend.commands.options import (
    add_can_bus_options,
    add_motion_option,
    add_seconds_option,
    add_suit_fault_options,
)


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
    dest = p.add_mutually_exclusive_group()
    dest.add_argument("--udp", metavar="HOST:PORT", help="send UDP datagrams to HOST:PORT")
    dest.add_argument(
        "--session",
        type=Path,
        metavar="DIR",
        help=(
            "write a recorded session into the sessions folder DIR, as fast as it can be computed "
            "(UDP datagrams; with a bare --can, CAN frames as `imucap serve --can` records them)"
        ),
    )
    p.add_argument(
        "--can",
        nargs="?",
        const="",
        metavar="INTERFACE[:CHANNEL]",
        help=(
            "send CAN frames through python-can, e.g. socketcan:can0, slcan:/dev/ttyACM0, virtual:x; "
            "with --session, no interface: the session holds CAN frames"
        ),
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
    add_suit_fault_options(p)
    p.add_argument(
        "--nodes",
        type=int,
        default=None,
        metavar="N",
        help="the first N segments carry a node (15 body segments, then the phalanges); default all",
    )
    p.add_argument("--name", default="virtual take", help="--session: the session's name")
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


def node_segments(n: int | None, hands: bool) -> tuple[str, ...] | None:
    """The segments of ``--nodes N`` (None: the default set); CliError if N is out of range."""
    if n is None:
        return None
    from fusion.skeleton.segments import BODY_SEGMENTS, HAND_SEGMENTS

    every = BODY_SEGMENTS + HAND_SEGMENTS
    if not 1 <= n <= len(every):
        raise CliError(f"--nodes must be 1..{len(every)} (15 body segments, then the phalanges), got {n}")
    return every[:n]


def check_destination(args: argparse.Namespace) -> None:
    """Exactly one of ``--udp``, ``--can INTERFACE`` and ``--session`` (with a bare ``--can``
    or none); ``--fd`` only with ``--can``. CliError says what to give."""
    if args.udp is None and args.can is None and args.session is None:
        raise CliError("give one of --udp HOST:PORT, --can INTERFACE[:CHANNEL] or --session DIR")
    if args.udp is not None and args.can is not None:
        raise CliError("give --udp or --can, not both")
    if args.session is not None and args.can:
        raise CliError(f"--session writes the CAN frames into the session: give --can without {args.can!r}")
    if args.session is None and args.can == "":
        raise CliError(
            "--can needs INTERFACE[:CHANNEL] (e.g. socketcan:can0), or --session DIR to store the frames"
        )
    if args.fd and args.can is None:
        raise CliError("--fd is CAN FD: add --can")


def run(args: argparse.Namespace) -> int:
    from backend.suit.senders import CanSender, UdpSender
    from backend.suit.virtual_suit import DEMO_MOTION, SuitParams, VirtualSuit

    check_destination(args)

    motion = args.motion or DEMO_MOTION
    if not motion.is_file():
        raise CliError(f"motion file {motion} not found")
    if args.truth is not None and not args.truth.parent.is_dir():
        raise CliError(f"folder of --truth {args.truth.parent} does not exist")
    if args.seconds is not None and not args.seconds > 0:
        raise CliError(f"--seconds must be more than 0, got {args.seconds}")
    joint_map = read_map(args.map)
    segments = node_segments(args.nodes, args.hands)
    hands = args.hands or (segments is not None and len(segments) > 15)
    # a take longer than the motion plays it again (looped), as --loop does
    loop = args.loop or (args.session is not None and args.seconds is not None)
    try:
        params = SuitParams(
            rate_hz=args.rate,
            hands=hands,
            loop=loop,
            loss=args.loss,
            still_s=args.still,
            jitter_s=args.jitter,
            gateway_id=args.gateway_id,
            seed=args.seed,
            record_truth=args.truth is not None,
            restart_at_s=args.restart_at,
            clock_jump=args.clock_jump,
            yaw_drift_deg_s=args.yaw_drift,
            strap_slip=args.strap_slip,
            mag_disturbance=args.mag_disturbance,
        )
        suit = VirtualSuit.from_bvh(motion, params, segments=segments, joint_map=joint_map)
    except ValueError as exc:
        raise CliError(str(exc)) from None
    if args.session is not None:
        return write_virtual_session(args, suit)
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


def write_virtual_session(args: argparse.Namespace, suit) -> int:
    """``--session DIR``: the take written as a recorded session, with a progress line every few s."""
    from backend.sessions.errors import StorageError
    from backend.suit.session_writer import write_session

    if args.loss or args.restart_at is not None or args.clock_jump is not None:
        print("note: --loss, --restart-at and --clock-jump shape the stored packets too", file=sys.stderr)
    if args.can is not None and (args.restart_at is not None or args.clock_jump is not None):
        print(
            "note: CAN samples are timed by receive time: --restart-at and --clock-jump do not touch them",
            file=sys.stderr,
        )
    t_start = time.monotonic()

    def progress(done_s: float, total_s: float | None) -> None:
        rate = done_s / max(time.monotonic() - t_start, 1e-9)
        print(f"  {done_s:8.1f} / {total_s:.1f} s of take ({rate:.0f} x real time)", file=sys.stderr)

    what = "UDP" if args.can is None else ("CAN FD" if args.fd else "CAN")
    print(
        f"virtual suit: {suit.n_nodes} nodes at {args.rate} Hz -> session in {args.session} ({what}), "
        f"{args.seconds if args.seconds is not None else suit.duration_s:.1f} s",
        file=sys.stderr,
    )
    transport = "udp" if args.can is None else "can"
    try:
        meta = write_session(
            args.session,
            suit,
            seconds=args.seconds,
            name=args.name,
            progress=progress,
            transport=transport,
            fd=args.fd,
        )
    except StorageError as exc:
        raise CliError(f"cannot write the session: {exc.strerror or exc}") from None
    except ValueError as exc:
        raise CliError(str(exc)) from None
    finally:
        if args.truth is not None:
            suit.save_truth(args.truth)
    print(
        f"session {meta['id']}: {meta['duration_s']:.1f} s, {meta['packets']} packets, "
        f"{meta['bytes'] / 1e6:.1f} MB in {time.monotonic() - t_start:.1f} s",
        file=sys.stderr,
    )
    print(meta["id"])
    return 0
