"""Feeds the 3D view (:class:`backend.viewer.SkeletonViewer`) from the server's poses.

This is the object ``imucap serve`` passes as ``create_app(settings, viewer=...)``. It draws in
a child process of its own by default in the server (``process=True``, :mod:`backend.viewer.process`:
the view's Python never delays the pipeline) or in threads of this process (``process=False``);
the figure placement below is :class:`FigureFeed`, which runs wherever the viewer runs.

- ``attach``: mounts the view's pages and WebSocket relay (``/view/body``, ``/view/hand``, see
  ``docs/viewer.md``) on the app, behind the app's token (the auth middleware and, as a second
  lock, the relay's own dependency);
- ``start``: starts viser and subscribes to the pose hub: live poses, or the playback's while a
  playback runs (the trail is cleared when the source changes);
- every actor (suit) is drawn, as its own figure: side by side across the floor,
  ``figure_spacing_m`` (1 m) apart along y, in the order their first poses came;
- the view's camera is fixed (URL options), so a figure that walks more than ``recentre_m``
  (1.5 m) from its place on the floor is put back there (its trail restarts); None keeps world
  positions as they are (relative to each figure's first pose);
- poses whose skeleton has fewer segments than the view's (a suit without finger nodes) are
  expanded: a segment without its own orientation takes its parent's (the fingers follow the
  hand, as :func:`fusion.skeleton.node_map.segment_orientations` does), joints from the view's FK.
"""

from __future__ import annotations

import asyncio
import logging

import numpy as np
from starlette.requests import HTTPConnection  # at module level: FastAPI resolves the annotation here

log = logging.getLogger("imucap.view")

__all__ = ["FigureFeed", "ViewFeed"]


class FigureFeed:
    """Draws poses into a :class:`backend.viewer.SkeletonViewer`: one figure per actor, side by
    side, put back on its place when it walks off (see the module docstring). Runs where the
    viewer runs: in the server (``ViewFeed(process=False)``) or in the view's own process
    (:mod:`backend.viewer.process`).

    Parameters
    ----------
    viewer : backend.viewer.SkeletonViewer
    recentre_m : float or None
        A figure more than this far (horizontally, m) from its place is put back there (1.5).
    figure_spacing_m : float
        Distance between the actors' places along y, m (1.0).
    """

    def __init__(self, viewer, recentre_m: float | None = 1.5, figure_spacing_m: float = 1.0):
        self.viewer = viewer
        self.skeleton = viewer.skeleton
        self._map: dict[tuple, np.ndarray] = {}
        self.recentre_m = recentre_m
        self.figure_spacing_m = figure_spacing_m
        self._figure_of: dict[int, int] = {}  # actor -> its figure in the view
        self._offset: dict[int, np.ndarray] = {}  # actor -> where its figure was put back (world, horizontal)
        self._shown_source: str | None = None
        self.errors = 0

    # ---- poses -------------------------------------------------------------------------------
    def _index(self, segments: tuple[str, ...], parents: tuple[int, ...]) -> np.ndarray:
        """For each view segment, the pose segment whose orientation it takes."""
        key = (segments, parents)
        idx = self._map.get(key)
        if idx is None:
            pos = {s: i for i, s in enumerate(segments)}
            sk = self.skeleton
            idx = np.zeros(len(sk.segments), np.int64)
            for i, s in enumerate(sk.segments):
                j = s
                while j not in pos and sk.parents[sk.index(j)] is not None:
                    j = sk.parents[sk.index(j)]
                idx[i] = pos.get(j, 0)
            self._map[key] = idx
        return idx

    def on_pose(self, pose, want: str) -> None:
        """Draw ``pose`` if it is of the source shown (``want``: "live" or "playback"); a change
        of source clears the figures and their trails."""
        if pose.source != want:
            return
        if want != self._shown_source:
            self._shown_source = want
            self._figure_of, self._offset = {}, {}
            self.viewer.set_figure_count(1)
            self.viewer.clear_trail()
        k = self._figure_of.get(pose.actor)
        if k is None:
            k = self._figure_of[pose.actor] = len(self._figure_of)
            self.viewer.set_figure_count(len(self._figure_of))
        root = pose.p_world_root
        offset = self._offset.get(pose.actor)
        restart = offset is None or (
            self.recentre_m is not None and np.hypot(*(root[:2] - offset[:2])) > self.recentre_m
        )
        if restart:
            offset = self._offset[pose.actor] = np.array([root[0], root[1], 0.0])
        n = len(self._figure_of)
        shift = np.array([0.0, (k - (n - 1) / 2) * self.figure_spacing_m, 0.0]) - offset
        try:
            if pose.segments == self.skeleton.segments:
                self.viewer.publish(
                    pose.q_world_segment,
                    pose.p_world_joint + shift,
                    root + shift,
                    figure=k,
                    restart_trail=restart,
                )
            else:
                q = pose.q_world_segment[self._index(pose.segments, pose.parents)]
                self.viewer.publish(q, None, root + shift, figure=k, restart_trail=restart)
        except ValueError as exc:  # a skeleton the view cannot draw: count, never stop the pipeline
            self.errors += 1
            if self.errors == 1:
                log.warning("the 3D view cannot draw this pose: %s", exc)

    def stats(self) -> dict:
        """The view's counters: the viewer's, the actors drawn, the source shown, feed errors."""
        import dataclasses

        return {
            **dataclasses.asdict(self.viewer.stats()),
            "running": self.viewer.running,
            "source": self._shown_source,
            "actors": list(self._figure_of),
            "feed_errors": self.errors,
        }


