"""The ``imucap`` command line: ``imucap serve``, ``imucap fuse``, ...

Each subcommand lives in ``backend/commands/<name>.py``.
"""

from __future__ import annotations

import argparse
import importlib
import sys

__all__ = ["CliError", "main"]

#: subcommand modules under backend.commands, in the order --help lists them
COMMANDS = ("serve", "demo-fusion", "fuse", "simulate", "listen", "evaluate")


class CliError(Exception):
    """A problem with the user's input; printed without a traceback, exit status 2."""


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="imucap", description="imucap: inertial motion capture from IMU nodes."
    )
    from backend import __version__

    parser.add_argument("--version", action="version", version=f"imucap {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMANDS:
        importlib.import_module(f"backend.commands.{name.replace('-', '_')}").add_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except CliError as exc:
        print(f"imucap {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":  # pragma: no cover
    # under ``python -m backend.cli`` this file is ``__main__``, a second copy of the module:
    # run the imported ``backend.cli`` so commands raise the CliError that ``main`` catches
    from backend.cli import main as _main

    sys.exit(_main())
