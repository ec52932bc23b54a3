"""What the 3D view is set up with: :class:`ViewerParams` (viser's address, the update rate,
the scene's look), the initial cameras (:class:`CameraView`, :data:`VIEWS`) and the counters a
viewer keeps (:class:`ViewerStats`).

Frames and units: world ENU, z up, metres.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from backend.viewer.camera_follow import FollowParams

__all__ = ["CameraView", "ViewerParams", "ViewerStats", "VIEWS"]


@dataclass(frozen=True)
class CameraView:
    """An initial camera for the viser client, world ENU m; given in the page URL."""

    position: tuple[float, float, float]
    look_at: tuple[float, float, float]
    up: tuple[float, float, float] = (0.0, 0.0, 1.0)

    def query(self) -> dict[str, str]:
        """The viser client's URL options for this camera (``initialCamera*``)."""

        def fmt(v):
            return ",".join(f"{x:.4g}" for x in v)

        return {
            "initialCameraPosition": fmt(self.position),
            "initialCameraLookAt": fmt(self.look_at),
            "initialCameraUp": fmt(self.up),
        }


#: the names of the views (``/view/<name>`` pages of :mod:`backend.viewer.relay`)
VIEWS = ("body", "hand")


@dataclass(frozen=True)
class ViewerParams:
    """Settings of :class:`backend.viewer.SkeletonViewer`.

    Attributes
    ----------
    host : str
        Interface viser listens on (default loopback: reach it through the relay).
    port : int
        viser's port; 0 (default) lets the OS pick a free one (read ``viewer.port``).
    max_rate_hz : float
        Upper bound of scene updates per second; poses in between are coalesced (120).
    flush_each_update : bool
        Send every scene update at once (default True); otherwise viser batches messages
        into ~1/60 s windows, which caps what browsers receive below 60 updates a second.
    show_axes : bool
        Draw every segment's axes (x red, y green, z blue) at its joint (default off).
    axes_length_m : float
        Length of the body segments' axes, m (fingers get a quarter).
    trail_points : int
        Points kept in the root's trail on the floor (default 600).
    trail_step_m : float
        A new trail point when the root moved this far horizontally, m (default 0.02).
    floor_z_m : float
        Height of the floor in the world, m (default 0).
    floor_size_m : float
        Side of the floor grid, m (default 12).
    hand_stage_origin : (3,) floats
        Where the hand stage is, world m: far from the body so the views never overlap.
    hand_spacing_m : float
        Each wrist sits this far left/right of the stage origin, m (default 0.11).
    body_camera, hand_camera : CameraView or None
        Initial cameras of the two views; None for the defaults (hand camera relative to
        ``hand_stage_origin``).
    follow : FollowParams
        The body view's follow camera (:mod:`backend.viewer.camera_follow`; on by default).
    """

    host: str = "127.0.0.1"
    port: int = 0
    max_rate_hz: float = 120.0
    flush_each_update: bool = True
    show_axes: bool = False
    axes_length_m: float = 0.08
    trail_points: int = 600
    trail_step_m: float = 0.02
    floor_z_m: float = 0.0
    floor_size_m: float = 12.0
    hand_stage_origin: tuple[float, float, float] = (0.0, 0.0, -40.0)
    hand_spacing_m: float = 0.11
    body_camera: CameraView | None = None
    hand_camera: CameraView | None = None
    follow: FollowParams = FollowParams()

    def __post_init__(self):
        if not (self.max_rate_hz > 0):
            raise ValueError(f"max_rate_hz must be positive, got {self.max_rate_hz}")
        if self.trail_points < 2:
            raise ValueError(f"trail_points must be at least 2, got {self.trail_points}")
        if not (self.trail_step_m > 0):
            raise ValueError(f"trail_step_m must be positive, got {self.trail_step_m}")
        if not 0 <= self.port <= 65535:
            raise ValueError(f"port must be 0..65535, got {self.port}")

    def camera(self, view: str) -> CameraView:
        """The initial camera of ``view`` (``"body"`` or ``"hand"``)."""
        if view == "body":
            return self.body_camera or CameraView((1.9, 2.5, 1.45), (0.15, 0.0, 0.85))
        if view == "hand":
            if self.hand_camera is not None:
                return self.hand_camera
            o = np.asarray(self.hand_stage_origin, dtype=float)
            return CameraView(tuple(o + (0.31, 0.12, 0.17)), tuple(o + (0.0, 0.0, 0.085)))
        raise ValueError(f"unknown view {view!r}; expected one of {VIEWS}")


@dataclass
class ViewerStats:
    """Counters of a viewer (read with :meth:`backend.viewer.SkeletonViewer.stats`).

    published: poses accepted by :meth:`~backend.viewer.SkeletonViewer.publish`; rejected: refused (NaN/inf);
    drawn: scene updates made (each draws the newest pose of every figure that has one);
    coalesced: accepted poses replaced by a newer one of their figure before being drawn;
    draw_s_last / draw_s_mean / draw_s_max: time of one scene update, s; errors: failed updates.
    """

    published: int = 0
    rejected: int = 0
    drawn: int = 0
    coalesced: int = 0
    draw_s_last: float = 0.0
    draw_s_mean: float = 0.0
    draw_s_max: float = 0.0
    errors: int = 0
    last_error: str | None = None
