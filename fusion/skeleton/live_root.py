"""Streaming root translation from the feet: the rules of :func:`fusion.skeleton.root_motion.root_from_feet`
(stance foot pinned, heel-to-ball roll, no jumps at switches, decaying height offset, and with
the pelvis node's motion the horizontal velocity filter of :mod:`fusion.skeleton.root_velocity`; stepped
by :class:`fusion.skeleton.root_motion.PinnedRoot`), one sample at a time, with a minimal stance detector
on the foot nodes' gyro and accelerometer. Live, the root cannot see what comes next: it is the
forward filter's, not smoothed as a recording's is. On top of the rules: a cap on the time step,
a clip on the velocity, and a bad pose that leaves the root where it was.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from fusion.sensor import GRAVITY
from fusion.skeleton import live_root_kernel as kernel
from fusion.skeleton import live_root_state as layout
from fusion.skeleton.root_motion import FOOT_SITES, PinnedRoot, RootParams, StanceParams
from fusion.skeleton.root_velocity import PelvisMotion, RootVelocityParams

__all__ = ["LiveRoot", "CompiledLiveRoot", "MAX_STEP_S"]

#: longest time step of the root, s: a longer gap between two poses (a silent suit, a clock
#: jump) counts as this long, so a coasting root cannot be carried away by it
MAX_STEP_S = 0.1


class LiveRoot:
    """Call :meth:`step` once per pose with the contact points relative to the root."""

    def __init__(
        self,
        site_names,
        params: RootParams = RootParams(),
        stance: StanceParams = StanceParams(),
        window: int = 5,
        calm_window: int = 10,
    ):
        idx = {n: k for k, n in enumerate(site_names)}
        self.ok = all(n in idx for s in "lr" for n in FOOT_SITES[s])
        self.cidx = {s: [idx[n] for n in FOOT_SITES[s]] for s in "lr"} if self.ok else {}
        self.stance_params = stance
        self._win = {s: deque(maxlen=window) for s in "lr"}
        # samples of :func:`fusion.skeleton.root_motion.calmness` (its calm_window_s at 100 Hz)
        self._calm = {s: deque(maxlen=calm_window) for s in "lr"}
        self._pelvis = deque(maxlen=window)  # |specific force| of the pelvis node: flight
        self._core = PinnedRoot(params)
        #: (left, right) of the last :meth:`support`: the feet its zero-velocity test flagged
        #: (the flight test keeps those; the calmer foot it may drop)
        self.sure = (False, False)

    def stance(self, side: str, gyr: np.ndarray | None, acc: np.ndarray | None) -> bool:
        """Minimal zero-velocity test of one foot node (None: no node, assume standing)."""
        if gyr is None or acc is None:
            return True
        w = self._win[side]
        w.append((math.hypot(*gyr), abs(math.hypot(*acc) - GRAVITY)))
        g = sum(x[0] for x in w) / len(w)
        a = sum(x[1] for x in w) / len(w)
        return g < self.stance_params.gyr_max and a < self.stance_params.acc_dev_max

    def support(self, feet: dict) -> dict[str, bool]:
        """Stance of both feet, as :func:`fusion.skeleton.root_motion.detect_support`: each foot's
        :meth:`stance`, and where neither stands, the calmer foot over the last samples
        (``feet[side]``: ``(gyr, acc[, q_world_sensor])`` of its node, or None), unless the pelvis node
        (``feet["pelvis"]``, optional) says the body is in flight."""
        st = {s: self.stance(s, *(feet.get(s) or (None, None))[:2]) for s in "lr"}
        self.sure = (st["l"], st["r"])
        calm = {}
        for s in "lr":
            f = feet.get(s)
            if f is None or f[0] is None or f[1] is None:
                continue
            w = self._calm[s]
            w.append(math.hypot(*f[0]) + abs(math.hypot(*f[1]) - GRAVITY) / self.stance_params.calm_acc_scale)
            calm[s] = sum(w) / len(w)
        flight = False
        pelvis = feet.get("pelvis")
        if pelvis is not None and pelvis[1] is not None:
            self._pelvis.append(math.hypot(*pelvis[1]))
            flight = sum(self._pelvis) / len(self._pelvis) < self.stance_params.flight_acc_max
        if self.stance_params.gap_rule == "calmer" and len(calm) == 2 and not (st["l"] or st["r"] or flight):
            st["l" if calm["l"] <= calm["r"] else "r"] = True
        return st

    def step(
        self,
        sites_rel: np.ndarray,
        stance: dict[str, bool],
        dt: float | None,
        pelvis: PelvisMotion | None = None,
        foot_rate=(0.0, 0.0),
        foot_accel=(0.0, 0.0),
    ) -> np.ndarray:
        """Root position (3,) m; ``sites_rel (K, 3)``: skeleton sites relative to the root;
        ``dt``: s since the previous step on the same clock (None, not finite or <= 0: 0.01 s;
        at most :data:`MAX_STEP_S`); ``pelvis``: the pelvis node's motion now (one sample of
        :func:`fusion.skeleton.root_velocity.pelvis_motion`, or None), ``foot_rate``, ``foot_accel``: the
        (left, right) foot nodes' angular rates, rad/s, and horizontal accelerations, m/s^2
        (:func:`fusion.skeleton.root_velocity.foot_motion`)."""
        if not self.ok:
            return np.zeros(3)
        dt = min(float(dt), MAX_STEP_S) if dt is not None and np.isfinite(dt) and dt > 0 else 0.01
        core = self._core
        r_prev = core.p_world_root
        imu = None if pelvis is None else (pelvis, foot_rate, foot_accel)
        r = core.step(
            sites_rel[self.cidx["l"]],
            sites_rel[self.cidx["r"]],
            bool(stance["l"]),
            bool(stance["r"]),
            dt,
            imu,
            sure=self.sure,
        )
        core.velocity = np.clip(core.velocity, -10.0, 10.0)
        if not np.all(np.isfinite(r)):  # a bad pose: the root stays, the filter starts afresh
            core.hold(r_prev if r_prev is not None else np.zeros(3))
            r = core.p_world_root
        return r.copy()

    @property
    def vel(self) -> np.ndarray:
        """The root's velocity (3,) m/s over the last step."""
        return self._core.velocity


