"""Each node's health, live: what the orientation filter knows of its sensors (magnetic
disturbance, rest, gyro bias and its uncertainty), how long since it last rested, a drift
warning, and the stance of the foot nodes; read from the pipeline's filter state at most every
:data:`EVERY_S`, never per pose.
"""

from __future__ import annotations

import math
import time

import numpy as np

from fusion.orientation import method_module

__all__ = ["EVERY_S", "DRIFT_SIGMA_DEG_S", "DRIFT_NO_REST_S", "NodeHealth"]

#: the health is computed again after this long at the earliest, s
EVERY_S = 0.5

#: a bias uncertainty above this (deg/s) warns of drift: the filter's start value (its
#: ``bias_sigma_init``, 0.5) plus what 100 s without any bias measurement add (its
#: ``bias_forgetting_time``); the heading may then drift by about this much every second
DRIFT_SIGMA_DEG_S = 0.6

#: a node that has not rested for this long (s) while its heading gets no magnetometer
#: correction (disturbed, or no reference field: a 6D node) warns of drift: its bias was last
#: measured at rest that long ago and nothing holds its heading
DRIFT_NO_REST_S = 600.0


def _deg(x: float, digits: int = 3) -> float | None:
    return None if not math.isfinite(x) else round(math.degrees(x), digits)


class NodeHealth:
    """The health of a :class:`~backend.live.pipeline.LivePipeline`'s nodes.

    :meth:`nodes` returns ``{(gateway_id, node): dict}``; each dict holds ``rest`` (bool),
    ``mag_disturbed`` (bool), ``mag_reference`` (a reference field is known), ``mag_norm_dev``
    (relative, None without a reference), ``mag_dip_dev_deg``, ``mag_rejected_s``,
    ``bias_deg_s`` (3 floats, sensor frame), ``bias_sigma_deg_s``, ``no_rest_s`` (s since the node
    was last seen at rest, or since it was first seen), ``drift`` (bool: the bias uncertainty is
    above :data:`DRIFT_SIGMA_DEG_S`, or no rest for :data:`DRIFT_NO_REST_S` without a trusted
    magnetometer) and, for the nodes
    on the feet, ``stance`` (bool: the root holds that foot on the ground). Nodes whose
    orientation is not imucap's filter (a tracker's own, another method) get ``stance`` only.
    """

    def __init__(self, pipeline, every_s: float = EVERY_S):
        self.pipeline = pipeline
        self.every_s = every_s
        state_cls = getattr(method_module(pipeline.method), "State", None)
        self._state_cls = state_cls if hasattr(state_cls, "health") else None
        self._at = -math.inf
        self._cache: dict[tuple[int, int], dict] = {}
        self.last_rest: dict[tuple[int, int], float] = {}  # host time.time() a node was last at rest

    def nodes(self) -> dict[tuple[int, int], dict]:
        """Per node key its health (the last one computed, if less than ``every_s`` old)."""
        t = time.monotonic()
        if t - self._at >= self.every_s:
            self._cache = self._compute(time.time())
            self._at = t
        return self._cache

    def _compute(self, now: float) -> dict[tuple[int, int], dict]:
        pipe = self.pipeline
        fs = pipe.filter_state()
        keys = [(int(gw), int(n)) for gw, n in fs["keys"]]
        out: dict[tuple[int, int], dict] = {k: {} for k in keys}
        own = {(d["gateway_id"], d["node"]) for d in pipe.nodes() if d["orientation"] != "imucap"}
        if self._state_cls is not None and keys:
            h = self._state_cls(fs["rows"]).health()
            sigma_deg = np.degrees(h.bias_sigma_rad_s)
            for i, k in enumerate(keys):
                if k in own:
                    continue
                if h.rest_detected[i] or k not in self.last_rest:
                    self.last_rest[k] = now
                no_rest = now - self.last_rest[k]
                mag_ok = h.mag_reference_known[i] and not h.mag_disturbed[i]
                out[k] = {
                    "rest": bool(h.rest_detected[i]),
                    "mag_disturbed": bool(h.mag_disturbed[i]),
                    "mag_reference": bool(h.mag_reference_known[i]),
                    "mag_norm_dev": None
                    if not math.isfinite(h.mag_norm_deviation[i])
                    else round(float(h.mag_norm_deviation[i]), 4),
                    "mag_dip_dev_deg": _deg(float(h.mag_dip_deviation_rad[i]), 2),
                    "mag_rejected_s": round(float(h.mag_rejection_s[i]), 2),
                    "bias_deg_s": [_deg(float(b)) for b in h.bias_rad_s[i]],
                    "bias_sigma_deg_s": round(float(sigma_deg[i]), 3),
                    "no_rest_s": round(no_rest, 1),
                    "drift": bool(
                        sigma_deg[i] > DRIFT_SIGMA_DEG_S or (no_rest > DRIFT_NO_REST_S and not mag_ok)
                    ),
                }
        for actor in pipe.actors.values():
            for side in "lr":
                i = actor.stance_slots.get(side)
                if i is not None and side in actor.stance and i < len(keys):
                    out[keys[i]]["stance"] = bool(actor.stance[side])
        for k in list(self.last_rest):
            if k not in out:
                del self.last_rest[k]
        return out
