"""Actors' proportions from a request: checked by the body model, 422 naming the field."""

from __future__ import annotations

from fastapi.exceptions import RequestValidationError

from fusion.skeleton.body_model import BodyLengthError, BodyProportions

__all__ = ["body_from_request", "bodies_from_request"]


def body_from_request(height_m: float, lengths: dict[str, float], loc: tuple) -> BodyProportions:
    """Proportions from a request's ``height_m`` and ``segment_lengths_m`` (m); 422 naming the
    field (``loc`` + ``height_m`` or ``segment_lengths_m.<name>``) if one is implausible."""
    try:
        return BodyProportions(height_m, lengths)
    except BodyLengthError as exc:
        where = ("height_m",) if exc.name == "height_m" else ("segment_lengths_m", exc.name)
        value = height_m if exc.name == "height_m" else lengths.get(exc.name)
        raise RequestValidationError(
            [{"type": "value_error", "loc": (*loc, *where), "msg": str(exc), "input": value}]
        ) from None


def bodies_from_request(proportions: dict, loc: tuple) -> dict[int, BodyProportions]:
    """``{gateway id: BodyProportions}`` from a request's ``{"<gateway id>": Proportions}``
    (:class:`backend.server.schemas.actors.Proportions`); 422 naming the field."""
    out = {}
    for key, p in proportions.items():
        if not key.isdigit() or int(key) > 65535:
            raise RequestValidationError(
                [
                    {
                        "type": "value_error",
                        "loc": (*loc, key),
                        "msg": f"{key!r} is not an actor: use its gateway id (0 to 65535)",
                        "input": key,
                    }
                ]
            )
        out[int(key)] = body_from_request(p.height_m, p.segment_lengths_m, (*loc, key))
    return out
