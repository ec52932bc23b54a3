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

Frames and units: world ENU, z up, metres; quaternions ``wxyz`` (``q_world_segment``).
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
import logging
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from backend.viewer import geometry as geo
from fusion.math import quaternion as qt
from fusion.skeleton.body_model import Skeleton
from fusion.skeleton.kinematics import forward_kinematics

__all__ = ["CameraView", "ViewerParams", "ViewerStats", "SkeletonViewer", "VIEWS"]

log = logging.getLogger(__name__)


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
    """Settings of :class:`SkeletonViewer`.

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
    """Counters of a viewer (read with :meth:`SkeletonViewer.stats`).

    published: poses accepted by :meth:`~SkeletonViewer.publish`; rejected: refused (NaN/inf);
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


@dataclass
class _Pending:
    q: np.ndarray
    joints: np.ndarray | None
    root: np.ndarray | None
    restart_trail: bool = False


@dataclass
class _Figure:
    """What the scene shows of one figure: its last drawn pose, placement and trail."""

    q: np.ndarray
    joints: np.ndarray
    placed: geo.Placed
    trail: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))


@dataclass
class _Handles:
    bones: object
    balls: object
    palms: object | None
    axes: object
    trail: object
    stage_bones: object | None
    stage_balls: object | None
    stage_palms: object | None
    others: list = field(default_factory=list)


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
        if not isinstance(skeleton, Skeleton):
            raise TypeError(
                f"skeleton must be a fusion.skeleton.body_model.Skeleton, got {type(skeleton).__name__}"
            )
        self.params = params
        self._skeleton = skeleton
        self._layout = geo.layout_for(skeleton)
        self._fk = geo.FastFK(skeleton)
        self._rest_root = self._rest_pose()[1][self._fk.root]
        self._anchor = geo.stage_anchor(self._layout, params.hand_stage_origin, params.hand_spacing_m)
        self._stage_q = geo.stage_rotations(self._layout)
        self._server = None
        self._lock = threading.Lock()  # pending pose and counters
        self._scene_lock = threading.RLock()  # handles (draw vs rebuild)
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._pending: dict[int, _Pending] = {}  # figure -> newest pose not drawn yet
        self._drawing = False  # poses were taken from _pending and are being drawn
        self._stats = ViewerStats()
        self._handles: _Handles | None = None
        self._show_axes = params.show_axes
        self._show_trail = True
        self._n_figures = 1  # what publish accepts (under _lock)
        self._figures: list[_Figure] = []  # what the scene shows (under _scene_lock)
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
            if h is None:
                return {}
            items = [h.bones, h.balls, h.palms, h.axes, h.trail, h.stage_bones, h.stage_balls,
                     h.stage_palms, *h.others]  # fmt: skip
            return {x.name: x for x in items if x is not None}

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
                self._handles.trail.visible = self._show_trail and len(self._trail_segments())

    def clear_trail(self) -> None:
        """Forget every figure's trail (e.g. when a playback starts)."""
        with self._scene_lock:
            for f in self._figures:
                f.trail = np.zeros((0, 3))
            if self._handles is not None:
                self._handles.trail.visible = False

    def set_skeleton(self, skeleton: Skeleton) -> None:
        """Draw another skeleton from now on (e.g. new segment lengths after calibration)."""
        if not isinstance(skeleton, Skeleton):
            raise TypeError(
                f"skeleton must be a fusion.skeleton.body_model.Skeleton, got {type(skeleton).__name__}"
            )
        p = self.params
        with self._scene_lock:
            with self._lock:
                self._skeleton = skeleton
                self._layout = geo.layout_for(skeleton)
                self._fk = geo.FastFK(skeleton)
                self._rest_root = self._rest_pose()[1][self._fk.root]
                self._anchor = geo.stage_anchor(self._layout, p.hand_stage_origin, p.hand_spacing_m)
                self._stage_q = geo.stage_rotations(self._layout)
                self._pending = {}
                self._figures = []
            if self._server is not None:
                self._build_scene()

    # ---- scene -------------------------------------------------------------------------------
    def _rest_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """N-pose facing +x, standing on the floor at the origin."""
        sk = self._skeleton
        q = np.tile(qt.IDENTITY, (len(sk.segments), 1))
        pose = forward_kinematics(sk, q)
        low = pose.sites[:, 2].min() if len(sk.sites) else pose.ends[:, 2].min()
        root = np.array([0.0, 0.0, self.params.floor_z_m - low])
        return q, forward_kinematics(sk, q, root).joints

    def _remove_handles(self) -> None:
        h = self._handles
        if h is None:
            return
        for x in (h.bones, h.balls, h.palms, h.axes, h.trail, h.stage_bones, h.stage_balls,
                  h.stage_palms, *h.others):  # fmt: skip
            if x is not None:
                x.remove()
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
            self._figures += [_Figure(q, joints, rest) for _ in range(n - len(self._figures))]
        del self._figures[n:]
        for f in self._figures:
            f.trail = np.zeros((0, 3))

    def _placed_all(self) -> geo.Placed:
        """Every figure's body instances, figure after figure; the hand stage of figure 0."""
        fs = self._figures
        if len(fs) == 1:
            return fs[0].placed
        body = ("bone_wxyz", "bone_pos", "ball_pos", "palm_wxyz", "palm_pos")
        return dataclasses.replace(
            fs[0].placed, **{k: np.concatenate([getattr(f.placed, k) for f in fs]) for k in body}
        )

    def _build_scene(self) -> None:
        scene = self._server.scene
        p, L = self.params, self._layout
        self._remove_handles()
        self._sync_figures()
        n = len(self._figures)
        placed = self._placed_all()
        q = np.concatenate([f.q for f in self._figures])
        joints = np.concatenate([f.joints for f in self._figures])
        bone_v, bone_f = geo.bone_mesh()
        ball_v, ball_f = geo.ball_mesh(1)
        plate_v, plate_f = geo.plate_mesh()
        others = []
        others.append(scene.add_grid(
            "/floor", p.floor_size_m, p.floor_size_m, plane="xy", cell_size=0.25, section_size=1.0,
            position=(0.0, 0.0, p.floor_z_m), shadow_opacity=0.2,
        ))  # fmt: skip

        def meshes(name, v, f, wxyz, pos, scales, colours):
            return scene.add_batched_meshes_simple(
                name, v, f, batched_wxyzs=wxyz, batched_positions=pos, batched_scales=scales,
                batched_colors=colours, flat_shading=True, lod="off",
            )  # fmt: skip

        def ident(k):
            return np.tile(np.array([1.0, 0, 0, 0], np.float32), (k, 1))

        def per_figure(a):  # one figure's instance table, for every figure
            return np.tile(a, (n,) + (1,) * (a.ndim - 1))

        bones = meshes("/body/bones", bone_v, bone_f, placed.bone_wxyz, placed.bone_pos,
                       per_figure(L.bone_scale), per_figure(L.bone_colour))  # fmt: skip
        balls = meshes("/body/joints", ball_v, ball_f, ident(n * len(L.ball_segment)), placed.ball_pos,
                       per_figure(L.ball_radius), per_figure(L.ball_colour))  # fmt: skip
        palms = None
        if len(L.palm_segment):
            palms = meshes("/body/palms", plate_v, plate_f, placed.palm_wxyz, placed.palm_pos,
                           per_figure(L.palm_scale), per_figure(L.palm_colour))  # fmt: skip
        finger = np.array([geo.is_finger(s) for s in self._skeleton.segments])
        axes = scene.add_batched_axes(
            "/body/axes", q.astype(np.float32), joints.astype(np.float32),
            per_figure(np.where(finger, 0.25, 1.0).astype(np.float32)),
            axes_length=p.axes_length_m, axes_radius=0.05 * p.axes_length_m, visible=self._show_axes,
        )  # fmt: skip
        trail = scene.add_line_segments(
            "/body/trail", np.zeros((1, 2, 3), np.float32), (90, 90, 100), thickness=0.01,
            visible=False,
        )  # fmt: skip
        stage_bones = stage_balls = stage_palms = None
        if len(L.hand_bones):
            stage_bones = meshes("/hands/bones", bone_v, bone_f, placed.stage_bone_wxyz,
                                 placed.stage_bone_pos, L.bone_scale[L.hand_bones],
                                 L.bone_colour[L.hand_bones])  # fmt: skip
            stage_balls = meshes("/hands/joints", ball_v, ball_f, ident(len(L.hand_balls)),
                                 placed.stage_ball_pos, L.ball_radius[L.hand_balls],
                                 L.ball_colour[L.hand_balls])  # fmt: skip
        if len(L.palm_segment):
            stage_palms = meshes("/hands/palms", plate_v, plate_f, placed.stage_palm_wxyz,
                                 placed.stage_palm_pos, L.palm_scale, L.palm_colour)  # fmt: skip
        if L.hand_segments:
            o = np.asarray(p.hand_stage_origin, dtype=float)
            others.append(scene.add_grid(
                "/hands/backdrop", 4 * p.hand_spacing_m + 0.1, 0.36, plane="yz",
                cell_size=0.01, section_size=0.05, position=tuple(o + (-0.09, 0.0, 0.09)),
                cell_color=(228, 228, 234), section_color=(190, 190, 200), shadow_opacity=0.15,
                plane_color=(250, 250, 252), plane_opacity=1.0,
            ))  # fmt: skip
        self._handles = _Handles(bones, balls, palms, axes, trail, stage_bones, stage_balls,
                                 stage_palms, others)  # fmt: skip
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
        sk = self._skeleton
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
            trail_moved |= self._add_trail_point(f, root)
        placed = self._placed_all()
        with self._server.atomic():
            h.bones.batched_wxyzs = placed.bone_wxyz
            h.bones.batched_positions = placed.bone_pos
            h.balls.batched_positions = placed.ball_pos
            if h.palms is not None:
                h.palms.batched_wxyzs = placed.palm_wxyz
                h.palms.batched_positions = placed.palm_pos
            if self._show_axes:
                h.axes.batched_wxyzs = np.concatenate([f.q for f in self._figures]).astype(np.float32)
                h.axes.batched_positions = np.concatenate([f.joints for f in self._figures]).astype(
                    np.float32
                )
            if h.stage_bones is not None:
                h.stage_bones.batched_wxyzs = placed.stage_bone_wxyz
                h.stage_bones.batched_positions = placed.stage_bone_pos
                h.stage_balls.batched_positions = placed.stage_ball_pos
            if h.stage_palms is not None:
                h.stage_palms.batched_wxyzs = placed.stage_palm_wxyz
                h.stage_palms.batched_positions = placed.stage_palm_pos
            if trail_moved:
                self._update_trail()
        if self.params.flush_each_update:
            self._server.flush()

    def _add_trail_point(self, f: _Figure, root: np.ndarray) -> bool:
        """A new point of ``f``'s trail when its root moved far enough; True if one was added."""
        p = np.array([root[0], root[1], self.params.floor_z_m + 0.003])
        if len(f.trail) and np.linalg.norm(p[:2] - f.trail[-1, :2]) < self.params.trail_step_m:
            return False
        f.trail = np.vstack([f.trail, p])[-self.params.trail_points :]
        return True

    def _trail_segments(self) -> np.ndarray:
        """Every figure's trail as line segments ``(M, 2, 3)``, figure after figure."""
        segs = [np.stack([f.trail[:-1], f.trail[1:]], axis=1) for f in self._figures if len(f.trail) >= 2]
        return np.concatenate(segs).astype(np.float32) if segs else np.zeros((0, 2, 3), np.float32)

    def _update_trail(self) -> None:
        h = self._handles
        seg = self._trail_segments()
        if not len(seg):
            return
        h.trail.points = seg
        if self._show_trail and not h.trail.visible:
            h.trail.visible = True
