"""The live 3D scene: a skeleton drawn by viser, updated from poses published by the pipeline.

:class:`SkeletonViewer` owns a :class:`viser.ViserServer` (its own daemon thread and port,
listening on loopback by default: :mod:`backend.viewer.relay` puts it behind the FastAPI app
and its token) and one drawing thread. The scene:

- the body: bones, joint balls, palm plates (batched meshes), optional per-segment axes
  (batched axes), a floor grid, the root's trail on the floor (line segments) and a contact
  marker on the floor under each foot in stance (``publish(..., stance=)``);
- the hand stage: both hands again, in their palm frames, at a fixed place away from the
  body (see :mod:`backend.viewer.geometry`), for the hand view.

Several figures (actors, one per suit) share the scene: :meth:`SkeletonViewer.set_figure_count`,
then ``publish(..., figure=k)``; each may have its own proportions
(:meth:`SkeletonViewer.set_figure_skeleton`). Every figure's instances sit in the same batched handles,
figure after figure, so an update costs the same handful of property updates whatever the
number of figures; the hand stage shows figure 0's hands.

:meth:`SkeletonViewer.publish` is cheap and thread-safe: it checks and copies the pose and
keeps only the latest one of each figure; the drawing thread takes them and updates every
handle, at most ``ViewerParams.max_rate_hz`` times a second. A pose with NaN or infinite
values is refused (counted, never drawn), so a glitch never reaches the browser. Playback
publishes into the same scene. A pose whose lowest sole point is below the floor is drawn raised
onto it (:meth:`backend.viewer.figure_state.FigureBody.floor_lift`). The body view's cameras
follow the figures (:mod:`backend.viewer.camera_follow`, the "Follow camera" checkbox).

Its settings and counters are in :mod:`backend.viewer.params`, the viser nodes it draws with
in :mod:`backend.viewer.handles`, each figure's state in :mod:`backend.viewer.figure_state`.

Frames and units: world ENU, z up, metres; quaternions ``wxyz`` (``q_world_segment``).

This module is long because :class:`SkeletonViewer` is one object that the publishing threads and
its drawing thread share: the pending poses, the figures' skeletons, the counters and the scene's
rebuild are read and written together under its two locks, which splitting it would spread apart
(the figures, the handles, the controls and the follow camera are modules of their own).
"""

from __future__ import annotations

import contextlib
import io
import logging
import threading
import time
from dataclasses import dataclass

import numpy as np

from backend.viewer import geometry as geo
from backend.viewer import viser_guard
from backend.viewer.camera_follow import CameraFollow
from backend.viewer.figure_state import (
    Figure,
    FigureBody,
    checked_pose,
    placed_all,
    stacked_contacts,
    stacked_pose,
    trail_segments,
)
from backend.viewer.handles import SceneHandles
from backend.viewer.params import CameraView, ViewerParams, ViewerStats
from backend.viewer.scene_gui import build_gui
from fusion.skeleton.body_model import Skeleton

__all__ = ["SkeletonViewer"]

log = logging.getLogger(__name__)


@dataclass
class _Pending:
    q: np.ndarray
    joints: np.ndarray | None
    root: np.ndarray | None
    restart_trail: bool = False
    stance: tuple[str, ...] = ()


