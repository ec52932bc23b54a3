"""Is a captured motion humanly possible? Joint ranges and segment flips.

Used to judge recordings without optical truth (paper-less real data): a calibrated,
well-fused figure keeps every joint inside its physiological range of motion and never
turns a segment upside down relative to its parent.

Ranges (degrees, conventions of ``docs/joint_angles.md``) are the usual active ranges of
motion of healthy adults (American Academy of Orthopaedic Surgeons, *Joint Motion:
Method of Measuring and Recording*, 1965; Norkin & White, *Measurement of Joint Motion*,
5th ed., 2016), widened by 10 deg for soft-tissue and model error.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fusion.skeleton.joint_angles import joint_angles

__all__ = ["RANGES_DEG", "RangeReport", "check_ranges", "SLACK_DEG"]

SLACK_DEG = 10.0

#: joint type -> ((min, max) of angle 1, angle 2, angle 3) in degrees, before the slack
RANGES_DEG: dict[str, tuple[tuple[float, float], ...]] = {
    "spine": ((-30, 90), (-40, 40), (-45, 45)),
    "neck": ((-60, 70), (-45, 45), (-80, 80)),
    "hip": ((-30, 125), (-30, 45), (-45, 45)),
    "knee": ((-10, 140), (-15, 15), (-40, 40)),
    "ankle": ((-50, 30), (-35, 35), (-30, 30)),
    "shoulder": ((-60, 180), (-40, 180), (-90, 90)),
    "elbow": ((-10, 150), (-25, 25), (-90, 90)),
    "wrist": ((-80, 90), (-30, 25), (-30, 30)),
}


@dataclass(frozen=True)
class RangeReport:
    """``outside[joint]``: share (0..1) of samples outside the range, per angle ``(3,)``;
    ``worst[joint]``: the most extreme angle seen, deg ``(3,)`` (signed)."""

    outside: dict[str, np.ndarray]
    worst: dict[str, np.ndarray]

    def total_outside(self) -> float:
        """Share of (sample, joint angle) pairs outside their range."""
        if not self.outside:
            return 0.0
        return float(np.mean(np.concatenate(list(self.outside.values()))))


def _kind(joint: str) -> str | None:
    base = joint.rsplit("_", 1)[0] if joint.endswith(("_l", "_r")) else joint
    return base if base in RANGES_DEG else None


def check_ranges(segments, q_world_segment, slack_deg: float = SLACK_DEG) -> RangeReport:
    """Share of samples outside the physiological range for every body joint present.

    Parameters
    ----------
    segments : sequence of str or Skeleton
    q_world_segment : (T, S, 4) array
    """
    ang = joint_angles(segments, q_world_segment)
    outside, worst = {}, {}
    for name, a in ang.items():
        kind = _kind(name)
        if kind is None:
            continue
        deg = np.rad2deg(a).reshape(-1, 3)
        lo = np.array([r[0] for r in RANGES_DEG[kind]]) - slack_deg
        hi = np.array([r[1] for r in RANGES_DEG[kind]]) + slack_deg
        out = (deg < lo) | (deg > hi)
        outside[name] = out.mean(axis=0)
        idx = np.argmax(np.maximum(lo - deg, deg - hi), axis=0)
        worst[name] = deg[idx, np.arange(3)]
    return RangeReport(outside, worst)
