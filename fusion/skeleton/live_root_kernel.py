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

State lives in one float array (:data:`STATE_SIZE`, the layout below) and the stance windows in
small arrays, so a step allocates only a few small arrays of its own. Sides are indices: 0 left, 1 right; ``-1`` is "none".
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = [
    "STATE_SIZE",
    "FEET_COLS",
    "SURE",
    "VELOCITY",
    "new_state",
    "root_params",
    "root_step",
    "gather_feet",
]

# ---- the state vector's layout (floats; integers and flags stored as floats) -----------------
_T = 0  # samples seen (PinnedRoot.t)
_HAS_P = 1  # the root's position is set
_P = 2  # p_world_root (3)
_V = 5  # velocity (3), m/s
_ANCHOR = 8
_ZOFF = 9
_SINCE = 10  # (2)
_PINK = 12  # (2), -1: no pin
_PINP = 14  # (2, 3)
_HAS_CPREV = 20
_CPREV = 21  # (2, 3, 3) the previous sample's contact points
_VN = 39  # the velocity filter: v_node (2), var, has a_prev, a_prev (2), dropped_s
_VAR = 41
_HAS_APREV = 42
_APREV = 43
_DROPPED = 45
_FHAS_Z = 46  # the flight filter: has z, z, vz, p (3), air_s, airborne (2)
_FZ = 47
_FVZ = 48
_FP = 49
_FAIR_S = 52
_FAIRB = 53
_SURE = 55  # (2) the zero-velocity test's own flags at the last support
_NWIN = 57  # samples in each foot's stance window (2), in its calm window (2), the pelvis's (1)
_NCALM = 59
_NPEL = 61
STATE_SIZE = 62
#: where the state holds the last support's zero-velocity flags (2) and the root's velocity (3)
SURE, VELOCITY = _SURE, _V

#: columns of a row of the ``feet`` array (rows: left foot, right foot, pelvis node): present
#: (1/0), has its orientation (1/0), gyr (3) rad/s, acc (3) m/s^2, q_world_sensor (4) wxyz
FEET_COLS = 12

# ---- the settings vector (root_params) -------------------------------------------------------
_NP = 36


def new_state(window: int = 5, calm_window: int = 10):
    """A fresh state: ``(state (STATE_SIZE,), stance windows (2, 2, window), calm windows
    (2, calm_window), pelvis window (window,))``."""
    s = np.zeros(STATE_SIZE)
    s[_ANCHOR] = -1.0
    s[_SINCE : _SINCE + 2] = -1.0
    s[_PINK : _PINK + 2] = -1.0
    s[_VAR] = 1.0
    s[_FP : _FP + 3] = (1.0, 0.0, 1.0)
    return s, np.zeros((2, 2, window)), np.zeros((2, calm_window)), np.zeros(window)


def root_params(params, stance, p_segment_node, gravity: float, max_step_s: float) -> np.ndarray:
    """The settings vector of :func:`root_step` from a ``RootParams``, a ``StanceParams``, the
    pelvis node's position in the pelvis frame (3,) m, g (m/s^2) and the longest time step, s."""
    vel, fl = params.velocity, params.flight
    p = np.zeros(_NP)
    p[0:5] = (stance.gyr_max, stance.acc_dev_max, stance.calm_acc_scale, stance.flight_acc_max,
              float(stance.gap_rule == "calmer"))  # fmt: skip
    p[5:11] = (params.floor_z, params.height_tau_s, float(params.pin_to_floor),
               float(params.no_stance == "lowest"), float(vel is not None), float(fl is not None))  # fmt: skip
    if vel is not None:
        p[11:21] = (vel.accel_noise, vel.pin_noise, vel.contact_uncertainty_m, vel.accel_max,
                    float(vel.gate is not None), vel.gate if vel.gate is not None else 0.0,
                    vel.accel_time_s, float(vel.both_feet), float(vel.drop_unsure), vel.max_drop_s)  # fmt: skip
    if fl is not None:
        p[21:26] = (fl.floor_z, fl.contact_tol_m, fl.accel_noise, fl.pin_noise_m, fl.max_flight_s)
    p[26:29] = p_segment_node
    p[29] = 2.0  # a value, so that ``x ** two`` is libm's pow as Python's ``x**2`` is
    p[30] = gravity
    p[31] = max_step_s
    return p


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
def _argmin_z(c):
    k = 0
    for j in range(1, c.shape[0]):
        if c[j, 2] < c[k, 2]:
            k = j
    return k


