"""The compiled live root's two filters (:mod:`fusion.skeleton.live_root_kernel`'s
``root_step`` calls them): the flight test, :func:`fusion.skeleton.flight.step`, and the
horizontal velocity filter, ``PinnedRoot._filtered`` with :func:`fusion.skeleton.root_velocity.update`,
on the state vector of :mod:`fusion.skeleton.live_root_state`; the same operations in the same
order as those references.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from fusion.skeleton.live_root_state import (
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
    S_PINK,
    S_PINP,
    S_SINCE,
    S_VAR,
    S_VN,
)  # fmt: skip
from fusion.skeleton.root_kernel import argmin_z, positive_part

__all__ = ["flight_step", "filtered_velocity"]


@njit(cache=True)
def flight_step(s, p, c, st_l, st_r, dt, f_world_z, r_world_z, sure0, sure1):
    """:func:`fusion.skeleton.flight.step` on the state vector; the flags with the feet in the air
    unflagged."""
    floor_z, tol, an, pn, max_flight = p[21], p[22], p[23], p[24], p[25]
    two = p[29]
    lo0 = min(c[0, 0, 2], c[0, 1, 2], c[0, 2, 2])
    lo1 = min(c[1, 0, 2], c[1, 1, 2], c[1, 2, 2])
    rz = r_world_z if math.isfinite(r_world_z) else 0.0
    zp0, zp1 = floor_z - lo0 + rz, floor_z - lo1 + rz
    if s[S_FHAS_Z] == 0.0:
        if st_l and st_r:
            z0 = zp1 if zp1 > zp0 else zp0
        elif st_l:
            z0 = zp0
        elif st_r:
            z0 = zp1
        else:
            z0 = zp1 if zp1 > zp0 else zp0
        s[S_FHAS_Z], s[S_FZ], s[S_FVZ] = 1.0, z0, 0.0
        s[S_FP], s[S_FP + 1], s[S_FP + 2], s[S_FAIR_S] = pn**two, 0.0, 1.0, 0.0
        return st_l, st_r
    a = f_world_z - p[30] if math.isfinite(f_world_z) else 0.0
    z = s[S_FZ] + s[S_FVZ] * dt + 0.5 * a * dt * dt
    vz = s[S_FVZ] + a * dt
    pzz, pzv, pvv = s[S_FP], s[S_FP + 1], s[S_FP + 2]
    q = an**two * dt
    pzz, pzv, pvv = (
        pzz + 2.0 * dt * pzv + dt * dt * pvv + q * dt * dt / 3.0,
        pzv + dt * pvv + q * dt / 2.0,
        pvv + q,
    )
    air0 = z - zp0 > tol and not sure0
    air1 = z - zp1 > tol and not sure1
    ok0, ok1 = st_l and not air0, st_r and not air1
    s[S_FAIRB] = 1.0 if air0 else 0.0
    s[S_FAIRB + 1] = 1.0 if air1 else 0.0
    if (st_l or st_r) and not (ok0 or ok1) and s[S_FAIR_S] + dt > max_flight:
        ok0, ok1 = st_l, st_r  # no jump lasts this long: believe the feet
        s[S_FAIRB] = s[S_FAIRB + 1] = 0.0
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
        s[S_FAIR_S] = 0.0
    else:
        s[S_FAIR_S] += dt
    s[S_FZ], s[S_FVZ], s[S_FP], s[S_FP + 1], s[S_FP + 2] = z, vz, pzz, pzv, pvv
    return ok0, ok1


@njit(cache=True)
def _gate_ok(p, ix, iy, var, base, two):
    return p[15] == 0.0 or ix * ix + iy * iy <= p[16] ** two * (var + base**two)


@njit(cache=True)
def filtered_velocity(
    s, p, r, r_prev, c, anchor, t, dt, f_w, w_w, r_w, rate, accel, air0, air1, sure0, sure1, two
):
    """``PinnedRoot._filtered`` with :func:`fusion.skeleton.root_velocity.update` (no history): ``r``
    (what the pin rules gave) gets its horizontal position from the filtered velocity, and the pins
    move along."""
    an, pin_noise, cu, amax = p[11], p[12], p[13], p[14]
    ats, both_feet, drop_unsure, max_drop_s = p[17], p[18] != 0.0, p[19] != 0.0, p[20]
    cand = np.zeros((2, 4))  # (v_pin x, v_pin y, rate, accel): the anchor's, then the other foot's
    cand_sure = np.zeros(2, dtype=np.bool_)
    n_cand = 0
    n_also = 0
    if anchor >= 0 and s[S_HAS_CPREV] != 0.0 and 0 <= s[S_SINCE + anchor] < t:
        k = int(s[S_PINK + anchor])
        cand[0, 0] = (s[S_CPREV + 9 * anchor + 3 * k] - c[anchor, k, 0]) / dt
        cand[0, 1] = (s[S_CPREV + 9 * anchor + 3 * k + 1] - c[anchor, k, 1]) / dt
        cand[0, 2], cand[0, 3] = rate[anchor], accel[anchor]
        n_cand = 1
        other = 1 - anchor
        if not (air0 if other == 0 else air1):
            ko = argmin_z(c[other])
            cand[1, 0] = (s[S_CPREV + 9 * other + 3 * ko] - c[other, ko, 0]) / dt
            cand[1, 1] = (s[S_CPREV + 9 * other + 3 * ko + 1] - c[other, ko, 1]) / dt
            cand[1, 2], cand[1, 3] = rate[other], accel[other]
            n_cand = 2
            if both_feet and 0 <= s[S_SINCE + other] < t:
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
    vx, vy = s[S_VN], s[S_VN + 1]
    var = s[S_VAR]
    if math.isfinite(fx + fy + lx + ly):
        n = math.hypot(fx, fy)
        if n > amax:
            fx, fy = fx * amax / n, fy * amax / n
            var += ((n - amax) * dt) ** two
        if s[S_HAS_APREV] != 0.0:
            px, py = s[S_APREV], s[S_APREV + 1]
        else:
            px, py = fx, fy
        vx, vy = vx + 0.5 * (fx + px) * dt, vy + 0.5 * (fy + py) * dt
        var += an**two * dt
        s[S_HAS_APREV], s[S_APREV], s[S_APREV + 1] = 1.0, fx, fy
    else:
        lx = ly = 0.0
        var = 1.0
        s[S_HAS_APREV] = 0.0
    dropped = False
    found = False
    u_ix, u_iy, u_s, u_passes, u_j = 0.0, 0.0, 0.0, False, -1
    for j in range(n_cand):
        ix, iy = cand[j, 0] + lx - vx, cand[j, 1] + ly - vy
        base = pin_noise + cu * positive_part(cand[j, 2])
        slide = ats * positive_part(cand[j, 3])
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
            if s[S_DROPPED] + dt <= max_drop_s:
                found = False
    if found:
        gain = var / u_s
        vx, vy = vx + gain * u_ix, vy + gain * u_iy
        var *= 1.0 - gain
        if u_passes and u_j == 0 and n_also == 1:
            ix, iy = cand[1, 0] + lx - vx, cand[1, 1] + ly - vy
            base = pin_noise + cu * positive_part(cand[1, 2])
            slide = ats * positive_part(cand[1, 3])
            if math.isfinite(ix + iy + base + slide) and _gate_ok(p, ix, iy, var, base, two):
                gain = var / (var + (base + slide) ** two)
                vx, vy = vx + gain * ix, vy + gain * iy
                var *= 1.0 - gain
    s[S_VN], s[S_VN + 1], s[S_VAR] = vx, vy, var
    if dropped:
        s[S_DROPPED] += dt
    elif s[S_DROPPED] != 0.0:
        s[S_DROPPED] = 0.0
    ox, oy = vx - lx, vy - ly
    nx, ny = r_prev[0] + ox * dt, r_prev[1] + oy * dt
    shx, shy = nx - r[0], ny - r[1]
    r[0], r[1] = nx, ny
    for j in range(2):
        if s[S_PINK + j] >= 0:
            s[S_PINP + 3 * j] += shx
            s[S_PINP + 3 * j + 1] += shy
