"""An actor's segment lengths estimated from what is known of them: the height, and any lengths
measured on them.

What is estimated from what (the still poses and the rotation of a calibration give each sensor's
orientation and bias, never a distance between joints; only the walk measures one, the legs'
scale, :mod:`fusion.skeleton.walk_legs`):

- the height: as given; else from the lengths measured, each divided by its anthropometric ratio
  (:class:`~fusion.skeleton.body_model.AnthropometricRatios`, Winter 2009 after Drillis & Contini
  1966) and averaged, counting only the lengths whose ratio is from those tables
  (:data:`RATIO_LENGTHS`; the pelvis, hip and shoulder widths are modelling choices); else the
  height the actor has now;
- every length not measured: its ratio times the height, rounded to ``Params.round_m``.

With ``walk`` (a :class:`~fusion.skeleton.walk_legs.WalkLegs` of the calibration walk) the height
is the one whose thigh and shank fit the walk's steps: the legs are measured (their scale, with
the thigh:shank ratio), and the height and the other lengths follow from them by the ratios. A
height given with a walk is refused (``BodyLengthError`` on ``height_m``): one or the other.

The uncertainty given with each estimate is ``Params.ratio_spread`` of the length: an assumed
spread of one person's segment-to-height ratio about the tables' averages (a few percent, the
order anthropometric surveys report; not measured here). A height from ``n`` lengths is given
``ratio_spread / sqrt(n)`` of itself. From a walk, the thigh and shank are given the walk's own
uncertainty (``ratio * WalkLegs.height_sd_m``, the scatter of its steps) and the height and the
other lengths that and ``ratio_spread`` combined (root sum of squares).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

from fusion.skeleton.body_model import BODY_LENGTH_NAMES, BodyLengthError, body_lengths
from fusion.skeleton.walk_legs import WalkLegs

__all__ = ["Params", "BodyEstimate", "RATIO_LENGTHS", "estimate_body"]

#: lengths whose ratio to the height comes from the anthropometric tables (the others are choices)
RATIO_LENGTHS = ("chest", "head", "upper_arm", "forearm", "hand", "thigh", "shank", "foot", "ankle_height")


@dataclass(frozen=True)
class Params:
    """How an estimate is made.

    ratio_spread : relative spread of a person's segment-to-height ratio (default 0.05, assumed)
    round_m : m, estimated lengths and heights are rounded to this (default 0.01 m)
    """

    ratio_spread: float = 0.05
    round_m: float = 0.01


@dataclass(frozen=True)
class BodyEstimate:
    """An estimate: ``height_m`` (m) and where it came from (``height_from``: ``"given"``,
    ``"lengths"``, ``"walk"`` or ``"current"``), every length of :data:`BODY_LENGTH_NAMES` (``lengths_m``, m),
    which of them were estimated (``estimated``) and each estimate's uncertainty
    (``uncertainty_m``, m; the height's under ``"height_m"`` when it was estimated)."""

    height_m: float
    height_from: str
    lengths_m: dict[str, float]
    estimated: tuple[str, ...]
    uncertainty_m: dict[str, float] = field(default_factory=dict)


def _round(x: float, step: float) -> float:
    return round(round(x / step) * step, 6)


def estimate_body(
    current_height_m: float,
    height_m: float | None = None,
    measured_m: Mapping[str, float] | None = None,
    params: Params = Params(),
    walk: WalkLegs | None = None,
) -> BodyEstimate:
    """The actor's height and every segment length (see the module docstring).

    Parameters
    ----------
    current_height_m : float
        The height the actor has now, m (used when neither a height nor a ratio length is given).
    height_m : float or None
        The actor's standing height, m, if measured.
    measured_m : mapping or None
        Lengths measured on the actor, m, by :data:`BODY_LENGTH_NAMES`; kept as they are.
    walk : WalkLegs or None
        The legs measured from a calibration walk: the height comes from them.

    Raises
    ------
    BodyLengthError
        For an unknown length name or a length that is not a positive finite number (``name``
        says which); the plausibility of the result is for ``BodyProportions`` to check.
    """
    measured = dict(measured_m or {})
    for k, v in measured.items():
        if k not in BODY_LENGTH_NAMES:
            raise BodyLengthError(
                k, f"unknown segment length {k!r}; the lengths are {', '.join(BODY_LENGTH_NAMES)}"
            )
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
            raise BodyLengthError(k, f"length {k!r} must be a positive number of metres, got {v!r}")
    ratio = body_lengths(1.0)
    uncertainty = {}
    walk_sd = 0.0
    if walk is not None:
        if height_m is not None:
            raise BodyLengthError("height_m", "give a height or estimate it from the walk, not both")
        height, source = _round(walk.height_m, params.round_m), "walk"
        walk_sd = walk.height_sd_m
        uncertainty["height_m"] = _round(math.hypot(walk_sd, height * params.ratio_spread), 0.001)
    elif height_m is not None:
        height, source = float(height_m), "given"
    else:
        from_ratio = [measured[k] / ratio[k] for k in RATIO_LENGTHS if k in measured]
        if from_ratio:
            height = _round(sum(from_ratio) / len(from_ratio), params.round_m)
            source = "lengths"
            uncertainty["height_m"] = _round(height * params.ratio_spread / math.sqrt(len(from_ratio)), 0.001)
        else:
            height, source = float(current_height_m), "current"
    model = body_lengths(height)
    estimated = tuple(k for k in BODY_LENGTH_NAMES if k not in measured)
    lengths = {
        k: float(measured[k]) if k in measured else _round(model[k], params.round_m)
        for k in BODY_LENGTH_NAMES
    }
    for k in estimated:
        r = ratio[k]
        if walk is not None and k in ("thigh", "shank"):
            uncertainty[k] = _round(r * walk_sd, 0.001)  # measured by the walk
        else:
            uncertainty[k] = _round(math.hypot(r * walk_sd, model[k] * params.ratio_spread), 0.001)
    return BodyEstimate(height, source, lengths, estimated, uncertainty)