@njit(cache=True)
def _pos(x):
    return 0.0 if 0.0 > x else x


@njit(cache=True)
def root_step(
    s, win, calm, pel, p, ok_sites, sites, cidx, feet, has_pelvis_seg, q_pelvis_seg, dt_raw, alpha, out
):
    """One pose's stance and root: ``out[0:3]`` the root (m, world), ``out[3:5]`` the stance of
    the left and right foot (1/0, the support's flags, before the flight test), ``out[5]`` 1 if the
    root is finite.

    s, win, calm, pel : the state (:func:`new_state`), updated in place
    p : the settings (:func:`root_params`)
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
        n0 = int(s[_NWIN + j])  # one window of (rate, deviation) pairs, as the reference's deque
        n, gm = _push_mean(win[j, 0], n0, g)
        _, am = _push_mean(win[j, 1], n0, abs(fa - grav))
        s[_NWIN + j] = n
        st[j] = gm < p[0] and am < p[1]
    s[_SURE] = 1.0 if st[0] else 0.0
    s[_SURE + 1] = 1.0 if st[1] else 0.0
    for j in range(2):
        if feet[j, 0] == 0.0:
            continue
        g = _norm3(feet[j, 2], feet[j, 3], feet[j, 4])
        fa = _norm3(feet[j, 5], feet[j, 6], feet[j, 7])
        n, calm_v[j] = _push_mean(calm[j], int(s[_NCALM + j]), g + abs(fa - grav) / p[2])
        s[_NCALM + j] = n
        n_calm += 1
    flight = False
    if feet[2, 0] != 0.0:
        n, m = _push_mean(pel, int(s[_NPEL]), _norm3(feet[2, 5], feet[2, 6], feet[2, 7]))
        s[_NPEL] = n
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
    has_prev = s[_HAS_P] != 0.0
    r_before = s[_P : _P + 3].copy()
    # ---- PinnedRoot.step ----
    gated = imu and p[10] != 0.0
    sure0, sure1 = s[_SURE] != 0.0, s[_SURE + 1] != 0.0
    st_l, st_r = st[0], st[1]
    if gated:
        st_l, st_r = _flight_step(s, p, c, st_l, st_r, dt, f_w[2], r_w[2], sure0, sure1)
    stg = np.zeros(2, dtype=np.bool_)
    stg[0], stg[1] = st_l, st_r
    t = int(s[_T])
    if not has_prev:
        lo_l = min(c[0, 0, 2], c[0, 1, 2], c[0, 2, 2])
        lo_r = min(c[1, 0, 2], c[1, 1, 2], c[1, 2, 2])
        lowest = lo_r if lo_r < lo_l else lo_l
        s[_P], s[_P + 1], s[_P + 2] = 0.0, 0.0, p[5] - lowest
        s[_HAS_P] = 1.0
    r_prev = s[_P : _P + 3].copy()
    vel = s[_V : _V + 3]
    for j in range(2):
        if stg[j] and s[_SINCE + j] < 0:
            s[_SINCE + j] = t
            k = _argmin_z(c[j])
            s[_PINK + j] = k
            for d in range(3):
                s[_PINP + 3 * j + d] = r_prev[d] + c[j, k, d]
    keep = -1
    if p[8] != 0.0 and not (st_l or st_r):
        keep = 1 if c[1, :, 2].min() < c[0, :, 2].min() else 0
    for j in range(2):
        if not stg[j] and j != keep:
            s[_SINCE + j] = -1.0
            s[_PINK + j] = -1.0
    if keep >= 0 and s[_SINCE + keep] < 0:
        s[_SINCE + keep] = t
    switched = False
    anchor = int(s[_ANCHOR])
    if anchor < 0 or s[_SINCE + anchor] < 0:
        switched = True
        s0, s1 = s[_SINCE], s[_SINCE + 1]
        if s0 >= 0 and s1 >= 0:
            anchor = 1 if s1 < s0 else 0
        elif s0 >= 0:
            anchor = 0
        elif s1 >= 0:
            anchor = 1
        else:
            anchor = -1
        if anchor >= 0:  # re-pin the new anchor (PinnedRoot._repin)
            k = _argmin_z(c[anchor])
            s[_PINK + anchor] = k
            if s[_HAS_CPREV] != 0.0 and 0 <= s[_SINCE + anchor] < t:
                for d in range(3):
                    s[_PINP + 3 * anchor + d] = r_prev[d] + s[_CPREV + 9 * anchor + 3 * k + d]
            else:
                for d in range(3):
                    s[_PINP + 3 * anchor + d] = r_prev[d] + vel[d] * dt + c[anchor, k, d]
    r = np.empty(3)
    if anchor < 0:
        for d in range(3):
            r[d] = r_prev[d] + vel[d] * dt
        vz = s[_FVZ] if gated else math.nan
        if math.isfinite(vz):
            r[2] = r_prev[2] + vz * dt
    else:
        ca = c[anchor]
        k = int(s[_PINK + anchor])
        k_low = _argmin_z(ca)
        if k_low != k:  # roll over heel -> ball
            for d in range(3):
                s[_PINP + 3 * anchor + d] = s[_PINP + 3 * anchor + d] - ca[k, d] + ca[k_low, d]
            k = k_low
            s[_PINK + anchor] = k
            switched = True
        for d in range(3):
            r[d] = s[_PINP + 3 * anchor + d] - ca[k, d]
        if p[7] != 0.0:
            z_exact = p[5] - ca[k, 2]
            if t == 0:
                s[_ZOFF] = 0.0
            elif switched:
                s[_ZOFF] = r_prev[2] - z_exact
            else:
                s[_ZOFF] *= 1.0 - alpha
            r[2] = z_exact + s[_ZOFF]
    if imu and p[9] != 0.0 and t > 0:
        air0 = s[_FAIRB] != 0.0 if gated else False
        air1 = s[_FAIRB + 1] != 0.0 if gated else False
        _filtered(
            s, p, r, r_prev, c, anchor, t, dt, f_w, w_w, r_w, rate, accel, air0, air1, sure0, sure1, two
        )
    for j in range(2):
        for k in range(3):
            for d in range(3):
                s[_CPREV + 9 * j + 3 * k + d] = c[j, k, d]
    s[_HAS_CPREV] = 1.0
    if t > 0:
        for d in range(3):
            vel[d] = (r[d] - r_prev[d]) / dt
    s[_ANCHOR] = anchor
    s[_P : _P + 3] = r
    s[_T] = t + 1
    # ---- LiveRoot: the velocity clip, and a bad pose that leaves the root where it was ----
    for d in range(3):
        v = vel[d]
        vel[d] = -10.0 if v < -10.0 else (10.0 if v > 10.0 else v)
    if not (math.isfinite(r[0]) and math.isfinite(r[1]) and math.isfinite(r[2])):
        if has_prev:
            s[_P : _P + 3] = r_before
        else:
            s[_P : _P + 3] = 0.0
        vel[:] = 0.0
        s[_VN], s[_VN + 1], s[_VAR], s[_HAS_APREV], s[_APREV], s[_APREV + 1], s[_DROPPED] = (
            0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0,
        )  # fmt: skip
        s[_FHAS_Z], s[_FZ], s[_FVZ], s[_FP], s[_FP + 1], s[_FP + 2], s[_FAIR_S] = (
            0.0, 0.0, 0.0, 1.0, 0.0, 1.0, 0.0,
        )  # fmt: skip
        s[_FAIRB] = s[_FAIRB + 1] = 0.0
    out[0:3] = s[_P : _P + 3]
    out[5] = 1.0


@njit(cache=True)
def _flight_step(s, p, c, st_l, st_r, dt, f_world_z, r_world_z, sure0, sure1):
    """:func:`fusion.skeleton.flight.step` on the state vector; the flags with the feet in the air
    unflagged."""
    floor_z, tol, an, pn, max_flight = p[21], p[22], p[23], p[24], p[25]
    two = p[29]
    lo0 = min(c[0, 0, 2], c[0, 1, 2], c[0, 2, 2])
    lo1 = min(c[1, 0, 2], c[1, 1, 2], c[1, 2, 2])
    rz = r_world_z if math.isfinite(r_world_z) else 0.0
    zp0, zp1 = floor_z - lo0 + rz, floor_z - lo1 + rz
    if s[_FHAS_Z] == 0.0:
        if st_l and st_r:
            z0 = zp1 if zp1 > zp0 else zp0
        elif st_l:
            z0 = zp0
        elif st_r:
            z0 = zp1
        else:
            z0 = zp1 if zp1 > zp0 else zp0
        s[_FHAS_Z], s[_FZ], s[_FVZ] = 1.0, z0, 0.0
        s[_FP], s[_FP + 1], s[_FP + 2], s[_FAIR_S] = pn**two, 0.0, 1.0, 0.0
        return st_l, st_r
    a = f_world_z - p[30] if math.isfinite(f_world_z) else 0.0
    z = s[_FZ] + s[_FVZ] * dt + 0.5 * a * dt * dt
    vz = s[_FVZ] + a * dt
    pzz, pzv, pvv = s[_FP], s[_FP + 1], s[_FP + 2]
    q = an**two * dt
    pzz, pzv, pvv = (
        pzz + 2.0 * dt * pzv + dt * dt * pvv + q * dt * dt / 3.0,
        pzv + dt * pvv + q * dt / 2.0,
        pvv + q,
    )
    air0 = z - zp0 > tol and not sure0
    air1 = z - zp1 > tol and not sure1
    ok0, ok1 = st_l and not air0, st_r and not air1
    s[_FAIRB] = 1.0 if air0 else 0.0
    s[_FAIRB + 1] = 1.0 if air1 else 0.0
    if (st_l or st_r) and not (ok0 or ok1) and s[_FAIR_S] + dt > max_flight:
        ok0, ok1 = st_l, st_r  # no jump lasts this long: believe the feet
        s[_FAIRB] = s[_FAIRB + 1] = 0.0
        if st_l and st_r:
            z = zp1 if zp1 > zp0 else zp0
        else:
            z = zp0 if st_l else zp1
        vz, pzz, pzv, pvv = 0.0, pn**two, 0.0, 1.0
    if ok0 or ok1:
        if ok0 and ok1:
            zm = zp1 if zp1 > zp0 else zp0
        else:
            zm = zp0 if ok0 else zp1
        sv = pzz + pn**two
        kz, kv = pzz / sv, pzv / sv
        innovation = zm - z
        z, vz = z + kz * innovation, vz + kv * innovation
        pzz, pzv, pvv = (1.0 - kz) * pzz, (1.0 - kz) * pzv, pvv - kv * pzv
        s[_FAIR_S] = 0.0
    else:
        s[_FAIR_S] += dt
    s[_FZ], s[_FVZ], s[_FP], s[_FP + 1], s[_FP + 2] = z, vz, pzz, pzv, pvv
    return ok0, ok1


@njit(cache=True)
def _gate_ok(p, ix, iy, var, base, two):
    return p[15] == 0.0 or ix * ix + iy * iy <= p[16] ** two * (var + base**two)


@njit(cache=True)
def _filtered(s, p, r, r_prev, c, anchor, t, dt, f_w, w_w, r_w, rate, accel, air0, air1, sure0, sure1, two):
    """``PinnedRoot._filtered`` with :func:`fusion.skeleton.root_velocity.update` (no history): ``r``
    (what the pin rules gave) gets its horizontal position from the filtered velocity, and the pins
    move along."""
    an, pin_noise, cu, amax = p[11], p[12], p[13], p[14]
    ats, both_feet, drop_unsure, max_drop_s = p[17], p[18] != 0.0, p[19] != 0.0, p[20]
    cand = np.zeros((2, 4))  # (v_pin x, v_pin y, rate, accel): the anchor's, then the other foot's
    cand_sure = np.zeros(2, dtype=np.bool_)
    n_cand = 0
    n_also = 0
    if anchor >= 0 and s[_HAS_CPREV] != 0.0 and 0 <= s[_SINCE + anchor] < t:
        k = int(s[_PINK + anchor])
        cand[0, 0] = (s[_CPREV + 9 * anchor + 3 * k] - c[anchor, k, 0]) / dt
        cand[0, 1] = (s[_CPREV + 9 * anchor + 3 * k + 1] - c[anchor, k, 1]) / dt
        cand[0, 2], cand[0, 3] = rate[anchor], accel[anchor]
        n_cand = 1
        other = 1 - anchor
        if not (air0 if other == 0 else air1):
            ko = _argmin_z(c[other])
            cand[1, 0] = (s[_CPREV + 9 * other + 3 * ko] - c[other, ko, 0]) / dt
            cand[1, 1] = (s[_CPREV + 9 * other + 3 * ko + 1] - c[other, ko, 1]) / dt
            cand[1, 2], cand[1, 3] = rate[other], accel[other]
            n_cand = 2
            if both_feet and 0 <= s[_SINCE + other] < t:
                n_also = 1
    i = 0 if anchor == 0 else 1
    if i == 0:
        cand_sure[0], cand_sure[1] = sure0, sure1
    else:
        cand_sure[0], cand_sure[1] = sure1, sure0
    # ---- root_velocity.update ----
    fx, fy = f_w[0], f_w[1]
    wx, wy, wz = w_w[0], w_w[1], w_w[2]
    rx, ry, rz = r_w[0], r_w[1], r_w[2]
    lx, ly = wy * rz - wz * ry, wz * rx - wx * rz
    vx, vy = s[_VN], s[_VN + 1]
    var = s[_VAR]
    if math.isfinite(fx + fy + lx + ly):
        n = math.hypot(fx, fy)
        if n > amax:
            fx, fy = fx * amax / n, fy * amax / n
            var += ((n - amax) * dt) ** two
        if s[_HAS_APREV] != 0.0:
            px, py = s[_APREV], s[_APREV + 1]
        else:
            px, py = fx, fy
        vx, vy = vx + 0.5 * (fx + px) * dt, vy + 0.5 * (fy + py) * dt
        var += an**two * dt
        s[_HAS_APREV], s[_APREV], s[_APREV + 1] = 1.0, fx, fy
    else:
        lx = ly = 0.0
        var = 1.0
        s[_HAS_APREV] = 0.0
    dropped = False
    found = False
    u_ix, u_iy, u_s, u_passes, u_j = 0.0, 0.0, 0.0, False, -1
    for j in range(n_cand):
        ix, iy = cand[j, 0] + lx - vx, cand[j, 1] + ly - vy
        base = pin_noise + cu * _pos(cand[j, 2])
        slide = ats * _pos(cand[j, 3])
        if not math.isfinite(ix + iy + base + slide):
            continue
        passes = _gate_ok(p, ix, iy, var, base, two)
        if not found or passes:
            u_ix, u_iy, u_s, u_passes, u_j = ix, iy, var + (base + slide) ** two, passes, j
            found = True
            if passes:
                break
    if found and not u_passes:
        if drop_unsure and not cand_sure[u_j]:
            dropped = True
            if s[_DROPPED] + dt <= max_drop_s:
                found = False
    if found:
        gain = var / u_s
        vx, vy = vx + gain * u_ix, vy + gain * u_iy
        var *= 1.0 - gain
        if u_passes and u_j == 0 and n_also == 1:
            ix, iy = cand[1, 0] + lx - vx, cand[1, 1] + ly - vy
            base = pin_noise + cu * _pos(cand[1, 2])
            slide = ats * _pos(cand[1, 3])
            if math.isfinite(ix + iy + base + slide) and _gate_ok(p, ix, iy, var, base, two):
                gain = var / (var + (base + slide) ** two)
                vx, vy = vx + gain * ix, vy + gain * iy
                var *= 1.0 - gain
    s[_VN], s[_VN + 1], s[_VAR] = vx, vy, var
    if dropped:
        s[_DROPPED] += dt
    elif s[_DROPPED] != 0.0:
        s[_DROPPED] = 0.0
    ox, oy = vx - lx, vy - ly
    nx, ny = r_prev[0] + ox * dt, r_prev[1] + oy * dt
    shx, shy = nx - r[0], ny - r[1]
    r[0], r[1] = nx, ny
    for j in range(2):
        if s[_PINK + j] >= 0:
            s[_PINP + 3 * j] += shx
            s[_PINP + 3 * j + 1] += shy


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
