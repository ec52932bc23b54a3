"""Glue between the server and the 3D view: ``create_app(settings, viewer=AppViewer())``.

- ``attach``: mounts the viser relay (``/view/body``, ``/view/hand``) behind the app's token
  middleware;
- ``start``: starts the :class:`~backend.viewer.SkeletonViewer` and feeds it every pose of the
  app's :class:`~backend.poses.PoseHub`: the live poses, or the playback's while one plays;
- with the demo suit, each calibration wizard step makes the virtual actor perform it
  (``VirtualSuit.perform``: still, rotate, npose, tpose, walk), so the wizard runs without hardware;
  once the result is computed the actor stands in the N-pose.

The cameras look at the origin: the scene is drawn relative to a centre that jumps to the figure
whenever it walks more than ``RECENTRE_M`` away (the root trail restarts then).
The viewer's skeleton has fingers (the hand view needs them); segments the pose does not carry
(fingers without finger nodes) follow their parent.
"""

from __future__ import annotations

import asyncio
import logging

import numpy as np

__all__ = ["AppViewer"]

log = logging.getLogger("imucap.viewer")

#: demo suit: the wizard's capture window opens this much later than asked (the suit generates
#: 1 s ahead and blends into each action over 1 s)
DEMO_LEAD_S = 2.5
#: the scene re-centres on the figure when it is this far (horizontally) from the view's centre, m
RECENTRE_M = 2.0


class AppViewer:
    def __init__(self):
        self.viewer = None
        self.ctx = None
        self._unsubscribe = None
        self._map_key = None
        self._index: list[int] = []
        self._parent: list[int] = []
        self._source = None
        self._centre = np.zeros(2)

    # ---- seam of backend.app ----------------------------------------------------------------
    def attach(self, app, ctx) -> None:
        from backend.viewer import SkeletonViewer
        from backend.viser_relay import mount_viewer
        from fusion.body_model import build_body

        self.ctx = ctx
        self.viewer = SkeletonViewer(build_body(ctx.settings.height_m, hands=True))
        mount_viewer(app, self.viewer)  # the app's AuthMiddleware guards these routes too

    async def start(self, ctx) -> None:
        self.ctx = ctx
        await asyncio.get_running_loop().run_in_executor(None, self.viewer.start)
        self._unsubscribe = ctx.poses.subscribe(self._on_pose)
        if ctx.suit_runner is not None and ctx.wizard is not None:
            self._follow_wizard(ctx.wizard, ctx.suit_runner.suit)

    async def stop(self) -> None:
        if self._unsubscribe is not None:
            self._unsubscribe()
            self._unsubscribe = None
        if self.viewer is not None:
            await asyncio.get_running_loop().run_in_executor(None, self.viewer.stop)

    # ---- poses -> scene -----------------------------------------------------------------------
    def _on_pose(self, pose) -> None:
        pb = self.ctx.playback
        want = "playback" if pb is not None and not pb.status().get("done") else "live"
        if pose.source != want:
            return
        root = np.asarray(pose.p_world_root, dtype=float)
        if want != self._source or np.hypot(*(root[:2] - self._centre)) > RECENTRE_M:
            # keep the figure in the cameras' view (they look at the origin): re-centre on it
            self._source = want
            self._centre = root[:2].copy()
            self.viewer.clear_trail()
        key = (pose.segments, pose.parents)
        if key != self._map_key:
            self._index, self._parent = self._mapping(pose.segments)
            self._map_key = key
        q = np.empty((len(self._index), 4))
        for i, (j, par) in enumerate(zip(self._index, self._parent)):
            q[i] = pose.q_world_segment[j] if j >= 0 else q[par] if par >= 0 else (1.0, 0.0, 0.0, 0.0)
        self.viewer.publish(q, None, root - np.array([self._centre[0], self._centre[1], 0.0]))

    def _mapping(self, segments) -> tuple[list[int], list[int]]:
        """For each viewer segment: its index in the pose (-1: follow the parent) and its parent's index."""
        sk = self.viewer.skeleton
        at = {s: i for i, s in enumerate(segments)}
        own = {s: i for i, s in enumerate(sk.segments)}
        return [at.get(s, -1) for s in sk.segments], [own.get(p, -1) if p else -1 for p in sk.parents]

    # ---- the demo actor follows the wizard ------------------------------------------------------
    @staticmethod
    def _follow_wizard(wizard, suit) -> None:
        start_step = wizard.start_step

        def start_and_perform(step: str, duration_s):
            out = start_step(step, duration_s)
            st = wizard.steps.get(step)
            if st is not None:  # the actor needs about 2 s to get there: the window opens then
                st["t_start"] += DEMO_LEAD_S
                st["t_end"] += DEMO_LEAD_S
            try:
                suit.perform(step)
            except Exception:  # noqa: BLE001 - the demo actor is a convenience, never a failure
                log.exception("the demo suit cannot perform %r", step)
            return out

        compute = wizard.compute

        def compute_then_stand():
            try:
                return compute()
            finally:  # the actor stands (N-pose) while the result is looked at, and afterwards
                try:
                    suit.perform("npose")
                except Exception:  # noqa: BLE001
                    log.exception("the demo suit cannot stand")

        wizard.start_step = start_and_perform
        wizard.compute = compute_then_stand
