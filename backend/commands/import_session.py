"""``imucap import``: a recording from elsewhere (x-IMU3 CSV folders, per-node IMU CSV files,
an imucap raw file) as a new session, which then plays back, reprocesses and exports like a
recorded one (:mod:`backend.sessions.importers`; formats, units and clocks in docs/hardware.md).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from backend.commands.errors import CliError

DEFAULT_SESSIONS = Path("sessions")


def add_parser(sub: argparse._SubParsersAction) -> None:
    from backend.sessions.importers import FORMATS

    p = sub.add_parser(
        "import",
        help="import a recording (x-IMU3 CSV folders, IMU CSV files, an imucap raw file) as a session",
        description=(
            "Read a recording made elsewhere and write it as a new session in the sessions folder: "
            "x-IMU3 Data Logger folders (one per device; the device name gives the segment), a folder "
            "of per-node CSV files in the 'imucap fuse' format (segments.json or file names give the "
            "segments), or an imucap raw file (*.imucraw). Bad input is an error naming the file and "
            "line (exit 2); no session is created then."
        ),
    )
    p.add_argument("path", type=Path, metavar="PATH", help="the recording's folder or file")
    p.add_argument(
        "--sessions", type=Path, default=DEFAULT_SESSIONS, help="sessions folder (default ./sessions)"
    )
    p.add_argument("--name", default=None, help="session name (default: the file or folder name)")
    p.add_argument(
        "--format", choices=FORMATS, default=None, help="the recording's format (default: detected)"
    )
    p.add_argument(
        "--map",
        type=Path,
        default=None,
        metavar="SEGMENTS.json",
        help='segment of each sensor or file: {"sensor name": "thigh_l", ...} (default: from the names)',
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from backend.sessions.errors import StorageError
    from backend.sessions.importers import ImportFailed, import_recording, read_segment_map
    from backend.sessions.store import SessionStore

    try:
        mapping = read_segment_map(args.map) if args.map is not None else None
        store = SessionStore(args.sessions)
        store.open()
        try:
            if not store.writable:
                raise CliError(store.read_only_reason)
            meta = import_recording(store, args.path, fmt=args.format, name=args.name, segment_map=mapping)
        finally:
            store.close()
    except ImportFailed as exc:
        raise CliError(str(exc)) from None
    except ValueError as exc:  # a bad --name
        raise CliError(str(exc)) from None
    except StorageError as exc:
        raise CliError(f"cannot write the session: {exc.strerror or exc}") from None
    segs = ", ".join(f"{n.get('label', n['node'])} -> {n['segment']}" for n in meta["nodes"])
    print(f"imported {args.path} as session {meta['id']} ({meta['duration_s']:.2f} s; {segs})")
    print(f"  in {Path(args.sessions).resolve() / meta['id']}")
    return 0