class ViewFeed:
    """The server's 3D view: the object ``imucap serve`` passes as ``create_app(settings, viewer=...)``.

    Parameters
    ----------
    height_m, hands : the drawn skeleton (``build_body(height_m, hands=hands)``).
    max_rate_hz : float
        Scene updates per second at most (30).
    recentre_m, figure_spacing_m : see :class:`FigureFeed`.
    process : bool
        Draw in a child process (:mod:`backend.viewer.process`, the server's default since the
        10-minute soak: the view's Python no longer shares the pipeline's GIL), or in threads of
        this process (False: tests that read the viewer's scene, tools).
    """

    def __init__(
        self,
        height_m: float = 1.75,
        hands: bool = True,
        max_rate_hz: float = 30.0,
        recentre_m: float | None = 1.5,
        figure_spacing_m: float = 1.0,
        process: bool = False,
    ):
        # 30 scene updates/s: each costs ~2 ms of Python; in the server's process at 60/s the soak
        # (3 suits x 40 nodes) measured p99 pose latency 5.4-12 ms, at 30/s 3.6 ms
        from backend.viewer import process as view_process

        if process and not view_process.supported():
            log.info(
                "this platform cannot run the 3D view in a process of its own: drawing it in the server's"
            )
            process = False
        self.process = process
        self.figure_spacing_m = figure_spacing_m
        if process:
            from backend.viewer.process import ViewProcess

            self.viewer = ViewProcess(height_m, hands, max_rate_hz, recentre_m, figure_spacing_m)
            self.feed = None
        else:
            from backend.viewer import SkeletonViewer, ViewerParams
            from fusion.skeleton.body_model import build_body

            self.viewer = SkeletonViewer(
                build_body(height_m, hands=hands), ViewerParams(max_rate_hz=max_rate_hz)
            )
            self.feed = FigureFeed(self.viewer, recentre_m, figure_spacing_m)
        self._ctx = None
        self._unsub = None

    # ---- the seam ---------------------------------------------------------------------------
    def attach(self, app, ctx) -> None:
        """Mount the view's pages and WebSocket relay behind the app's token."""
        from fastapi import HTTPException

        from backend.viewer.relay import mount_viewer

        def require_token(conn: HTTPConnection) -> None:
            ok, _ = ctx.auth.check_scope(conn.scope)
            if not ok:
                raise HTTPException(401, "the 3D view needs the server's access token (open the printed URL)")

        mount_viewer(app, self.viewer, require_token)
        self._ctx = ctx

    async def start(self, ctx) -> None:
        self._ctx = ctx
        await asyncio.get_running_loop().run_in_executor(None, self.viewer.start)
        self._unsub = ctx.poses.subscribe(self.on_pose)

    async def stop(self) -> None:
        if self._unsub is not None:
            self._unsub()
            self._unsub = None
        await asyncio.get_running_loop().run_in_executor(None, self.viewer.stop)

    def on_pose(self, pose) -> None:
        ctx = self._ctx
        want = "playback" if ctx is not None and ctx.playback is not None else "live"
        if pose.source != want:
            return
        if self.feed is None:
            self.viewer.send(pose, want)
        else:
            self.feed.on_pose(pose, want)

    def stats(self) -> dict:
        """The view's counters (``GET /api/health`` -> ``view``)."""
        return self.viewer.stats() if self.feed is None else self.feed.stats()
