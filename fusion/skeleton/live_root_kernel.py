"""The live root's step compiled: :class:`fusion.skeleton.live_root.LiveRoot`'s ``support`` and
``step`` with the feet's and the pelvis node's motion (``backend.live.actor``'s
``foot_motion`` / ``pelvis_motion``), in one numba call a pose.

The same rules in the same order as the reference, which stays in Python and numpy
(:class:`~fusion.skeleton.live_root.LiveRoot` stepping :class:`fusion.skeleton.root_motion.PinnedRoot`,
:func:`fusion.skeleton.flight.step` and :func:`fusion.skeleton.root_velocity.update`): the stance
windows' means, the calmer-foot and flight rules, the pins and their roll, the re-pin at a switch,
the decaying height offset, the flight filter, the horizontal velocity filter with its gate, the
cap on the time step, the velocity clip and the bad pose that leaves the root where it was. What is
not the same arithmetic: the norms (``math.hypot`` of 3 numbers in Python is CPython's own
correctly-rounded sum, here ``sqrt`` of the sum of squares; of 2, libm's ``hypot``), which differ
in the last bit at times, so the fast root is the reference's within ~1e-12 m, not bit for bit
(``tests/backend/test_live_pose_compiled.py`` holds them together over a virtual-suit stream, the
flags exactly). The height smoother's ``1 - exp(-dt / tau)`` is NumPy's, computed by the caller.

State lives in one float array (:mod:`fusion.skeleton.live_root_state`) and the stance windows in
small arrays, so a step allocates only a few small arrays of its own. Sides are indices: 0 left, 1 right; ``-1`` is "none".
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from fusion.skeleton.live_root_filters import filtered_velocity, flight_step
from fusion.skeleton.live_root_state import (
    S_ANCHOR,
    S_APREV,
    S_CPREV,
    S_DROPPED,
    S_FAIR_S,
    S_FAIRB,
    S_FHAS_Z,
    S_FP,
    S_FVZ,
    S_FZ,
    S_HAS_APREV,
    S_HAS_CPREV,
    S_HAS_P,
    S_NCALM,
    S_NPEL,
    S_NWIN,
    S_P,
    S_PINK,
    S_PINP,
    S_SINCE,
    S_SURE,
    S_T,
    S_V,
    S_VAR,
    S_VN,
    S_ZOFF,
)  # fmt: skip
from fusion.skeleton.root_kernel import argmin_z

__all__ = ["root_step", "gather_feet"]


@njit(cache=True)
def _norm3(x, y, z):
    return math.sqrt(x * x + y * y + z * z)


@njit(cache=True)
def _rot(q0, q1, q2, q3, vx, vy, vz):
    """``fusion.skeleton.root_velocity``'s one-vector rotation, the same operations."""
    tx, ty, tz = 2.0 * (q2 * vz - q3 * vy), 2.0 * (q3 * vx - q1 * vz), 2.0 * (q1 * vy - q2 * vx)
    return (
        vx + q0 * tx + (q2 * tz - q3 * ty),
        vy + q0 * ty + (q3 * tx - q1 * tz),
        vz + q0 * tz + (q1 * ty - q2 * tx),
    )


@njit(cache=True)
def _push_mean(buf, n, x):
    """Append ``x`` to the window ``buf[:n]`` (the oldest dropped when full, as a deque with a
    maxlen); returns ``(new n, mean from the oldest to the newest)``, summed as Python's ``sum``."""
    m = buf.shape[0]
    if n < m:
        buf[n] = x
        n += 1
    else:
        for i in range(m - 1):
            buf[i] = buf[i + 1]
        buf[m - 1] = x
    acc = 0.0
    for i in range(n):
        acc += buf[i]
    return n, acc / n


