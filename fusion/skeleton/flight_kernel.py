"""The flight test over a recording, compiled: :func:`fusion.skeleton.flight.gate_stance`'s loop
in numba, the same operations in the same order as :func:`fusion.skeleton.flight.step` (so the
same bits; ``tests/fusion/test_flight.py`` checks it against the Python loop).

The Python loop costs about 16 us a frame (a 10-minute take at 100 Hz: about 1 s of a BVH
export); this one well under 1 us.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from fusion.sensor import GRAVITY

__all__ = ["gate_loop"]

# the filter's state row: started, z, vz, p_zz, p_zv, p_vv, air_s, airborne_l, airborne_r, height
_N_STATE = 10


@njit(cache=True, inline="always")
def _max2(a, b):
    """Python's ``max((a, b))``: the first unless the second is greater (so NaN as Python has it)."""
    return b if b > a else a


@njit(cache=True, inline="always")
def _step(s, prm, low_l, low_r, fl, fr, dt, f_world_z, r_world_z, ul, ur):
    """:func:`fusion.skeleton.flight.step` on the state row ``s``; ``prm``: floor_z,
    contact_tol_m, accel_noise**2, pin_noise_m**2, max_flight_s. Returns the two flags."""
    floor_z, tol, q2, pin2, max_flight = prm[0], prm[1], prm[2], prm[3], prm[4]
    rz = r_world_z if math.isfinite(r_world_z) else 0.0
    zp_l = floor_z - low_l + rz
    zp_r = floor_z - low_r + rz
    if s[0] == 0.0:
        if fl != fr:
            z0 = zp_l if fl else zp_r
        else:  # both flagged, or neither: every foot
            z0 = _max2(zp_l, zp_r)
        s[0], s[1], s[2], s[3], s[4], s[5], s[6] = 1.0, z0, 0.0, pin2, 0.0, 1.0, 0.0
        return fl, fr
    a = f_world_z - GRAVITY if math.isfinite(f_world_z) else 0.0
    z = s[1] + s[2] * dt + 0.5 * a * dt * dt
    vz = s[2] + a * dt
    pzz, pzv, pvv = s[3], s[4], s[5]
    q = q2 * dt
    pzz, pzv, pvv = (
        pzz + 2.0 * dt * pzv + dt * dt * pvv + q * dt * dt / 3.0,
        pzv + dt * pvv + q * dt / 2.0,
        pvv + q,
    )
    air_l = z - zp_l > tol and not ul
    air_r = z - zp_r > tol and not ur
    ok_l = fl and not air_l
    ok_r = fr and not air_r
    s[7] = 1.0 if air_l else 0.0
    s[8] = 1.0 if air_r else 0.0
    h = math.inf  # Python's min over the flagged feet, in order, inf for none
    if fl:
        h = z - zp_l
    if fr and (not fl or z - zp_r < h):
        h = z - zp_r
    s[9] = h
    if (fl or fr) and not (ok_l or ok_r) and s[6] + dt > max_flight:
        ok_l, ok_r = fl, fr  # no jump lasts this long: the filter has drifted, believe the feet
        s[7], s[8] = 0.0, 0.0
        z = _max2(zp_l, zp_r) if fl and fr else (zp_l if fl else zp_r)
        vz, pzz, pzv, pvv = 0.0, pin2, 0.0, 1.0
    if ok_l or ok_r:
        zm = _max2(zp_l, zp_r) if ok_l and ok_r else (zp_l if ok_l else zp_r)
        sv = pzz + pin2
        kz, kv = pzz / sv, pzv / sv
        innovation = zm - z
        z, vz = z + kz * innovation, vz + kv * innovation
        pzz, pzv, pvv = (1.0 - kz) * pzz, (1.0 - kz) * pzv, pvv - kv * pzv
        s[6] = 0.0
    else:
        s[6] += dt
    s[1], s[2], s[3], s[4], s[5] = z, vz, pzz, pzv, pvv
    return ok_l, ok_r


@njit(cache=True)
def gate_loop(
    prm, low_l, low_r, stance_l, stance_r, sure_l, sure_r, dt, f_world_z, r_world_z, lift_m, n_back, backdate
):
    """:func:`fusion.skeleton.flight.gate_stance`'s loop: ``low_*`` (T,) the lowest contact
    point of each foot relative to the root, m; the flags (T,) bool; ``prm`` as :func:`_step`'s.
    Returns ``(out_l, out_r, air (T, 2), z (T,), vz (T,))``."""  # fmt: skip
    T = len(stance_l)
    s = np.zeros(_N_STATE)
    s[9] = math.inf
    ground = np.zeros(_N_STATE)
    out_l = np.zeros(T, dtype=np.bool_)
    out_r = np.zeros(T, dtype=np.bool_)
    air = np.zeros((T, 2), dtype=np.bool_)
    z = np.empty(T)
    vz = np.empty(T)
    ground_t = -1
    for t in range(T):
        was_standing = t > 0 and (out_l[t - 1] or out_r[t - 1])
        out_l[t], out_r[t] = _step(
            s, prm, low_l[t], low_r[t], stance_l[t], stance_r[t], dt, f_world_z[t], r_world_z[t],
            sure_l[t], sure_r[t],
        )  # fmt: skip
        air[t, 0], air[t, 1] = s[7] != 0.0, s[8] != 0.0
        z[t], vz[t] = s[1], s[2]
        standing = out_l[t] or out_r[t]
        if standing and s[9] <= lift_m:
            ground_t = t
            ground[:] = s
        elif backdate and was_standing and not standing and 0 <= ground_t and t - ground_t <= n_back + 1:
            s[:] = ground  # take-off: the rising feet's pins after ground_t are dropped
            for k in range(ground_t + 1, t + 1):
                _step(s, prm, low_l[k], low_r[k], False, False, dt, f_world_z[k], r_world_z[k], False, False)
                out_l[k] = False
                out_r[k] = False
                air[k, 0], air[k, 1] = True, True
                z[k], vz[k] = s[1], s[2]
            ground_t = -1
    return out_l, out_r, air, z, vz
