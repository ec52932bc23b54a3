"""What a request to the sessions (and the live state around them) can be refused with.

HTTP-free: the web server maps each class to a status code in one place
(:mod:`backend.server.errors`); the CLI and tests catch them like any exception. ``detail`` is
what a person reads: a sentence saying what to do, or a dict for structured refusals.
"""

from __future__ import annotations

import errno

__all__ = [
    "Conflict",
    "Invalid",
    "NotFound",
    "StorageError",
    "STORAGE_ERRNOS",
    "is_storage_error",
    "describe_storage_error",
]

#: the errors of a disk that refuses writes: full, over quota, read-only, not permitted
STORAGE_ERRNOS = frozenset(
    e for e in (errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EACCES, errno.EPERM) if e is not None
)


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


class StorageError(OSError):
    """The sessions folder refused a write (full, read-only, not permitted).

    ``StorageError(errno or None, message)``: ``strerror`` is the message a person reads (what
    happened and what to do); the web server answers it with 507.
    """

    @property
    def detail(self) -> str:
        return self.strerror or str(self)


def is_storage_error(exc: BaseException) -> bool:
    """True if ``exc`` is an OSError of a disk that refuses writes (:data:`STORAGE_ERRNOS`)."""
    return isinstance(exc, StorageError) or (isinstance(exc, OSError) and exc.errno in STORAGE_ERRNOS)


def describe_storage_error(exc: OSError) -> str:
    """A sentence for a person: what the disk refused and what to do."""
    if isinstance(exc, StorageError) and exc.strerror:
        return exc.strerror
    if exc.errno == errno.ENOSPC:
        return "the disk is full (ENOSPC): free some space; everything recorded until now is kept"
    if exc.errno == errno.EDQUOT:
        return "the disk quota is exceeded (EDQUOT): free some space; everything recorded until now is kept"
    if exc.errno in (errno.EACCES, errno.EPERM, errno.EROFS):
        return (
            f"the sessions folder is not writable ({errno.errorcode.get(exc.errno, exc.errno)}): "
            "check its permissions; everything recorded until now is kept"
        )
    return f"writing the recording failed ({exc}); everything recorded until now is kept"
