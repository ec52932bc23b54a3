"""Command-line options that several ``imucap`` subcommands declare the same way."""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from backend.commands.errors import CliError

__all__ = [
    "add_motion_option",
    "add_can_bus_options",
    "add_seconds_option",
    "add_file_options",
    "bvh_options",
    "add_suit_fault_options",
    "parse_strap_slip",
    "parse_mag_disturbance",
]


def add_motion_option(p: argparse.ArgumentParser) -> None:
    """``--motion FILE.bvh`` (a Path, None: the shipped CMU walk)."""
    p.add_argument(
        "--motion", type=Path, default=None, help="BVH file (default: the shipped CMU 131_01 walk)"
    )


def add_can_bus_options(p: argparse.ArgumentParser) -> None:
    """``--bitrate`` and the repeatable ``--can-option KEY=VALUE`` of a python-can bus."""
    p.add_argument("--bitrate", type=int, default=1_000_000, help="CAN bit rate (default 1000000)")
    p.add_argument(
        "--can-option",
        action="append",
        metavar="KEY=VALUE",
        help="extra python-can interface option, repeatable (e.g. tty_baudrate=2000000, data_bitrate=2000000)",
    )


def add_seconds_option(p: argparse.ArgumentParser) -> None:
    """``--seconds S``: stop after this long (a float, None: never)."""
    p.add_argument("--seconds", type=float, default=None, help="stop after this many seconds")


def add_file_options(p: argparse.ArgumentParser) -> None:
    """What ``imucap export`` (and ``batch``) writes: ``--format`` (required), ``--actor``,
    ``--table`` and the BVH's ``--names``, ``--rest``, ``--units``, ``--fps``, ``--extra``."""
    from backend.export.bvh_rig import FPS, NAMES, RESTS, UNITS
    from backend.export.session_files import FORMATS, TABLES

    p.add_argument("--format", required=True, choices=FORMATS, help="what to write")
    p.add_argument(
        "--actor", type=int, default=None, help="bvh and csv: which actor (gateway id; default the lowest)"
    )
    p.add_argument(
        "--table", choices=TABLES, default="frames", help="csv: frames or samples (default frames)"
    )
    p.add_argument("--names", choices=NAMES, default="imucap", help="bvh: joint names (default imucap)")
    p.add_argument("--rest", choices=RESTS, default="npose", help="bvh: rest pose (default npose)")
    p.add_argument("--units", choices=tuple(UNITS), default="m", help="bvh: m or cm (default m)")
    p.add_argument("--fps", type=int, choices=FPS, default=None, help="bvh: frame rate (default the take's)")
    p.add_argument("--extra", default="", help="bvh: coupled joints to add, any of neck,clavicle,toe")


def bvh_options(args: argparse.Namespace):
    """The ``BvhOptions`` of :func:`add_file_options`'s options; CliError if they do not go together."""
    from backend.export.bvh_rig import BvhOptions

    try:
        return BvhOptions(args.names, args.rest, args.units, args.fps, BvhOptions.parse_extra(args.extra))
    except ValueError as exc:
        raise CliError(str(exc)) from None


def parse_strap_slip(spec: str) -> tuple[str, float, float]:
    """``SEGMENT:DEG@AT`` (e.g. ``thigh_l:30@20``) -> ``(segment, deg, at_s)``; ArgumentTypeError
    if malformed."""
    seg, _, rest = spec.partition(":")
    deg, sep, at = rest.partition("@")
    try:
        out = (seg, float(deg), float(at))
    except ValueError:
        out = None
    if not seg or not sep or out is None or not all(map(math.isfinite, out[1:])) or out[2] < 0:
        raise argparse.ArgumentTypeError(
            f"expected SEGMENT:DEG@AT with AT >= 0, e.g. thigh_l:30@20, got {spec!r}"
        )
    return out


def parse_mag_disturbance(spec: str) -> tuple[str, float, float, float]:
    """``SEGMENT:UT@AT+DUR`` (e.g. ``hand_r:40@10+30``) -> ``(segment, uT, at_s, dur_s)``;
    ArgumentTypeError if malformed."""
    seg, _, rest = spec.partition(":")
    ut, sep, when = rest.partition("@")
    at, plus, dur = when.partition("+")
    try:
        out = (seg, float(ut), float(at), float(dur))
    except ValueError:
        out = None
    if not (seg and sep and plus and out is not None and all(map(math.isfinite, out[1:]))) or not (
        out[2] >= 0 and out[3] > 0
    ):
        raise argparse.ArgumentTypeError(
            f"expected SEGMENT:UT@AT+DUR with AT >= 0 and DUR > 0 (seconds), e.g. hand_r:40@10+30, got {spec!r}"
        )
    return out


def add_suit_fault_options(p: argparse.ArgumentParser, prefix: str = "") -> None:
    """The virtual suit's drift, slip and disturbance faults: ``--{prefix}yaw-drift DEG_S``,
    ``--{prefix}strap-slip SEGMENT:DEG@AT`` and ``--{prefix}mag-disturbance SEGMENT:UT@AT+DUR``
    (``SuitParams.yaw_drift_deg_s``, ``strap_slip`` and ``mag_disturbance``)."""
    p.add_argument(
        f"--{prefix}yaw-drift",
        type=float,
        default=0.0,
        metavar="DEG_S",
        help="fault: every node's heading drifts at DEG_S deg/s (a turning magnetic disturbance); "
        "a heading reset removes it",
    )
    p.add_argument(
        f"--{prefix}strap-slip",
        type=parse_strap_slip,
        default=None,
        metavar="SEGMENT:DEG@AT",
        help="fault: at AT seconds the node on SEGMENT slips by DEG deg about the segment's long axis, "
        "e.g. thigh_l:30@20; a mounting reset recovers it",
    )
    p.add_argument(
        f"--{prefix}mag-disturbance",
        type=parse_mag_disturbance,
        default=None,
        metavar="SEGMENT:UT@AT+DUR",
        help="fault: from AT seconds on, for DUR seconds, the node on SEGMENT is near iron (UT uT more, "
        "world-fixed), e.g. hand_r:40@10+30; the dashboard shows its magnetometer disturbed",
    )
