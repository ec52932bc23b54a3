"""The ``imucap`` command line: ``imucap serve``, ``imucap fuse``, ...

This module only builds the parser and dispatches; each subcommand lives in
``backend/commands/<name>.py`` and raises :class:`backend.commands.errors.CliError` for bad
input (printed as ``imucap COMMAND: error: ...``, exit status 2).
"""

from __future__ import annotations

import argparse
import importlib
import sys

from backend.commands.errors import CliError

__all__ = ["build_parser", "main"]

#: subcommand modules under backend.commands, in the order --help lists them
COMMANDS = (
    "serve",
    "demo-fusion",
    "fuse",
    "simulate",
    "listen",
    "evaluate",
    "import",
    "export",
    "batch",
)
#: subcommands whose module is not named after them (``import`` is a Python keyword)
MODULES = {"import": "import_session", "export": "export_session"}


def build_parser() -> argparse.ArgumentParser:
    """The ``imucap`` parser with every subcommand of :data:`COMMANDS`."""
    parser = argparse.ArgumentParser(
        prog="imucap", description="imucap: inertial motion capture from IMU nodes."
    )
    from backend import __version__

    parser.add_argument("--version", action="version", version=f"imucap {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMANDS:
        importlib.import_module(f"backend.commands.{MODULES.get(name, name.replace('-', '_'))}").add_parser(
            sub
        )
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run ``imucap`` with ``argv`` (default: the process arguments); returns the exit status."""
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
    sys.exit(main())
