"""Error-state Kalman filter for a foot-mounted (or any) IMU: paper eq. 10-14, Sola's form.

Nominal state per node: ``q_world_sensor``, gyro bias ``b_g`` (rad/s), displacement ``p``
(m, world ENU), velocity ``v`` (m/s, world ENU), accelerometer bias ``b_a`` (m/s^2). It is
propagated by the strapdown equations (paper eq. 5-9, :func:`fusion.displacement.strapdown.propagate`).

Error state, 15 values in the paper's order (eq. 10)::

    dx = [dtheta (0:3), db_g (3:6), dS (6:9), dv (9:12), db_a (12:15)]

with the attitude error local to the sensor frame, ``q_true = q_nominal * exp(dtheta)``
(eq. 11; ``dtheta`` is a rotation vector, twice the vector part of the paper's ``dq``).

Error propagation over one step ``dt`` (Sola 2017, arXiv:1711.02508, sec. 5.4, local angular
error; our reading of paper eq. 12)::

    dtheta <- Exp(-(y_g - b_g) dt) dtheta - db_g dt
    dv     <- dv - C(q) [y_a - b_a]x dtheta dt - C(q) db_a dt
    dS     <- dS + dv dt
    db_g, db_a: random walks (paper eq. 4)

Measurements (each applied only while the stance flag is set; see ``docs/displacement.md``):

- ZUPT: ``v = 0`` (the paper's zero-velocity update);
- gravity: ``y_a = C(q)^T (0, 0, g) + b_a`` (the paper's accelerometer correction);
- stance displacement, our reading of eq. 14 (``U = [I, -I]``): the displacement since the
  start of the stance is zero, ``S_k - S_onset = 0``;
- ZARU (optional, off by default): zero angular rate, ``y_g = b_g``;
- heading hold (optional, off by default): the heading does not change during a stance;
- magnetometer heading (when ``mag`` is given and ``mag_heading_std`` is set): the horizontal
  field points north, gated on its norm; the start window then also sets the initial heading
  from the field (a tilt-compensated compass).

Corrections are injected into the nominal state (paper eq. 13, with ``+`` signs for an error
defined as true minus nominal) and the covariance is reset with Sola's Jacobian.

Shapes: streaming steps ``(N, 3)``; ``update`` handles N nodes at once.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from fusion.displacement.strapdown import (
    StillStart,
    StillStartParams,
    attitude_from_accel,
    gravity_world,
    propagate,
)
from fusion.math import quaternion as quat
from fusion.sensor import GRAVITY

__all__ = [
    "HOLD_WEIGHTS",
    "EskfParams",
    "EskfState",
    "PAPER",
    "IMUCAP",
    "init_state",
    "initial_covariance",
    "update",
]

I3 = np.eye(3)
#: how the stance displacement holds of one stance add up (``EskfParams.hold_weight``)
HOLD_WEIGHTS = ("sample", "stance", "duration", "length", "walk")
TH, BG, S, V, BA = slice(0, 3), slice(3, 6), slice(6, 9), slice(9, 12), slice(12, 15)


@dataclass(frozen=True)
class EskfParams:
    """Noise and measurement settings (SI units). A measurement with std ``None`` is off.

    Attributes
    ----------
    gyr_noise : float
        Gyro white noise density, rad/s/sqrt(Hz) (process noise of ``dtheta``).
    acc_noise : float
        Accelerometer white noise density, m/s^2/sqrt(Hz) (process noise of ``dv``); set
        above the datasheet value to cover the model's errors during the swing.
    gyr_bias_walk : float
        Gyro bias random walk, rad/s/sqrt(s).
    acc_bias_walk : float
        Accelerometer bias random walk, m/s^2/sqrt(s).
    init_tilt, init_heading : float
        Initial attitude standard deviations, rad.
    init_gyr_bias, init_acc_bias : float
        Initial bias standard deviations, rad/s and m/s^2.
    init_vel : float
        Initial velocity standard deviation, m/s.
    zupt_std : float or None
        Zero-velocity measurement noise, m/s.
    gravity_std : float or None
        Gravity (accelerometer) measurement noise, m/s^2.
    hold_position_std : float or None
        Stance displacement measurement noise (eq. 14 reading), m; with ``hold_weight``
        ``"walk"`` the density of the sensor's motion during a stance, m/sqrt(s).
    hold_weight : str
        How the stance displacement holds of one stance add up (:data:`HOLD_WEIGHTS`).
        ``"sample"``: every stance sample after the first is a measurement of std
        ``hold_position_std``, so a stance of ``n`` samples weighs ``n`` of them (a long, slow
        stance pins the foot hardest). ``"stance"``: the ``j``-th hold of a stance has variance
        ``hold_position_std^2 j (j + 1)``, so the holds of a stance together weigh
        ``1 - 1/(n + 1)`` of one measurement of std ``hold_position_std``, about one per
        stance whatever its length. ``"duration"``: variance ``hold_position_std^2 j`` (the
        weight grows as ``log n``). ``"length"``: variance ``hold_position_std^2 n_e`` with
        ``n_e`` the stance's expected length in holds, estimated online: the longer of the
        previous stance's and this one's so far. The holds of a stance then weigh together
        about one measurement of std ``hold_position_std``, spread evenly over the stance, for a
        slow stance of 300 samples as for a running one of 10: the sensor on the shoe moves by
        a centimetre or two while the foot stands (heel-to-toe roll), over any stance.
        ``"walk"``: the sensor's motion during a stance as a random walk of density
        ``hold_position_std`` (m/sqrt(s)), so the stance's displacement has the variance
        ``hold_position_std^2 tau`` over a stance of ``tau`` seconds; spread over the stance's
        expected length ``n_e`` as above, each hold's variance is
        ``hold_position_std^2 dt n_e^2``. A slow stance is held looser than a running one, as
        the foot rolls further over it.
    zaru_std : float or None
        Zero angular rate measurement noise, rad/s.
    hold_heading_std : float or None
        Heading hold measurement noise during a stance, rad.
    mag_heading_std : float or None
        Magnetometer heading measurement noise, rad (used only with ``mag``).
    mag_norm_tol : float
        Reject a magnetometer sample whose norm differs from the start norm by more than this
        fraction.
    gravity : float
        Local gravity, m/s^2.
    start : StillStartParams
        Initial attitude and gyro bias from the first still samples.
    """

    gyr_noise: float = np.deg2rad(0.03)
    acc_noise: float = 0.02
    gyr_bias_walk: float = np.deg2rad(0.01)
    acc_bias_walk: float = 0.002
    init_tilt: float = np.deg2rad(1.0)
    init_heading: float = np.deg2rad(0.1)
    init_gyr_bias: float = np.deg2rad(0.2)
    init_acc_bias: float = 0.1
    init_vel: float = 0.01
    zupt_std: float | None = 0.01
    gravity_std: float | None = 0.3
    hold_position_std: float | None = None
    hold_weight: str = "sample"
    zaru_std: float | None = None
    hold_heading_std: float | None = None
    mag_heading_std: float | None = None
    mag_norm_tol: float = 0.1
    gravity: float = GRAVITY
    start: StillStartParams = field(default_factory=StillStartParams)

    def __post_init__(self):
        if self.hold_weight not in HOLD_WEIGHTS:
            raise ValueError(
                f"hold_weight must be one of {', '.join(HOLD_WEIGHTS)}, got {self.hold_weight!r}"
            )
        for name in ("gyr_noise", "acc_noise", "gyr_bias_walk", "acc_bias_walk", "gravity"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)!r}")
        for name in (
            "zupt_std",
            "gravity_std",
            "hold_position_std",
            "zaru_std",
            "hold_heading_std",
            "mag_heading_std",
        ):
            v = getattr(self, name)
            if v is not None and not v > 0:
                raise ValueError(f"{name} must be positive or None (off), got {v!r}")


#: the paper's filter: ZUPT, gravity and the stance displacement of eq. 14
PAPER = EskfParams(hold_position_std=0.01, mag_heading_std=np.deg2rad(5.0))
#: imucap: process noise that admits the model errors of a swinging foot, a loose gravity
#: update and a stance displacement hold whose tolerance follows the stance's expected length:
#: the sensor's motion over a stance as a random walk of 0.06 m/sqrt(s) (1.6 cm over a running
#: stance of 0.07 s, 4.4 cm over a slow one of 0.55 s; docs/displacement.md). Zero angular
#: rate and heading hold are available but off: the foot still turns during a stance, and both
#: measured worse on the foot-mounted trials (docs/displacement.md).
IMUCAP = EskfParams(
    gyr_noise=np.deg2rad(0.1),
    gyr_bias_walk=np.deg2rad(0.1),
    gravity_std=1.0,
    hold_position_std=0.06,
    hold_weight="walk",
    mag_heading_std=np.deg2rad(10.0),
)


@dataclass
class EskfState:
    """Plain arrays for N nodes (world frame ENU)."""

    q_world_sensor: np.ndarray  # (N, 4)
    b_g: np.ndarray  # (N, 3) rad/s
    p_world: np.ndarray  # (N, 3) m
    v_world: np.ndarray  # (N, 3) m/s
    b_a: np.ndarray  # (N, 3) m/s^2
    P: np.ndarray  # (N, 15, 15) error covariance
    stance: np.ndarray  # (N,) bool, stance flag of the previous sample
    q_onset: np.ndarray  # (N, 4) attitude at the start of the current stance
    p_onset: np.ndarray  # (N, 3) displacement at the start of the current stance
    held: np.ndarray  # (N,) int, stance displacement holds so far in the current stance
    last_held: np.ndarray  # (N,) int, stance displacement holds of the previous stance
    mag_norm: np.ndarray  # (N,) uT, field norm at the start (nan: none yet)
    start: StillStart


def init_state(n_nodes: int, params: EskfParams = IMUCAP) -> EskfState:
    if n_nodes < 1:
        raise ValueError(f"n_nodes must be at least 1, got {n_nodes}")
    return EskfState(
        q_world_sensor=np.tile(quat.IDENTITY, (n_nodes, 1)),
        b_g=np.zeros((n_nodes, 3)),
        p_world=np.zeros((n_nodes, 3)),
        v_world=np.zeros((n_nodes, 3)),
        b_a=np.zeros((n_nodes, 3)),
        P=np.tile(initial_covariance(params), (n_nodes, 1, 1)),
        stance=np.zeros(n_nodes, dtype=bool),
        q_onset=np.tile(quat.IDENTITY, (n_nodes, 1)),
        p_onset=np.zeros((n_nodes, 3)),
        held=np.zeros(n_nodes, dtype=int),
        last_held=np.zeros(n_nodes, dtype=int),
        mag_norm=np.full(n_nodes, np.nan),
        start=StillStart(n_nodes, params.start, params.gravity),
    )


def initial_covariance(p: EskfParams) -> np.ndarray:
    """The error state's covariance at the start, ``(15, 15)``, diagonal: tilt and heading
    (rad^2), gyro bias ((rad/s)^2), position (1e-12 m^2: the start defines the origin),
    velocity ((m/s)^2) and accelerometer bias ((m/s^2)^2), in the state order."""
    d = np.concatenate(
        [
            [p.init_tilt**2, p.init_tilt**2, p.init_heading**2],
            np.full(3, p.init_gyr_bias**2),
            np.full(3, 1e-12),
            np.full(3, p.init_vel**2),
            np.full(3, p.init_acc_bias**2),
        ]
    )
    return np.diag(d)


def _transition(q, gyr_c, acc_c, dt):
    """Error transition ``F (n, 15, 15)`` for one step (see the module docstring)."""
    n = len(q)
    F = np.tile(np.eye(15), (n, 1, 1))
    F[:, TH, TH] = np.swapaxes(quat.to_matrix(quat.from_rotvec(gyr_c * dt[:, None])), -1, -2)
    F[:, TH, BG] = -I3 * dt[:, None, None]
    R = quat.to_matrix(q)
    F[:, V, TH] = -(R @ quat.skew(acc_c)) * dt[:, None, None]
    F[:, V, BA] = -R * dt[:, None, None]
    F[:, S, V] = I3 * dt[:, None, None]
    return F


def _process_noise(p: EskfParams, dt):
    n = len(dt)
    Qd = np.zeros((n, 15))
    Qd[:, TH] = (p.gyr_noise**2 * dt)[:, None]
    Qd[:, BG] = (p.gyr_bias_walk**2 * dt)[:, None]
    Qd[:, V] = (p.acc_noise**2 * dt)[:, None]
    Qd[:, BA] = (p.acc_bias_walk**2 * dt)[:, None]
    out = np.zeros((n, 15, 15))
    idx = np.arange(15)
    out[:, idx, idx] = Qd
    return out


def _correct(st: EskfState, idx: np.ndarray, r: np.ndarray, H: np.ndarray, var: np.ndarray) -> None:
    """Kalman update of nodes ``idx`` with residuals ``r (n, m)``, ``H (n, m, 15)``, variances
    ``(m,)`` or ``(n, m)``."""
    var = np.broadcast_to(var, r.shape)
    P = st.P[idx]
    PHt = P @ np.swapaxes(H, -1, -2)
    Sm = H @ PHt + var[:, :, None] * np.eye(r.shape[1])
    K = np.swapaxes(np.linalg.solve(Sm, np.swapaxes(PHt, -1, -2)), -1, -2)  # P H^T S^-1
    dx = (K @ r[..., None])[..., 0]
    IKH = np.eye(15) - K @ H
    P = IKH @ P @ np.swapaxes(IKH, -1, -2) + K @ (var[:, :, None] * np.swapaxes(K, -1, -2))  # Joseph form
    # inject (paper eq. 13) and reset (Sola 2017, sec. 6.3)
    st.q_world_sensor[idx] = quat.normalize(quat.mul(st.q_world_sensor[idx], quat.from_rotvec(dx[:, TH])))
    st.b_g[idx] += dx[:, BG]
    st.p_world[idx] += dx[:, S]
    st.v_world[idx] += dx[:, V]
    st.b_a[idx] += dx[:, BA]
    G = np.tile(np.eye(15), (len(idx), 1, 1))
    G[:, TH, TH] = I3 - 0.5 * quat.skew(dx[:, TH])
    P = G @ P @ np.swapaxes(G, -1, -2)
    st.P[idx] = 0.5 * (P + np.swapaxes(P, -1, -2))


def _rows(n: int, m: int) -> np.ndarray:
    return np.zeros((n, m, 15))


def _stance_updates(st: EskfState, idx, gyr, acc, mag, dt, p: EskfParams) -> None:
    n = len(idx)
    R = quat.to_matrix(st.q_world_sensor[idx])
    # ZUPT, ZARU and gravity in one update
    blocks_r, blocks_H, blocks_var = [], [], []
    if p.zupt_std is not None:
        H = _rows(n, 3)
        H[:, :, V] = I3
        blocks_r.append(-st.v_world[idx])
        blocks_H.append(H)
        blocks_var.append(np.full(3, p.zupt_std**2))
    if p.zaru_std is not None:
        H = _rows(n, 3)
        H[:, :, BG] = I3
        blocks_r.append(gyr[idx] - st.b_g[idx])
        blocks_H.append(H)
        blocks_var.append(np.full(3, p.zaru_std**2))
    if p.gravity_std is not None:
        u = np.einsum("nji,j->ni", R, np.array([0.0, 0.0, p.gravity]))  # C(q)^T g_up
        H = _rows(n, 3)
        H[:, :, TH] = quat.skew(u)
        H[:, :, BA] = I3
        blocks_r.append(acc[idx] - (u + st.b_a[idx]))
        blocks_H.append(H)
        blocks_var.append(np.full(3, p.gravity_std**2))
    if blocks_r:
        _correct(
            st, idx, np.concatenate(blocks_r, 1), np.concatenate(blocks_H, 1), np.concatenate(blocks_var)
        )
    # holds during a stance that started before this sample
    held = idx[st.stance[idx]]
    if len(held):
        blocks_r, blocks_H, blocks_var = [], [], []
        if p.hold_position_std is not None:  # our reading of paper eq. 14
            st.held[held] += 1
            j = st.held[held].astype(float)
            expected = np.maximum(j, st.last_held[held])
            scale = {
                "sample": np.ones_like(j),
                "stance": j * (j + 1.0),
                "duration": j,
                "length": expected,
                "walk": dt[held] * expected**2,
            }[p.hold_weight]
            H = _rows(len(held), 3)
            H[:, :, S] = I3
            blocks_r.append(st.p_onset[held] - st.p_world[held])
            blocks_H.append(H)
            blocks_var.append(np.repeat(p.hold_position_std**2 * scale[:, None], 3, axis=1))
        if p.hold_heading_std is not None:
            e = quat.to_rotvec(quat.mul(st.q_onset[held], quat.conj(st.q_world_sensor[held])))
            H = _rows(len(held), 1)
            H[:, 0, TH] = quat.to_matrix(st.q_world_sensor[held])[:, 2, :]
            blocks_r.append(e[:, 2:3])
            blocks_H.append(H)
            blocks_var.append(np.full((len(held), 1), p.hold_heading_std**2))
        if blocks_r:
            _correct(
                st,
                held,
                np.concatenate(blocks_r, 1),
                np.concatenate(blocks_H, 1),
                np.concatenate(blocks_var, 1),
            )
    if mag is not None and p.mag_heading_std is not None:
        _mag_update(st, idx, mag, p)


def _mag_update(st: EskfState, idx, mag, p: EskfParams) -> None:
    m = mag[idx]
    norm = np.linalg.norm(m, axis=-1)
    ref = st.mag_norm[idx]
    ok = np.isfinite(ref) & (np.abs(norm - ref) <= p.mag_norm_tol * ref)
    use = idx[ok]
    if not len(use):
        return
    q = st.q_world_sensor[use]
    m_w = quat.rotate(q, mag[use])
    horiz = np.hypot(m_w[:, 0], m_w[:, 1])
    good = horiz > 0.1 * np.linalg.norm(m_w, axis=-1)
    use, q, m_w = use[good], q[good], m_w[good]
    if not len(use):
        return
    h = np.arctan2(m_w[:, 0], m_w[:, 1])  # angle of the horizontal field from north, towards east
    H = _rows(len(use), 1)
    H[:, 0, TH] = -quat.to_matrix(q)[:, 2, :]
    _correct(st, use, -h[:, None], H, np.array([p.mag_heading_std**2]))


def _heading_from_mag(q, mag):
    """Turn ``q_world_sensor (n, 4)`` about world z so the horizontal field points north (+y)."""
    m_w = quat.rotate(q, mag)
    ok = np.hypot(m_w[:, 0], m_w[:, 1]) > 0.1 * np.linalg.norm(m_w, axis=-1)
    alpha = np.where(ok, np.arctan2(m_w[:, 0], m_w[:, 1]), 0.0)
    return quat.normalize(quat.mul(quat.from_heading(alpha), q))


def update(st: EskfState, gyr, acc, mag, dt, stance, params: EskfParams = IMUCAP):
    """One sample for N nodes.

    Parameters
    ----------
    gyr : (N, 3) rad/s; acc : (N, 3) m/s^2; mag : (N, 3) uT or None (sensor frame).
    dt : (N,) s, time since the previous sample.
    stance : (N,) bool, zero-velocity flag of this sample.

    Returns
    -------
    ``q_world_sensor (N, 4)`` and ``p_world (N, 3)`` (m; 0 during the start window).
    """
    p = params
    gyr = np.asarray(gyr, dtype=float)
    acc = np.asarray(acc, dtype=float)
    dt = np.broadcast_to(np.asarray(dt, dtype=float), (len(gyr),))
    stance = np.broadcast_to(np.asarray(stance, dtype=bool), (len(gyr),))
    running = st.start.done.copy()
    idx = np.flatnonzero(running)
    if len(idx):
        gyr_c = gyr[idx] - st.b_g[idx]
        acc_c = acc[idx] - st.b_a[idx]
        F = _transition(st.q_world_sensor[idx], gyr_c, acc_c, dt[idx])
        q, v, s, _ = propagate(
            st.q_world_sensor[idx],
            st.v_world[idx],
            st.p_world[idx],
            gyr_c,
            acc_c,
            dt[idx],
            gravity_world(p.gravity),
        )
        st.q_world_sensor[idx], st.v_world[idx], st.p_world[idx] = q, v, s
        st.P[idx] = F @ st.P[idx] @ np.swapaxes(F, -1, -2) + _process_noise(p, dt[idx])
        on = idx[stance[idx]]
        if len(on):
            _stance_updates(st, on, gyr, acc, mag, dt, p)
        onset = idx[stance[idx] & ~st.stance[idx]]
        st.q_onset[onset] = st.q_world_sensor[onset]
        st.p_onset[onset] = st.p_world[onset]
        st.held[onset] = 0
        ended = idx[~stance[idx] & st.stance[idx]]
        st.last_held[ended] = st.held[ended]
        st.stance[idx] = stance[idx]
    if not np.all(running):
        waiting = np.flatnonzero(~running)
        closed = st.start.push(gyr, acc, dt)
        st.q_world_sensor[waiting] = attitude_from_accel(st.start.acc_mean[waiting])
        if mag is not None:
            st.mag_norm[waiting] = np.linalg.norm(mag[waiting], axis=-1)
            if p.mag_heading_std is not None:
                st.q_world_sensor[waiting] = _heading_from_mag(st.q_world_sensor[waiting], mag[waiting])
        if p.start.estimate_gyr_bias:
            st.b_g[closed] = st.start.gyr_mean[closed]
        st.stance[waiting] = True
        st.q_onset[waiting] = st.q_world_sensor[waiting]
    return st.q_world_sensor.copy(), st.p_world.copy()
