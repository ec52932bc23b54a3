"""The base of the request bodies: numbers must be finite.

JSON has no NaN or Infinity; :mod:`backend.server.strict_json` refuses those tokens (and
``1e999``) before a route runs, and :class:`RequestBody` refuses what lax parsing would turn into
them (the strings ``"NaN"``, ``"inf"``, ``"-Infinity"`` for a number field): 422 naming the field.
"""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict

__all__ = ["RequestBody"]


class RequestBody(BaseModel):
    """A JSON request body: every float field finite (``allow_inf_nan=False``)."""

    model_config = ConfigDict(allow_inf_nan=False)