class SkeletonViewer:
    """The live 3D view of one skeleton, drawn for one or several figures (see the module docstring).

    Parameters
    ----------
    skeleton : fusion.skeleton.body_model.Skeleton
        What is drawn (every figure); poses must give its segments in its order. Build it with
        ``build_body(height, hands=True)`` so the hand view has fingers (segments without a
        node follow their parent, see :func:`fusion.skeleton.node_map.segment_orientations`).
    params : ViewerParams

    Use::

        viewer = SkeletonViewer(build_body(1.75, hands=True)).start()
        viewer.publish(q_world_segment, pose.joints, p_world_root)   # from any thread
        viewer.stop()
    """

    def __init__(self, skeleton: Skeleton, params: ViewerParams = ViewerParams()):
        self.params = params
        self._use_skeleton(skeleton)
        self._server = None
        self._lock = threading.Lock()  # pending pose and counters
        self._scene_lock = threading.RLock()  # handles (draw vs rebuild)
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._pending: dict[int, _Pending] = {}  # figure -> newest pose not drawn yet
        self._drawing = False  # poses were taken from _pending and are being drawn
        self._stats = ViewerStats()
        self._handles: SceneHandles | None = None
        self._show_axes = params.show_axes
        self._show_trail = True
        self._n_figures = 1  # what publish accepts (under _lock)
        self._figures: list[Figure] = []  # what the scene shows (under _scene_lock)
        self._skeleton_of: dict[int, Skeleton] = {}  # figure -> its own skeleton (under _lock)
        self._follow: CameraFollow | None = None
        self._follow_on = params.follow.enabled
        self._rebuild = False  # the figure count changed: the drawing thread rebuilds the scene

    # ---- lifecycle ---------------------------------------------------------------------------
    def start(self) -> SkeletonViewer:
        """Start viser (its own thread and port) and the drawing thread; returns ``self``."""
        if self._server is not None:
            raise RuntimeError("the viewer is already running")
        import viser  # imported here: no work at import time

        self._stop.clear()
        with contextlib.redirect_stdout(io.StringIO()):  # viser's banner names its own port
            server = viser.ViserServer(host=self.params.host, port=self.params.port, verbose=False)
        self._server = server
        log.info("viser listens on %s:%d (reach it through the app)", self.params.host, server.get_port())
        server.scene.set_up_direction("+z")
        self._follow = CameraFollow(server, self.params.follow, self.params.hand_stage_origin)
        self._follow.enabled = self._follow_on
        with self._scene_lock:
            self._build_scene()
        self._build_gui()
        self._thread = threading.Thread(target=self._run, name="imucap-viewer", daemon=True)
        self._thread.start()
        return self

    def stop(self, timeout: float = 5.0) -> None:
        """Stop the drawing thread and viser. Safe to call twice."""
        self._stop.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(timeout)
            self._thread = None
        if self._server is not None:
            try:
                self._server.stop()
            finally:
                self._server = None
                self._handles = None
                self._follow = None

    def __enter__(self) -> SkeletonViewer:
        return self if self._server is not None else self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    @property
    def running(self) -> bool:
        return self._server is not None

    @property
    def port(self) -> int:
        """The port viser actually listens on (it may differ from ``params.port``)."""
        if self._server is None:
            raise RuntimeError("the viewer is not running: call start() first")
        return int(self._server.get_port())

    @property
    def host(self) -> str:
        return self.params.host

    def require_key(self, key: str) -> None:
        """Before :meth:`start`: viser's port answers requests with ``key`` only (the relay's, from
        :attr:`upstream_headers`; :mod:`backend.viewer.viser_guard`)."""
        viser_guard.require_key(key)
        self._key = key

    @property
    def upstream_headers(self) -> dict[str, str] | None:
        key = getattr(self, "_key", None)
        return None if key is None else {viser_guard.KEY_HEADER: key}

    @property
    def server(self):
        """The :class:`viser.ViserServer` (for extra scene content; None before start)."""
        return self._server

    @property
    def skeleton(self) -> Skeleton:
        return self._skeleton

    @property
    def layout(self) -> geo.Layout:
        """The instance tables of the drawn skeleton (:func:`backend.viewer.geometry.layout_for`)."""
        return self._layout

    def handles(self) -> dict[str, object]:
        """The viser handles of the scene by scene name (``"/body/bones"``, ...: every figure's
        instances, figure after figure; for tests and tools: read them, do not keep them across
        :meth:`set_skeleton` or a change of the figure count)."""
        with self._scene_lock:
            h = self._handles
            return {} if h is None else {x.name: x for x in h.all()}

    def placed(self, q_world_segment, p_world_joint) -> geo.Placed:
        """Where this viewer draws every instance of one figure for a pose (see :func:`geometry.place`)."""
        return geo.place(self._layout, np.asarray(q_world_segment, float), np.asarray(p_world_joint, float),
                         self._anchor, self._stage_q)  # fmt: skip

    def drawn(self, figure: int = 0) -> tuple[np.ndarray, np.ndarray, Skeleton]:
        """What figure ``figure`` shows now: ``q_world_segment (S, 4)``, joints ``(S, 3)`` world m
        (after the floor lift) and its skeleton (copies; for tests and tools)."""
        with self._scene_lock:
            f = self._figures[figure]
            return f.q.copy(), f.joints.copy(), f.body.skeleton

    def camera(self, view: str) -> CameraView:
        """Initial camera of ``view`` (``"body"`` or ``"hand"``)."""
        return self.params.camera(view)

    # ---- poses -------------------------------------------------------------------------------
    @property
    def figure_count(self) -> int:
        """How many figures the scene draws (default 1)."""
        return self._n_figures

    def set_figure_count(self, n: int) -> None:
        """Draw ``n`` figures from now on (thread-safe, returns quickly): new ones stand in the
        N-pose at the origin until their first pose, figures from ``n`` on are dropped; every
        trail restarts. The drawing thread rebuilds the scene."""
        if not isinstance(n, int) or n < 1:
            raise ValueError(f"the figure count must be an integer >= 1, got {n!r}")
        with self._lock:
            if n == self._n_figures:
                return
            self._n_figures = n
            self._pending = {k: v for k, v in self._pending.items() if k < n}
            self._skeleton_of = {k: v for k, v in self._skeleton_of.items() if k < n}
            self._rebuild = True
        self._wake.set()

    def set_figure_skeleton(self, figure: int, skeleton: Skeleton | None) -> None:
        """Draw figure ``figure`` with ``skeleton`` (an actor's own proportions: the view's segments
        in the view's order, ``ValueError`` otherwise), None for the view's; thread-safe, returns
        quickly (the drawing thread rebuilds the scene)."""
        if skeleton is not None and (
            not isinstance(skeleton, Skeleton)
            or skeleton.segments != self._skeleton.segments
            or skeleton.parents != self._skeleton.parents
        ):
            raise ValueError("a figure's skeleton must have the view's segments and parents")
        with self._lock:
            if not 0 <= figure < self._n_figures:
                raise ValueError(f"figure must be 0..{self._n_figures - 1}, got {figure!r}")
            if self._skeleton_of.get(figure) is skeleton:
                return
            if skeleton is None:
                self._skeleton_of.pop(figure, None)
            else:
                self._skeleton_of[figure] = skeleton
            self._rebuild = True
        self._wake.set()

    def publish(
        self,
        q_world_segment,
        p_world_joint=None,
        p_world_root=None,
        *,
        figure: int = 0,
        restart_trail: bool = False,
        stance: tuple[str, ...] = (),
    ) -> bool:
        """Show a pose of one figure (its latest wins); thread-safe, returns quickly.

        Parameters
        ----------
        q_world_segment : (S, 4) array
            Orientation of every segment of the skeleton, wxyz, in ``skeleton.segments``
            order (e.g. :func:`fusion.skeleton.node_map.segment_orientations`).
        p_world_joint : (S, 3) array, optional
            Each segment's origin (proximal joint), world ENU m, e.g.
            ``forward_kinematics(skeleton, q, root).joints``; computed here when omitted.
        p_world_root : (3,) array, optional
            The root (pelvis origin), world m: used for the trail, and for the joints when
            ``p_world_joint`` is omitted; default ``p_world_joint[root]``, else the N-pose
            standing height at the origin.
        figure : int
            Which figure, ``0 .. figure_count - 1`` (ValueError otherwise).
        restart_trail : bool
            The figure's trail starts again at this pose (e.g. the figure was moved back to the
            middle of the floor); kept when the pose is coalesced.
        stance : tuple of str
            The feet on the ground (``"l"``, ``"r"``): a contact marker on the floor under each.

        Returns
        -------
        bool
            False if the pose was refused: it contains NaN or infinite values, or a zero
            quaternion. Wrong shapes raise ``ValueError``.
        """
        if not isinstance(figure, (int, np.integer)) or not 0 <= figure < self._n_figures:
            raise ValueError(f"figure must be 0..{self._n_figures - 1} (set_figure_count), got {figure!r}")
        checked = checked_pose(self._layout.n_segments, q_world_segment, p_world_joint, p_world_root)
        if checked is None:
            with self._lock:
                self._stats.rejected += 1
            return False
        q, joints, root = checked
        with self._lock:
            old = self._pending.get(int(figure))
            if old is not None:
                self._stats.coalesced += 1
                restart_trail = restart_trail or old.restart_trail
            self._pending[int(figure)] = _Pending(q, joints, root, restart_trail, tuple(stance))
            self._stats.published += 1
        self._wake.set()
        return True

    def stats(self) -> ViewerStats:
        """A copy of the counters."""
        with self._lock:
            return ViewerStats(**vars(self._stats))

    def wait_drawn(self, n: int, timeout: float = 5.0) -> bool:
        """Wait until at least ``n`` scene updates were made (tests and tools); True if so."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            with self._lock:
                if self._stats.drawn >= n and not self._pending and not self._drawing and not self._rebuild:
                    return True
            time.sleep(0.002)
        return False

    # ---- options -----------------------------------------------------------------------------
    @property
    def show_axes(self) -> bool:
        return self._show_axes

    @show_axes.setter
    def show_axes(self, value: bool) -> None:
        self._show_axes = bool(value)
        with self._scene_lock:
            if self._handles is not None:
                self._handles.axes.visible = self._show_axes

    @property
    def show_trail(self) -> bool:
        return self._show_trail

    @show_trail.setter
    def show_trail(self, value: bool) -> None:
        self._show_trail = bool(value)
        with self._scene_lock:
            if self._handles is not None:
                self._handles.trail.visible = self._show_trail and len(trail_segments(self._figures))

    @property
    def follow(self) -> bool:
        """Whether the body view's cameras follow the figures (the "Follow camera" checkbox)."""
        return self._follow_on

    @follow.setter
    def follow(self, value: bool) -> None:
        self._follow_on = bool(value)
        if self._follow is not None:
            self._follow.enabled = self._follow_on
            if hasattr(self, "_cb_follow") and self._cb_follow.value != self._follow_on:
                self._cb_follow.value = self._follow_on

    def follow_target(self) -> np.ndarray | None:
        """Where the body view's cameras look while following (world m), None before a pose."""
        return None if self._follow is None else self._follow.target

    def clear_trail(self) -> None:
        """Forget every figure's trail (e.g. when a playback starts)."""
        with self._scene_lock:
            for f in self._figures:
                f.trail = np.zeros((0, 3))
            if self._handles is not None:
                self._handles.trail.visible = False

    def set_skeleton(self, skeleton: Skeleton) -> None:
        """Draw another skeleton from now on (e.g. new segment lengths after calibration)."""
        with self._scene_lock:
            with self._lock:
                self._use_skeleton(skeleton)
                self._pending = {}
                self._figures = []
                self._skeleton_of = {}
            if self._server is not None:
                self._build_scene()

    # ---- scene -------------------------------------------------------------------------------
    def _use_skeleton(self, skeleton: Skeleton) -> None:
        """Check ``skeleton`` and set up what is drawn from it (layout, FK, rest root, hand stage)."""
        if not isinstance(skeleton, Skeleton):
            raise TypeError(
                f"skeleton must be a fusion.skeleton.body_model.Skeleton, got {type(skeleton).__name__}"
            )
        p = self.params
        self._skeleton = skeleton
        self._body = FigureBody.of(skeleton)
        self._layout = self._body.layout
        self._fk = self._body.fk
        self._rest_root = self._body.rest_pose(p.floor_z_m)[1][self._fk.root]
        self._anchor = geo.stage_anchor(self._layout, p.hand_stage_origin, p.hand_spacing_m)
        self._stage_q = geo.stage_rotations(self._layout)

    def _remove_handles(self) -> None:
        if self._handles is not None:
            self._handles.remove()
            self._handles = None

    def _sync_figures(self) -> None:
        """As many figures as the figure count (new ones in the N-pose at the origin), each with
        its skeleton; when the count changed, every trail restarts (the figures may be placed anew)."""
        n = self._n_figures
        with self._lock:
            own = dict(self._skeleton_of)

        def body(k):
            sk = own.get(k, self._skeleton)
            return self._body if sk is self._skeleton else FigureBody.of(sk)

        for k, f in enumerate(self._figures):  # a figure whose skeleton changed keeps its pose
            if f.body.skeleton is not own.get(k, self._skeleton):
                f.use_body(body(k), self._anchor, self._stage_q, stage=k == 0)
        if len(self._figures) == n:
            return
        for k in range(len(self._figures), n):
            self._figures.append(
                Figure.at_rest(body(k), self.params.floor_z_m, self._anchor, self._stage_q, k == 0)
            )
        del self._figures[n:]
        for f in self._figures:
            f.trail = np.zeros((0, 3))

    def _build_scene(self) -> None:
        self._remove_handles()
        self._sync_figures()
        self._handles = SceneHandles.build(
            self._server.scene,
            self.params,
            [f.body.layout for f in self._figures],
            self._skeleton.segments,
            placed_all(self._figures),
            *stacked_pose(self._figures),
            *stacked_contacts(self._figures),
            self._show_axes,
        )
        self._update_trail()

    def _build_gui(self) -> None:
        self._cb_follow = build_gui(self._server.gui, self)

    # ---- drawing -----------------------------------------------------------------------------
    def _run(self) -> None:
        min_dt = 1.0 / self.params.max_rate_hz
        last = 0.0
        while not self._stop.is_set():
            self._wake.wait(0.5)
            if self._stop.is_set():
                break
            wait = last + min_dt - time.monotonic()
            if wait > 0:
                time.sleep(wait)
            with self._lock:
                poses, self._pending = self._pending, {}
                rebuild, self._rebuild = self._rebuild, False
                self._wake.clear()
                self._drawing = bool(poses) or rebuild
            if not self._drawing:
                continue
            last = time.monotonic()
            try:
                with self._scene_lock:
                    if rebuild:
                        self._build_scene()
                    if poses:
                        self._draw(poses)
            except Exception as exc:  # noqa: BLE001 - a bad update must not end the viewer
                log.exception("viewer update failed")
                with self._lock:
                    self._drawing = False
                    self._stats.errors += 1
                    self._stats.last_error = f"{type(exc).__name__}: {exc}"
                continue
            dt = time.monotonic() - last
            with self._lock:
                self._drawing = False
                if poses:
                    s = self._stats
                    s.drawn += 1
                    s.draw_s_last = dt
                    s.draw_s_max = max(s.draw_s_max, dt)
                    s.draw_s_mean += (dt - s.draw_s_mean) / s.drawn

    def _draw(self, poses: dict[int, _Pending]) -> None:
        h = self._handles
        if h is None:
            return
        sk, p = self._skeleton, self.params
        trail_moved = False
        for k, pose in poses.items():
            if k >= len(self._figures) or pose.q.shape[0] != len(sk.segments):  # changed since publish
                continue
            f = self._figures[k]
            joints = pose.joints
            if joints is None:
                joints = f.body.fk.joints(pose.q, pose.root if pose.root is not None else self._rest_root)
            root = pose.root if pose.root is not None else joints[self._fk.root]
            f.show(pose.q, joints, pose.stance, p.floor_z_m, self._anchor, self._stage_q, stage=k == 0)
            if pose.restart_trail:
                f.trail = np.zeros((0, 3))
                trail_moved = True
            trail_moved |= f.add_trail_point(root, p.floor_z_m, p.trail_step_m, p.trail_points)
        placed = placed_all(self._figures)
        with self._server.atomic():
            h.update(placed, stacked_contacts(self._figures),
                     *(stacked_pose(self._figures) if self._show_axes else ()))  # fmt: skip
            if trail_moved:
                self._update_trail()
            if self._follow is not None:
                self._follow.update([f.placed.ball_pos for f in self._figures], time.monotonic())
        if self.params.flush_each_update:
            self._server.flush()

    def _update_trail(self) -> None:
        h = self._handles
        seg = trail_segments(self._figures)
        if not len(seg):
            return
        h.trail.points = seg
        if self._show_trail and not h.trail.visible:
            h.trail.visible = True
