"""Compiled (numba) batch of :mod:`fusion.displacement.error_state_ins` for one node at a time.

Same maths, same order of operations, as the reference ``error_state_ins.update``; the tests
check that both give the same trajectory. Used by :func:`fusion.displacement.estimate_displacement`;
:func:`batch_record` also returns what the smoother
(:mod:`fusion.displacement.error_state_smoother`) needs of the run, sample by sample.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from fusion.displacement.error_state_ins import HOLD_WEIGHTS, EskfParams, initial_covariance
from fusion.orientation.fqa import fqa_scalar

__all__ = ["batch", "batch_record", "ForwardRecord"]


@numba.njit(cache=True)
def _qmul(p, q):
    return np.array(
        [
            p[0] * q[0] - p[1] * q[1] - p[2] * q[2] - p[3] * q[3],
            p[0] * q[1] + p[1] * q[0] + p[2] * q[3] - p[3] * q[2],
            p[0] * q[2] - p[1] * q[3] + p[2] * q[0] + p[3] * q[1],
            p[0] * q[3] + p[1] * q[2] - p[2] * q[1] + p[3] * q[0],
        ]
    )


@numba.njit(cache=True)
def _from_rotvec(r):
    a = np.sqrt(r[0] ** 2 + r[1] ** 2 + r[2] ** 2)
    if a < 1e-8:
        k = 0.5 - a * a / 48.0
    else:
        k = np.sin(0.5 * a) / a
    return np.array([np.cos(0.5 * a), k * r[0], k * r[1], k * r[2]])


@numba.njit(cache=True)
def _to_rotvec(q):
    if q[0] < 0:
        q = -q
    w = min(max(q[0], -1.0), 1.0)
    s = np.sqrt(q[1] ** 2 + q[2] ** 2 + q[3] ** 2)
    ang = 2.0 * np.arctan2(s, w)
    if s < 1e-12:
        k = 2.0 / (w if w != 0 else 1.0)
    else:
        k = ang / s
    return k * q[1:]


@numba.njit(cache=True)
def _to_matrix(q):
    w, x, y, z = q[0], q[1], q[2], q[3]
    R = np.empty((3, 3))
    R[0, 0] = 1 - 2 * (y * y + z * z)
    R[0, 1] = 2 * (x * y - w * z)
    R[0, 2] = 2 * (x * z + w * y)
    R[1, 0] = 2 * (x * y + w * z)
    R[1, 1] = 1 - 2 * (x * x + z * z)
    R[1, 2] = 2 * (y * z - w * x)
    R[2, 0] = 2 * (x * z - w * y)
    R[2, 1] = 2 * (y * z + w * x)
    R[2, 2] = 1 - 2 * (x * x + y * y)
    return R


@numba.njit(cache=True)
def _skew(v):
    S = np.zeros((3, 3))
    S[0, 1] = -v[2]
    S[0, 2] = v[1]
    S[1, 0] = v[2]
    S[1, 2] = -v[0]
    S[2, 0] = -v[1]
    S[2, 1] = v[0]
    return S


@numba.njit(cache=True)
def _attitude_from_accel(a):
    w, x, y, z = fqa_scalar(a[0], a[1], a[2], 0.0, 0.0, 0.0, False, 1.0, 0.0)
    return np.array([w, x, y, z])


@numba.njit(cache=True)
def _measurement(m):
    """Zeroed residual ``(m,)``, Jacobian ``(m, 15)`` and variances ``(m,)`` of ``m`` rows."""
    return np.zeros(m), np.zeros((m, 15)), np.zeros(m)


@numba.njit(cache=True)
def _correct(q, bg, p, v, ba, P, r, H, var):
    PHt = P @ H.T
    Sm = H @ PHt + np.diag(var)
    K = np.linalg.solve(Sm, PHt.T).T
    dx = K @ r
    IKH = np.eye(15) - K @ H
    P2 = IKH @ P @ IKH.T + K @ (np.diag(var) @ K.T)
    qn = _qmul(q, _from_rotvec(dx[0:3]))
    q[:] = qn / np.sqrt(np.sum(qn * qn))
    bg += dx[3:6]
    p += dx[6:9]
    v += dx[9:12]
    ba += dx[12:15]
    G = np.eye(15)
    G[0:3, 0:3] = np.eye(3) - 0.5 * _skew(dx[0:3])
    P2 = G @ P2 @ G.T
    P[:, :] = 0.5 * (P2 + P2.T)


@numba.njit(cache=True)
def _run(gyr, acc, mag, has_mag, dt, stance, P0, noise, stds, hold_weight, mag_tol, g, start, record):
    T = gyr.shape[0]
    q_out = np.empty((T, 4))
    p_out = np.empty((T, 3))
    R_ = T if record else 0
    nominal = np.zeros((R_, 16))
    correction = np.zeros((R_, 15))
    P_out = np.zeros((R_, 15, 15))
    F_out = np.zeros((R_, 15, 15))
    Q_out = np.zeros((R_, 15))
    running = np.zeros(T, dtype=np.bool_)
    gyr_noise, acc_noise, gyr_bias_walk, acc_bias_walk = noise[0], noise[1], noise[2], noise[3]
    zupt, zaru, grav, hold_p, hold_h, mag_s = stds[0], stds[1], stds[2], stds[3], stds[4], stds[5]
    init_duration, still_gyr, still_acc, est_bias = start[0], start[1], start[2], start[3]
    q = np.array([1.0, 0.0, 0.0, 0.0])
    bg = np.zeros(3)
    p = np.zeros(3)
    v = np.zeros(3)
    ba = np.zeros(3)
    P = P0.copy()
    prev = False
    q_on = q.copy()
    p_on = np.zeros(3)
    held = 0  # hold updates so far in the current stance
    last_held = 0  # hold updates of the previous stance
    mag_norm = np.nan
    n = 0.0
    elapsed = 0.0
    acc_sum = np.zeros(3)
    gyr_sum = np.zeros(3)
    done = False
    gw = np.array([0.0, 0.0, -g])
    q_pred, bg_pred, p_pred, v_pred, ba_pred = q.copy(), bg.copy(), p.copy(), v.copy(), ba.copy()
    for k in range(T):
        h = dt[k]
        if done:
            wc = gyr[k] - bg
            ac = acc[k] - ba
            # error transition (before the nominal step, with the previous attitude)
            F = np.eye(15)
            F[0:3, 0:3] = _to_matrix(_from_rotvec(wc * h)).T
            F[0:3, 3:6] = -np.eye(3) * h
            R = _to_matrix(q)
            F[9:12, 0:3] = -(R @ _skew(ac)) * h
            F[9:12, 12:15] = -R * h
            F[6:9, 9:12] = np.eye(3) * h
            # nominal step, paper eq. 5-9
            qn = _qmul(q, _from_rotvec(wc * h))
            q = qn / np.sqrt(np.sum(qn * qn))
            a = _to_matrix(q) @ ac + gw
            p = p + v * h + 0.5 * a * h * h
            v = v + a * h
            P = F @ P @ F.T
            for i in range(3):
                P[i, i] += gyr_noise**2 * h
                P[3 + i, 3 + i] += gyr_bias_walk**2 * h
                P[9 + i, 9 + i] += acc_noise**2 * h
                P[12 + i, 12 + i] += acc_bias_walk**2 * h
            running[k] = True
            if record:
                F_out[k] = F
                for i in range(3):
                    Q_out[k, i] = gyr_noise**2 * h
                    Q_out[k, 3 + i] = gyr_bias_walk**2 * h
                    Q_out[k, 9 + i] = acc_noise**2 * h
                    Q_out[k, 12 + i] = acc_bias_walk**2 * h
                q_pred, bg_pred, p_pred, v_pred, ba_pred = q.copy(), bg.copy(), p.copy(), v.copy(), ba.copy()
            if stance[k]:
                R = _to_matrix(q)
                m = 0
                m += 3 if zupt > 0 else 0
                m += 3 if zaru > 0 else 0
                m += 3 if grav > 0 else 0
                if m > 0:
                    r, H, var = _measurement(m)
                    j = 0
                    if zupt > 0:
                        for i in range(3):
                            H[j + i, 9 + i] = 1.0
                            r[j + i] = -v[i]
                            var[j + i] = zupt**2
                        j += 3
                    if zaru > 0:
                        for i in range(3):
                            H[j + i, 3 + i] = 1.0
                            r[j + i] = gyr[k, i] - bg[i]
                            var[j + i] = zaru**2
                        j += 3
                    if grav > 0:
                        u = R.T @ np.array([0.0, 0.0, g])
                        H[j : j + 3, 0:3] = _skew(u)
                        for i in range(3):
                            H[j + i, 12 + i] = 1.0
                            r[j + i] = acc[k, i] - (u[i] + ba[i])
                            var[j + i] = grav**2
                        j += 3
                    _correct(q, bg, p, v, ba, P, r, H, var)
                if prev:
                    m = (3 if hold_p > 0 else 0) + (1 if hold_h > 0 else 0)
                    if m > 0:
                        r, H, var = _measurement(m)
                        j = 0
                        if hold_p > 0:
                            held += 1
                            if hold_weight == 1:  # per stance: variances sigma^2 j (j + 1)
                                scale = held * (held + 1.0)
                            elif hold_weight == 2:  # by duration: sigma^2 j
                                scale = float(held)
                            elif hold_weight == 3:  # by the expected stance length
                                scale = float(max(held, last_held))
                            elif hold_weight == 4:  # a random walk over the expected stance
                                scale = h * float(max(held, last_held)) ** 2
                            else:
                                scale = 1.0
                            for i in range(3):
                                H[j + i, 6 + i] = 1.0
                                r[j + i] = p_on[i] - p[i]
                                var[j + i] = hold_p**2 * scale
                            j += 3
                        if hold_h > 0:
                            qc = q.copy()
                            qc[1:] = -qc[1:]
                            e = _to_rotvec(_qmul(q_on, qc))
                            H[j, 0:3] = _to_matrix(q)[2, :]
                            r[j] = e[2]
                            var[j] = hold_h**2
                            j += 1
                        _correct(q, bg, p, v, ba, P, r, H, var)
                if has_mag and mag_s > 0:
                    mk = mag[k]
                    nrm = np.sqrt(np.sum(mk * mk))
                    if np.isfinite(mag_norm) and abs(nrm - mag_norm) <= mag_tol * mag_norm:
                        mw = _to_matrix(q) @ mk
                        if np.hypot(mw[0], mw[1]) > 0.1 * np.sqrt(np.sum(mw * mw)):
                            H = np.zeros((1, 15))
                            H[0, 0:3] = -_to_matrix(q)[2, :]
                            r = np.array([-np.arctan2(mw[0], mw[1])])
                            _correct(q, bg, p, v, ba, P, r, H, np.array([mag_s**2]))
                if not prev:
                    q_on = q.copy()
                    p_on = p.copy()
                    held = 0
            if prev and not stance[k]:
                last_held = held
            prev = stance[k]
        else:
            gn = np.sqrt(np.sum(gyr[k] ** 2))
            an = np.sqrt(np.sum(acc[k] ** 2))
            still = gn <= still_gyr and abs(an - g) <= still_acc
            first = n == 0
            if still or first:
                acc_sum += acc[k]
                gyr_sum += gyr[k]
                n += 1
            if not first:
                elapsed += h
            close = (not still and not first) or elapsed >= init_duration
            done = close
            q = _attitude_from_accel(acc_sum / max(n, 1.0))
            if has_mag:
                mag_norm = np.sqrt(np.sum(mag[k] ** 2))
                if mag_s > 0:
                    mw = _to_matrix(q) @ mag[k]
                    if np.hypot(mw[0], mw[1]) > 0.1 * np.sqrt(np.sum(mw * mw)):
                        alpha = np.arctan2(mw[0], mw[1])
                        qh = np.array([np.cos(0.5 * alpha), 0.0, 0.0, np.sin(0.5 * alpha)])
                        qn = _qmul(qh, q)
                        q = qn / np.sqrt(np.sum(qn * qn))
            if close and est_bias:
                bg = gyr_sum / max(n, 1.0)
            prev = True
            q_on = q.copy()
        q_out[k] = q
        p_out[k] = p
        if record:
            nominal[k, 0:4] = q
            nominal[k, 4:7] = bg
            nominal[k, 7:10] = p
            nominal[k, 10:13] = v
            nominal[k, 13:16] = ba
            P_out[k] = P
            if running[k] and stance[k]:
                qc = q_pred.copy()
                qc[1:] = -qc[1:]
                correction[k, 0:3] = _to_rotvec(_qmul(qc, q))
                correction[k, 3:6] = bg - bg_pred
                correction[k, 6:9] = p - p_pred
                correction[k, 9:12] = v - v_pred
                correction[k, 12:15] = ba - ba_pred
    return q_out, p_out, nominal, correction, P_out, F_out, Q_out, running


def batch(gyr, acc, mag, dt, stance, params: EskfParams):
    """One node: ``gyr, acc, mag (T, 3)`` (mag may be None), ``dt (T,)`` s, ``stance (T,)`` bool.

    Returns ``q_world_sensor (T, 4)`` and ``p_world (T, 3)``, as the streaming reference.
    """
    return _call(gyr, acc, mag, dt, stance, params, False)[:2]


@dataclass(frozen=True)
class ForwardRecord:
    """What a smoother needs of one node's forward filter run, per sample ``k`` (``T`` samples).

    Attributes
    ----------
    nominal : (T, 16)
        The nominal state after sample ``k``'s updates: ``q_world_sensor`` (wxyz, 0:4), ``b_g``
        (rad/s, 4:7), ``p_world`` (m, 7:10), ``v_world`` (m/s, 10:13), ``b_a`` (m/s^2, 13:16).
    correction : (T, 15)
        The error state injected at sample ``k`` by its updates (nominal after minus nominal
        after the prediction, attitude as a local rotation vector), in the error state order;
        0 without an update.
    P : (T, 15, 15)
        The error covariance after sample ``k``'s updates (and resets).
    F : (T, 15, 15)
        The error transition from sample ``k - 1`` to ``k`` (identity while not running).
    Q : (T, 15)
        The diagonal of the process noise added in that step.
    running : (T,) bool
        Whether sample ``k`` was propagated (false in the still start window).
    """

    nominal: np.ndarray
    correction: np.ndarray
    P: np.ndarray
    F: np.ndarray
    Q: np.ndarray
    running: np.ndarray


def batch_record(gyr, acc, mag, dt, stance, params: EskfParams) -> ForwardRecord:
    """:func:`batch` (same inputs and filter), returning the per-sample :class:`ForwardRecord`."""
    return ForwardRecord(*_call(gyr, acc, mag, dt, stance, params, True)[2:])


def _call(gyr, acc, mag, dt, stance, params: EskfParams, record: bool):
    p = params
    gyr = np.ascontiguousarray(gyr, dtype=float)
    acc = np.ascontiguousarray(acc, dtype=float)
    has_mag = mag is not None
    mag = np.ascontiguousarray(mag if has_mag else np.zeros_like(gyr), dtype=float)
    off = -1.0
    stds = np.array(
        [
            off if s is None else float(s)
            for s in (
                p.zupt_std,
                p.zaru_std,
                p.gravity_std,
                p.hold_position_std,
                p.hold_heading_std,
                p.mag_heading_std,
            )
        ]
    )
    return _run(
        gyr,
        acc,
        mag,
        has_mag,
        np.ascontiguousarray(dt, dtype=float),
        np.ascontiguousarray(stance, dtype=np.bool_),
        initial_covariance(p),
        np.array([p.gyr_noise, p.acc_noise, p.gyr_bias_walk, p.acc_bias_walk]),
        stds,
        HOLD_WEIGHTS.index(p.hold_weight),
        float(p.mag_norm_tol),
        float(p.gravity),
        np.array(
            [
                p.start.init_duration,
                p.start.still_gyr,
                p.start.still_acc,
                1.0 if p.start.estimate_gyr_bias else 0.0,
            ]
        ),
        record,
    )