class CompiledLiveRoot:
    """:class:`LiveRoot`'s :meth:`~LiveRoot.support` and :meth:`~LiveRoot.step`, and the feet's
    and the pelvis node's motion they take (``backend.live.actor``'s), in one compiled call a pose
    (:func:`fusion.skeleton.live_root_kernel.root_step`; :class:`LiveRoot` is its reference).
    Same arguments as :class:`LiveRoot`. The pelvis node's position in the pelvis frame is the
    default ``RootVelocityParams().p_segment_node``, as ``pelvis_motion`` takes it live."""

    def __init__(
        self,
        site_names,
        params: RootParams = RootParams(),
        stance: StanceParams = StanceParams(),
        window: int = 5,
        calm_window: int = 10,
    ):
        idx = {n: k for k, n in enumerate(site_names)}
        self.ok = all(n in idx for s in "lr" for n in FOOT_SITES[s])
        self._cidx = np.array(
            [[idx[n] for n in FOOT_SITES[s]] for s in "lr"] if self.ok else np.zeros((2, 3)), dtype=np.int64
        )
        self._tau = params.height_tau_s
        self._p = layout.root_params(params, stance, RootVelocityParams().p_segment_node, GRAVITY, MAX_STEP_S)
        self._state, self._win, self._calm, self._pel = layout.new_state(window, calm_window)
        self._out = np.zeros(6)
        self._no_pelvis = np.zeros(4)

    def step(self, sites_rel: np.ndarray, feet: np.ndarray, q_world_pelvis, dt: float | None):
        """The root (3,) m and the stance ``(left, right)`` of one pose.

        ``sites_rel (K, 3)``: skeleton sites relative to the root, m; ``feet (3,
        fusion.skeleton.live_root_state.FEET_COLS)``: the left foot's, the right foot's and the
        pelvis node's newest sample (rows of zeros: no such node; see ``FEET_COLS``);
        ``q_world_pelvis (4,)``: the pelvis segment's orientation (wxyz; None: the rig has no
        pelvis); ``dt`` as :meth:`LiveRoot.step`'s."""
        dt_raw = math.nan if dt is None else float(dt)
        alpha = 1.0
        if self._tau > 0:  # NumPy's exp, as PinnedRoot.step computes it, of the capped step
            d = min(dt_raw, MAX_STEP_S) if np.isfinite(dt_raw) and dt_raw > 0 else 0.01
            alpha = 1.0 - np.exp(-d / self._tau)
        has_pelvis = q_world_pelvis is not None
        out = self._out
        kernel.root_step(
            self._state, self._win, self._calm, self._pel, self._p, self.ok, sites_rel, self._cidx, feet,
            has_pelvis, q_world_pelvis if has_pelvis else self._no_pelvis, dt_raw, float(alpha), out,
        )  # fmt: skip
        return out[:3].copy(), bool(out[3]), bool(out[4])

    @property
    def sure(self) -> tuple[bool, bool]:
        """(left, right) of the last step: the feet the zero-velocity test itself flagged."""
        return bool(self._state[layout.S_SURE]), bool(self._state[layout.S_SURE + 1])

    @property
    def vel(self) -> np.ndarray:
        """The root's velocity (3,) m/s over the last step."""
        return self._state[layout.S_V : layout.S_V + 3].copy()
