"""The viser scene nodes of the 3D view: made, updated and removed together.

:class:`SceneHandles` holds every handle :class:`backend.viewer.SkeletonViewer` draws with:
the body's bones, joint balls and palm plates (batched meshes, every figure's instances
figure after figure, each figure with its own proportions), the feet's contact markers on the
floor (flat discs, two per figure), the segments' axes, the root trails (line segments), the hand stage's
bones, balls and palms (figure 0's hands), and the floor and the hand stage's backdrop (grids).
:meth:`SceneHandles.build` adds them to a viser scene from the arrays of
:mod:`backend.viewer.geometry`; :meth:`SceneHandles.update` moves them to new instances.

Frames and units: world ENU, z up, metres; quaternions ``wxyz``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from backend.viewer import geometry as geo
from backend.viewer.params import ViewerParams

__all__ = ["SceneHandles", "CONTACT_COLOUR"]

#: RGB of the feet's contact markers: purple, apart from both sides' colours
CONTACT_COLOUR = (190, 90, 230)


@dataclass
class SceneHandles:
    """The viser handles of one scene (None where the skeleton has no such part)."""

    bones: object
    balls: object
    palms: object | None
    axes: object
    trail: object
    contacts: object
    stage_bones: object | None
    stage_balls: object | None
    stage_palms: object | None
    others: list = field(default_factory=list)
    _contacts: tuple = (None, None)  # the contact markers last sent (positions, scales)

    def all(self) -> list:
        """Every handle that exists, in a fixed order."""
        items = [self.bones, self.balls, self.palms, self.axes, self.trail, self.contacts, self.stage_bones,
                 self.stage_balls, self.stage_palms, *self.others]  # fmt: skip
        return [x for x in items if x is not None]

    def remove(self) -> None:
        """Take every handle out of the scene."""
        for x in self.all():
            x.remove()

    @classmethod
    def build(
        cls,
        scene,
        params: ViewerParams,
        layouts: list[geo.Layout],
        segments: tuple[str, ...],
        placed: geo.Placed,
        q_world_segment: np.ndarray,
        p_world_joint: np.ndarray,
        contact_pos: np.ndarray,
        contact_scale: np.ndarray,
        show_axes: bool,
    ) -> SceneHandles:
        """Add the scene's nodes for ``n_figures`` figures.

        Parameters
        ----------
        scene : viser.SceneApi
            ``viser.ViserServer.scene``.
        params : ViewerParams
            The floor, axes and hand stage settings.
        layouts : list of backend.viewer.geometry.Layout
            The instance tables of each figure (the same rows, each figure's own sizes); the
            hand stage draws the first's.
        segments : tuple of str
            The skeleton's segments (the fingers' axes are drawn shorter).
        placed : backend.viewer.geometry.Placed
            Every figure's body instances, figure after figure, and the hand stage's.
        q_world_segment : (n_figures * S, 4) array
            Every figure's segment orientations, wxyz (the axes).
        p_world_joint : (n_figures * S, 3) array
            Every figure's joints, world m (the axes).
        contact_pos, contact_scale : (n_figures * 2, 3) arrays
            Every figure's contact markers, left then right foot
            (:meth:`backend.viewer.figure_state.FigureBody.contacts`).
        show_axes : bool
            Whether the axes start visible.

        The trail starts hidden, with one empty segment; the contact markers too small to see.
        """
        p, L, n = params, layouts[0], len(layouts)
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

        def stacked(name):  # every figure's own column of its instance table
            return np.concatenate([getattr(x, name) for x in layouts])

        bones = meshes("/body/bones", bone_v, bone_f, placed.bone_wxyz, placed.bone_pos,
                       stacked("bone_scale"), per_figure(L.bone_colour))  # fmt: skip
        balls = meshes("/body/joints", ball_v, ball_f, ident(n * len(L.ball_segment)), placed.ball_pos,
                       stacked("ball_radius"), per_figure(L.ball_colour))  # fmt: skip
        palms = None
        if len(L.palm_segment):
            palms = meshes("/body/palms", plate_v, plate_f, placed.palm_wxyz, placed.palm_pos,
                           stacked("palm_scale"), per_figure(L.palm_colour))  # fmt: skip
        contacts = meshes("/body/contacts", ball_v, ball_f, ident(2 * n), contact_pos, contact_scale,
                          np.tile(np.array([CONTACT_COLOUR], np.uint8), (2 * n, 1)))  # fmt: skip
        finger = np.array([geo.is_finger(s) for s in segments])
        axes = scene.add_batched_axes(
            "/body/axes", q_world_segment.astype(np.float32), p_world_joint.astype(np.float32),
            per_figure(np.where(finger, 0.25, 1.0).astype(np.float32)),
            axes_length=p.axes_length_m, axes_radius=0.05 * p.axes_length_m, visible=show_axes,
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
        return cls(bones, balls, palms, axes, trail, contacts, stage_bones, stage_balls, stage_palms, others)

    def update(self, placed: geo.Placed, contacts, q_world_segment=None, p_world_joint=None) -> None:
        """Move the instances to ``placed`` and the contact markers to ``contacts`` (positions,
        scales; every figure's, as in :meth:`build`); the axes too when ``q_world_segment`` and
        ``p_world_joint`` are given (call inside viser's ``atomic()``)."""
        pos, scale = contacts
        if not (np.array_equal(pos, self._contacts[0]) and np.array_equal(scale, self._contacts[1])):
            self.contacts.batched_positions, self.contacts.batched_scales = pos, scale
            self._contacts = (pos, scale)
        self.bones.batched_wxyzs = placed.bone_wxyz
        self.bones.batched_positions = placed.bone_pos
        self.balls.batched_positions = placed.ball_pos
        if self.palms is not None:
            self.palms.batched_wxyzs = placed.palm_wxyz
            self.palms.batched_positions = placed.palm_pos
        if q_world_segment is not None:
            self.axes.batched_wxyzs = q_world_segment.astype(np.float32)
            self.axes.batched_positions = p_world_joint.astype(np.float32)
        if self.stage_bones is not None:
            self.stage_bones.batched_wxyzs = placed.stage_bone_wxyz
            self.stage_bones.batched_positions = placed.stage_bone_pos
            self.stage_balls.batched_positions = placed.stage_ball_pos
        if self.stage_palms is not None:
            self.stage_palms.batched_wxyzs = placed.stage_palm_wxyz
            self.stage_palms.batched_positions = placed.stage_palm_pos
