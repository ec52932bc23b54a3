"""What a request to the sessions (and the live state around them) can be refused with.

HTTP-free: the web server maps each class to a status code in one place
(:mod:`backend.server.errors`); the CLI and tests catch them like any exception. ``detail`` is
what a person reads: a sentence saying what to do, or a dict for structured refusals.
"""

from __future__ import annotations

__all__ = ["Conflict", "Invalid", "NotFound"]


class _Refusal:
    """Mixin: ``detail`` is the first argument (text or a JSON-ready dict)."""

    @property
    def detail(self):
        return self.args[0] if self.args else ""


class Conflict(_Refusal, RuntimeError):
    """The request cannot be done in the current state (something runs, data is missing)."""


class Invalid(_Refusal, ValueError):
    """The request itself is invalid (a bad name, method or value)."""


class NotFound(_Refusal, LookupError):
    """What the request names does not exist."""
