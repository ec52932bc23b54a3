"""Root translation from the feet: the stance foot is pinned to the floor.

Inertial suits measure orientations well and positions badly; the figure's translation
comes instead from the legs' kinematics: while a foot stands on the floor, one of its
contact points (heel or ball; the lowest at that instant) does not move, so the root
is ``p_world_root = p_pin - (p_world_contact - p_world_root)`` evaluated with the pose.

Rules (streaming: each sample uses only the past):

- the *anchor* foot is the one that has stood longest; the root follows its pin;
- a foot that touches down is pinned where it is (its lowest contact point), with the
  height of the floor (``floor_z``) so the figure does not sink or float;
- the pinned contact point rolls from heel to ball: when another point of the
  anchor foot becomes the lowest, it is re-pinned at its current place (no jump);
- when the anchor lifts, the other standing foot becomes the anchor, re-pinned where it
  is (no jump); with no foot on the floor the root keeps its last velocity (a simple
  choice for the short flight phases of running);
- vertically the root puts the anchor's contact point on the floor; at a switch the
  height difference is kept as an offset that decays with ``RootParams.height_tau_s``,
  so switching anchors never makes the figure hop.

Stance flags come from a zero-velocity detector (the displacement issue's ZUPT detector,
or :func:`detect_stance` here, a minimal one to swap).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fusion.body_model import Skeleton
from fusion.kinematics import forward_kinematics
from fusion.signal_model import GRAVITY

__all__ = ["RootParams", "StanceParams", "detect_stance", "root_from_feet", "FOOT_SITES"]

#: contact points per side (sites of :func:`fusion.body_model.build_body`): the heel, and the
#: ball (metatarsal heads), about which the foot turns at heel-off while the toes bend; the
#: rigid foot's toe tip is for drawing only
FOOT_SITES = {s: (f"heel_{s}", f"ball_{s}") for s in ("l", "r")}


@dataclass(frozen=True)
class StanceParams:
    """Thresholds of :func:`detect_stance` (a foot node at rest on the floor).

    gyr_max : rad/s, foot angular rate below which the foot may stand (default 1.0 rad/s)
    acc_dev_max : m/s^2, allowed deviation of the specific force norm from g (default 2.0)
    window_s : s, moving-average window of both tests (default 0.05 s)
    min_duration_s : s, shorter stance phases are dropped (default 0.05 s)
    """

    gyr_max: float = 1.0
    acc_dev_max: float = 2.0
    window_s: float = 0.05
    min_duration_s: float = 0.05


def _moving_average(x: np.ndarray, n: int) -> np.ndarray:
    if n <= 1:
        return x
    k = np.ones(n) / n
    pad = n // 2
    xp = np.pad(x, (pad, n - 1 - pad), mode="edge")
    return np.convolve(xp, k, mode="valid")


def detect_stance(gyr_foot, acc_foot, rate_hz: float, params: StanceParams = StanceParams()) -> np.ndarray:
    """Per-sample stance flags ``(T,)`` of one foot node from its gyro and accelerometer.

    Parameters
    ----------
    gyr_foot : (T, 3) array, rad/s, sensor frame
    acc_foot : (T, 3) array, specific force, m/s^2, sensor frame
    """
    g = np.asarray(gyr_foot, dtype=float)
    a = np.asarray(acc_foot, dtype=float)
    if g.ndim != 2 or g.shape[1] != 3 or a.shape != g.shape:
        raise ValueError(f"gyr_foot and acc_foot must both be (T, 3), got {g.shape}, {a.shape}")
    if rate_hz <= 0:
        raise ValueError(f"rate_hz must be positive, got {rate_hz}")
    n = max(1, int(round(params.window_s * rate_hz)))
    w = _moving_average(np.linalg.norm(g, axis=1), n)
    f = _moving_average(np.abs(np.linalg.norm(a, axis=1) - GRAVITY), n)
    stance = (w < params.gyr_max) & (f < params.acc_dev_max)
    return _drop_short(stance, int(round(params.min_duration_s * rate_hz)))


def _drop_short(flags: np.ndarray, min_len: int) -> np.ndarray:
    out = flags.copy()
    if min_len <= 1:
        return out
    d = np.diff(np.concatenate([[0], flags.astype(int), [0]]))
    starts, stops = np.flatnonzero(d == 1), np.flatnonzero(d == -1)
    for a, b in zip(starts, stops):
        if b - a < min_len:
            out[a:b] = False
    return out


@dataclass(frozen=True)
class RootParams:
    """Settings of :func:`root_from_feet`.

    floor_z : m, floor height in the world frame (default 0)
    height_tau_s : s, time constant of the vertical correction smoother (default 0.1 s)
    pin_to_floor : bool, pin contact points at ``floor_z`` (True) or at their own height
    """

    floor_z: float = 0.0
    height_tau_s: float = 0.1
    pin_to_floor: bool = True


def root_from_feet(
    skeleton: Skeleton,
    q_world_segment,
    stance_l,
    stance_r,
    *,
    rate_hz: float,
    p_world_root0=None,
    params: RootParams = RootParams(),
) -> np.ndarray:
    """Root positions ``(T, 3)`` (m, world) that keep the standing foot in place.

    Parameters
    ----------
    skeleton : Skeleton
        Must have the sites ``heel_<s>`` and ``ball_<s>`` (see :func:`build_body`).
    q_world_segment : (T, S, 4) array
    stance_l, stance_r : (T,) bool arrays
        Per-sample stance flags of each foot.
    p_world_root0 : (3,) array, optional
        Root position of the first sample; default: horizontally at the origin and
        high enough that the lowest contact point touches the floor.
    """
    q = np.asarray(q_world_segment, dtype=float)
    if q.ndim != 3:
        raise ValueError(f"q_world_segment must have shape (T, S, 4), got {q.shape}")
    T = q.shape[0]
    st = {"l": np.asarray(stance_l, dtype=bool), "r": np.asarray(stance_r, dtype=bool)}
    for s, f in st.items():
        if f.shape != (T,):
            raise ValueError(f"stance_{s} must have shape ({T},), got {f.shape}")
    if rate_hz <= 0:
        raise ValueError(f"rate_hz must be positive, got {rate_hz}")
    site_index = {n.name: k for k, n in enumerate(skeleton.sites)}
    try:
        cidx = {s: [site_index[n] for n in FOOT_SITES[s]] for s in ("l", "r")}
    except KeyError as e:
        raise ValueError(f"skeleton has no foot contact site {e.args[0]!r}") from None
    # contact points relative to the root, (T, 2, 3) per side
    rel = forward_kinematics(skeleton, q).sites
    c = {s: rel[:, cidx[s], :] for s in ("l", "r")}
    dt = 1.0 / rate_hz
    alpha = 1.0 - np.exp(-dt / params.height_tau_s) if params.height_tau_s > 0 else 1.0

    root = np.empty((T, 3))
    if p_world_root0 is None:
        lowest = min(c["l"][0, :, 2].min(), c["r"][0, :, 2].min())
        r = np.array([0.0, 0.0, params.floor_z - lowest])
    else:
        r = np.asarray(p_world_root0, dtype=float).reshape(3).copy()
    vel = np.zeros(3)
    z_off = 0.0  # decaying vertical offset that keeps the root continuous at switches
    since = {"l": -1, "r": -1}  # sample at which the current stance began
    pin: dict[str, tuple[int, np.ndarray] | None] = {"l": None, "r": None}
    anchor: str | None = None
    for t in range(T):
        r_prev = r
        for s in ("l", "r"):
            if st[s][t] and since[s] < 0:
                since[s] = t
                k = int(np.argmin(c[s][t, :, 2]))
                pin[s] = (k, r_prev + c[s][t, k])  # where it touches down
            elif not st[s][t]:
                since[s] = -1
                pin[s] = None
        standing = [s for s in ("l", "r") if since[s] >= 0]
        switched = False
        if anchor not in standing:
            switched = True
            anchor = min(standing, key=lambda s: since[s]) if standing else None
            if anchor is not None:  # re-pin where the new anchor is now: no jump
                k = int(np.argmin(c[anchor][t, :, 2]))
                pin[anchor] = (k, r_prev + c[anchor][t, k])
        if anchor is None:
            r = r_prev + vel * dt
        else:
            k, p = pin[anchor]
            k_low = int(np.argmin(c[anchor][t, :, 2]))
            if k_low != k:  # roll over heel -> ball, the new point pinned where it is
                p = p - c[anchor][t, k] + c[anchor][t, k_low]
                k = k_low
                pin[anchor] = (k, p)
                switched = True
            r = p - c[anchor][t, k]
            if params.pin_to_floor:
                z_exact = params.floor_z - c[anchor][t, k, 2]
                if switched and t > 0:
                    z_off = r_prev[2] - z_exact
                elif t == 0:
                    z_off = 0.0
                else:
                    z_off *= 1.0 - alpha
                r[2] = z_exact + z_off
        if t > 0:
            vel = (r - r_prev) / dt
        root[t] = r
    return root
