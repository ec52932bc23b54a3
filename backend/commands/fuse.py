"""``imucap fuse INPUT.csv -o OUTPUT.csv [--position] [--method NAME] [--offline]``: one node from a CSV.

``--offline``: imucap HD, the acausal estimate of the whole recording, same columns: the
orientation of :mod:`fusion.orientation.offline`; with ``--position``, the displacement
method's filter smoothed over the recording (:mod:`fusion.displacement.error_state_smoother`;
``imucap`` or ``paper``).

Without ``--position``: orientation, ``t,qw,qx,qy,qz``. With ``--position``: orientation and
displacement from :func:`fusion.displacement.estimate_displacement`, ``t,qw,qx,qy,qz,px,py,pz,stance``
(``p`` in m, world frame ENU, 0 at the first sample; ``stance`` 0/1 the zero-velocity flag), and
``--method`` names a displacement method.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from backend.commands.errors import CliError


def add_parser(sub: argparse._SubParsersAction) -> None:
    from fusion.displacement import METHODS as POSITION_METHODS
    from fusion.orientation import METHODS

    p = sub.add_parser(
        "fuse",
        help="fuse one node's gyro/accel(/mag) CSV into orientation quaternions",
        description=(
            "Read a CSV with columns t (s), gyr_x,gyr_y,gyr_z (rad/s), acc_x,acc_y,acc_z (m/s^2) "
            "and optionally mag_x,mag_y,mag_z (uT); write t,qw,qx,qy,qz (q_world_sensor, "
            "world frame ENU). With --position also px,py,pz (m, world frame ENU, starting at 0) "
            "and stance (0/1)."
        ),
    )
    p.add_argument("input", type=Path, help="input CSV")
    p.add_argument("-o", "--output", type=Path, required=True, help="output CSV")
    p.add_argument(
        "--method",
        default="imucap",
        help=(
            f"orientation method: {', '.join(METHODS)}; with --position a displacement method: "
            f"{', '.join(POSITION_METHODS)} (default: imucap)"
        ),
    )
    p.add_argument(
        "--position",
        action="store_true",
        help="also estimate displacement (foot-mounted ZUPT filter): adds px,py,pz,stance",
    )
    p.add_argument(
        "--offline",
        action="store_true",
        help=(
            "imucap HD: the acausal estimate that uses the whole recording, same columns. "
            "Orientation (--method imucap only): forward-backward smoothing of gyro bias, "
            "inclination, heading and magnetic disturbance. With --position (--method imucap or "
            "paper): the zero-velocity filter smoothed backward over the recording, with stance "
            "found from both sides of each sample"
        ),
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from backend.export.imu_csv import ImuCsvError, read_imu_csv, write_csv_atomic
    from fusion.orientation import METHODS

    if getattr(args, "position", False):
        from fusion.displacement import METHODS as POSITION_METHODS

        if args.method not in POSITION_METHODS:
            raise CliError(
                f"unknown displacement method {args.method!r}; choose one of {', '.join(POSITION_METHODS)}"
            )
    elif args.method not in METHODS:
        raise CliError(f"unknown method {args.method!r}; choose one of {', '.join(METHODS)}")
    offline = getattr(args, "offline", False)
    position = getattr(args, "position", False)
    if offline and position and args.method == "integrate":
        raise CliError(
            "--offline --position smooths a zero-velocity filter: use --method imucap or paper "
            "(integrate has no filter to smooth)"
        )
    if offline and not position and args.method != "imucap":
        raise CliError(
            f"--offline smooths the imucap orientation filter; drop --method (got --method {args.method})"
        )
    if args.output.parent and not args.output.parent.is_dir():
        raise CliError(f"output folder {args.output.parent} does not exist")
    try:
        rec = read_imu_csv(args.input)
    except ImuCsvError as exc:
        raise CliError(str(exc)) from None
    if getattr(args, "position", False):
        from fusion.displacement import estimate_displacement

        try:
            q, p, stance = estimate_displacement(
                rec.gyr, rec.acc, rec.mag, t=rec.t, method=args.method, offline=offline
            )
        except ValueError as exc:
            raise CliError(str(exc)) from None
        write_csv_atomic(
            args.output,
            ["t", "qw", "qx", "qy", "qz", "px", "py", "pz", "stance"],
            [rec.t, *q.T, *p.T, stance.astype(float)],
        )
        return 0
    from fusion.orientation import estimate_orientation

    q = estimate_orientation(rec.gyr, rec.acc, rec.mag, t=rec.t, method=args.method, offline=offline)
    write_csv_atomic(args.output, ["t", "qw", "qx", "qy", "qz"], [rec.t, *q.T])
    return 0
