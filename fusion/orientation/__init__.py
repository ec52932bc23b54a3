"""Orientation estimation: every method by name, batch and streaming.

Methods (see ``docs/orientation.md``):

- ``gyro``: gyro-only integration, paper eq. 5-6 (drifts);
- ``cf``: the paper's complementary filter, eq. 16-17, with the FQA reference;
- ``paper``: the paper's complementary + Kalman method, eq. 16-19;
- ``imucap``: the default, the most accurate (rest and motion gyro-bias estimation,
  magnetic disturbance rejection, 6D without magnetometer, fast start-up, irregular
  time steps).

``estimate_orientation(..., offline=True)``, or ``method="offline"``, is imucap HD, the acausal
estimate of a whole recording (:mod:`fusion.orientation.offline`): a batch-only smoother around
``imucap``. It does not fulfil the method contract (:class:`OrientationMethod`: a streaming
update and a compiled kernel, what the live pipeline and playback run), so it is not in
:data:`METHODS` but in :data:`OFFLINE_METHODS`; :data:`BATCH_METHODS` lists every name that batch
work (``estimate_orientation``, session processing and the exports) takes, and
:func:`streaming_method` names the method that runs live in its place.

Shapes: one node ``(T, 3)`` -> ``(T, 4)``; many nodes ``(T, N, 3)`` -> ``(T, N, 4)``.
Output is ``q_world_sensor``, wxyz, world frame ENU (x east, y north, z up).
"""

from __future__ import annotations

import importlib

import numpy as np

from fusion.orientation.contract import OrientationMethod

__all__ = [
    "METHODS",
    "OFFLINE_METHODS",
    "BATCH_METHODS",
    "streaming_method",
    "estimate_orientation",
    "OrientationFilter",
    "method_module",
    "OrientationMethod",
    "time_steps",
    "check_imu_arrays",
]

#: method name -> module implementing :class:`~fusion.orientation.contract.OrientationMethod`
METHODS: dict[str, str] = {
    "imucap": "fusion.orientation.imucap_filter",
    "paper": "fusion.orientation.paper_kalman",
    "cf": "fusion.orientation.complementary",
    "gyro": "fusion.orientation.gyro_integration",
}


#: batch-only methods (no streaming update): name -> the method of :data:`METHODS` it smooths
OFFLINE_METHODS: dict[str, str] = {"offline": "imucap"}

#: every method name that batch work takes: :data:`METHODS`, then :data:`OFFLINE_METHODS`
BATCH_METHODS: tuple[str, ...] = (*METHODS, *OFFLINE_METHODS)


def streaming_method(method: str) -> str:
    """The method of :data:`METHODS` that runs ``method`` in a stream (the live pipeline, a
    playback, a saved filter state): ``method`` itself, or the method a batch-only one smooths
    (``offline`` -> ``imucap``). Raises ``ValueError`` for a name not in :data:`BATCH_METHODS`."""
    if method in OFFLINE_METHODS:
        return OFFLINE_METHODS[method]
    if method not in METHODS:
        raise ValueError(f"unknown orientation method {method!r}; choose one of {', '.join(BATCH_METHODS)}")
    return method


def method_module(method: str) -> OrientationMethod:
    """The module of orientation method ``method`` (a key of :data:`METHODS`).

    Raises ``ValueError`` for an unknown name and ``TypeError`` when the module lacks part of
    :class:`~fusion.orientation.contract.OrientationMethod`.
    """
    if method not in METHODS:
        raise ValueError(f"unknown orientation method {method!r}; choose one of {', '.join(METHODS)}")
    mod = importlib.import_module(METHODS[method])
    if not isinstance(mod, OrientationMethod):
        raise TypeError(f"{METHODS[method]} does not provide the OrientationMethod contract")
    return mod


def time_steps(T: int, rate_hz: float | None = None, t=None) -> np.ndarray:
    """Per-sample time steps ``(T,)`` in s from a nominal rate or from timestamps ``t (T,)``.

    ``dt[k] = t[k] - t[k-1]``; the first sample gets the median step. Timestamps must
    increase strictly.
    """
    if t is not None:
        t = np.asarray(t, dtype=float)
        if t.shape != (T,):
            raise ValueError(f"timestamps t must have shape ({T},), got {t.shape}")
        if T == 1:
            if rate_hz is None:
                raise ValueError("one sample needs rate_hz to know its time step")
            return np.array([1.0 / rate_hz])
        d = np.diff(t)
        if not np.all(d > 0) or not np.all(np.isfinite(d)):
            k = int(np.flatnonzero(~(d > 0))[0]) + 1
            raise ValueError(f"timestamps must increase strictly; sample {k} does not")
        first = 1.0 / rate_hz if rate_hz is not None else float(np.median(d))
        return np.concatenate([[first], d])
    if rate_hz is None or not np.isfinite(rate_hz) or rate_hz <= 0:
        raise ValueError(f"rate_hz must be a positive number, got {rate_hz!r}")
    return np.full(T, 1.0 / float(rate_hz))


