"""What the 3D view shows of each figure (actor): its last drawn pose, where its instances
are, and its root's trail on the floor; and the figures stacked for viser's batched handles
(every figure's instances, figure after figure).

Frames and units: world ENU, z up, metres; quaternions ``wxyz``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from backend.viewer import geometry as geo

__all__ = ["Figure", "placed_all", "stacked_pose", "trail_segments"]


@dataclass
class Figure:
    """One figure of the scene.

    Attributes
    ----------
    q : (S, 4) array
        Its segments' orientations, wxyz, as last drawn.
    joints : (S, 3) array
        Its joints, world m, as last drawn.
    placed : backend.viewer.geometry.Placed
        Its instances (:func:`backend.viewer.geometry.place`).
    trail : (T, 3) array
        Its root's trail on the floor, world m, oldest first.
    """

    q: np.ndarray
    joints: np.ndarray
    placed: geo.Placed
    trail: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))

    def add_trail_point(self, root: np.ndarray, floor_z_m: float, step_m: float, max_points: int) -> bool:
        """A new trail point under ``root`` (just above the floor at ``floor_z_m``) when the root
        moved at least ``step_m`` horizontally since the last one; the trail keeps its last
        ``max_points``. True if a point was added."""
        p = np.array([root[0], root[1], floor_z_m + 0.003])
        if len(self.trail) and np.linalg.norm(p[:2] - self.trail[-1, :2]) < step_m:
            return False
        self.trail = np.vstack([self.trail, p])[-max_points:]
        return True


def placed_all(figures: list[Figure]) -> geo.Placed:
    """Every figure's body instances, figure after figure; the hand stage of figure 0."""
    if len(figures) == 1:
        return figures[0].placed
    body = ("bone_wxyz", "bone_pos", "ball_pos", "palm_wxyz", "palm_pos")
    return dataclasses.replace(
        figures[0].placed, **{k: np.concatenate([getattr(f.placed, k) for f in figures]) for k in body}
    )


def stacked_pose(figures: list[Figure]) -> tuple[np.ndarray, np.ndarray]:
    """Every figure's orientations ``(F * S, 4)`` and joints ``(F * S, 3)``, figure after figure."""
    return np.concatenate([f.q for f in figures]), np.concatenate([f.joints for f in figures])


def trail_segments(figures: list[Figure]) -> np.ndarray:
    """Every figure's trail as line segments ``(M, 2, 3)`` float32, figure after figure."""
    segs = [np.stack([f.trail[:-1], f.trail[1:]], axis=1) for f in figures if len(f.trail) >= 2]
    return np.concatenate(segs).astype(np.float32) if segs else np.zeros((0, 2, 3), np.float32)
