"""Displacement estimation: every method by name, batch and streaming.

Methods (see ``docs/displacement.md``):

- ``integrate``: strapdown double integration, paper eq. 7-9, no correction (drifts by metres
  within seconds, paper Table 1);
- ``paper``: the paper's error-state Kalman filter, eq. 10-14, with the SHOE zero-velocity
  detector, ZUPT, gravity and the stance displacement update;
- ``imucap`` (default): the same filter with a combined zero-velocity detector (SHOE with an
  adaptive threshold over the last stride, the stride period estimated online from the angular
  rate, a stance that ends when its statistic has risen a fixed contrast above the stance's own
  floor, one stance per stride, a gate on the current angular rate and an onset delay) and noise settings measured on foot-mounted walking and running. Causal: the
  streaming filter and the batch give the same result.

Offline (imucap HD, ``estimate_displacement(..., offline=True)``, batch only): the filter of
the method (``imucap`` or ``paper``) smoothed over the whole take, a Rauch-Tung-Striebel pass
backward over the error-state filter, stance found from a window centred on each sample
(:mod:`fusion.displacement.error_state_smoother`).

Shapes: one node ``(T, 3)`` -> ``q (T, 4)``, ``p (T, 3)``, ``stance (T,)``; many nodes
``(T, N, 3)`` -> ``(T, N, 4)``, ``(T, N, 3)``, ``(T, N)``. ``q`` is ``q_world_sensor`` (wxyz);
``p`` is the displacement in m, world frame ENU (z up), 0 at the first sample.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fusion.displacement import error_state_ins as eskf
from fusion.displacement import error_state_ins_fast as eskf_fast
from fusion.displacement import error_state_smoother as smoother
from fusion.displacement import strapdown
from fusion.displacement import zero_velocity as zv
from fusion.orientation import check_imu_arrays, time_steps
from fusion.sensor import GRAVITY

__all__ = ["METHODS", "MethodParams", "DisplacementFilter", "estimate_displacement"]


@dataclass(frozen=True)
class MethodParams:
    """A displacement method: a zero-velocity detector and a filter.

    Attributes
    ----------
    detector : DetectorParams
        Zero-velocity detector settings (its flags are reported by every method).
    filter : EskfParams or StrapdownParams
        ``StrapdownParams`` integrates without correction; ``EskfParams`` runs the
        error-state Kalman filter.
    """

    detector: zv.DetectorParams
    filter: eskf.EskfParams | strapdown.StrapdownParams


#: method name -> its parameters
METHODS: dict[str, MethodParams] = {
    "imucap": MethodParams(detector=zv.IMUCAP, filter=eskf.IMUCAP),
    "paper": MethodParams(detector=zv.SHOE, filter=eskf.PAPER),
    "integrate": MethodParams(detector=zv.IMUCAP, filter=strapdown.StrapdownParams()),
}


def _method(method: str, params: MethodParams | None) -> MethodParams:
    if params is not None:
        return params
    if method not in METHODS:
        raise ValueError(f"unknown displacement method {method!r}; choose one of {', '.join(METHODS)}")
    return METHODS[method]


class DisplacementFilter:
    """Streaming displacement for N nodes: one ``update`` call per time step for all nodes.

    >>> f = DisplacementFilter(n_nodes=2, method="imucap")
    >>> q, p, stance = f.update(gyr, acc, None, dt)  # (2, 3) inputs -> (2, 4), (2, 3), (2,)
    """

    def __init__(self, n_nodes: int, method: str = "imucap", params: MethodParams | None = None):
        if n_nodes < 1:
            raise ValueError(f"n_nodes must be at least 1, got {n_nodes}")
        self.method = method
        self.params = _method(method, params)
        self.n_nodes = n_nodes
        self.reset()

    def reset(self) -> None:
        self._skipped_dt = np.zeros(self.n_nodes)
        self.detector = zv.ZeroVelocityDetector(self.n_nodes, self.params.detector)
        if isinstance(self.params.filter, eskf.EskfParams):
            self.state = eskf.init_state(self.n_nodes, self.params.filter)
        else:
            self.state = strapdown.init_state(self.n_nodes, self.params.filter)

    def update(self, gyr, acc, mag=None, dt=0.005):
        """Inputs ``(N, 3)`` (rad/s, m/s^2, uT), ``dt`` s scalar or ``(N,)``.

        Returns ``q_world_sensor (N, 4)``, ``p_world (N, 3)`` m and ``stance (N,)`` bool.
        A node whose sample is not finite (a dropped or corrupt sample) skips it: its state is
        unchanged, it reports its last attitude and displacement and no stance, and the skipped
        time is added to the step of its next good sample.
        """
        shape = (self.n_nodes, 3)
        gyr = np.asarray(gyr, dtype=float).reshape(shape)
        acc = np.asarray(acc, dtype=float).reshape(shape)
        if mag is not None:
            mag = np.asarray(mag, dtype=float).reshape(shape)
        dt = np.broadcast_to(np.asarray(dt, dtype=float), (self.n_nodes,))
        if not np.all(dt > 0) or not np.all(np.isfinite(dt)):
            raise ValueError("dt must be positive and finite")
        ok = np.isfinite(gyr).all(axis=1) & np.isfinite(acc).all(axis=1)
        if mag is not None:
            ok &= np.isfinite(mag).all(axis=1)
        # time skipped by a node is added to its next good sample's step
        dt = dt + self._skipped_dt
        self._skipped_dt = np.where(ok, 0.0, dt)
        if ok.all():
            return self._step(gyr, acc, mag, dt)
        # a node with a non-finite sample skips it: its state stays as it was
        bad = ~ok
        saved = [(obj, name, getattr(obj, name)[bad].copy()) for obj, name in self._node_arrays()]
        gyr, acc = gyr.copy(), acc.copy()
        gyr[bad], acc[bad] = 0.0, [0.0, 0.0, GRAVITY]
        if mag is not None:
            mag = mag.copy()
            mag[bad] = [0.0, 20.0, -40.0]
        q, p, stance = self._step(gyr, acc, mag, dt)
        for obj, name, values in saved:
            getattr(obj, name)[bad] = values
        q[bad] = self.state.q_world_sensor[bad]
        p[bad] = self.state.p_world[bad]
        stance[bad] = False
        return q, p, stance

    def _step(self, gyr, acc, mag, dt):
        stance = self.detector.update(gyr, acc)
        if isinstance(self.params.filter, eskf.EskfParams):
            q, p = eskf.update(self.state, gyr, acc, mag, dt, stance, self.params.filter)
        else:
            q, p = strapdown.update(self.state, gyr, acc, dt, self.params.filter)
        return q, p, stance

    def _node_arrays(self):
        """(object, attribute) of every per-node array of the detector and filter state."""
        out = []
        todo = [self.detector, self.state, self.state.start]
        todo += [obj for obj in (self.detector.gait, self.detector.stride) if obj is not None]
        for obj in todo:
            for name, val in vars(obj).items():
                if isinstance(val, np.ndarray) and val.shape[:1] == (self.n_nodes,):
                    out.append((obj, name))
        return out


def estimate_displacement(
    gyr,
    acc,
    mag=None,
    *,
    rate_hz: float | None = None,
    t=None,
    method: str = "imucap",
    params: MethodParams | None = None,
    fast: bool = True,
    offline: bool = False,
    smoothing: smoother.SmootherParams | None = None,
):
    """Batch displacement estimate.

    Parameters
    ----------
    gyr : (T, 3) or (T, N, 3) array
        Angular rate, rad/s, sensor frame.
    acc : same shape as ``gyr``
        Specific force, m/s^2, sensor frame (reads +9.81 on the axis that points up at rest).
    mag : same shape as ``gyr``, optional
        Magnetic field, uT, sensor frame.
    rate_hz : float, optional
        Sample rate, when samples are evenly spaced.
    t : (T,) array, optional
        Timestamps in s (irregular sampling, gaps).
    method : str
        One of :data:`METHODS`.
    params : MethodParams, optional
        Overrides the method's parameters.
    fast : bool
        Use the compiled filter (:mod:`fusion.displacement.error_state_ins_fast`); ``False`` runs the
        streaming reference sample by sample (same result, slower).
    offline : bool
        imucap HD: the method's filter smoothed over the whole take (acausal;
        :mod:`fusion.displacement.error_state_smoother`); needs a filter method (not ``integrate``).
    smoothing : SmootherParams, optional
        With ``offline``: the smoother's settings (default: a SHOE window centred on each sample).

    Returns
    -------
    q : (T, 4) or (T, N, 4), ``q_world_sensor`` wxyz, world ENU.
    p : (T, 3) or (T, N, 3), displacement in m, world ENU, 0 at the start.
    stance : (T,) or (T, N) bool, the zero-velocity flag.
    """
    mp = _method(method, params)
    gyr, acc, mag, single = check_imu_arrays(gyr, acc, mag)
    T = gyr.shape[0]
    if np.any(np.linalg.norm(acc[0], axis=-1) < 1e-6):
        raise ValueError("the first accelerometer sample must be non-zero (it sets the initial attitude)")
    dt = time_steps(T, rate_hz, t)
    N = gyr.shape[1]
    if offline:
        if not isinstance(mp.filter, eskf.EskfParams):
            raise ValueError(
                f"offline smoothing needs a Kalman filter method (imucap or paper), not {method!r}"
            )
        sp = smoothing if smoothing is not None else smoother.SmootherParams()
        q = np.empty((T, N, 4))
        p = np.empty((T, N, 3))
        stance = np.empty((T, N), dtype=bool)
        for n in range(N):
            q[:, n], p[:, n], stance[:, n] = smoother.smooth(
                gyr[:, n], acc[:, n], None if mag is None else mag[:, n], dt, mp.detector, mp.filter, sp
            )
    elif not fast or not isinstance(mp.filter, eskf.EskfParams):
        f = DisplacementFilter(N, method, mp)
        q = np.empty((T, N, 4))
        p = np.empty((T, N, 3))
        stance = np.empty((T, N), dtype=bool)
        for k in range(T):
            q[k], p[k], stance[k] = f.update(gyr[k], acc[k], None if mag is None else mag[k], dt[k])
    else:
        stance = zv.detect(gyr, acc, mp.detector)
        q = np.empty((T, N, 4))
        p = np.empty((T, N, 3))
        for n in range(N):
            q[:, n], p[:, n] = eskf_fast.batch(
                gyr[:, n], acc[:, n], None if mag is None else mag[:, n], dt, stance[:, n], mp.filter
            )
    if single:
        return q[:, 0], p[:, 0], stance[:, 0]
    return q, p, stance
