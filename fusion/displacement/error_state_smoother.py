"""Offline (imucap HD) displacement: a Rauch-Tung-Striebel smoother over the error-state INS.

The forward pass is the causal error-state Kalman filter of
:mod:`fusion.displacement.error_state_ins` (its compiled batch,
:func:`fusion.displacement.error_state_ins_fast.batch_record`), which keeps per sample ``k``
the nominal state after the updates ``x_k``, the error covariance after the updates ``P_k``,
the transition ``F_k`` (from ``k - 1`` to ``k``), the process noise ``Q_k`` and the error
injected by the updates ``c_k``. The filter runs closed loop (every correction goes into the
nominal state and the error estimate is reset to 0), so the filtered error is 0 at every
sample and the predicted error too. The backward pass (Rauch, Tung, Striebel 1965, in the
error-state form of Colomar, Nilsson, Handel 2012, "Smoothing for ZUPT-aided INSs") then
is, from the last sample down::

    P^-_{k+1} = F_{k+1} P_k F_{k+1}^T + Q_{k+1}        (the filter's prediction)
    C_k       = P_k F_{k+1}^T (P^-_{k+1})^-1
    e_k       = C_k (c_{k+1} + e_{k+1}),    e_{T-1} = 0

``e_k`` is the smoothed error relative to the filter's nominal state at ``k`` (``c_{k+1} +
e_{k+1}`` is the smoothed error at ``k + 1`` relative to the *predicted* nominal state there,
to first order), injected as the filter injects its corrections: ``q <- q * exp(e_theta)``,
``p <- p + e_S`` and so on. At the last sample the smoother equals the filter.

Stance detection may look both ways, since the whole take is known. The default
(``stance="centred"``) centres the detector's SHOE window on the sample: the causal detector
(trailing window of ``W`` samples, so its flags lag by ``(W - 1) / 2`` samples) run on the
take, its flags moved ``(W - 1) // 2`` samples earlier. The other modes run the detector
forward and on the time-reversed samples: ``"both"`` keeps a sample where both say stance,
``"either"`` where one does; ``"forward"`` keeps the causal flags. The detector's exit rules
(hysteresis, the exit relative to the stance's floor) make the two directions differ (run forward it ends a stance late, run backward it ends it
early, in forward time); ``docs/displacement.md`` gives what each mode measured.

No tuned parameter of its own: the smoother reuses the filter's noise model and the
detector's settings as they are.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from fusion.displacement import error_state_ins_fast as eskf_fast
from fusion.displacement import zero_velocity as zv
from fusion.displacement.error_state_ins import EskfParams
from fusion.math import quaternion as quat

__all__ = ["SmootherParams", "STANCE_MODES", "stance_flags", "smoothed_errors", "smooth"]

#: how the stance flags of the smoother are found (see :class:`SmootherParams`)
STANCE_MODES = ("centred", "forward", "both", "either")


@dataclass(frozen=True)
class SmootherParams:
    """Settings of the offline smoother.

    Attributes
    ----------
    stance : str
        ``"centred"`` (default): the causal detector's flags moved half its SHOE window earlier
        (a window centred on the sample); ``"both"``: stance where the detector run forward
        *and* the detector run on the time-reversed samples agree; ``"either"``: where either
        says stance; ``"forward"``: the causal detector's flags, as the filter.
    """

    stance: str = "centred"

    def __post_init__(self):
        if self.stance not in STANCE_MODES:
            raise ValueError(f"stance must be one of {', '.join(STANCE_MODES)}, got {self.stance!r}")


def stance_flags(gyr, acc, detector: zv.DetectorParams, mode: str = "centred") -> np.ndarray:
    """Stance flags ``(T,)`` or ``(T, N)`` bool of a whole take (``gyr`` rad/s, ``acc`` m/s^2,
    ``(T, 3)`` or ``(T, N, 3)``), found forward, backward or both (``mode``, see
    :class:`SmootherParams`)."""
    if mode not in STANCE_MODES:
        raise ValueError(f"mode must be one of {', '.join(STANCE_MODES)}, got {mode!r}")
    gyr = np.asarray(gyr, dtype=float)
    acc = np.asarray(acc, dtype=float)
    forward = zv.detect(gyr, acc, detector)
    if mode == "forward":
        return forward
    if mode == "centred":
        lag = (int(detector.window) - 1) // 2
        if lag == 0 or len(forward) <= lag:
            return forward
        return np.concatenate([forward[lag:], np.repeat(forward[-1:], lag, axis=0)])
    backward = zv.detect(gyr[::-1], acc[::-1], detector)[::-1]
    return forward & backward if mode == "both" else forward | backward


@numba.njit(cache=True)
def _backward(correction, P, F, Q, running):
    T = correction.shape[0]
    e = np.zeros((T, 15))
    for k in range(T - 2, -1, -1):
        if not running[k + 1]:
            e[k] = e[k + 1]  # the start window: the nominal state stands still
            continue
        FP = F[k + 1] @ P[k]
        P_pred = FP @ F[k + 1].T
        for i in range(15):
            P_pred[i, i] += Q[k + 1, i]
        P_pred = 0.5 * (P_pred + P_pred.T)
        Ct = np.linalg.solve(P_pred, FP)  # C_k^T = (P^-)^-1 F P_k (both covariances symmetric)
        e[k] = Ct.T @ (correction[k + 1] + e[k + 1])
    return e


def smoothed_errors(record: eskf_fast.ForwardRecord) -> np.ndarray:
    """The smoothed error state ``(T, 15)`` relative to the filter's nominal states (backward
    pass, see the module docstring); 0 at the last sample. Samples of the start window take the
    error of its last sample (the nominal state does not move there)."""
    return _backward(
        np.ascontiguousarray(record.correction),
        np.ascontiguousarray(record.P),
        np.ascontiguousarray(record.F),
        np.ascontiguousarray(record.Q),
        np.ascontiguousarray(record.running),
    )


def smooth(
    gyr,
    acc,
    mag,
    dt,
    detector: zv.DetectorParams,
    filter_params: EskfParams,
    params: SmootherParams = SmootherParams(),
):
    """Smoothed attitude and displacement of one node over a whole take.

    Parameters
    ----------
    gyr, acc : (T, 3)
        Angular rate (rad/s) and specific force (m/s^2), sensor frame.
    mag : (T, 3) uT or None
    dt : (T,) s, time since the previous sample.
    detector, filter_params : the zero-velocity detector and the error-state filter of the
        forward pass (a displacement method's ``MethodParams``).
    params : SmootherParams

    Returns
    -------
    q : (T, 4) ``q_world_sensor`` wxyz; p : (T, 3) m, world ENU, 0 at the first sample;
    stance : (T,) bool, the flags used.
    """
    stance = stance_flags(gyr, acc, detector, params.stance)
    record = eskf_fast.batch_record(gyr, acc, mag, dt, stance, filter_params)
    e = smoothed_errors(record)
    q = quat.normalize(quat.mul(record.nominal[:, 0:4], quat.from_rotvec(e[:, 0:3])))
    p = record.nominal[:, 7:10] + e[:, 6:9]
    return q, p - p[0], stance  # the first sample is the origin, as the filter's
