"""The live 3D scene: a skeleton drawn by viser, updated from poses published by the pipeline.

:class:`SkeletonViewer` owns a :class:`viser.ViserServer` (its own daemon thread and port,
listening on loopback by default: :mod:`backend.viewer.relay` puts it behind the FastAPI app
and its token) and one drawing thread. The scene:

- the body: bones, joint balls, palm plates (batched meshes), optional per-segment axes
  (batched axes), a floor grid and the root's trail on the floor (line segments);
- the hand stage: both hands again, in their palm frames, at a fixed place away from the
  body (see :mod:`backend.viewer.geometry`), for the hand view.

Several figures (actors, one per suit) share the scene: :meth:`SkeletonViewer.set_figure_count`,
then ``publish(..., figure=k)``. Every figure's instances sit in the same batched handles,
figure after figure, so an update costs the same handful of property updates whatever the
number of figures; the hand stage shows figure 0's hands.

:meth:`SkeletonViewer.publish` is cheap and thread-safe: it checks and copies the pose and
keeps only the latest one of each figure; the drawing thread takes them and updates every
handle, at most ``ViewerParams.max_rate_hz`` times a second. A pose with NaN or infinite
values is refused (counted, never drawn), so a glitch never reaches the browser. Playback
publishes into the same scene.

Its settings and counters are in :mod:`backend.viewer.params`, the viser nodes it draws with
in :mod:`backend.viewer.handles`, each figure's state in :mod:`backend.viewer.figure_state`.

Frames and units: world ENU, z up, metres; quaternions ``wxyz`` (``q_world_segment``).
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
from backend.viewer.figure_state import Figure, placed_all, stacked_pose, trail_segments
from backend.viewer.handles import SceneHandles
from backend.viewer.params import CameraView, ViewerParams, ViewerStats
from fusion.math import quaternion as qt
from fusion.skeleton.body_model import Skeleton
from fusion.skeleton.kinematics import forward_kinematics

__all__ = ["SkeletonViewer"]

log = logging.getLogger(__name__)


@dataclass
class _Pending:
    q: np.ndarray
    joints: np.ndarray | None
    root: np.ndarray | None
    restart_trail: bool = False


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

        Returns
        -------
        bool
            False if the pose was refused: it contains NaN or infinite values, or a zero
            quaternion. Wrong shapes raise ``ValueError``.
        """
        if not isinstance(figure, (int, np.integer)) or not 0 <= figure < self._n_figures:
            raise ValueError(f"figure must be 0..{self._n_figures - 1} (set_figure_count), got {figure!r}")
        S = self._layout.n_segments
        q = np.array(q_world_segment, dtype=float)
        if q.shape != (S, 4):
            raise ValueError(f"q_world_segment must have shape ({S}, 4), got {q.shape}")
        joints = None
        if p_world_joint is not None:
            joints = np.array(p_world_joint, dtype=float)
            if joints.shape != (S, 3):
                raise ValueError(f"p_world_joint must have shape ({S}, 3), got {joints.shape}")
        root = None
        if p_world_root is not None:
            root = np.array(p_world_root, dtype=float).reshape(-1)
            if root.shape != (3,):
                raise ValueError(f"p_world_root must have 3 values, got shape {np.shape(p_world_root)}")
        n = np.linalg.norm(q, axis=-1, keepdims=True)
        ok = (
            np.all(np.isfinite(q))
            and np.all(n > 1e-9)
            and (joints is None or np.all(np.isfinite(joints)))
            and (root is None or np.all(np.isfinite(root)))
        )
        if not ok:
            with self._lock:
                self._stats.rejected += 1
            return False
        q /= n
        with self._lock:
            old = self._pending.get(int(figure))
            if old is not None:
                self._stats.coalesced += 1
                restart_trail = restart_trail or old.restart_trail
            self._pending[int(figure)] = _Pending(q, joints, root, restart_trail)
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
        self._layout = geo.layout_for(skeleton)
        self._fk = geo.FastFK(skeleton)
        self._rest_root = self._rest_pose()[1][self._fk.root]
        self._anchor = geo.stage_anchor(self._layout, p.hand_stage_origin, p.hand_spacing_m)
        self._stage_q = geo.stage_rotations(self._layout)

    def _rest_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """N-pose facing +x, standing on the floor at the origin."""
        sk = self._skeleton
        q = np.tile(qt.IDENTITY, (len(sk.segments), 1))
        pose = forward_kinematics(sk, q)
        low = pose.sites[:, 2].min() if len(sk.sites) else pose.ends[:, 2].min()
        root = np.array([0.0, 0.0, self.params.floor_z_m - low])
        return q, forward_kinematics(sk, q, root).joints

    def _remove_handles(self) -> None:
        if self._handles is not None:
            self._handles.remove()
            self._handles = None

    def _sync_figures(self) -> None:
        """As many figures as the figure count (new ones in the N-pose at the origin); when the
        count changed, every trail restarts (the figures may be placed anew)."""
        n = self._n_figures
        if len(self._figures) == n:
            return
        if len(self._figures) < n:
            q, joints = self._rest_pose()
            rest = self.placed(q, joints)
            self._figures += [Figure(q, joints, rest) for _ in range(n - len(self._figures))]
        del self._figures[n:]
        for f in self._figures:
            f.trail = np.zeros((0, 3))

    def _build_scene(self) -> None:
        self._remove_handles()
        self._sync_figures()
        self._handles = SceneHandles.build(
            self._server.scene,
            self.params,
            self._layout,
            self._skeleton.segments,
            len(self._figures),
            placed_all(self._figures),
            *stacked_pose(self._figures),
            self._show_axes,
        )
        self._update_trail()

    def _build_gui(self) -> None:
        gui = self._server.gui
        cb_axes = gui.add_checkbox("Segment axes", initial_value=self._show_axes)
        cb_trail = gui.add_checkbox("Root trail", initial_value=self._show_trail)
        btn = gui.add_button("Clear trail")

        @cb_axes.on_update
        def _(_event) -> None:
            self.show_axes = cb_axes.value

        @cb_trail.on_update
        def _(_event) -> None:
            self.show_trail = cb_trail.value

        @btn.on_click
        def _(_event) -> None:
            self.clear_trail()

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
            joints = pose.joints
            if joints is None:
                root = pose.root if pose.root is not None else self._rest_root
                joints = self._fk.joints(pose.q, root)
            root = pose.root if pose.root is not None else joints[self._fk.root]
            f = self._figures[k]
            f.q, f.joints = pose.q, joints
            f.placed = geo.place(self._layout, pose.q, joints, self._anchor, self._stage_q, stage=k == 0)
            if pose.restart_trail:
                f.trail = np.zeros((0, 3))
                trail_moved = True
            trail_moved |= f.add_trail_point(root, p.floor_z_m, p.trail_step_m, p.trail_points)
        placed = placed_all(self._figures)
        with self._server.atomic():
            h.update(placed, *(stacked_pose(self._figures) if self._show_axes else ()))
            if trail_moved:
                self._update_trail()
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
