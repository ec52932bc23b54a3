"""Request bodies: JSON only, and strict JSON.

:class:`StrictJsonRoute` is the route class of every router with state-changing routes
(``APIRouter(route_class=StrictJsonRoute)``). Before the route runs, a request with a method
that changes state (POST, PUT, PATCH, DELETE):

- with a ``Content-Type`` that is not ``application/json`` (or ``application/<x>+json``), or with a
  body and no ``Content-Type``, gets **415** with what to send. A cross-site HTML form or a
  ``fetch`` without preflight can only send ``text/plain``, form or multipart bodies, so no
  other site can send a body to these routes. A request without a body and without a
  ``Content-Type`` (``fetch(url, {method: "POST"})``, the pages' stop buttons) passes: that it
  comes from the server's own pages is checked by the Origin check, not here.
- with a body that is not strict JSON gets **422** naming the field (``loc``:
  ``["body", "t_s"]``): ``NaN``, ``Infinity``, ``-Infinity``, a number too large for a float
  (``1e999``), a lone surrogate (``"\\ud800"``) in a string or a key, or text that is not UTF-8.
  Python's ``json`` (which FastAPI uses) accepts the first three and turns ``1e999`` into
  ``inf``; here they are refused before it sees them.

The request models refuse non-finite numbers too (:class:`backend.server.schemas.requests.RequestBody`:
``allow_inf_nan=False``), e.g. the strings ``"NaN"`` or ``"inf"`` for a number field.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable

from fastapi import Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from fastapi.routing import APIRoute

__all__ = ["StrictJsonRoute", "check_json_body", "is_json_media_type", "STATE_CHANGING"]

#: methods whose requests change state: their bodies must be JSON
STATE_CHANGING = frozenset({"POST", "PUT", "PATCH", "DELETE"})


class _NotFinite:
    """Stands in for a NaN/Infinity token or an out-of-range number while the body is walked."""

    def __init__(self, text: str):
        self.text = text


def _float(text: str):
    x = float(text)
    return x if math.isfinite(x) else _NotFinite(text)


def _lone_surrogate(s: str) -> bool:
    try:
        s.encode("utf-8")
    except UnicodeEncodeError:
        return True
    return False


def _printable(s: str) -> str:
    """``s`` with lone surrogates written as ``\\udxxx`` (valid text), at most 100 characters."""
    return s.encode("utf-8", "backslashreplace").decode("utf-8")[:100]


def _surrogate_error(loc: tuple, s: str, what: str) -> dict:
    return {
        "type": "string_unicode",
        "loc": loc,
        "msg": f"{what} holds a lone surrogate (an unpaired \\ud800-\\udfff escape): send valid Unicode",
        "input": _printable(s),
    }


def _walk(x, loc: tuple, errors: list[dict]) -> None:
    if isinstance(x, _NotFinite):
        errors.append(
            {
                "type": "finite_number",
                "loc": loc,
                "msg": f"{x.text} is not a finite number: send a finite number (JSON has no NaN or Infinity)",
                "input": x.text,
            }
        )
    elif isinstance(x, str):
        if _lone_surrogate(x):
            errors.append(_surrogate_error(loc, x, "the text"))
    elif isinstance(x, dict):
        for k, v in x.items():
            if _lone_surrogate(k):
                k = _printable(k)
                errors.append(_surrogate_error((*loc, k), k, "the key"))
            _walk(v, (*loc, k), errors)
    elif isinstance(x, list):
        for i, v in enumerate(x):
            _walk(v, (*loc, i), errors)


def check_json_body(body: bytes) -> list[dict]:
    """The problems of a JSON request body, as FastAPI validation errors (``loc`` from
    ``"body"``); ``[]`` if it is strict JSON (or empty)."""
    if not body.strip():
        return []
    try:
        text = body.decode("utf-8")
    except UnicodeDecodeError as exc:
        return [
            {
                "type": "json_invalid",
                "loc": ("body", exc.start),
                "msg": f"the body is not UTF-8 text (byte {exc.start}): send JSON in UTF-8",
                "input": None,
            }
        ]
    try:
        data = json.loads(text, parse_constant=_NotFinite, parse_float=_float)
    except ValueError as exc:
        pos = getattr(exc, "pos", 0)
        return [
            {"type": "json_invalid", "loc": ("body", pos), "msg": f"JSON decode error: {exc}", "input": {}}
        ]
    errors: list[dict] = []
    _walk(data, ("body",), errors)
    return errors


def is_json_media_type(content_type: str) -> bool:
    """True for ``application/json`` and ``application/<x>+json`` (parameters such as
    ``charset`` ignored)."""
    media = content_type.split(";", 1)[0].strip().lower()
    return media == "application/json" or (media.startswith("application/") and media.endswith("+json"))


def _unsupported(message: str) -> JSONResponse:
    return JSONResponse({"detail": message}, status_code=415)


class StrictJsonRoute(APIRoute):
    """An :class:`~fastapi.routing.APIRoute` whose state-changing requests carry JSON only, and
    strict JSON (see the module doc)."""

    def get_route_handler(self) -> Callable:
        handler = super().get_route_handler()

        async def strict_handler(request: Request):
            if request.method in STATE_CHANGING:
                ctype = request.headers.get("content-type")
                body = await request.body()
                if ctype is not None and not is_json_media_type(ctype):
                    return _unsupported(
                        f"this route takes JSON only: send the body with Content-Type: application/json "
                        f"(got {ctype.split(';', 1)[0].strip()[:100]!r})"
                    )
                if ctype is None and body.strip():
                    return _unsupported(
                        "this route takes JSON only: send the body with Content-Type: application/json"
                    )
                errors = check_json_body(body)
                if errors:
                    raise RequestValidationError(errors, body=None)
            return await handler(request)

        return strict_handler
