"""Session ids and names that can never escape the sessions folder."""

from __future__ import annotations

import re
import secrets
import time
import unicodedata

from backend.sessions.errors import Invalid

__all__ = ["new_session_id", "is_valid_id", "check_name", "safe_filename", "ID_PATTERN"]

#: session ids are made by the server: ``20261212T212600-1a2b3c``; anything else is refused
ID_PATTERN = re.compile(r"^[0-9]{8}T[0-9]{6}-[0-9a-f]{6}$")


def new_session_id(now: float | None = None) -> str:
    t = time.gmtime(time.time() if now is None else now)
    return time.strftime("%Y%m%dT%H%M%S", t) + "-" + secrets.token_hex(3)


def is_valid_id(session_id: str) -> bool:
    return isinstance(session_id, str) and ID_PATTERN.fullmatch(session_id) is not None


def check_name(name: str) -> str:
    """A session name as the user typed it (kept in metadata only, never used as a path).

    Raises :class:`~backend.sessions.errors.Invalid` (a ValueError) for empty names, control
    characters or more than 120 characters.
    """
    if not isinstance(name, str):
        raise Invalid("the name must be text")
    name = name.strip()
    if not name:
        raise Invalid("give the session a name (any text, e.g. 'walk 1')")
    if len(name) > 120:
        raise Invalid(f"the name has {len(name)} characters; keep it to 120")
    if any(unicodedata.category(c).startswith("C") for c in name):
        raise Invalid("the name contains control characters; use letters, digits, spaces and punctuation")
    return name


def safe_filename(name: str, fallback: str = "session") -> str:
    """A download file name stem from a session name: ASCII letters, digits, ``-`` and ``_`` only
    (no dots, no separators), at most 80 characters (``"../x y"`` -> ``"x_y"``)."""
    s = unicodedata.normalize("NFKD", name).encode("ascii", "ignore").decode()
    s = re.sub(r"[^A-Za-z0-9-]+", "_", s)
    s = s.strip("_-")[:80].strip("_-")
    return s or fallback
