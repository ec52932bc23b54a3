"""Flight: which flagged feet really stand on the floor, from the pelvis node's vertical motion.

A stance flag says a foot node is calm (:func:`fusion.skeleton.root_motion.detect_support`: the
zero-velocity test, or the calmer of two feet between stances). Calm is not on the floor: at a
jump's take-off the feet leave the floor while the calmer-foot rule still flags one of them, and
in a dance of hops no foot ever passes the zero-velocity test. Pinning a foot in the air drags
the root with the foot (at a forward jump's take-off the legs tuck forward, and the pinned root
lags by 0.1 m/s over the whole flight).

The pelvis node knows its own height: its vertical specific force minus g is its vertical
acceleration (gravity is vertical; a tilt error of a few degrees changes the vertical part by a
fraction of a percent). A small Kalman filter keeps the node's height and vertical velocity:

- state: ``z`` (m, world, the node's height) and ``vz`` (m/s), covariance ``P`` (2x2);
- predict: ``z += vz dt + a dt^2 / 2``, ``vz += a dt``, ``a = f_world_z - g`` (the node's
  own accelerometer: no lever arm), process noise ``accel_noise^2 dt`` on the acceleration;
- test each flagged foot: the predicted node height puts that foot's lowest contact point at
  ``h = z - (r_world_z - c_z) - floor_z`` above the floor (``c``: contact points relative to the
  root, ``r_world``: the node relative to the root); a foot with ``h > contact_tol_m`` is in the
  air and loses its flag (one below the floor is landing: it keeps it), unless its own node
  passes the zero-velocity test (``sure``): a foot node at rest, its specific force g, stands
  (a foot in the air falls or swings), whatever a height from approximate segment lengths says;
- correct with the pinned height (the lowest of the feet that kept their flags on the floor),
  noise ``pin_noise_m``; with no foot left the filter only predicts: the ballistic phase, from
  the take-off velocity the pinned chain gave it while the last foot stood;
- a flight longer than ``max_flight_s`` is no jump: the filter has drifted, the flagged feet are
  believed again and the filter restarts on them.

:func:`fusion.skeleton.root_motion.root_from_feet` (batch) and
:class:`fusion.skeleton.root_motion.PinnedRoot` (streaming, so the live root too) apply it to the
stance flags whenever the pelvis node's motion is given (``RootParams.flight``); while no foot
stands, the horizontal root comes from the velocity filter's prediction
(:mod:`fusion.skeleton.root_velocity`: the pelvis node's horizontal specific force integrated from
the take-off velocity) and the vertical moves with this filter's vertical velocity (ballistic in a
flight; the node's, the pelvis turning aside).

Pure numpy; floats per sample (this runs once per live pose).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fusion.sensor import GRAVITY

__all__ = ["FlightParams", "FlightState", "step", "gate_stance"]


@dataclass(frozen=True)
class FlightParams:
    """Settings of the flight test (module docstring).

    floor_z : m, the floor's height in the world (default 0, as ``RootParams.floor_z``)
    contact_tol_m : m, a flagged foot whose lowest contact point the predicted height puts
        higher than this above the floor is in the air (default 0.04: the estimated pose's
        contact points differ by 1-2 cm from foot to foot, and a foot taking off is that high
        within 20-30 ms)
    accel_noise : m/s^2/sqrt(Hz), noise density of the node's vertical acceleration (sensor
        noise, bias, the orientation's error; default 0.3)
    pin_noise_m : m, noise of the pinned height (the pose's error; default 0.01)
    max_flight_s : s, a longer spell with no foot on the floor is the filter's drift, not a
        flight (default 1.0 s: a standing high jump stays in the air for about 0.6 s)
    lift_m : m, a flagged foot at most this high (predicted) is surely on the floor; a recording
        (:func:`gate_stance`, ``backdate=True``) dates a flight's start back to the last sample
        with such a foot, and reruns the filter from there without the pins of the rising feet
        (default 0.015: a foot is found in the air only ``contact_tol_m`` up, 20-90 ms after it
        left, and its pins in between slow the take-off; live, the past cannot change)
    backdate_max_s : s, at most this far back (default 0: off. On the virtual suit, 0.15 s took
        CMU 01_01's drift from 0.155 to 0.120 m with seed 0 but 0.189 to 0.192 m with seed 1, and
        the Bandai dance's from 0.62 to 0.93 m (seeds 0 and 1): its hops are short and the
        rerun filter then carries the root on a prediction that is off)
    """

    floor_z: float = 0.0
    contact_tol_m: float = 0.04
    accel_noise: float = 0.02
    pin_noise_m: float = 0.01
    max_flight_s: float = 1.0
    lift_m: float = 0.015
    backdate_max_s: float = 0.0

    def __post_init__(self):
        if not (self.contact_tol_m > 0 and self.accel_noise > 0 and self.pin_noise_m > 0):
            raise ValueError(
                "contact_tol_m, accel_noise and pin_noise_m must be positive, got "
                f"{self.contact_tol_m}, {self.accel_noise}, {self.pin_noise_m}"
            )
        if not self.max_flight_s > 0:
            raise ValueError(f"max_flight_s must be positive, got {self.max_flight_s}")
        if not (0 <= self.lift_m <= self.contact_tol_m and self.backdate_max_s >= 0):
            raise ValueError(
                "lift_m must be within 0..contact_tol_m and backdate_max_s not negative, got "
                f"{self.lift_m}, {self.backdate_max_s}"
            )


class FlightState:
    """The filter's state: ``z`` m and ``vz`` m/s of the pelvis node (None until the first
    sample), covariance ``p`` (``p_zz, p_zv, p_vv``), ``air_s``: time since the last foot on
    the floor, s; ``airborne``: (left, right), whether the last sample's predicted height put
    each foot, flagged or not, in the air (a foot in the air cannot be the standing one);
    ``height``: the predicted height above the floor of the lowest flagged foot, m (inf: none)."""

    def __init__(self):
        self.z: float | None = None
        self.vz = 0.0
        self.p = (1.0, 0.0, 1.0)
        self.air_s = 0.0
        self.airborne = (False, False)
        self.height = math.inf

    def copy(self) -> FlightState:
        """An independent copy (its fields are floats and tuples)."""
        out = FlightState()
        out.z, out.vz, out.p, out.air_s, out.airborne, out.height = (
            self.z,
            self.vz,
            self.p,
            self.air_s,
            self.airborne,
            self.height,
        )
        return out

    @property
    def in_flight(self) -> bool:
        """No foot on the floor at the last sample."""
        return self.air_s > 0.0


def step(
    params: FlightParams,
    state: FlightState,
    c_l,
    c_r,
    st_l: bool,
    st_r: bool,
    dt: float,
    f_world_z: float,
    r_world_z: float,
    sure=(False, False),
) -> tuple[bool, bool]:
    """One sample: the stance flags ``(st_l, st_r)`` with the feet in the air unflagged.

    ``c_l``, ``c_r``: (K, 3) contact points relative to the root, m; ``dt`` s; ``f_world_z``:
    the pelvis node's vertical specific force, m/s^2 (+g at rest); ``r_world_z``: the node's
    height above the root joint, m; ``sure``: (left, right), the feet whose flags come from the
    zero-velocity test itself (kept whatever the height says). ``state`` is updated in place. A
    sample without a usable pelvis value (NaN) predicts without acceleration."""
    lows = (float(np.min(c_l[:, 2])), float(np.min(c_r[:, 2])))
    flags = (bool(st_l), bool(st_r))
    rz = float(r_world_z) if math.isfinite(r_world_z) else 0.0
    # the node's height that puts each foot's lowest point on the floor
    z_pin = tuple(params.floor_z - lo + rz for lo in lows)
    if state.z is None:
        on = [z for z, f in zip(z_pin, flags) if f] or list(z_pin)
        state.z, state.vz, state.p, state.air_s = max(on), 0.0, (params.pin_noise_m**2, 0.0, 1.0), 0.0
        return flags
    a = float(f_world_z) - GRAVITY if math.isfinite(f_world_z) else 0.0
    z = state.z + state.vz * dt + 0.5 * a * dt * dt
    vz = state.vz + a * dt
    pzz, pzv, pvv = state.p
    q = params.accel_noise**2 * dt
    pzz, pzv, pvv = (
        pzz + 2.0 * dt * pzv + dt * dt * pvv + q * dt * dt / 3.0,
        pzv + dt * pvv + q * dt / 2.0,
        pvv + q,
    )
    # a foot is on the floor unless the predicted height lifts it clear of it
    air = tuple(z - zp > params.contact_tol_m and not bool(u) for zp, u in zip(z_pin, sure))
    ok = tuple(f and not a for f, a in zip(flags, air))
    state.airborne = air
    state.height = min((z - zp for zp, f in zip(z_pin, flags) if f), default=math.inf)
    if any(flags) and not any(ok) and state.air_s + dt > params.max_flight_s:
        ok = flags  # no jump lasts this long: the filter has drifted, believe the feet
        state.airborne = (False, False)
        z, vz, (pzz, pzv, pvv) = (
            max(zp for zp, f in zip(z_pin, flags) if f),
            0.0,
            (params.pin_noise_m**2, 0.0, 1.0),
        )
    if any(ok):
        zm = max(zp for zp, o in zip(z_pin, ok) if o)  # the lowest standing foot is on the floor
        s = pzz + params.pin_noise_m**2
        kz, kv = pzz / s, pzv / s
        innovation = zm - z
        z, vz = z + kz * innovation, vz + kv * innovation
        pzz, pzv, pvv = (1.0 - kz) * pzz, (1.0 - kz) * pzv, pvv - kv * pzv
        state.air_s = 0.0
    else:
        state.air_s += dt
    state.z, state.vz, state.p = z, vz, (pzz, pzv, pvv)
    return ok


def gate_stance(
    c_l,
    c_r,
    stance_l,
    stance_r,
    dt: float,
    f_world_z,
    r_world_z,
    params: FlightParams = FlightParams(),
    backdate: bool = True,
    sure_l=None,
    sure_r=None,
    fast: bool = True,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """:func:`step` over a recording: ``(stance_l, stance_r, airborne, z_node, vz_node)``, the
    flags ``(T,)`` with the feet in the air unflagged, :attr:`FlightState.airborne` ``(T, 2)`` and
    the filter's node height ``(T,)`` m and vertical velocity ``(T,)`` m/s. ``c_l``, ``c_r``: (T, K, 3) contact points relative to the
    root; ``f_world_z``, ``r_world_z``: (T,). ``backdate``: a flight starts at the last sample
    with a flagged foot within ``params.lift_m`` of the floor (at most ``backdate_max_s`` back;
    the samples after it rerun without pins); False: as :func:`step` live, sample by sample.
    ``sure_l``, ``sure_r``: (T,) the zero-velocity test's own flags (:func:`step`'s ``sure``;
    default none). ``fast``: the compiled loop (:func:`fusion.skeleton.flight_kernel.gate_loop`,
    the same bits); False: this module's Python loop over :func:`step`, the reference."""
    T = len(stance_l)
    n_back = int(round(params.backdate_max_s / dt))
    if fast:
        from fusion.skeleton.flight_kernel import gate_loop

        def flags(f):
            return np.zeros(T, dtype=bool) if f is None else np.ascontiguousarray(f, dtype=bool)

        prm = np.array(
            [
                params.floor_z,
                params.contact_tol_m,
                params.accel_noise**2,
                params.pin_noise_m**2,
                params.max_flight_s,
            ]
        )
        return gate_loop(
            prm,
            np.ascontiguousarray(np.min(np.asarray(c_l)[..., 2], axis=1), dtype=float),
            np.ascontiguousarray(np.min(np.asarray(c_r)[..., 2], axis=1), dtype=float),
            flags(stance_l),
            flags(stance_r),
            flags(sure_l),
            flags(sure_r),
            float(dt),
            np.ascontiguousarray(f_world_z, dtype=float),
            np.ascontiguousarray(r_world_z, dtype=float),
            float(params.lift_m),
            n_back,
            bool(backdate),
        )
    state = FlightState()
    out_l = np.zeros(T, dtype=bool)
    out_r = np.zeros(T, dtype=bool)
    air = np.zeros((T, 2), dtype=bool)
    z = np.empty(T)
    vz = np.empty(T)
    fz = np.asarray(f_world_z, dtype=float).tolist()
    rz = np.asarray(r_world_z, dtype=float).tolist()
    sl = np.asarray(stance_l, dtype=bool).tolist()
    sr = np.asarray(stance_r, dtype=bool).tolist()
    no = [False] * T
    ul = no if sure_l is None else np.asarray(sure_l, dtype=bool).tolist()
    ur = no if sure_r is None else np.asarray(sure_r, dtype=bool).tolist()
    ground_t, ground_state = -1, None  # the last sample with a foot surely on the floor
    for t in range(T):
        was_standing = t > 0 and (out_l[t - 1] or out_r[t - 1])
        out_l[t], out_r[t] = step(
            params, state, c_l[t], c_r[t], sl[t], sr[t], dt, fz[t], rz[t], (ul[t], ur[t])
        )
        air[t] = state.airborne
        z[t], vz[t] = state.z, state.vz
        standing = out_l[t] or out_r[t]
        if standing and state.height <= params.lift_m:
            ground_t, ground_state = t, state.copy()
        elif backdate and was_standing and not standing and 0 <= ground_t and t - ground_t <= n_back + 1:
            # take-off: the rising feet's pins after ground_t are dropped, the filter reruns
            state = ground_state.copy()
            for k in range(ground_t + 1, t + 1):
                step(params, state, c_l[k], c_r[k], False, False, dt, fz[k], rz[k])
                out_l[k] = out_r[k] = False
                air[k] = (True, True)
                z[k], vz[k] = state.z, state.vz
            ground_t = -1
    return out_l, out_r, air, z, vz
