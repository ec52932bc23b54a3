"""The hand view's note when no finger nodes are present.

Without finger nodes the view's fingers follow their hand, drawn at rest: the hand view then
shows a label at the hand stage that says so and how to get moving fingers. It is hidden while
the poses drawn on the hand stage (figure 0's) have finger segments.
"""

from __future__ import annotations

import numpy as np

from fusion.skeleton.segments import HAND_SEGMENTS

__all__ = ["NO_FINGERS_TEXT", "FingerNote"]

NO_FINGERS_TEXT = (
    "No finger nodes: the fingers are drawn at rest, following the hand.\n"
    "For moving fingers start the demo with hands: imucap serve --demo --hands "
    "(IMUCAP_DEMO_HANDS=1), or a virtual suit: imucap simulate --hands, or strap nodes on the fingers."
)

#: where the note sits, from the hand stage's origin (ViewerParams.hand_stage_origin), m: above
#: the fingertips, in the hand view's frame
NOTE_OFFSET_M = (0.0, 0.0, 0.24)

_FINGERS = frozenset(HAND_SEGMENTS)


class FingerNote:
    """The note in a running :class:`backend.viewer.SkeletonViewer`'s scene (``/hand/note``).

    :meth:`update` with each drawn pose's segment names of the hand stage's figure; the label is
    made on the first call after the viewer started, and shown or hidden when that changes.
    """

    def __init__(self, viewer):
        self.viewer = viewer
        self.finger_nodes: bool | None = None  # None: no pose yet
        self._label = None

    def update(self, segments: tuple[str, ...]) -> None:
        present = not _FINGERS.isdisjoint(segments)
        if present == self.finger_nodes and self._label is not None:
            return
        self.finger_nodes = present
        server = self.viewer.server
        if server is None:
            return
        if self._label is None:
            origin = np.asarray(self.viewer.params.hand_stage_origin, dtype=float)
            self._label = server.scene.add_label(
                "/hand/note",
                NO_FINGERS_TEXT,
                position=tuple(origin + NOTE_OFFSET_M),
                visible=not present,
                anchor="bottom-center",
            )
        else:
            self._label.visible = not present

    @property
    def shown(self) -> bool:
        """Whether the note is in the scene and visible."""
        return self._label is not None and bool(self._label.visible)

    @property
    def text(self) -> str | None:
        return None if self._label is None else self._label.text

    @property
    def position(self) -> np.ndarray | None:
        """Where the note is in the scene (world, m), None before the first pose."""
        return None if self._label is None else np.asarray(self._label.position, dtype=float)
