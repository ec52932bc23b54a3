"""The body view's follow camera: every body-view browser's camera looks at the figures, smoothly,
with the whole of them in view.

:class:`CameraFollow` keeps a target: the middle of the figures' extent (their drawn joints and
ends), low-pass filtered with the time constant ``FollowParams.smoothing_s`` so the camera glides
after a walking figure instead of shaking with each step; and a radius, the farthest drawn point
from the target (filtered the same way). On every scene update, for each browser of the body
view whose camera viser knows (a browser reports its camera when it connects and whenever it
moves), the camera keeps the direction the user looks from (orbiting stays free) and is put at
``look_at = target``, ``position = target + direction * distance``; the distance is the user's,
but at least what frames the whole sphere of that radius in the narrower of the camera's two
fields of view (:func:`framing_distance`: a phone held upright is narrow across, so the camera
backs off until the figure fits from side to side). Zooming in closer than that is undone while
following: switch "Follow camera" off to look closer.

The hand view's browsers (same viser server, their cameras at the hand stage far below the floor)
are left alone: a camera whose ``look_at`` is within ``hand_view_radius_m`` of the hand stage is a
hand view's.

Frames and units: world ENU, z up, metres; fields of view in rad.
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass

import numpy as np

__all__ = ["FollowParams", "CameraFollow", "framing_distance", "smooth"]


@dataclass(frozen=True)
class FollowParams:
    """Settings of the follow camera (:class:`CameraFollow`).

    Attributes
    ----------
    enabled : bool
        Follow from the start (the "Follow camera" checkbox; default on).
    smoothing_s : float
        Time constant of the target's and the radius' low-pass, s (0.4): a step of the figure
        is 63 % followed after this long; 0 follows at once.
    margin : float
        The framed sphere's radius is the figures' extent times this (1.15: some floor around
        the feet and room above the head).
    min_radius_m : float
        Frame at least a sphere of this radius, m (0.6).
    hand_view_radius_m : float
        A camera looking at a point this close to the hand stage is a hand view's, m (5).
    """

    enabled: bool = True
    smoothing_s: float = 0.4
    margin: float = 1.15
    min_radius_m: float = 0.6
    hand_view_radius_m: float = 5.0

    def __post_init__(self):
        if not self.smoothing_s >= 0:
            raise ValueError(f"smoothing_s must be >= 0, got {self.smoothing_s}")
        if not self.margin >= 1:
            raise ValueError(f"margin must be >= 1, got {self.margin}")
        if not self.min_radius_m > 0:
            raise ValueError(f"min_radius_m must be positive, got {self.min_radius_m}")


def smooth(previous, new, dt_s: float, smoothing_s: float):
    """One step of a first-order low-pass from ``previous`` towards ``new`` after ``dt_s`` s
    (time constant ``smoothing_s`` s); ``new`` itself when there is no ``previous`` or no smoothing."""
    if previous is None or smoothing_s <= 0:
        return new
    a = 1.0 - math.exp(-max(dt_s, 0.0) / smoothing_s)
    return previous + a * (np.asarray(new) - previous)


def framing_distance(radius_m: float, fov_vertical_rad: float, aspect: float) -> float:
    """Distance (m) from which a sphere of ``radius_m`` fills the narrower field of view of a
    camera with vertical field of view ``fov_vertical_rad`` and ``aspect`` (width / height)."""
    half_v = 0.5 * fov_vertical_rad
    half_h = math.atan(math.tan(half_v) * aspect)
    return radius_m / math.sin(min(half_v, half_h))


class CameraFollow:
    """The follow camera of one viser server (see the module docstring).

    Parameters
    ----------
    server : viser.ViserServer or None
        Whose browsers' cameras follow; None keeps the target only (tests, tools).
    params : FollowParams
    hand_stage_origin : (3,) floats
        Where the hand stage is, world m (``ViewerParams.hand_stage_origin``).
    """

    def __init__(self, server, params: FollowParams, hand_stage_origin):
        self.params = params
        self.enabled = params.enabled
        self._stage = np.asarray(hand_stage_origin, dtype=float)
        self._lock = threading.Lock()
        self._cameras: dict[int, object] = {}  # client id -> its camera, once the browser reported it
        self.target: np.ndarray | None = None
        self.radius_m: float | None = None
        self._t: float | None = None
        self.moves = 0  # camera updates sent

        if server is not None:
            server.on_client_connect(self._connect)
            server.on_client_disconnect(self._disconnect)

    def _connect(self, client) -> None:
        @client.camera.on_update
        def _(camera) -> None:
            with self._lock:
                self._cameras[client.client_id] = camera

    def _disconnect(self, client) -> None:
        with self._lock:
            self._cameras.pop(client.client_id, None)

    def update(self, points: list[np.ndarray], now_s: float) -> None:
        """Follow the figures' drawn points (each figure's ``(K, 3)`` world m) at time ``now_s``
        (s, monotonic): move the target, then every body view's camera if following."""
        pts = np.concatenate([np.asarray(p, dtype=float).reshape(-1, 3) for p in points])
        if not len(pts) or not np.all(np.isfinite(pts)):
            return
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        centre = 0.5 * (lo + hi)
        radius = max(
            self.params.margin * float(np.linalg.norm(pts - centre, axis=1).max()), self.params.min_radius_m
        )
        dt = 0.0 if self._t is None else now_s - self._t
        self._t = now_s
        self.target = smooth(self.target, centre, dt, self.params.smoothing_s)
        self.radius_m = float(smooth(self.radius_m, radius, dt, self.params.smoothing_s))
        if not self.enabled:
            return
        with self._lock:
            cameras = list(self._cameras.values())
        for cam in cameras:
            self._move(cam)

    def _move(self, cam) -> None:
        look_at = np.asarray(cam.look_at, dtype=float)
        if np.linalg.norm(look_at - self._stage) < self.params.hand_view_radius_m:
            return  # a hand view
        offset = np.asarray(cam.position, dtype=float) - look_at
        d = float(np.linalg.norm(offset))
        direction = offset / d if d > 1e-6 else np.array([0.6, 0.8, 0.3]) / np.linalg.norm([0.6, 0.8, 0.3])
        need = framing_distance(self.radius_m, float(cam.fov), float(cam.aspect))
        target = self.target
        position = target + direction * max(d, need)
        if np.allclose(look_at, target, atol=1e-4) and np.allclose(cam.position, position, atol=1e-4):
            return
        cam.position = position  # viser moves look_at with it (by the same offset) ...
        cam.look_at = target  # ... so the target goes second
        self.moves += 1
