"""The actors' figures in the 3D view: :class:`FigureFeed` draws poses into a
:class:`backend.viewer.SkeletonViewer`, one figure per actor, side by side across the floor,
put back on its place when it walks off; :class:`FigureViewParams` says which view to draw and
:meth:`FigureViewParams.build` makes the viewer and its feed.

It runs wherever the viewer runs: in the server (:class:`backend.viewer.feed.ViewFeed` with
``process=False``) or in the view's own process (:mod:`backend.viewer.process`). See
:mod:`backend.viewer.feed` for the placement rules.
"""

from __future__ import annotations

import dataclasses
import logging
from dataclasses import dataclass

import numpy as np

from backend.viewer.finger_note import FingerNote

log = logging.getLogger("imucap.view")

__all__ = ["FigureFeed", "FigureViewParams"]


@dataclass(frozen=True)
class FigureViewParams:
    """The 3D view the server draws.

    Attributes
    ----------
    height_m : float
        Actor height of the drawn skeleton, m (``build_body(height_m, hands=hands)``; 1.75).
    hands : bool
        Draw the hands (the hand view needs them; default True).
    max_rate_hz : float
        Scene updates per second at most (30; :class:`backend.viewer.ViewerParams`).
    recentre_m : float or None
        A figure more than this far (horizontally, m) from its place is put back there (1.5);
        None keeps world positions.
    figure_spacing_m : float
        Distance between the actors' places along y, m (1.0).
    """

    height_m: float = 1.75
    hands: bool = True
    max_rate_hz: float = 30.0
    recentre_m: float | None = 1.5
    figure_spacing_m: float = 1.0

    def build(self) -> FigureFeed:
        """A (not started) :class:`backend.viewer.SkeletonViewer` of this view and its
        :class:`FigureFeed` (the viewer is ``feed.viewer``)."""
        from backend.viewer import SkeletonViewer, ViewerParams
        from fusion.skeleton.body_model import build_body

        viewer = SkeletonViewer(
            build_body(self.height_m, hands=self.hands), ViewerParams(max_rate_hz=self.max_rate_hz)
        )
        return FigureFeed(viewer, recentre_m=self.recentre_m, figure_spacing_m=self.figure_spacing_m)


class FigureFeed:
    """Draws poses into a :class:`backend.viewer.SkeletonViewer`: one figure per actor, side by
    side, put back on its place when it walks off (the rules: :mod:`backend.viewer.feed`). Runs
    where the viewer runs: in the server (``ViewFeed(process=False)``) or in the view's own
    process (:mod:`backend.viewer.process`).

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
        self.finger_note = FingerNote(viewer)  # the hand view says when no finger nodes are present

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
        if k == 0:  # the hand stage shows figure 0's hands
            self.finger_note.update(pose.segments)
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
        return {
            **dataclasses.asdict(self.viewer.stats()),
            "running": self.viewer.running,
            "source": self._shown_source,
            "actors": list(self._figure_of),
            "feed_errors": self.errors,
            "finger_nodes": self.finger_note.finger_nodes,
        }
