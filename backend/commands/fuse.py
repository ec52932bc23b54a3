"""``imucap fuse INPUT.csv -o OUTPUT.csv [--method NAME]``: orientation of one node from a CSV."""

from __future__ import annotations

import argparse
from pathlib import Path


def add_parser(sub: argparse._SubParsersAction) -> None:
    from fusion.orientation import METHODS

    p = sub.add_parser(
        "fuse",
        help="fuse one node's gyro/accel(/mag) CSV into orientation quaternions",
        description=(
            "Read a CSV with columns t (s), gyr_x,gyr_y,gyr_z (rad/s), acc_x,acc_y,acc_z (m/s^2) "
            "and optionally mag_x,mag_y,mag_z (uT); write t,qw,qx,qy,qz (q_world_sensor, "
            "world frame ENU)."
        ),
    )
    p.add_argument("input", type=Path, help="input CSV")
    p.add_argument("-o", "--output", type=Path, required=True, help="output CSV")
    p.add_argument(
        "--method",
        default="imucap",
        help=f"orientation method: {', '.join(METHODS)} (default: imucap)",
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from backend.cli import CliError
    from backend.imu_csv import ImuCsvError, read_imu_csv, write_csv_atomic
    from fusion.orientation import METHODS, estimate_orientation

    if args.method not in METHODS:
        raise CliError(f"unknown method {args.method!r}; choose one of {', '.join(METHODS)}")
    if args.output.parent and not args.output.parent.is_dir():
        raise CliError(f"output folder {args.output.parent} does not exist")
    try:
        rec = read_imu_csv(args.input)
    except ImuCsvError as exc:
        raise CliError(str(exc)) from None
    q = estimate_orientation(rec.gyr, rec.acc, rec.mag, t=rec.t, method=args.method)
    write_csv_atomic(args.output, ["t", "qw", "qx", "qy", "qz"], [rec.t, *q.T])
    return 0
