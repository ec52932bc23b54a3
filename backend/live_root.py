"""Streaming root translation from the feet: the rules of :func:`fusion.root_motion.root_from_feet`
(stance foot pinned, heel-to-ball roll, no jumps at switches, decaying height offset, and with
the pelvis node's motion the horizontal velocity filter of :mod:`fusion.root_velocity`), one
sample at a time, with a minimal stance detector on the foot nodes' gyro and accelerometer.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from fusion.root_motion import FOOT_SITES, RootParams, StanceParams, filtered_step, repin_point
from fusion.root_velocity import PelvisMotion, RootVelocityState
from fusion.signal_model import GRAVITY

__all__ = ["LiveRoot", "MAX_STEP_S"]

#: longest time step of the root, s: a longer gap between two poses (a silent suit, a clock
#: jump) counts as this long, so a coasting root cannot be carried away by it
MAX_STEP_S = 0.1


class LiveRoot:
    """Call :meth:`step` once per pose with the contact points relative to the root."""

    def __init__(self, site_names, params: RootParams = RootParams(), stance: StanceParams = StanceParams(),
                 window: int = 5, calm_window: int = 10):
        idx = {n: k for k, n in enumerate(site_names)}
        self.ok = all(n in idx for s in "lr" for n in FOOT_SITES[s])
        self.cidx = {s: [idx[n] for n in FOOT_SITES[s]] for s in "lr"} if self.ok else {}
        self.params, self.stance_params = params, stance
        self._win = {s: deque(maxlen=window) for s in "lr"}
        # samples of :func:`fusion.root_motion.calmness` (its calm_window_s at 100 Hz)
        self._calm = {s: deque(maxlen=calm_window) for s in "lr"}
        self._pelvis = deque(maxlen=window)  # |specific force| of the pelvis node: flight
        self.r: np.ndarray | None = None
        self.vel = np.zeros(3)
        self.z_off = 0.0
        self.since = {"l": -1, "r": -1}
        self.pin: dict = {"l": None, "r": None}
        self.anchor: str | None = None
        self.k = 0
        self._vel = RootVelocityState()
        self._c_prev: dict | None = None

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
        """Stance of both feet, as :func:`fusion.root_motion.detect_support`: each foot's
        :meth:`stance`, and where neither stands, the calmer foot over the last samples
        (``feet[side]``: ``(gyr, acc)`` of its node, or None), unless the pelvis node
        (``feet["pelvis"]``, optional) says the body is in flight."""
        st = {s: self.stance(s, *(feet.get(s) or (None, None))) for s in "lr"}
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

    def step(self, sites_rel: np.ndarray, stance: dict[str, bool], dt: float | None,
             pelvis: PelvisMotion | None = None, foot_rate=(0.0, 0.0)) -> np.ndarray:
        """Root position (3,) m; ``sites_rel (K, 3)``: skeleton sites relative to the root;
        ``dt``: s since the previous step on the same clock (None, not finite or <= 0: 0.01 s;
        at most :data:`MAX_STEP_S`); ``pelvis``: the pelvis node's motion now (one sample of
        :func:`fusion.root_velocity.pelvis_motion`, or None), ``foot_rate``: the (left, right)
        foot nodes' angular rates, rad/s."""
        p = self.params
        if not self.ok:
            return np.zeros(3)
        c = {s: sites_rel[self.cidx[s]] for s in "lr"}
        if self.r is None:
            lowest = min(c["l"][:, 2].min(), c["r"][:, 2].min())
            self.r = np.array([0.0, 0.0, p.floor_z - lowest])
        r_prev = self.r
        t = self.k
        self.k += 1
        for s in "lr":
            if stance[s] and self.since[s] < 0:
                self.since[s] = t
                k = int(np.argmin(c[s][:, 2]))
                self.pin[s] = (k, r_prev + c[s][k])
            elif not stance[s]:
                self.since[s] = -1
                self.pin[s] = None
        standing = [s for s in "lr" if self.since[s] >= 0]
        switched = False
        if self.anchor not in standing:
            switched = True
            self.anchor = min(standing, key=lambda s: self.since[s]) if standing else None
        dt = min(float(dt), MAX_STEP_S) if dt is not None and np.isfinite(dt) and dt > 0 else 0.01
        if switched and self.anchor is not None:
            k = int(np.argmin(c[self.anchor][:, 2]))
            self.pin[self.anchor] = (k, repin_point(self.anchor, k, c, self._c_prev, self.since, t, r_prev,
                                                    self.vel, dt))
        if self.anchor is None:
            r = r_prev + self.vel * dt
        else:
            a = self.anchor
            k, pin = self.pin[a]
            k_low = int(np.argmin(c[a][:, 2]))
            if k_low != k:
                pin = pin - c[a][k] + c[a][k_low]
                k = k_low
                self.pin[a] = (k, pin)
                switched = True
            r = pin - c[a][k]
            if p.pin_to_floor:
                z_exact = p.floor_z - c[a][k, 2]
                if switched and t > 0:
                    self.z_off = r_prev[2] - z_exact
                elif t == 0:
                    self.z_off = 0.0
                else:
                    alpha = 1.0 - np.exp(-dt / p.height_tau_s) if p.height_tau_s > 0 else 1.0
                    self.z_off *= 1.0 - alpha
                r[2] = z_exact + self.z_off
        if pelvis is not None and p.velocity is not None and t > 0:
            r = filtered_step(p.velocity, self._vel, self.pin, self.since, t, c, self._c_prev, self.anchor, r,
                              r_prev, dt, pelvis, foot_rate)
        self._c_prev = c
        if t > 0:
            self.vel = np.clip((r - r_prev) / dt, -10.0, 10.0)
        if not np.all(np.isfinite(r)):
            r = r_prev.copy()
            self.vel = np.zeros(3)
            self._vel = RootVelocityState()
        self.r = r
        return r
