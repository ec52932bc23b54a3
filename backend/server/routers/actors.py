"""Actors (one per suit, by gateway id): ``GET /api/actors``, ``GET /api/actors/{id}`` and
``PUT /api/actors/{id}`` (name, height, segment lengths), ``POST /api/actors/{id}/estimate`` (the
lengths not measured from the height, :mod:`fusion.skeleton.body_estimate`; the height from the
legs the calibration walk measured with ``"from": "walk"``). A change is saved (``actors.json``, kept
over a restart), applies to the live figure at once and to every recording started after it
(a recording keeps the proportions it was recorded with; reprocess one with ``proportions`` to
change them)."""

from __future__ import annotations

from fastapi import APIRouter
from fastapi.exceptions import RequestValidationError

from backend.server.deps import Ctx
from backend.server.schemas.actors import ActorEstimate, ActorInfo, ActorList, ActorUpdate, EstimateRequest
from backend.server.schemas.base import MODEL_ROUTE
from backend.server.services.actors import body_from_request
from backend.server.strict_json import StrictJsonRoute
from backend.sessions.actors import ActorSettings, actor_entry, save_actors
from backend.sessions.calibrations import last_walk
from backend.sessions.errors import Conflict, NotFound, StorageError
from fusion.skeleton.body_estimate import estimate_body
from fusion.skeleton.body_model import BodyLengthError
from fusion.skeleton.walk_legs import WalkLegs

router = APIRouter(prefix="/api/actors", tags=["actors"], route_class=StrictJsonRoute)


def _known(ctx) -> list[int]:
    """Actors sending now, with a name or proportions, or with a calibration of their own."""
    return sorted(set(ctx.pipeline.actors) | set(ctx.actors) | set(ctx.pipeline.actor_calibrations))


def _settings(ctx, actor: int) -> ActorSettings:
    saved = ctx.actors.get(actor)
    return saved if saved is not None else ActorSettings(None, ctx.pipeline.body_of(actor))


def _info(ctx, actor: int) -> dict:
    return actor_entry(actor, _settings(ctx, actor)) | {"live": actor in ctx.pipeline.actors}


def _check_known(ctx, actor: int) -> None:
    if actor not in _known(ctx):
        known = ", ".join(map(str, _known(ctx))) or "none yet: switch a suit on"
        raise NotFound(f"no actor {actor} (actors: {known}); GET /api/actors lists them")


@router.get("", response_model=ActorList, **MODEL_ROUTE)
async def list_actors(ctx: Ctx) -> dict:
    """Every actor: those sending now, and those given a name, proportions or a calibration."""
    return {"actors": [_info(ctx, a) for a in _known(ctx)]}


@router.get("/{actor}", response_model=ActorInfo, **MODEL_ROUTE)
async def get_actor(actor: int, ctx: Ctx) -> dict:
    _check_known(ctx, actor)
    return _info(ctx, actor)


@router.put("/{actor}", response_model=ActorInfo, **MODEL_ROUTE)
async def put_actor(actor: int, body: ActorUpdate, ctx: Ctx) -> dict:
    """Set an actor's name, height and/or segment lengths: saved, and its live figure rebuilt
    with them at once. 422 naming the field for a value the body model finds implausible."""
    _check_known(ctx, actor)
    old = _settings(ctx, actor)
    height = old.body.height_m if body.height_m is None else body.height_m
    lengths = dict(old.body.lengths_m) if body.segment_lengths_m is None else body.segment_lengths_m
    new = ActorSettings(
        old.name if "name" not in body.model_fields_set else body.name,
        body_from_request(height, lengths, ("body",)),
    )
    _save(ctx, actor, new)
    return _info(ctx, actor)


def _save(ctx, actor: int, new: ActorSettings) -> None:
    """Save ``new`` as the actor's settings (actors.json) and rebuild its live figure."""
    actors = {**ctx.actors, actor: new}
    try:
        save_actors(ctx.store.root, actors)
    except OSError as exc:
        raise StorageError(exc.errno, f"cannot save the actor: {exc.strerror or exc}") from exc
    ctx.actors = actors
    ctx.pipeline.set_body(actor, new.body)


def _walk_of(ctx, actor: int) -> dict:
    """``{"session_id", "legs"}``: the legs measured by the walk of the actor's last accepted
    calibration (with a walk step). 409 saying what to do when there is none or it measured none."""
    found = last_walk(ctx.store, actor)
    if found is None:
        raise Conflict(
            f"actor {actor} has no accepted calibration with a walk: calibrate it with the wizard, "
            "walk step included, then estimate from the walk"
        )
    sid, quality = found
    legs = quality.get("legs")
    if not legs or "unavailable" in legs:
        why = (legs or {}).get("unavailable", "it was calibrated before the walk measured legs")
        raise Conflict(f"the calibration of actor {actor} (session {sid}) did not measure the legs: {why}")
    return {"session_id": sid, "legs": legs}


@router.post("/{actor}/estimate", response_model=ActorEstimate, **MODEL_ROUTE)
async def estimate(actor: int, body: EstimateRequest, ctx: Ctx) -> dict:
    """Estimate an actor's height and segment lengths from what is known (``EstimateRequest``)
    and, with ``save`` (default), save them as its proportions: every length is then given, so it
    no longer follows a later change of the height. 422 naming the field for an unknown or
    implausible length, or a height estimated outside 0.5 to 2.5 m; with ``"from": "walk"``, 409
    when the actor's last accepted calibration with a walk did not measure its legs (or there is none)."""
    _check_known(ctx, actor)
    old = _settings(ctx, actor)
    walk = _walk_of(ctx, actor) if body.from_ == "walk" else None
    try:
        est = estimate_body(
            old.body.height_m,
            body.height_m,
            body.segment_lengths_m,
            walk=None if walk is None else WalkLegs.from_quality(walk["legs"]),
        )
    except BodyLengthError as exc:
        where = ("body", "height_m") if exc.name == "height_m" else ("body", "segment_lengths_m", exc.name)
        value = body.height_m if exc.name == "height_m" else body.segment_lengths_m.get(exc.name)
        raise RequestValidationError(
            [{"type": "value_error", "loc": where, "msg": str(exc), "input": value}]
        ) from None
    checked = body_from_request(est.height_m, est.lengths_m, ("body",))
    if body.save:
        _save(ctx, actor, ActorSettings(old.name, checked))
        info = _info(ctx, actor)
    else:
        info = actor_entry(actor, ActorSettings(old.name, checked)) | {"live": actor in ctx.pipeline.actors}
    return {
        "actor": info,
        "saved": body.save,
        "height_m": est.height_m,
        "height_from": est.height_from,
        "segment_lengths_m": est.lengths_m,
        "estimated": list(est.estimated),
        "uncertainty_m": est.uncertainty_m,
        "walk": walk,
        "proportions": {"height_m": est.height_m, "segment_lengths_m": est.lengths_m},
    }
