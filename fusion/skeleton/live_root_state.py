"""The compiled live root's state and settings as flat arrays
(:mod:`fusion.skeleton.live_root_kernel`, :mod:`fusion.skeleton.live_root_filters`): the offsets of
each field in the state vector, a fresh state, and the settings vector made from the reference's
frozen ``Params``.
"""

from __future__ import annotations

import numpy as np

__all__ = ["STATE_SIZE", "FEET_COLS", "new_state", "root_params"]

# ---- the state vector's layout (floats; integers and flags stored as floats) -----------------
S_T = 0  # samples seen (PinnedRoot.t)
S_HAS_P = 1  # the root's position is set
S_P = 2  # p_world_root (3)
S_V = 5  # velocity (3), m/s
S_ANCHOR = 8
S_ZOFF = 9
S_SINCE = 10  # (2)
S_PINK = 12  # (2), -1: no pin
S_PINP = 14  # (2, 3)
S_HAS_CPREV = 20
S_CPREV = 21  # (2, 3, 3) the previous sample's contact points
S_VN = 39  # the velocity filter: v_node (2), var, has a_prev, a_prev (2), dropped_s
S_VAR = 41
S_HAS_APREV = 42
S_APREV = 43
S_DROPPED = 45
S_FHAS_Z = 46  # the flight filter: has z, z, vz, p (3), air_s, airborne (2)
S_FZ = 47
S_FVZ = 48
S_FP = 49
S_FAIR_S = 52
S_FAIRB = 53
S_SURE = 55  # (2) the zero-velocity test's own flags at the last support
S_NWIN = 57  # samples in each foot's stance window (2), in its calm window (2), the pelvis's (1)
S_NCALM = 59
S_NPEL = 61
STATE_SIZE = 62

#: columns of a row of the ``feet`` array (rows: left foot, right foot, pelvis node): present
#: (1/0), has its orientation (1/0), gyr (3) rad/s, acc (3) m/s^2, q_world_sensor (4) wxyz
FEET_COLS = 12

# ---- the settings vector (root_params) -------------------------------------------------------
S_NP = 36


def new_state(window: int = 5, calm_window: int = 10):
    """A fresh state: ``(state (STATE_SIZE,), stance windows (2, 2, window), calm windows
    (2, calm_window), pelvis window (window,))``."""
    s = np.zeros(STATE_SIZE)
    s[S_ANCHOR] = -1.0
    s[S_SINCE : S_SINCE + 2] = -1.0
    s[S_PINK : S_PINK + 2] = -1.0
    s[S_VAR] = 1.0
    s[S_FP : S_FP + 3] = (1.0, 0.0, 1.0)
    return s, np.zeros((2, 2, window)), np.zeros((2, calm_window)), np.zeros(window)


def root_params(params, stance, p_segment_node, gravity: float, max_step_s: float) -> np.ndarray:
    """The settings vector of :func:`fusion.skeleton.live_root_kernel.root_step` from a ``RootParams``, a ``StanceParams``, the
    pelvis node's position in the pelvis frame (3,) m, g (m/s^2) and the longest time step, s."""
    vel, fl = params.velocity, params.flight
    p = np.zeros(S_NP)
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
