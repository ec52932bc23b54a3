"""The 3D view's controls in viser's panel: segment axes, the root trail (and clearing it), and
the body view's follow camera (:mod:`backend.viewer.camera_follow`).
"""

from __future__ import annotations

__all__ = ["build_gui"]


def build_gui(gui, viewer):
    """Add the controls of ``viewer`` (a :class:`backend.viewer.SkeletonViewer`) to ``gui``
    (``viser.ViserServer.gui``); returns the "Follow camera" checkbox (the viewer keeps it in step
    with its ``follow`` property)."""
    cb_axes = gui.add_checkbox("Segment axes", initial_value=viewer.show_axes)
    cb_trail = gui.add_checkbox("Root trail", initial_value=viewer.show_trail)
    btn = gui.add_button("Clear trail")
    cb_follow = gui.add_checkbox("Follow camera", initial_value=viewer.follow)

    @cb_follow.on_update
    def _(_event) -> None:
        viewer.follow = cb_follow.value

    @cb_axes.on_update
    def _(_event) -> None:
        viewer.show_axes = cb_axes.value

    @cb_trail.on_update
    def _(_event) -> None:
        viewer.show_trail = cb_trail.value

    @btn.on_click
    def _(_event) -> None:
        viewer.clear_trail()

    return cb_follow
