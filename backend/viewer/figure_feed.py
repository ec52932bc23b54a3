"""The actors' figures in the 3D view: :class:`FigureFeed` draws poses into a
:class:`backend.viewer.SkeletonViewer`, one figure per actor, side by side across the floor,
put back on its place when it walks off; :class:`FigureViewParams` says which view to draw and
:meth:`FigureViewParams.build` makes the viewer and its feed.

It runs wherever the viewer runs: in the server (:class:`backend.viewer.feed.ViewFeed` with
``process=False``) or in the view's own process (:mod:`backend.viewer.process`). See
:mod:`backend.viewer.feed` for the placement rules.

Each figure is drawn with its actor's own proportions (``Pose.body``: height and measured
segment lengths) and the coupled neck and clavicles (:mod:`fusion.skeleton.coupled_joints`): the
view's skeleton is ``coupled_skeleton(build_body(...))``, the pose's segments give the body's
orientations and :func:`~fusion.skeleton.coupled_joints.coupled_orientations` the coupled
joints'; the feet the pose's root estimate holds on the ground (``Pose.stance``) get contact
markers.
"""

from __future__ import annotations

import dataclasses
import logging
from dataclasses import dataclass

import numpy as np

from backend.viewer.finger_note import FingerNote
from fusion.skeleton.body_model import BodyProportions, Skeleton, build_body
from fusion.skeleton.coupled_joints import COUPLED_SEGMENTS, coupled_orientations, coupled_skeleton

log = logging.getLogger("imucap.view")

__all__ = ["FigureFeed", "FigureViewParams"]


@dataclass(frozen=True)
class FigureViewParams:
    """The 3D view the server draws.

    Attributes
    ----------
    height_m : float
        Actor height of the drawn skeleton until an actor's pose says its own, m
        (``coupled_skeleton(build_body(height_m, hands=hands))``; 1.75).
    hands : bool
        Draw the hands (the hand view needs them; default True).
    max_rate_hz : float
        Scene updates per second at most (30; :class:`backend.viewer.ViewerParams`).
    recentre_m : float or None
        A figure more than this far (horizontally, m) from its place is put back there (1.5);
        None keeps world positions.
    figure_spacing_m : float
        Distance between the actors' places along y, m (1.0).
    follow_recentre_m : float
        ``recentre_m`` while the view's camera follows the figures, m (5.0: no jumps back while
        the camera keeps up, and the figures stay on the 12-m floor grid).
    """

    height_m: float = 1.75
    hands: bool = True
    max_rate_hz: float = 30.0
    recentre_m: float | None = 1.5
    figure_spacing_m: float = 1.0
    follow_recentre_m: float = 5.0

    def build(self) -> FigureFeed:
        """A (not started) :class:`backend.viewer.SkeletonViewer` of this view and its
        :class:`FigureFeed` (the viewer is ``feed.viewer``)."""
        from backend.viewer import SkeletonViewer, ViewerParams

        viewer = SkeletonViewer(
            coupled_skeleton(build_body(self.height_m, hands=self.hands)),
            ViewerParams(max_rate_hz=self.max_rate_hz),
        )
        return FigureFeed(viewer, self.recentre_m, self.figure_spacing_m, self.follow_recentre_m)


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
    follow_recentre_m : float
        ``recentre_m`` while the viewer's camera follows (``viewer.follow``), m (5.0).
    """

    def __init__(
        self,
        viewer,
        recentre_m: float | None = 1.5,
        figure_spacing_m: float = 1.0,
        follow_recentre_m: float = 5.0,
    ):
        self.viewer = viewer
        self.skeleton = viewer.skeleton
        self._map: dict[tuple, np.ndarray] = {}
        self.recentre_m = recentre_m
        self.follow_recentre_m = follow_recentre_m
        self.figure_spacing_m = figure_spacing_m
        self._figure_of: dict[int, int] = {}  # actor -> its figure in the view
        self._offset: dict[int, np.ndarray] = {}  # actor -> where its figure was put back (world, horizontal)
        self._shown_source: str | None = None
        self.errors = 0
        self.finger_note = FingerNote(viewer)  # the hand view says when no finger nodes are present
        sk = self.skeleton
        self._coupled = all(s in sk for s in COUPLED_SEGMENTS)
        self._hands = any(s.startswith("thumb") for s in sk.segments)
        #: the segments the poses give (the view's but the coupled ones)
        self._base = tuple(s for s in sk.segments if not (self._coupled and s in COUPLED_SEGMENTS))
        self._skeletons: dict[tuple, Skeleton] = {}  # an actor's proportions -> its figure
        self._body_of: dict[int, BodyProportions] = {}  # figure -> the proportions it is drawn with

    # ---- poses -------------------------------------------------------------------------------
    def _index(self, segments: tuple[str, ...], parents: tuple[int, ...]) -> np.ndarray:
        """For each view segment, the pose segment whose orientation it takes."""
        key = (segments, parents)
        idx = self._map.get(key)
        if idx is None:
            pos = {s: i for i, s in enumerate(segments)}
            sk = self.skeleton
            idx = np.zeros(len(self._base), np.int64)
            for i, s in enumerate(self._base):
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
            self._figure_of, self._offset, self._body_of = {}, {}, {}
            self.viewer.set_figure_count(1)
            self.viewer.set_figure_skeleton(0, None)
            self.viewer.clear_trail()
        k = self._figure_of.get(pose.actor)
        if k is None:
            k = self._figure_of[pose.actor] = len(self._figure_of)
            self.viewer.set_figure_count(len(self._figure_of))
        root = pose.p_world_root
        offset = self._offset.get(pose.actor)
        limit = self.recentre_m
        if limit is not None and getattr(self.viewer, "follow", False):
            limit = max(limit, self.follow_recentre_m)
        restart = offset is None or (limit is not None and np.hypot(*(root[:2] - offset[:2])) > limit)
        if restart:
            offset = self._offset[pose.actor] = np.array([root[0], root[1], 0.0])
        if k == 0:  # the hand stage shows figure 0's hands
            self.finger_note.update(pose.segments)
        n = len(self._figure_of)
        shift = np.array([0.0, (k - (n - 1) / 2) * self.figure_spacing_m, 0.0]) - offset
        try:
            body = getattr(pose, "body", None)
            if body is not None and self._body_of.get(k) != body:
                self._body_of[k] = body
                self.viewer.set_figure_skeleton(k, self.skeleton_of(body))
            q = pose.q_world_segment[self._index(pose.segments, pose.parents)]
            if self._coupled:
                q = coupled_orientations(self.skeleton, self._base, q)
            stance = tuple(getattr(pose, "stance", ()))
            self.viewer.publish(q, None, root + shift, figure=k, restart_trail=restart, stance=stance)
        except ValueError as exc:  # a skeleton the view cannot draw: count, never stop the pipeline
            self.errors += 1
            if self.errors == 1:
                log.warning("the 3D view cannot draw this pose: %s", exc)

    def skeleton_of(self, body: BodyProportions) -> Skeleton:
        """The view's skeleton with ``body``'s proportions (made once per proportions)."""
        key = (body.height_m, tuple(sorted(body.lengths_m.items())))
        sk = self._skeletons.get(key)
        if sk is None:
            sk = build_body(body.height_m, lengths=body.lengths_m, hands=self._hands)
            sk = self._skeletons[key] = coupled_skeleton(sk) if self._coupled else sk
        return sk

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
