"""``imucap export``: a session's files from the command line, the same bytes the download route
gives (:func:`backend.export.session_files.session_file`), for recorded and imported sessions alike.

``--method NAME`` processes with another orientation method than the one saved with the session
(``offline``: imucap HD, :mod:`fusion.orientation.offline`), as the route's ``method`` query does;
the processed cache keeps each method's files apart.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from backend.commands.errors import CliError
from backend.commands.options import add_file_options, bvh_options

DEFAULT_SESSIONS = Path("sessions")


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "export",
        help="write a session as BVH, CSV, JSON, raw or a zip of everything",
        description=(
            "Process a session (recorded or imported) with the method, calibrations and filter state "
            "saved with it, and write it in one format: the same file the sessions page downloads."
        ),
    )
    p.add_argument(
        "session", metavar="SESSION_ID_OR_DIR", help="a session id in --sessions, or a session folder"
    )
    p.add_argument(
        "-o",
        "--output",
        type=Path,
        default=None,
        help="output file, '-' for stdout (default: the download's file name)",
    )
    p.add_argument(
        "--sessions", type=Path, default=DEFAULT_SESSIONS, help="sessions folder (default ./sessions)"
    )
    p.add_argument(
        "--method",
        default=None,
        help="orientation method to process with (default: the session's own; offline: imucap HD, "
        "the whole take smoothed)",
    )
    add_file_options(p)
    p.set_defaults(func=run)


def _open_store(args: argparse.Namespace):
    """``(store, session id)`` for an id in ``--sessions`` or a session folder."""
    from backend.sessions.names import is_valid_id
    from backend.sessions.store import SessionStore

    given = Path(args.session)
    if given.is_dir() and (given / "meta.json").is_file():
        root, sid = given.resolve().parent, given.resolve().name
    elif is_valid_id(args.session):
        root, sid = args.sessions, args.session
    else:
        raise CliError(
            f"{args.session!r} is neither a session folder nor a session id (like 20250101T120000-abc123)"
        )
    store = SessionStore(root)
    store.open()
    return store, sid


def run(args: argparse.Namespace) -> int:
    from backend.export.session_files import session_file
    from backend.sessions.errors import Conflict, Invalid
    from backend.sessions.reprocess import with_method
    from backend.sessions.store import SessionNotFound

    bvh = bvh_options(args)
    try:
        with_method({}, args.method)
    except Invalid as exc:
        raise CliError(str(exc)) from None
    store, sid = _open_store(args)
    try:
        try:
            meta = store.get(sid)
        except (SessionNotFound, FileNotFoundError):
            raise CliError(
                f"no session {sid} in {store.root}; list them with the sessions page or pass its folder"
            ) from None
        if meta.get("state") in ("recording", "calibrating"):
            raise CliError(f"session {sid} is still recording: stop it first")
        meta["size_bytes"] = store.size(sid)
        meta = with_method(meta, args.method)
        try:
            f = session_file(store, sid, meta, args.format, table=args.table, actor=args.actor, bvh=bvh)
        except (Conflict, ValueError) as exc:  # UnknownActor, a raw file that is not one
            raise CliError(f"session {sid}: {exc}") from None
    finally:
        store.close()
    if args.output is not None and str(args.output) == "-":
        sys.stdout.buffer.write(f.data)
        sys.stdout.buffer.flush()
        return 0
    out = args.output if args.output is not None else Path(f.filename)
    try:
        out.write_bytes(f.data)
    except OSError as exc:
        raise CliError(f"cannot write {out}: {exc.strerror or exc}") from None
    print(f"wrote {out} ({len(f.data)} bytes, {args.format})", file=sys.stderr)
    return 0
