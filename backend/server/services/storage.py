"""The sessions folder as the health route reports it: writable or not, and what to do."""

from __future__ import annotations

from backend.server.context import ServerContext

__all__ = ["storage_status"]


def storage_status(ctx: ServerContext) -> dict:
    """``folder`` (the sessions folder), ``writable``, ``recording`` (whether recordings can be
    started), ``message`` (why not, and what to do; None when writable)."""
    st = ctx.store
    return {
        "folder": str(st.root),
        "writable": st.writable,
        "recording": st.writable,
        "message": st.read_only_reason,
    }
