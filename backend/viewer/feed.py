"""Feeds the 3D view (:class:`backend.viewer.SkeletonViewer`) from the server's poses.

This is the object ``imucap serve`` passes as ``create_app(settings, viewer=...)``. It draws in
a child process of its own by default in the server (``process=True``, :mod:`backend.viewer.process`:
the view's Python never delays the pipeline) or in threads of this process (``process=False``);
the figure placement below is :class:`backend.viewer.figure_feed.FigureFeed`, which runs
wherever the viewer runs.

- ``attach``: mounts the view's pages and WebSocket relay (``/view/body``, ``/view/hand``, see
  ``docs/viewer.md``) on the app, behind the app's token (the auth middleware and, as a second
  lock, the relay's own dependency);
- ``start``: starts viser and subscribes to the pose hub: live poses, or the playback's while a
  playback runs (the trail is cleared when the source changes);
- every actor (suit) is drawn, as its own figure: side by side across the floor,
  ``figure_spacing_m`` (1 m) apart along y, in the order their first poses came;
- a figure that walks more than ``recentre_m`` (1.5 m) from its place on the floor is put back
  there (its trail restarts), 5 m while the body view's camera follows the figures
  (:mod:`backend.viewer.camera_follow`: they stay on the 12-m floor); None keeps world positions
  as they are (relative to each figure's first pose);
- with the view in its own process, poses are not sent as they come: each actor's newest is kept
  and sent at twice the draw rate (``max_rate_hz``; the child draws each actor's newest anyway),
  from a timer on the event loop, so pickling and the socket write stay out of the pose path and
  the child gets 60 poses a second per actor instead of every one (100 per suit);
- poses whose skeleton has fewer segments than the view's (a suit without finger nodes) are
  expanded: a segment without its own orientation takes its parent's (the fingers follow the
  hand, as :func:`fusion.skeleton.node_map.segment_orientations` does), joints from the view's FK.
"""

from __future__ import annotations

import asyncio
import logging
import secrets

from starlette.requests import HTTPConnection  # at module level: FastAPI resolves the annotation here

from backend.viewer.figure_feed import FigureViewParams

log = logging.getLogger("imucap.view")

__all__ = ["ViewFeed"]


class ViewFeed:
    """The server's 3D view: the object ``imucap serve`` passes as ``create_app(settings, viewer=...)``.

    Parameters
    ----------
    height_m, hands : the drawn skeleton (``build_body(height_m, hands=hands)``).
    max_rate_hz : float
        Scene updates per second at most (30).
    recentre_m, figure_spacing_m : see :class:`backend.viewer.figure_feed.FigureViewParams`.
    process : bool
        Draw in a child process (:mod:`backend.viewer.process`, the server's default since the
        10-minute soak: the view's Python no longer shares the pipeline's GIL), or in threads of
        this process (False: tests that read the viewer's scene, tools).
    private : bool
        With ``process=False``: viser's port refuses every request without a fresh random key that
        only the app's relay sends (:mod:`backend.viewer.viser_guard`; it guards every viser server
        this process starts afterwards, so tools that reach viser directly leave it off). The view's
        own process always has one.
    """

    def __init__(
        self,
        height_m: float = 1.75,
        hands: bool = True,
        max_rate_hz: float = 30.0,
        recentre_m: float | None = 1.5,
        figure_spacing_m: float = 1.0,
        process: bool = False,
        private: bool = False,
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
        view = FigureViewParams(height_m, hands, max_rate_hz, recentre_m, figure_spacing_m)
        if process:
            self.viewer = view_process.ViewProcess(view)
            self.feed = None
        else:
            self.feed = view.build()
            self.viewer = self.feed.viewer
            if private:  # viser in this process: its port takes the relay's key only
                self.viewer.require_key(secrets.token_urlsafe(32))
        self._ctx = None
        self._unsub = None
        # the view's process: each (source, actor)'s newest pose not sent yet, and the timer
        self._send_every_s = 0.5 / max_rate_hz
        self._unsent: dict[tuple[str, int], object] = {}
        self._send_timer: asyncio.TimerHandle | None = None
        self._last_send = float("-inf")  # loop time of the last send
        self._loop: asyncio.AbstractEventLoop | None = None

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
        self._loop = asyncio.get_running_loop()
        await self._loop.run_in_executor(None, self.viewer.start)
        self._unsub = ctx.poses.subscribe(self.on_pose)

    async def stop(self) -> None:
        if self._unsub is not None:
            self._unsub()
            self._unsub = None
        if self._send_timer is not None:
            self._send_timer.cancel()
            self._send_timer = None
        self._unsent.clear()
        await asyncio.get_running_loop().run_in_executor(None, self.viewer.stop)

    def on_pose(self, pose) -> None:
        ctx = self._ctx
        want = "playback" if ctx is not None and ctx.playback is not None else "live"
        if pose.source != want:
            return
        if self.feed is not None:
            self.feed.on_pose(pose, want)
        elif self._loop is None:  # not started on a loop (tools): at once
            self.viewer.send(pose, want)
        else:
            self._unsent[(want, pose.actor)] = pose
            if self._send_timer is None:  # on the sends' own beat, not a period after this pose
                due = self._last_send + self._send_every_s - self._loop.time()
                self._send_timer = self._loop.call_later(max(0.0, due), self._send_unsent)

    def _send_unsent(self) -> None:
        """The timer: every actor's newest pose since the last send, to the view's process."""
        self._send_timer = None
        self._last_send = self._loop.time()
        unsent, self._unsent = self._unsent, {}
        for (want, _actor), pose in unsent.items():
            self.viewer.send(pose, want)

    def stats(self) -> dict:
        """The view's counters (``GET /api/health`` -> ``view``)."""
        return self.viewer.stats() if self.feed is None else self.feed.stats()
