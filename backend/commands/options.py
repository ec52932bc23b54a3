"""Command-line options that several ``imucap`` subcommands declare the same way."""

from __future__ import annotations

import argparse
from pathlib import Path

__all__ = ["add_motion_option", "add_can_bus_options", "add_seconds_option"]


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