@njit(cache=True)
def root_step(
    s, win, calm, pel, p, ok_sites, sites, cidx, feet, has_pelvis_seg, q_pelvis_seg, dt_raw, alpha, out
):
    """One pose's stance and root: ``out[0:3]`` the root (m, world), ``out[3:5]`` the stance of
    the left and right foot (1/0, the support's flags, before the flight test), ``out[5]`` 1 if the
    root is finite.

    s, win, calm, pel : the state (:func:`fusion.skeleton.live_root_state.new_state`), updated in place
    p : the settings (:func:`fusion.skeleton.live_root_state.root_params`)
    ok_sites : the skeleton has the feet's contact points (else the root is 0, the stance still tested)
    sites : (K, 3) the skeleton's sites relative to the root, m; ``cidx`` (2, 3) int: the left and right
        foot's contact points among them (heel, ball, knee; any with ``ok_sites`` False)
    feet : (3, FEET_COLS) the left foot's, the right foot's and the pelvis node's newest sample
    has_pelvis_seg, q_pelvis_seg : whether the rig has a pelvis, its segment orientation (4,) wxyz
    dt_raw : s since the previous pose (NaN: none)
    alpha : ``1 - exp(-dt / height_tau_s)`` of the capped ``dt`` (computed by the caller, as NumPy does)
    """
    two = p[29]
    grav = p[30]
    # ---- LiveRoot.support ----
    st = np.zeros(2, dtype=np.bool_)
    calm_v = np.zeros(2)
    n_calm = 0
    for j in range(2):
        if feet[j, 0] == 0.0:
            st[j] = True  # no node: assume it stands
            continue
        g = _norm3(feet[j, 2], feet[j, 3], feet[j, 4])
        fa = _norm3(feet[j, 5], feet[j, 6], feet[j, 7])
        n0 = int(s[S_NWIN + j])  # one window of (rate, deviation) pairs, as the reference's deque
        n, gm = _push_mean(win[j, 0], n0, g)
        _, am = _push_mean(win[j, 1], n0, abs(fa - grav))
        s[S_NWIN + j] = n
        st[j] = gm < p[0] and am < p[1]
    s[S_SURE] = 1.0 if st[0] else 0.0
    s[S_SURE + 1] = 1.0 if st[1] else 0.0
    for j in range(2):
        if feet[j, 0] == 0.0:
            continue
        g = _norm3(feet[j, 2], feet[j, 3], feet[j, 4])
        fa = _norm3(feet[j, 5], feet[j, 6], feet[j, 7])
        n, calm_v[j] = _push_mean(calm[j], int(s[S_NCALM + j]), g + abs(fa - grav) / p[2])
        s[S_NCALM + j] = n
        n_calm += 1
    flight = False
    if feet[2, 0] != 0.0:
        n, m = _push_mean(pel, int(s[S_NPEL]), _norm3(feet[2, 5], feet[2, 6], feet[2, 7]))
        s[S_NPEL] = n
        flight = m < p[3]
    if p[4] != 0.0 and n_calm == 2 and not (st[0] or st[1] or flight):
        if calm_v[0] <= calm_v[1]:
            st[0] = True
        else:
            st[1] = True
    out[3] = 1.0 if st[0] else 0.0
    out[4] = 1.0 if st[1] else 0.0
    # ---- the feet's and the pelvis node's motion (Actor._imu_motion) ----
    rate = np.zeros(2)
    accel = np.zeros(2)
    for j in range(2):
        if feet[j, 0] == 0.0:
            continue
        rate[j] = _norm3(feet[j, 2], feet[j, 3], feet[j, 4])
        if feet[j, 1] != 0.0:
            fx, fy, _ = _rot(
                feet[j, 8], feet[j, 9], feet[j, 10], feet[j, 11], feet[j, 5], feet[j, 6], feet[j, 7]
            )
            accel[j] = math.hypot(fx, fy)
    imu = feet[2, 0] != 0.0 and feet[2, 1] != 0.0 and has_pelvis_seg
    f_w = np.zeros(3)
    w_w = np.zeros(3)
    r_w = np.zeros(3)
    if imu:
        q = feet[2, 8:12]
        f_w[0], f_w[1], f_w[2] = _rot(q[0], q[1], q[2], q[3], feet[2, 5], feet[2, 6], feet[2, 7])
        w_w[0], w_w[1], w_w[2] = _rot(q[0], q[1], q[2], q[3], feet[2, 2], feet[2, 3], feet[2, 4])
        qp = q_pelvis_seg
        r_w[0], r_w[1], r_w[2] = _rot(qp[0], qp[1], qp[2], qp[3], p[26], p[27], p[28])
    if not ok_sites:
        out[0] = out[1] = out[2] = 0.0
        out[5] = 1.0
        return
    # ---- LiveRoot.step ----
    c = np.empty((2, 3, 3))
    for j in range(2):
        for k in range(3):
            for d in range(3):
                c[j, k, d] = sites[cidx[j, k], d]
    dt = min(dt_raw, p[31]) if math.isfinite(dt_raw) and dt_raw > 0 else 0.01
    has_prev = s[S_HAS_P] != 0.0
    r_before = s[S_P : S_P + 3].copy()
    # ---- PinnedRoot.step ----
    gated = imu and p[10] != 0.0
    sure0, sure1 = s[S_SURE] != 0.0, s[S_SURE + 1] != 0.0
    st_l, st_r = st[0], st[1]
    if gated:
        st_l, st_r = flight_step(s, p, c, st_l, st_r, dt, f_w[2], r_w[2], sure0, sure1)
    stg = np.zeros(2, dtype=np.bool_)
    stg[0], stg[1] = st_l, st_r
    t = int(s[S_T])
    if not has_prev:
        lo_l = min(c[0, 0, 2], c[0, 1, 2], c[0, 2, 2])
        lo_r = min(c[1, 0, 2], c[1, 1, 2], c[1, 2, 2])
        lowest = lo_r if lo_r < lo_l else lo_l
        s[S_P], s[S_P + 1], s[S_P + 2] = 0.0, 0.0, p[5] - lowest
        s[S_HAS_P] = 1.0
    r_prev = s[S_P : S_P + 3].copy()
    vel = s[S_V : S_V + 3]
    for j in range(2):
        if stg[j] and s[S_SINCE + j] < 0:
            s[S_SINCE + j] = t
            k = argmin_z(c[j])
            s[S_PINK + j] = k
            for d in range(3):
                s[S_PINP + 3 * j + d] = r_prev[d] + c[j, k, d]
    keep = -1
    if p[8] != 0.0 and not (st_l or st_r):
        keep = 1 if c[1, :, 2].min() < c[0, :, 2].min() else 0
    for j in range(2):
        if not stg[j] and j != keep:
            s[S_SINCE + j] = -1.0
            s[S_PINK + j] = -1.0
    if keep >= 0 and s[S_SINCE + keep] < 0:
        s[S_SINCE + keep] = t
    switched = False
    anchor = int(s[S_ANCHOR])
    if anchor < 0 or s[S_SINCE + anchor] < 0:
        switched = True
        s0, s1 = s[S_SINCE], s[S_SINCE + 1]
        if s0 >= 0 and s1 >= 0:
            anchor = 1 if s1 < s0 else 0
        elif s0 >= 0:
            anchor = 0
        elif s1 >= 0:
            anchor = 1
        else:
            anchor = -1
        if anchor >= 0:  # re-pin the new anchor (PinnedRoot._repin)
            k = argmin_z(c[anchor])
            s[S_PINK + anchor] = k
            if s[S_HAS_CPREV] != 0.0 and 0 <= s[S_SINCE + anchor] < t:
                for d in range(3):
                    s[S_PINP + 3 * anchor + d] = r_prev[d] + s[S_CPREV + 9 * anchor + 3 * k + d]
            else:
                for d in range(3):
                    s[S_PINP + 3 * anchor + d] = r_prev[d] + vel[d] * dt + c[anchor, k, d]
    r = np.empty(3)
    if anchor < 0:
        for d in range(3):
            r[d] = r_prev[d] + vel[d] * dt
        vz = s[S_FVZ] if gated else math.nan
        if math.isfinite(vz):
            r[2] = r_prev[2] + vz * dt
    else:
        ca = c[anchor]
        k = int(s[S_PINK + anchor])
        k_low = argmin_z(ca)
        if k_low != k:  # roll over heel -> ball
            for d in range(3):
                s[S_PINP + 3 * anchor + d] = s[S_PINP + 3 * anchor + d] - ca[k, d] + ca[k_low, d]
            k = k_low
            s[S_PINK + anchor] = k
            switched = True
        for d in range(3):
            r[d] = s[S_PINP + 3 * anchor + d] - ca[k, d]
        if p[7] != 0.0:
            z_exact = p[5] - ca[k, 2]
            if t == 0:
                s[S_ZOFF] = 0.0
            elif switched:
                s[S_ZOFF] = r_prev[2] - z_exact
            else:
                s[S_ZOFF] *= 1.0 - alpha
            r[2] = z_exact + s[S_ZOFF]
    if imu and p[9] != 0.0 and t > 0:
        air0 = s[S_FAIRB] != 0.0 if gated else False
        air1 = s[S_FAIRB + 1] != 0.0 if gated else False
        filtered_velocity(
            s, p, r, r_prev, c, anchor, t, dt, f_w, w_w, r_w, rate, accel, air0, air1, sure0, sure1, two
        )
    for j in range(2):
        for k in range(3):
            for d in range(3):
                s[S_CPREV + 9 * j + 3 * k + d] = c[j, k, d]
    s[S_HAS_CPREV] = 1.0
    if t > 0:
        for d in range(3):
            vel[d] = (r[d] - r_prev[d]) / dt
    s[S_ANCHOR] = anchor
    s[S_P : S_P + 3] = r
    s[S_T] = t + 1
    # ---- LiveRoot: the velocity clip, and a bad pose that leaves the root where it was ----
    for d in range(3):
        v = vel[d]
        vel[d] = -10.0 if v < -10.0 else (10.0 if v > 10.0 else v)
    if not (math.isfinite(r[0]) and math.isfinite(r[1]) and math.isfinite(r[2])):
        if has_prev:
            s[S_P : S_P + 3] = r_before
        else:
            s[S_P : S_P + 3] = 0.0
        vel[:] = 0.0
        s[S_VN], s[S_VN + 1], s[S_VAR], s[S_HAS_APREV], s[S_APREV], s[S_APREV + 1], s[S_DROPPED] = (
            0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0,
        )  # fmt: skip
        s[S_FHAS_Z], s[S_FZ], s[S_FVZ], s[S_FP], s[S_FP + 1], s[S_FP + 2], s[S_FAIR_S] = (
            0.0, 0.0, 0.0, 1.0, 0.0, 1.0, 0.0,
        )  # fmt: skip
        s[S_FAIRB] = s[S_FAIRB + 1] = 0.0
    out[0:3] = s[S_P : S_P + 3]
    out[5] = 1.0


@njit(cache=True)
def gather_feet(slots, gyr, acc, sensor_map, q_ws, out):
    """The ``feet`` rows of :func:`root_step` from a pipeline's per-node arrays: ``slots (3,)`` the
    left foot's, the right foot's and the pelvis node's row (-1: none), ``gyr``, ``acc`` (N, 3),
    ``sensor_map (N, 4, 4)`` (the calibrated world's ``q_world_sensor = sensor_map @ q_ws``) and
    ``q_ws (N, 4)``, into ``out (3, FEET_COLS)``."""
    for j in range(3):
        i = slots[j]
        if i < 0:
            out[j, :] = 0.0
            continue
        out[j, 0] = 1.0
        out[j, 1] = 1.0
        for d in range(3):
            out[j, 2 + d] = gyr[i, d]
            out[j, 5 + d] = acc[i, d]
        for a in range(4):
            x = 0.0
            for b in range(4):
                x += sensor_map[i, a, b] * q_ws[i, b]
            out[j, 8 + a] = x
