"""The sensor signal model of paper eq. 1-4, for an MPU9250-class 9-axis node.

Used two ways: to simulate a node from true motion (the virtual suit), and to derive
filter noise parameters. Pure numpy; randomness only through a ``numpy.random.Generator``
passed in.

Model, per axis, at sample ``t`` (SI units, sensor frame):

- gyroscope (eq. 1):      ``y_g = S_g (omega + b_g) + w_g``
- accelerometer (eq. 2):  ``y_a = S_a (f + b_a) + w_a`` with specific force ``f = a - g``
  (the paper writes ``a + g`` with ``g`` pointing up; at rest the accelerometer reads
  ``+9.81`` on the axis that points up)
- magnetometer (eq. 3):   ``y_m = m + d_m + w_m``
- bias drift (eq. 4):     ``b_t = b_{t-1} + u_t``, a random walk for the gyro, a first-order
  Gauss-Markov process for the accelerometer

followed by the converter: saturation at the full-scale range and quantisation to int16
counts.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fusion.sensor import GRAVITY

__all__ = [
    "SensorParams",
    "SimulatedSignals",
    "simulate_signals",
    "to_counts",
    "from_counts",
    "SensorErrorState",
    "init_error_state",
    "apply_errors",
]


@dataclass(frozen=True)
class SensorParams:
    """Error model of one node. Defaults: MPU9250 datasheet and typical bench values.

    Attributes
    ----------
    gyr_noise_density : float
        White noise of the gyro, rad/s/sqrt(Hz) (datasheet 0.01 deg/s/sqrt(Hz)).
    gyr_bias_init : float
        Standard deviation of the turn-on gyro bias, rad/s (about 1 deg/s).
    gyr_bias_walk : float
        Gyro bias random walk, rad/s/sqrt(s) (eq. 4).
    acc_noise_density : float
        Accelerometer white noise, m/s^2/sqrt(Hz) (datasheet 300 ug/sqrt(Hz)).
    acc_bias_init : float
        Standard deviation of the turn-on accelerometer bias, m/s^2.
    acc_bias_walk : float
        Accelerometer bias Gauss-Markov driving noise, m/s^2/sqrt(s).
    acc_bias_tau : float
        Correlation time of the accelerometer bias, s (eq. 4, first-order Markov).
    mag_noise : float
        Magnetometer white noise, uT per sample (standard deviation).
    scale_error : float
        Standard deviation of the per-axis scale factor error of gyro and accelerometer (unitless).
    gyr_range_dps, acc_range_g : float
        Full-scale ranges; outputs saturate there.
    """

    gyr_noise_density: float = np.deg2rad(0.01)
    gyr_bias_init: float = np.deg2rad(1.0)
    gyr_bias_walk: float = np.deg2rad(0.002)
    acc_noise_density: float = 300e-6 * GRAVITY
    acc_bias_init: float = 0.05
    acc_bias_walk: float = 0.0005
    acc_bias_tau: float = 300.0
    mag_noise: float = 0.3
    scale_error: float = 0.003
    gyr_range_dps: float = 2000.0
    acc_range_g: float = 16.0

    def white_noise_std(self, rate_hz: float) -> tuple[float, float, float]:
        """Per-sample standard deviations (gyro rad/s, accel m/s^2, mag uT) at ``rate_hz``."""
        if rate_hz <= 0:
            raise ValueError(f"rate_hz must be positive, got {rate_hz}")
        s = np.sqrt(rate_hz)
        return self.gyr_noise_density * s, self.acc_noise_density * s, self.mag_noise


@dataclass(frozen=True)
class SimulatedSignals:
    """Measured signals and the hidden truth of the error model, all ``(T, ..., 3)``."""

    gyr: np.ndarray  # rad/s, sensor frame
    acc: np.ndarray  # m/s^2, sensor frame
    mag: np.ndarray  # uT, sensor frame
    gyr_bias: np.ndarray  # rad/s
    acc_bias: np.ndarray  # m/s^2


def _bias_walk(rng, shape, dt, init, walk, tau=None) -> np.ndarray:
    """Eq. 4: random walk (``tau=None``) or first-order Gauss-Markov bias over the time axis 0."""
    T = shape[0]
    b = np.empty(shape)
    b[0] = rng.normal(0.0, init, shape[1:])
    steps = rng.normal(0.0, walk * np.sqrt(dt), shape)
    a = 1.0 if tau is None else np.exp(-dt / tau)
    for t in range(1, T):
        b[t] = a * b[t - 1] + steps[t]
    return b


def simulate_signals(
    gyr_true: np.ndarray,
    acc_true: np.ndarray,
    mag_true: np.ndarray,
    *,
    rate_hz: float,
    params: SensorParams = SensorParams(),
    rng: np.random.Generator,
) -> SimulatedSignals:
    """Apply the error model (paper eq. 1-4) to true signals.

    Parameters
    ----------
    gyr_true : (T, ..., 3) array
        True angular rate, rad/s, sensor frame.
    acc_true : (T, ..., 3) array
        True specific force (acceleration minus gravity), m/s^2, sensor frame.
    mag_true : (T, ..., 3) array
        True magnetic field including disturbances ``d_m``, uT, sensor frame.
    rate_hz : float
        Sample rate.
    rng : numpy.random.Generator
        Source of all randomness.
    """
    gyr_true = np.asarray(gyr_true, dtype=float)
    acc_true = np.asarray(acc_true, dtype=float)
    mag_true = np.asarray(mag_true, dtype=float)
    if not (gyr_true.shape == acc_true.shape == mag_true.shape) or gyr_true.shape[-1] != 3:
        raise ValueError(
            "gyr_true, acc_true and mag_true must share a (T, ..., 3) shape, got "
            f"{gyr_true.shape}, {acc_true.shape}, {mag_true.shape}"
        )
    dt = 1.0 / rate_hz
    shape = gyr_true.shape
    sg, sa, sm = params.white_noise_std(rate_hz)
    b_g = _bias_walk(rng, shape, dt, params.gyr_bias_init, params.gyr_bias_walk)
    b_a = _bias_walk(rng, shape, dt, params.acc_bias_init, params.acc_bias_walk, params.acc_bias_tau)
    scale_g = 1.0 + rng.normal(0.0, params.scale_error, shape[1:])
    scale_a = 1.0 + rng.normal(0.0, params.scale_error, shape[1:])
    gyr = scale_g * (gyr_true + b_g) + rng.normal(0.0, sg, shape)  # eq. 1
    acc = scale_a * (acc_true + b_a) + rng.normal(0.0, sa, shape)  # eq. 2
    mag = mag_true + rng.normal(0.0, sm, shape)  # eq. 3
    g_max = np.deg2rad(params.gyr_range_dps)
    a_max = params.acc_range_g * GRAVITY
    return SimulatedSignals(
        gyr=np.clip(gyr, -g_max, g_max),
        acc=np.clip(acc, -a_max, a_max),
        mag=mag,
        gyr_bias=b_g,
        acc_bias=b_a,
    )


def to_counts(x: np.ndarray, lsb: float) -> np.ndarray:
    """Quantise SI values to int16 counts (round to nearest, saturate at the int16 limits)."""
    c = np.rint(np.asarray(x, dtype=float) / lsb)
    return np.clip(c, -32768, 32767).astype(np.int16)


def from_counts(counts: np.ndarray, lsb: float) -> np.ndarray:
    """int16 counts back to SI values."""
    return np.asarray(counts, dtype=float) * lsb


# ---- streaming error model (the virtual suit generates signals chunk by chunk) -------------


@dataclass
class SensorErrorState:
    """Hidden error state of N nodes, carried from one chunk to the next (all ``(N, 3)``).

    ``gyr_bias`` rad/s and ``acc_bias`` m/s^2 evolve (eq. 4); ``gyr_scale`` / ``acc_scale``
    (unitless, about 1) and ``mag_offset`` (uT, hard iron) are fixed per node.
    """

    gyr_bias: np.ndarray
    acc_bias: np.ndarray
    gyr_scale: np.ndarray
    acc_scale: np.ndarray
    mag_offset: np.ndarray


def init_error_state(
    n_nodes: int, params: SensorParams, rng: np.random.Generator, mag_offset_std_ut: float = 0.0
) -> SensorErrorState:
    """Turn-on biases and scale factors of ``n_nodes`` nodes (and an optional hard-iron offset)."""
    shape = (n_nodes, 3)
    return SensorErrorState(
        gyr_bias=rng.normal(0.0, params.gyr_bias_init, shape),
        acc_bias=rng.normal(0.0, params.acc_bias_init, shape),
        gyr_scale=1.0 + rng.normal(0.0, params.scale_error, shape),
        acc_scale=1.0 + rng.normal(0.0, params.scale_error, shape),
        mag_offset=rng.normal(0.0, mag_offset_std_ut, shape) if mag_offset_std_ut else np.zeros(shape),
    )


def apply_errors(
    gyr_true: np.ndarray,
    acc_true: np.ndarray,
    mag_true: np.ndarray,
    state: SensorErrorState,
    *,
    rate_hz: float,
    params: SensorParams = SensorParams(),
    rng: np.random.Generator,
) -> SimulatedSignals:
    """Paper eq. 1-4 on one chunk ``(T, N, 3)`` of true signals, continuing ``state`` (updated in
    place to the end of the chunk). Vectorised over time: the gyro bias random walk is a
    cumulative sum, the accelerometer's Gauss-Markov bias a first-order recursive filter.
    Outputs saturate at the full-scale ranges; quantise with :func:`to_counts`."""
    gyr_true = np.asarray(gyr_true, dtype=float)
    acc_true = np.asarray(acc_true, dtype=float)
    mag_true = np.asarray(mag_true, dtype=float)
    if (
        not (gyr_true.shape == acc_true.shape == mag_true.shape)
        or gyr_true.ndim != 3
        or gyr_true.shape[-1] != 3
    ):
        raise ValueError(
            f"true signals must share a (T, N, 3) shape, got {gyr_true.shape}, {acc_true.shape}, {mag_true.shape}"
        )
    if gyr_true.shape[1:] != state.gyr_bias.shape:
        raise ValueError(f"state is for {state.gyr_bias.shape[0]} nodes, signals have {gyr_true.shape[1]}")
    from scipy.signal import lfilter

    dt = 1.0 / rate_hz
    shape = gyr_true.shape
    sg, sa, sm = params.white_noise_std(rate_hz)
    b_g = state.gyr_bias + np.cumsum(
        rng.normal(0.0, params.gyr_bias_walk * np.sqrt(dt), shape), axis=0
    )  # eq. 4
    a = np.exp(-dt / params.acc_bias_tau)
    u = rng.normal(0.0, params.acc_bias_walk * np.sqrt(dt), shape)
    b_a, _ = lfilter([1.0], [1.0, -a], u, axis=0, zi=(a * state.acc_bias)[None])  # eq. 4, Gauss-Markov
    state.gyr_bias = b_g[-1].copy()
    state.acc_bias = b_a[-1].copy()
    gyr = state.gyr_scale * (gyr_true + b_g) + rng.normal(0.0, sg, shape)  # eq. 1
    acc = state.acc_scale * (acc_true + b_a) + rng.normal(0.0, sa, shape)  # eq. 2
    mag = mag_true + state.mag_offset + rng.normal(0.0, sm, shape)  # eq. 3
    g_max = np.deg2rad(params.gyr_range_dps)
    a_max = params.acc_range_g * GRAVITY
    return SimulatedSignals(np.clip(gyr, -g_max, g_max), np.clip(acc, -a_max, a_max), mag, b_g, b_a)
