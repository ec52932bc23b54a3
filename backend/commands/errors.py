"""The error a subcommand raises for a problem with the user's input."""

from __future__ import annotations

__all__ = ["CliError"]


class CliError(Exception):
    """A problem with the user's input; printed without a traceback, exit status 2.

    ``backend.cli.main`` prints it as ``imucap COMMAND: error: MESSAGE`` on stderr.
    """
