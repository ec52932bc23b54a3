"""Compiled form of :func:`fusion.skeleton.root_motion.root_from_feet`'s per-sample loop.

The same recursion as :class:`fusion.skeleton.root_motion.PinnedRoot` stepped once per sample
with the velocity filter of :func:`fusion.skeleton.root_velocity.update` (and the backward pass of
:func:`fusion.skeleton.root_velocity.smooth`), in one numba loop over the whole recording: the
same floating-point operations in the same order, so the result is bit for bit the reference's
(``root_from_feet(..., reference=True)``, tested equal). What the reference computes with
functions whose compiled twins could round differently (the exponential of the height smoother,
``math.hypot`` of the pelvis node's horizontal specific force) is computed before, in Python.

Sides are indices: 0 left, 1 right; ``-1`` is "none" (no anchor, no pin, no stance).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = ["root_positions", "pinned_root", "smooth_velocities", "argmin_z", "positive_part"]


@njit(cache=True)
def argmin_z(c):
    """Index of the lowest of the contact points ``c (K, 3)``, the first of equals."""
    k = 0
    for j in range(1, c.shape[0]):
        if c[j, 2] < c[k, 2]:
            k = j
    return k


@njit(cache=True)
def positive_part(x):
    """``max(x, 0.0)`` as Python gives it (``x`` unless 0 is larger: NaN and -0.0 stay)."""
    return 0.0 if 0.0 > x else x


@njit(cache=True)
def pinned_root(
    c,
    stance,
    dt,
    p0,
    has_p0,
    floor_z,
    pin_to_floor,
    lowest_rule,
    z_keep,
    filt,
    vp,
    f_world,
    f_norm,
    w_world,
    r_world,
    foot_rate,
    foot_accel,
    air,
    vz_air,
    sure,
    root,
    history,
):
    """Root positions into ``root (T, 3)`` and the velocity filter's history into
    ``history (T - 1, 9)`` (``update``'s tuples; written only with ``filt``).

    c : (2, T, K, 3) contact points relative to the root, left then right
    stance : (2, T) bool
    z_keep : ``1 - alpha`` of the height smoother (``alpha = 1 - exp(-dt / height_tau_s)``)
    filt : run the velocity filter (the pelvis motion given and ``RootParams.velocity`` set)
    vp : (9,) the filter's settings: accel_noise**2, pin_noise, contact_uncertainty_m,
        accel_max, has gate (1/0), gate**2, accel_time_s, 2.0 (a value, so that
        ``** two`` is libm's pow as in Python, not folded into a product), both_feet (1/0),
        drop_unsure (1/0), max_drop_s, landing_after_s given (1/0), landing_after_s
    f_norm : (T,) ``math.hypot`` of ``f_world[:, :2]``
    air : (2, T) bool, feet the flight test puts in the air (no alternative to the anchor's pin)
    vz_air : (T,) the flight test's vertical velocity, m/s (NaN: none); with no anchor the root's
        height moves with it
    sure : (2, T) bool, the flags of the zero-velocity test itself: with drop_unsure, a pin that
        fails the gate (no other passing) corrects nothing unless its foot's flag is one of these
    """
    T = c.shape[1]
    an2, pin_noise, cu, amax = vp[0], vp[1], vp[2], vp[3]
    has_gate, gate2, ats = vp[4] != 0.0, vp[5], vp[6]
    two = vp[7]  # Python's x**2 is libm's pow, not x * x (they differ in the last bit at times)
    both_feet = vp[8] != 0.0
    drop_unsure = vp[9] != 0.0
    max_drop_s = vp[10]
    has_landing, landing_after_s = vp[11] != 0.0, vp[12]
    dropped_s = 0.0  # how long the spell of failing pins of calmer-foot flags has lasted
    unpinned_s = 0.0  # how long no pin has been used (RootVelocityState.unpinned_s)
    r_prev = np.empty(3)
    if has_p0:
        r_prev[:] = p0
    velocity = np.zeros(3)
    anchor = -1
    z_off = 0.0
    since = np.full(2, -1, dtype=np.int64)
    pin_k = np.full(2, -1, dtype=np.int64)
    pin_p = np.zeros((2, 3))
    # the velocity filter's state
    v_nx, v_ny, var = 0.0, 0.0, 1.0
    has_a_prev = False
    a_px, a_py = 0.0, 0.0
    r = np.empty(3)
    cand = np.empty((2, 4))  # (v_pin x, v_pin y, rate, accel) of the anchor, then the other foot
    cand_sure = np.zeros(2, dtype=np.bool_)
    for t in range(T):
        cl, cr = c[0, t], c[1, t]
        if t == 0 and not has_p0:
            lo_l = cl[:, 2].min()
            lo_r = cr[:, 2].min()
            lowest = lo_r if lo_r < lo_l else lo_l
            r_prev[0] = 0.0
            r_prev[1] = 0.0
            r_prev[2] = floor_z - lowest
        st0, st1 = stance[0, t], stance[1, t]
        for s in range(2):
            if stance[s, t] and since[s] < 0:
                since[s] = t
                k = argmin_z(c[s, t])
                pin_k[s] = k
                for d in range(3):
                    pin_p[s, d] = r_prev[d] + c[s, t, k, d]
        keep = -1
        if lowest_rule and not (st0 or st1):
            keep = 1 if cr[:, 2].min() < cl[:, 2].min() else 0
        for s in range(2):
            if not stance[s, t] and s != keep:
                since[s] = -1
                pin_k[s] = -1
        if keep >= 0 and since[keep] < 0:
            since[keep] = t
        switched = False
        if anchor < 0 or since[anchor] < 0:
            switched = True
            if since[0] >= 0 and since[1] >= 0:
                anchor = 1 if since[1] < since[0] else 0
            elif since[0] >= 0:
                anchor = 0
            elif since[1] >= 0:
                anchor = 1
            else:
                anchor = -1
            if anchor >= 0:  # re-pin the new anchor (PinnedRoot._repin)
                k = argmin_z(c[anchor, t])
                pin_k[anchor] = k
                if t > 0 and 0 <= since[anchor] < t:
                    for d in range(3):
                        pin_p[anchor, d] = r_prev[d] + c[anchor, t - 1, k, d]
                else:
                    for d in range(3):
                        pin_p[anchor, d] = r_prev[d] + velocity[d] * dt + c[anchor, t, k, d]
        if anchor < 0:
            for d in range(3):
                r[d] = r_prev[d] + velocity[d] * dt
            if math.isfinite(vz_air[t]):  # in the air: ballistic
                r[2] = r_prev[2] + vz_air[t] * dt
        else:
            ca = c[anchor, t]
            k = pin_k[anchor]
            k_low = argmin_z(ca)
            if k_low != k:  # roll over heel -> ball
                for d in range(3):
                    pin_p[anchor, d] = pin_p[anchor, d] - ca[k, d] + ca[k_low, d]
                k = k_low
                pin_k[anchor] = k
                switched = True
            for d in range(3):
                r[d] = pin_p[anchor, d] - ca[k, d]
            if pin_to_floor:
                z_exact = floor_z - ca[k, 2]
                if t == 0:
                    z_off = 0.0
                elif switched:
                    z_off = r_prev[2] - z_exact
                else:
                    z_off *= z_keep
                r[2] = z_exact + z_off
        if filt and t > 0:  # PinnedRoot._filtered and root_velocity.update
            n_cand = 0
            n_also = 0  # 1: the other foot stands too and its pin corrects after the anchor's
            if anchor >= 0 and 0 <= since[anchor] < t:
                other = 1 - anchor
                for j, (s, k) in enumerate(((anchor, pin_k[anchor]), (other, argmin_z(c[other, t])))):
                    cand[j, 0] = (c[s, t - 1, k, 0] - c[s, t, k, 0]) / dt
                    cand[j, 1] = (c[s, t - 1, k, 1] - c[s, t, k, 1]) / dt
                cand[0, 2] = foot_rate[t, anchor]
                cand[0, 3] = foot_accel[t, anchor]
                cand[1, 2] = foot_rate[t, other]
                cand[1, 3] = foot_accel[t, other]
                cand_sure[0] = sure[anchor, t]
                cand_sure[1] = sure[other, t]
                n_cand = 1 if air[other, t] else 2
                if n_cand == 2 and both_feet and 0 <= since[other] < t:
                    n_also = 1
            fx, fy = f_world[t, 0], f_world[t, 1]
            wx, wy, wz = w_world[t, 0], w_world[t, 1], w_world[t, 2]
            rx, ry, rz = r_world[t, 0], r_world[t, 1], r_world[t, 2]
            lx, ly = wy * rz - wz * ry, wz * rx - wx * rz
            vx, vy = v_nx, v_ny
            broken = False
            clipped = False
            if math.isfinite(fx + fy + lx + ly):
                n = f_norm[t]
                if n > amax:
                    fx, fy = fx * amax / n, fy * amax / n
                    var += ((n - amax) * dt) ** two
                    broken = clipped = True
                px, py = (a_px, a_py) if has_a_prev else (fx, fy)
                vx, vy = vx + 0.5 * (fx + px) * dt, vy + 0.5 * (fy + py) * dt
                var += an2 * dt
                has_a_prev = True
                a_px, a_py = fx, fy
            else:
                lx = ly = 0.0
                var = 1.0
                has_a_prev = False
            vpx, vpy, var_p = vx, vy, var
            found = False
            dropped = False
            u_ix, u_iy, u_s, u_passes, u_j = 0.0, 0.0, 0.0, False, -1
            for j in range(n_cand):
                ix, iy = cand[j, 0] + lx - vx, cand[j, 1] + ly - vy
                base = pin_noise + cu * positive_part(cand[j, 2])
                slide = ats * positive_part(cand[j, 3])
                if not math.isfinite(ix + iy + base + slide):
                    continue
                s_gate = var + base**two
                passes = (not has_gate) or ix * ix + iy * iy <= gate2 * s_gate
                if not found or passes:
                    u_ix, u_iy, u_s, u_passes, u_j = ix, iy, var + (base + slide) ** two, passes, j
                    found = True
                    if passes:
                        break
            if found and not u_passes:
                broken = True
                if drop_unsure and not cand_sure[u_j]:
                    dropped = True  # a spell of failing pins of calmer-foot flags goes on
                    if dropped_s + dt <= max_drop_s:
                        found = False  # a sliding foot: the prediction carries on
                        if has_landing and unpinned_s >= landing_after_s:
                            broken = clipped  # a flight's landing: the prediction holds across it
            dropped_s = dropped_s + dt if dropped else 0.0
            if n_cand == 0 or (dropped and not found):
                unpinned_s += dt
            elif found:
                unpinned_s = 0.0
            if found:
                gain = var / u_s
                vx, vy = vx + gain * u_ix, vy + gain * u_iy
                var *= 1.0 - gain
                if u_passes and u_j == 0 and n_also == 1:  # both feet stand: the other's pin too
                    ix, iy = cand[1, 0] + lx - vx, cand[1, 1] + ly - vy
                    base = pin_noise + cu * positive_part(cand[1, 2])
                    slide = ats * positive_part(cand[1, 3])
                    if math.isfinite(ix + iy + base + slide) and not (
                        has_gate and ix * ix + iy * iy > gate2 * (var + base**two)
                    ):
                        gain = var / (var + (base + slide) ** two)
                        vx, vy = vx + gain * ix, vy + gain * iy
                        var *= 1.0 - gain
            v_nx, v_ny = vx, vy
            h = history[t - 1]
            h[0], h[1], h[2], h[3], h[4], h[5], h[6], h[7] = vpx, vpy, var_p, vx, vy, var, lx, ly
            h[8] = 1.0 if broken else 0.0
            ox, oy = vx - lx, vy - ly
            nx, ny = r_prev[0] + ox * dt, r_prev[1] + oy * dt
            sx, sy = nx - r[0], ny - r[1]
            r[0], r[1] = nx, ny
            for s in range(2):
                if pin_k[s] >= 0:
                    pin_p[s, 0] += sx
                    pin_p[s, 1] += sy
        if t > 0:
            for d in range(3):
                velocity[d] = (r[d] - r_prev[d]) / dt
        root[t] = r
        r_prev[:] = r


@njit(cache=True)
def smooth_velocities(history, out):
    """:func:`fusion.skeleton.root_velocity.smooth` of ``history (K, 9)`` into ``out (K, 2)``."""
    K = history.shape[0]
    if K == 0:
        return
    h = history[K - 1]
    sx, sy = h[3], h[4]
    out[K - 1, 0] = sx - h[6]
    out[K - 1, 1] = sy - h[7]
    for k in range(K - 2, -1, -1):
        nxt, h = history[k + 1], history[k]
        if nxt[8] != 0.0:
            sx, sy = h[3], h[4]
        else:
            cc = h[5] / nxt[2]
            sx, sy = h[3] + cc * (sx - nxt[0]), h[4] + cc * (sy - nxt[1])
        out[k, 0] = sx - h[6]
        out[k, 1] = sy - h[7]


def root_positions(
    c_l,
    c_r,
    st_l,
    st_r,
    dt,
    p_world_root0,
    smoothing,
    params,
    pelvis,
    w,
    fa,
    air=None,
    vz_air=None,
    sure=None,
):
    """:func:`fusion.skeleton.root_motion.root_from_feet` after its checks, compiled: the contact
    points ``c_l``, ``c_r`` (T, K, 3) relative to the root, the stance flags (T,), ``dt`` s, the
    root of the first sample (or None), whether to smooth, its ``RootParams`` (its velocity
    settings already those of the smoothing pass) and, or Nones, the pelvis node's
    ``PelvisMotion`` of (T, 3) arrays, the feet's rates and accelerations (T, 2), and the feet the
    flight test puts in the air (T, 2) bool or None, and its vertical velocity (T,) m/s or None,
    and the zero-velocity test's own flags (sure_l, sure_r) of (T,) bool or None (none sure).
    Returns the root positions (T, 3), m."""
    T = len(st_l)
    c = np.ascontiguousarray(np.stack([c_l, c_r]), dtype=float)
    stance = np.ascontiguousarray(np.stack([st_l, st_r]))
    has_p0 = p_world_root0 is not None
    p0 = np.asarray(p_world_root0, dtype=float).reshape(3).copy() if has_p0 else np.zeros(3)
    tau = params.height_tau_s
    alpha = 1.0 - np.exp(-dt / tau) if tau > 0 else 1.0  # as PinnedRoot.step computes it
    vel = params.velocity
    filt = pelvis is not None and vel is not None
    vp = np.zeros(13)
    vp[7] = 2.0
    if filt:
        f = np.ascontiguousarray(pelvis.f_world)
        f_norm = np.array([math.hypot(x, y) for x, y in f[:, :2].tolist()])
        arrays = (f, f_norm, *(np.ascontiguousarray(x) for x in (pelvis.w_world, pelvis.r_world, w, fa)))
        gate = vel.gate if vel.gate is not None else 0.0
        vp[:4] = (vel.accel_noise**2, vel.pin_noise, vel.contact_uncertainty_m, vel.accel_max)
        vp[4:7] = (float(vel.gate is not None), gate**2, vel.accel_time_s)
        vp[8] = float(vel.both_feet)
        vp[9] = float(vel.drop_unsure)
        vp[10] = vel.max_drop_s
        vp[11] = float(vel.landing_after_s is not None)
        vp[12] = vel.landing_after_s if vel.landing_after_s is not None else 0.0
    else:
        arrays = (
            np.zeros((T, 3)),
            np.zeros(T),
            np.zeros((T, 3)),
            np.zeros((T, 3)),
            np.zeros((T, 2)),
            np.zeros((T, 2)),
        )
    air = (
        np.zeros((2, T), dtype=np.bool_)
        if air is None
        else np.ascontiguousarray(np.asarray(air, dtype=bool).T)
    )
    vz_air = np.full(T, np.nan) if vz_air is None else np.ascontiguousarray(vz_air, dtype=float)
    sure = (
        np.zeros((2, T), dtype=np.bool_)
        if sure is None
        else np.ascontiguousarray(np.stack([np.asarray(f, dtype=bool) for f in sure]))
    )
    root = np.empty((T, 3))
    history = np.zeros((max(T - 1, 0), 9))
    pinned_root(
        c, stance, dt, p0, has_p0, params.floor_z, params.pin_to_floor, params.no_stance == "lowest",
        1.0 - alpha, filt, vp, *arrays, air, vz_air, sure, root, history,
    )  # fmt: skip
    if smoothing and T > 1:
        v = np.empty((T - 1, 2))
        smooth_velocities(history, v)
        root[1:, :2] = root[0, :2] + np.cumsum(v, axis=0) * dt
    return root
