"""The actor's leg length measured from a calibration walk: the feet's zero-velocity
displacement against the legs' orientations.

At every step's double support both feet are on the floor, one ahead of the other. Two
independent measurements say how far apart they are along the walking direction ``d``:

- the feet's displacement, each foot node's error-state INS with zero-velocity updates
  (:mod:`fusion.displacement`, paper eq. 10-14), brought into the common world of the
  calibration by its heading at the start: ``y = (p_left - p_right) . d`` (m);
- the legs' chain, hip to knee to ankle, from the calibrated pelvis, thigh and shank
  orientations: ``ankle_s = R_pelvis hip_s + l_thigh R_thigh (-z) + l_shank R_shank (-z)``, so
  ``y = H a`` with ``a = (ankle_l - ankle_r) . d`` computed for a body of unit height (Winter's
  thigh 0.245, shank 0.246 and hip width 0.100 of the height H: the thigh:shank ratio makes the
  leg one unknown, its scale).

Both are taken relative to the standing start (feet side by side), which cancels where the
foot nodes sit on the feet; each foot is taken where it stands (the mean of its nearest
zero-velocity stance). One sample per step: the largest spread of the legs, found from the
orientations alone, where both feet have a stance within ``Params.max_stance_gap_s``. ``H`` is
the least-squares fit of the strides, the differences from one step to the next (from the
standing start): between two double supports one foot stood and the other swung, so each is one
foot's stance-to-stance displacement, the ZUPT filter's best figure, and a slow drift of one
foot's filter against the other's cancels. The leg length is ``(0.245 + 0.246) H``; its
uncertainty the residual scatter, ``s / sqrt(sum da^2)``. The other lengths follow from ``H`` by the ratios
(:mod:`fusion.skeleton.body_estimate`): only the leg is measured.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fusion.displacement import estimate_displacement
from fusion.math import quaternion as qt
from fusion.skeleton.body_model import AnthropometricRatios

__all__ = ["Params", "WalkLegs", "WalkLegsError", "LEG_SEGMENTS", "legs_from_walk"]

#: the segments whose orientations the estimate needs (the pelvis is optional)
LEG_SEGMENTS = ("thigh_l", "shank_l", "thigh_r", "shank_r")

_DOWN = np.array([0.0, 0.0, -1.0])


class WalkLegsError(ValueError):
    """The walk cannot measure the legs; the message says what to do."""


@dataclass(frozen=True)
class Params:
    """How the legs are measured from a walk.

    method : the displacement method of the foot nodes (default ``"imucap"``, the ZUPT-corrected
        error-state INS; :data:`fusion.displacement.METHODS`)
    min_span : a step counts when the legs' spread along the walk is at least this fraction of
        the height (default 0.12: a 0.21 m step for a 1.75 m actor)
    min_step_s : s, steps at least this far apart (default 0.3 s)
    min_steps : steps needed (default 3)
    max_stance_gap_s : s, a step counts when each foot's zero-velocity stance is at most this far
        from it (default 0.3 s: the front foot has landed, the rear one has just left its stance)
    min_distance_m : m, the feet must move at least this far forward (default 1.0 m)
    ratios : the anthropometric ratios (thigh, shank, hip width as fractions of the height)
    """

    method: str = "imucap"
    min_span: float = 0.12
    min_step_s: float = 0.3
    min_steps: int = 3
    max_stance_gap_s: float = 0.3
    min_distance_m: float = 1.0
    ratios: AnthropometricRatios = AnthropometricRatios()

    def __post_init__(self):
        if not all(
            x > 0 for x in (self.min_span, self.min_step_s, self.min_distance_m, self.max_stance_gap_s)
        ):
            raise ValueError("min_span, min_step_s, min_distance_m and max_stance_gap_s must be positive")
        if self.min_steps < 2:
            raise ValueError(f"min_steps must be at least 2, got {self.min_steps}")


@dataclass(frozen=True)
class WalkLegs:
    """What the walk measured.

    height_m, height_sd_m : the height whose Winter legs fit the steps (m) and its standard
        uncertainty from the strides' residual scatter (m; statistical: neither a bias of the
        displacement filter nor the ratios' spread between people is in it)
    leg_m, leg_sd_m : thigh plus shank (hip to ankle), m, and its uncertainty, m
    steps_m : (K,) the feet's span along the walk at each step, m (from the displacement; the sign
        says which foot is ahead)
    spans_per_height : (K,) the legs' span at each step for a body of unit height (from the
        orientations)
    residual_m : RMS of the strides' misfit, m
    walked_m : how far the feet moved forward, m
    """

    height_m: float
    height_sd_m: float
    leg_m: float
    leg_sd_m: float
    steps_m: np.ndarray
    spans_per_height: np.ndarray
    residual_m: float
    walked_m: float

    def quality(self) -> dict:
        """JSON figures (m, rounded to 1 mm)."""
        return {
            "height_m": round(self.height_m, 3),
            "height_sd_m": round(self.height_sd_m, 3),
            "leg_m": round(self.leg_m, 3),
            "leg_sd_m": round(self.leg_sd_m, 3),
            "steps": len(self.steps_m),
            "steps_m": [round(float(s), 3) for s in self.steps_m],
            "spans_per_height": [round(float(a), 4) for a in self.spans_per_height],
            "residual_m": round(self.residual_m, 3),
            "walked_m": round(self.walked_m, 3),
        }

    @classmethod
    def from_quality(cls, d) -> WalkLegs:
        """:meth:`quality` read back (as saved with a calibration). ValueError if it is not one."""
        try:
            return cls(
                float(d["height_m"]), float(d["height_sd_m"]), float(d["leg_m"]), float(d["leg_sd_m"]),
                np.asarray(d["steps_m"], dtype=float), np.asarray(d["spans_per_height"], dtype=float),
                float(d["residual_m"]), float(d["walked_m"]),
            )  # fmt: skip
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"not the legs of a walk: {exc!r}") from None


def _unit_ankles(q_world_segment: dict[str, np.ndarray], r: AnthropometricRatios) -> np.ndarray:
    """``(T, 2, 3)``: the left and right ankle relative to the pelvis origin for a body of unit
    height (world frame, units of the height)."""
    out = []
    for side, sign in (("l", 1.0), ("r", -1.0)):
        ankle = qt.rotate(q_world_segment[f"thigh_{side}"], r.thigh * _DOWN)
        ankle = ankle + qt.rotate(q_world_segment[f"shank_{side}"], r.shank * _DOWN)
        if "pelvis" in q_world_segment:
            ankle = ankle + qt.rotate(q_world_segment["pelvis"], np.array([0.0, sign * r.hip_width / 2, 0.0]))
        out.append(ankle)
    return np.stack(out, axis=1)


def _peaks(x: np.ndarray, min_value: float, min_gap: int) -> np.ndarray:
    """Indices of the local maxima of ``x`` (T,) at least ``min_value``, each the largest within
    ``min_gap`` samples either side."""
    idx = []
    for k in np.flatnonzero(x >= min_value):
        a, b = max(0, k - min_gap), min(len(x), k + min_gap + 1)
        if x[k] == x[a:b].max() and (not idx or k - idx[-1] > min_gap):
            idx.append(int(k))
    return np.array(idx, dtype=int)


def _stance_runs(flag: np.ndarray) -> list[tuple[int, int]]:
    """``[(first, last + 1), ...]``: the runs of ``flag`` (T,) bool."""
    edges = np.diff(np.concatenate([[0], flag.astype(np.int8), [0]]))
    return list(zip(np.flatnonzero(edges == 1).tolist(), np.flatnonzero(edges == -1).tolist()))


def _gap(run: tuple[int, int], k: int) -> int:
    """Samples from ``k`` to the stance run ``(first, last + 1)`` (0 inside it)."""
    return 0 if run[0] <= k < run[1] else min(abs(run[0] - k), abs(run[1] - 1 - k))


def _stance_gap(runs: list[tuple[int, int]], k: int) -> int:
    """Samples from ``k`` to the nearest of ``runs``."""
    return min(_gap(r, k) for r in runs)


def _at_stance(x: np.ndarray, runs: list[tuple[int, int]], k: int) -> float:
    """The mean of ``x`` over the stance run nearest sample ``k``: where the foot stands at a
    double support (the foot that just landed is flagged a moment later; the ZUPT settles it)."""
    a, b = min(runs, key=lambda r: _gap(r, k))
    return float(x[a:b].mean())


def legs_from_walk(
    q_world_segment: dict[str, np.ndarray],
    foot_gyr,
    foot_acc,
    q_world_foot_sensor,
    *,
    rate_hz: float,
    params: Params = Params(),
) -> WalkLegs:
    """The leg scale from a walk (see the module docstring).

    Parameters
    ----------
    q_world_segment : {segment: (T, 4) array}
        Calibrated orientations (wxyz, the common world, ENU) of ``thigh_l``, ``shank_l``,
        ``thigh_r``, ``shank_r`` and, if measured, ``pelvis``.
    foot_gyr, foot_acc : (T, 2, 3) arrays
        The left and right foot nodes' angular rate (rad/s) and specific force (m/s^2), sensor
        frames, bias-corrected; the walk starts and ends standing.
    q_world_foot_sensor : (T, 2, 4) array
        The foot nodes' calibrated orientations in the same world as ``q_world_segment`` (their
        headings at the start put the displacement into that world).
    rate_hz : float
        Sample rate, Hz.

    Raises
    ------
    WalkLegsError
        Too short a walk, too few steps, or steps the legs do not explain (a negative scale).
    ValueError
        For arrays of the wrong shape or a missing segment.
    """
    missing = [s for s in LEG_SEGMENTS if s not in q_world_segment]
    if missing:
        raise ValueError(f"the legs need the orientations of {', '.join(missing)}")
    gyr = np.asarray(foot_gyr, dtype=float)
    acc = np.asarray(foot_acc, dtype=float)
    q_foot = np.asarray(q_world_foot_sensor, dtype=float)
    T = gyr.shape[0]
    if gyr.shape != (T, 2, 3) or acc.shape != (T, 2, 3) or q_foot.shape != (T, 2, 4):
        raise ValueError(
            f"foot_gyr, foot_acc must be (T, 2, 3) and q_world_foot_sensor (T, 2, 4); got "
            f"{gyr.shape}, {acc.shape}, {q_foot.shape}"
        )
    q_seg = {k: np.asarray(v, dtype=float) for k, v in q_world_segment.items()}
    if any(v.shape != (T, 4) for v in q_seg.values()):
        raise ValueError(f"every q_world_segment must have shape ({T}, 4)")
    if not rate_hz > 0:
        raise ValueError(f"rate_hz must be positive, got {rate_hz}")
    if T < 2 * rate_hz:
        raise WalkLegsError("the walk is too short to measure the legs: walk 4-6 steps")

    # the feet's displacement (each INS's own world), turned into the calibration's world
    q_ins, p_ins, stance = estimate_displacement(gyr, acc, rate_hz=rate_hz, method=params.method)
    # the rotation from each INS's world to the calibration's, at the standing start: its yaw
    turn = qt.from_heading(qt.heading(qt.mul(q_foot[0], qt.conj(q_ins[0]))))  # (2, 4)
    p = qt.rotate(turn[None], p_ins)  # (T, 2, 3)
    walked = 0.5 * (p[-1, 0, :2] + p[-1, 1, :2])
    dist = float(np.linalg.norm(walked))
    if dist < params.min_distance_m:
        raise WalkLegsError(
            f"the feet moved {dist:.2f} m: walk at least {params.min_distance_m:.1f} m "
            "(4-6 steps) straight forward to measure the legs"
        )
    d = walked / dist
    ank = _unit_ankles(q_seg, params.ratios)
    a = (ank[:, 0, :2] - ank[:, 1, :2]) @ d
    a = a - a[0]
    k = _peaks(np.abs(a), params.min_span, max(1, int(round(params.min_step_s * rate_hz / 2))))
    if len(k) < params.min_steps:
        raise WalkLegsError(
            f"{len(k)} steps seen, {params.min_steps} needed to measure the legs: walk 4-6 "
            "normal steps straight forward"
        )
    along = p[..., :2] @ d  # (T, 2) m
    runs = [_stance_runs(stance[:, j]) for j in range(2)]
    if not all(runs):
        raise WalkLegsError("a foot never stood still: stand still before and after the walk")
    gap = int(round(params.max_stance_gap_s * rate_hz))
    k = np.array([i for i in k if all(_stance_gap(r, i) <= gap for r in runs)], dtype=int)
    if len(k) < params.min_steps:
        raise WalkLegsError(
            f"{len(k)} steps with both feet down seen, {params.min_steps} needed to measure the legs: "
            "walk 4-6 normal steps straight forward and stand still at the end"
        )

    def span(i):
        return _at_stance(along[:, 0], runs[0], i) - _at_stance(along[:, 1], runs[1], i)

    yk = np.array([span(i) for i in k]) - span(0)
    ak = a[k]
    # fit the strides, span to span from the standing start: between two double supports one foot
    # stood (it cancels) and the other swung, so each difference is one foot's stance-to-stance
    # displacement, where the ZUPT filter is best; a slow drift between the two feet's filters
    # (a shift of one against the other) cancels too
    dy, da = np.diff(yk, prepend=0.0), np.diff(ak, prepend=0.0)
    saa = float(da @ da)
    H = float(da @ dy) / saa
    if not H > 0:
        raise WalkLegsError("the steps do not fit the legs' orientations: repeat the walk")
    res = dy - H * da
    s = math.sqrt(float(res @ res) / (len(k) - 1))
    sd = s / math.sqrt(saa)
    leg = params.ratios.thigh + params.ratios.shank
    return WalkLegs(
        height_m=H,
        height_sd_m=sd,
        leg_m=leg * H,
        leg_sd_m=leg * sd,
        steps_m=yk,
        spans_per_height=ak,
        residual_m=math.sqrt(float(res @ res) / len(k)),  # of the strides
        walked_m=dist,
    )