def _check(name: str, a, T: int | None = None):
    a = np.asarray(a, dtype=float)
    if a.ndim not in (2, 3) or a.shape[-1] != 3:
        raise ValueError(f"{name} must have shape (T, 3) or (T, N, 3), got {a.shape}")
    if T is not None and a.shape[0] != T:
        raise ValueError(f"{name} has {a.shape[0]} samples, gyr has {T}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} contains NaN or infinite values")
    return a


def check_imu_arrays(gyr, acc, mag=None):
    """Validate batch inputs and bring them to ``(T, N, 3)``.

    Returns ``gyr, acc, mag (or None), single`` where ``single`` says the input was one
    node ``(T, 3)``. Raises ``ValueError`` naming the array for wrong shapes or NaN.
    """
    gyr = _check("gyr", gyr)
    T = gyr.shape[0]
    acc = _check("acc", acc, T)
    if acc.shape != gyr.shape:
        raise ValueError(f"acc shape {acc.shape} differs from gyr shape {gyr.shape}")
    if mag is not None:
        mag = _check("mag", mag, T)
        if mag.shape != gyr.shape:
            raise ValueError(f"mag shape {mag.shape} differs from gyr shape {gyr.shape}")
    single = gyr.ndim == 2
    if single:
        gyr, acc = gyr[:, None], acc[:, None]
        mag = None if mag is None else mag[:, None]
    return gyr, acc, mag, single


def estimate_orientation(
    gyr,
    acc,
    mag=None,
    *,
    rate_hz: float | None = None,
    t=None,
    method: str = "imucap",
    params=None,
    offline: bool = False,
) -> np.ndarray:
    """Batch orientation estimate ``q_world_sensor``.

    Parameters
    ----------
    gyr : (T, 3) or (T, N, 3) array
        Angular rate, rad/s, sensor frame.
    acc : same shape as ``gyr``
        Specific force, m/s^2, sensor frame (reads +9.81 upwards at rest).
    mag : same shape as ``gyr``, optional
        Magnetic field, uT, sensor frame. Without it the heading is gyro-only (6D).
    rate_hz : float, optional
        Sample rate, when samples are evenly spaced.
    t : (T,) array, optional
        Timestamps in s, for irregular sampling and gaps (overrides ``rate_hz`` spacing).
    method : str
        One of :data:`BATCH_METHODS` (``offline``: as ``method="imucap", offline=True``).
    params : the method's ``Params``, optional
        For ``offline``, imucap's.
    offline : bool
        The acausal imucap HD estimate (forward-backward smoothing of the bias, inclination,
        heading and magnetic disturbance over the whole recording,
        :mod:`fusion.orientation.offline`); only with ``method="imucap"``.

    Returns
    -------
    (T, 4) or (T, N, 4) array, wxyz, world frame ENU.
    """
    if method in OFFLINE_METHODS:
        method, offline = OFFLINE_METHODS[method], True
    mod = method_module(method)
    gyr, acc, mag, single = check_imu_arrays(gyr, acc, mag)
    T = gyr.shape[0]
    dt = time_steps(T, rate_hz, t)
    dt = np.broadcast_to(dt[:, None], gyr.shape[:2])
    p = mod.Params() if params is None else params
    if offline:
        if method != "imucap":
            raise ValueError(f"offline=True smooths the imucap filter; use method='imucap', not {method!r}")
        from fusion.orientation.offline import smooth_orientation

        q = smooth_orientation(gyr, acc, mag, dt, p).q
    else:
        q = mod.batch(gyr, acc, mag, dt, p)
    return q[:, 0] if single else q


class OrientationFilter:
    """Streaming filter for N nodes: one ``update`` call per time step for all nodes.

    >>> f = OrientationFilter(n_nodes=17, method="imucap")
    >>> q = f.update(gyr, acc, mag, dt)   # (17, 3) inputs -> (17, 4) q_world_sensor
    """

    def __init__(self, n_nodes: int, method: str = "imucap", params=None):
        if n_nodes < 1:
            raise ValueError(f"n_nodes must be at least 1, got {n_nodes}")
        self.method = method
        self._mod = method_module(method)
        self.params = self._mod.Params() if params is None else params
        self.n_nodes = n_nodes
        self.state = self._mod.init_state(n_nodes, self.params)

    def reset(self) -> None:
        self.state = self._mod.init_state(self.n_nodes, self.params)

    def update(self, gyr, acc, mag=None, dt=0.01) -> np.ndarray:
        """Inputs ``(N, 3)``; ``dt`` in s, scalar or ``(N,)``. Returns ``q_world_sensor (N, 4)``."""
        shape = (self.n_nodes, 3)
        gyr = np.asarray(gyr, dtype=float).reshape(shape)
        acc = np.asarray(acc, dtype=float).reshape(shape)
        if mag is not None:
            mag = np.asarray(mag, dtype=float).reshape(shape)
        dt = np.broadcast_to(np.asarray(dt, dtype=float), (self.n_nodes,))
        if not np.all(dt > 0):
            raise ValueError("dt must be positive")
        return self._mod.update(self.state, gyr, acc, mag, dt, self.params)
