"""imucap HD: the acausal (offline) orientation estimate of a whole recording.

A smoother around the causal imucap filter (:mod:`fusion.orientation.imucap_filter`), with the
same ``Params`` and no parameter of its own:

1. **two passes**: the causal filter runs forward, and backward in time (the samples reversed,
   the gyro negated, the same accelerometer and magnetometer). Each pass records, per sample,
   its gyro-bias estimate, the bias covariance and its magnetic disturbance flag (the backward
   pass sees the bias negated);
2. **bias jumps**: the filter models the bias as a slow random walk (0.1 deg/s per
   ``bias_forgetting_time``); a bias step (a knock, a temperature jump) is a random-walk jump
   that model does not expect, and neither pass follows it (the forward pass stays on the old
   bias after the step, the backward pass on the new one before it). Where the two passes
   disagree beyond their covariances (``d = b_f - b_b``, ``d^T (P_f + P_b)^-1 d`` over the
   chi-square 99.9 % quantile for 3 degrees of freedom, :data:`JUMP_CHI2`), the sample of
   largest disagreement is taken as a jump: both passes run again with the bias covariance
   grown there by the jump's variance (per axis, the prior ``bias_sigma_init^2`` plus the
   square of the disagreement, so that the step the passes see is within one standard
   deviation), and the test repeats on the new passes (:func:`bias_jumps`, at most
   :data:`MAX_JUMP_ROUNDS` jumps per node). A recording without a jump runs the two passes
   once;
3. **smoothed bias**: the two estimates are combined with their information matrices (the
   two-filter smoother of the random walk, with its jumps): ``I = I_f + (I_b - I_0)``,
   ``b = I^-1 (I_f b_f + (I_b - I_0) b_b)``, where ``I_0`` is the prior information both passes
   start from (``bias_sigma_init``), counted once (``I_b - I_0`` is clipped to positive
   semi-definite, as forgetting can take the backward pass below its prior). Exact property: at
   the last sample the backward pass has only its prior, so the smoothed bias *equals* the
   forward pass's bias there (not symmetric: the prior is taken out of the backward pass only);
   without a jump the forward pass is the causal filter itself;
4. **re-integration**: the gyro minus the smoothed bias is integrated into the quasi-inertial
   frame I (exact exponential map; no rotation across a gap, the mean of both ends' rates
   across a hole, as the causal filter does);
5. **inclination**: the accelerometer rotated into frame I is averaged with a two-sided
   exponential kernel ``exp(-|t - t_k| / tau_acc)`` (zero phase: no lag); linear
   accelerations of bounded motion average out, the mean is gravity, and the correction turns
   it onto world z;
6. **heading**: the magnetometer's horizontal direction in the resulting 6D frame gives a
   heading offset per sample; its unit vector is averaged with the kernel
   ``exp(-|t - t_k| / tau_mag)``, weighting only samples that *both* passes found undisturbed
   (a disturbed stretch takes the heading from its undisturbed surroundings, bridged by the
   gyro). Without magnetometer the heading follows the gyro (6D).

7. **heading of the forward pass** (9D only): the result keeps its inclination and takes the
   forward pass's heading (the rotation about world z between the two: a swing-twist split).
   Measured on the 15 BROAD trials of ``../shared/data`` (a structural choice made there, no
   parameter): the two-sided magnetometer heading of step 6 was worse than the causal one
   (2.16 against 1.76 deg mean heading RMSE; the backward pass starts cold at the recording's
   end, and its disturbance flags miss what the forward pass learned), while the smoothed
   inclination is better (0.60 against 0.73 deg). Together: 1.88 deg mean total against
   offline VQF's 2.37 and the causal filter's 1.94 (no bias jump is found on those trials).

Gaps (a time step over ``gap_time``) split the recording into segments that are smoothed
separately. The causal filter's time constants keep their physical meaning: a symmetric kernel
cancels the drift of a residual bias to first order, where the causal low-passes lag behind it.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from fusion.math import quaternion as qt
from fusion.math.kernel_io import prepare
from fusion.math.qscalar import qexp_step, qmul, qrot
from fusion.orientation.imucap_kernel import step
from fusion.orientation.imucap_params import DEG, Params
from fusion.orientation.imucap_state import S_BIAS, S_BIASP, S_FLAGS_MAGDIST, STATE_SIZE, WORK_SIZE
from fusion.orientation.samples import node_sample

__all__ = [
    "OfflineResult",
    "smooth_orientation",
    "smooth_bias",
    "passes",
    "disagreement",
    "bias_jumps",
    "with_heading_of",
    "JUMP_CHI2",
    "MAX_JUMP_ROUNDS",
]

#: the disagreement of the two passes (chi-square, 3 degrees of freedom) above which the bias
#: jumped: the 99.9 % quantile (scipy.stats.chi2.ppf(0.999, 3)), a false alarm at one test in 1000
JUMP_CHI2 = 16.266
#: at most this many jumps per node (each round runs both passes again: a bound on the cost)
MAX_JUMP_ROUNDS = 4


class OfflineResult:
    """What the offline estimate found, all ``(T, N, ...)``.

    Attributes
    ----------
    q : (T, N, 4) array
        Smoothed ``q_world_sensor``, wxyz, world ENU.
    bias : (T, N, 3) array
        Smoothed gyro bias, rad/s, sensor frame.
    bias_forward, bias_backward : (T, N, 3) arrays
        The two passes' bias estimates that were combined, rad/s (the backward one already
        negated back), with the jumps allowed for.
    mag_undisturbed : (T, N) bool array
        Samples both passes found magnetically undisturbed (all false without magnetometer).
    q_forward : (T, N, 4) array
        The forward pass's estimate (with the jumps allowed for).
    bias_jumps : (T, N) bool array
        Samples where the gyro bias was found to jump (:func:`bias_jumps`; the jump lies
        between the sample before and this one).
    q_causal, bias_causal : (T, N, 4) and (T, N, 3) arrays
        The causal filter's estimate and bias (the first forward pass; the same as
        ``q_forward``, ``bias_forward`` where no node has a jump).
    """

    def __init__(self, q, bias, forward, bias_backward, mag_undisturbed, bias_jumps, causal):
        self.q = q
        self.bias = bias
        self.q_forward, self.bias_forward = forward
        self.bias_backward = bias_backward
        self.mag_undisturbed = mag_undisturbed
        self.bias_jumps = bias_jumps
        self.q_causal, self.bias_causal = causal


@njit(cache=True, error_model="numpy")
def _record(p, gyr, acc, mag, has_mag, dt, jump, out, bias, cov, dist):
    """The causal filter over ``(T, N)`` samples from fresh states, recording each sample's
    bias ``(T, N, 3)``, bias covariance ``(T, N, 9)`` and disturbance flag ``(T, N)``.

    ``jump (T, N, 3)``: before the step into sample ``t`` the bias covariance's diagonal grows by
    ``jump[t, n]`` (rad/s)^2 (a random-walk jump of the bias; zero: none)."""
    T, N = gyr.shape[0], gyr.shape[1]
    rows = np.zeros((N, STATE_SIZE))
    work = np.empty(WORK_SIZE)
    for t in range(T):
        for n in range(N):
            gx, gy, gz, ax, ay, az, mx, my, mz = node_sample(gyr, acc, mag, has_mag, t, n)
            s = rows[n]
            if t > 0:
                for i in range(3):
                    s[S_BIASP + 4 * i] += jump[t, n, i]
            step(s, p, gx, gy, gz, ax, ay, az, mx, my, mz, has_mag, dt[t, n], out[t, n], work)
            for i in range(3):
                bias[t, n, i] = s[S_BIAS + i]
            for i in range(9):
                cov[t, n, i] = s[S_BIASP + i]
            dist[t, n] = s[S_FLAGS_MAGDIST]


def _run_pass(p, g, a, m, has_mag, d, jump):
    T, N = g.shape[:2]
    out = np.empty((T, N, 4))
    bias = np.empty((T, N, 3))
    cov = np.empty((T, N, 9))
    dist = np.empty((T, N))
    _record(p, g, a, m, has_mag, d, np.ascontiguousarray(jump), out, bias, cov, dist)
    return out, bias, cov.reshape(T, N, 3, 3), dist > 0.5


def passes(gyr, acc, mag, dt, params: Params = Params(), jump_var=None):
    """The forward and the backward pass of the causal filter.

    Inputs ``(T, N, 3)`` (``mag`` may be None) and ``dt (T, N)`` s as for
    :func:`fusion.orientation.imucap_filter.batch`. The backward pass runs on the reversed
    samples with the gyro negated; each reversed step is a forward step undone: the step into
    reversed sample ``j`` (forward sample ``T-1-j``) is forward step ``T-j``, with its time step
    and its (negated) rate, so that the gyro stays aligned with the other sensors.

    ``jump_var (T, N, 3)`` (rad/s)^2, optional: the variance per axis of a jump of the bias
    between sample ``k-1`` and ``k`` (zero: no jump; ``jump_var[0]`` is not used); both passes
    add it to their bias covariance's diagonal as they cross that step (the forward pass before
    sample ``k``, the backward pass before sample ``k-1``).

    Returns ``(q_f, b_f, P_f, dist_f), (b_b, P_b, dist_b)``: quaternions ``(T, N, 4)``, biases
    ``(T, N, 3)`` rad/s, covariances ``(T, N, 3, 3)`` (rad/s)^2, disturbance flags ``(T, N)``;
    the backward results put back in forward time order and its bias negated back.
    """
    g, a, m, has_mag, d = prepare(gyr, acc, mag, dt)
    jump = np.zeros(d.shape + (3,)) if jump_var is None else np.asarray(jump_var, dtype=float)
    if jump.shape != d.shape + (3,):
        raise ValueError(f"jump_var must have shape {d.shape + (3,)} (T, N, 3), got {jump.shape}")
    if not np.all(np.isfinite(jump) & (jump >= 0.0)):
        raise ValueError("jump_var must hold finite variances >= 0")
    pa = params.as_array()
    fwd = _run_pass(pa, g, a, m, has_mag, d, jump)
    d_rev = np.ascontiguousarray(np.concatenate([d[:1], d[:0:-1]]))
    # the step into reversed sample j is forward step T - j, turned by that step's rate
    g_rev = np.ascontiguousarray(-np.concatenate([g[-1:], g[:0:-1]]))
    a_rev = np.ascontiguousarray(a[::-1])
    m_rev = np.ascontiguousarray(m[::-1]) if has_mag else m
    # and crosses the jump of forward step T - j
    jump_rev = np.concatenate([np.zeros_like(jump[:1]), jump[:0:-1]])
    _, b_b, P_b, dist_b = _run_pass(pa, g_rev, a_rev, m_rev, has_mag, d_rev, jump_rev)
    return fwd, (-b_b[::-1], P_b[::-1], dist_b[::-1])


def disagreement(b_f, P_f, b_b, P_b) -> np.ndarray:
    """How far the two passes' biases ``(..., 3)`` lie apart for their covariances
    ``(..., 3, 3)``: ``d^T (P_f + P_b)^-1 d`` with ``d = b_f - b_b``, shape ``(...)``.

    Where the bias follows the filter's random walk, the two passes estimate it from disjoint
    data and ``d`` is zero-mean with covariance ``P_f + P_b`` (the backward prior makes that a
    little larger than needed): chi-square with 3 degrees of freedom."""
    d = b_f - b_b
    return np.einsum("...i,...i->...", d, np.linalg.solve(P_f + P_b, d[..., None])[..., 0])


def bias_jumps(gyr, acc, mag, dt, params: Params = Params()):
    """Where the gyro bias jumped, and the two passes that allow for those jumps.

    A bias step is a random-walk jump that the filter's slow random walk
    (``bias_forgetting_time``) does not expect: the forward pass is still on the old bias past
    the step, the backward pass on the new one before it, and :func:`disagreement` peaks at the
    step. Each round takes, per node, the sample of largest disagreement above
    :data:`JUMP_CHI2` as a jump, with the variance per axis ``bias_sigma_init^2 + d_i^2`` (the
    prior's, plus the step the passes disagree by, so that it lies within one standard
    deviation), and runs both passes again on those nodes, until no node finds a new one (at
    most :data:`MAX_JUMP_ROUNDS` rounds). Samples already taken as jumps are not tested again.

    Inputs as for :func:`passes`. Returns ``jumps, (forward, backward), causal``: ``jumps (T, N)``
    bool, the last passes' results as :func:`passes` returns them, and ``causal = (q, bias)``,
    the first forward pass (the causal filter).
    """
    g, a, m, has_mag, d = prepare(gyr, acc, mag, dt)
    m_in = m if has_mag else None
    jump_var = np.zeros(d.shape + (3,))
    jumps = np.zeros(d.shape, dtype=bool)
    (q_f, b_f, P_f, dist_f), (b_b, P_b, dist_b) = passes(g, a, m_in, d, params)
    causal = (q_f.copy(), b_f.copy())
    var0 = (params.bias_sigma_init * DEG) ** 2
    for _ in range(MAX_JUMP_ROUNDS):
        D = disagreement(b_f, P_f, b_b, P_b)
        D[jumps] = 0.0
        D[0] = 0.0  # no step before the first sample
        k = np.argmax(D, axis=0)
        nodes = np.flatnonzero(D[k, np.arange(D.shape[1])] > JUMP_CHI2)
        if nodes.size == 0:
            break
        k = k[nodes]
        jumps[k, nodes] = True
        jump_var[k, nodes] = var0 + (b_f[k, nodes] - b_b[k, nodes]) ** 2
        sub = (g[:, nodes], a[:, nodes], m[:, nodes] if has_mag else None, d[:, nodes])
        fwd, bwd = passes(*sub, params, jump_var[:, nodes])
        for full, part in zip((q_f, b_f, P_f, dist_f, b_b, P_b, dist_b), fwd + bwd):
            full[:, nodes] = part
    return jumps, ((q_f, b_f, P_f, dist_f), (b_b, P_b, dist_b)), causal


def smooth_bias(b_f, P_f, b_b, P_b, sigma_init_rad: float) -> np.ndarray:
    """Two-filter combination of forward and backward bias estimates ``(..., 3)`` with
    covariances ``(..., 3, 3)``; the shared prior (``sigma_init_rad`` rad/s per axis) counted
    once. Returns the smoothed bias ``(..., 3)``, rad/s."""
    I_f = np.linalg.inv(P_f)
    I_b = np.linalg.inv(P_b)
    I_b = 0.5 * (I_b + np.swapaxes(I_b, -1, -2)) - np.eye(3) / sigma_init_rad**2
    # clip to positive semi-definite; eigenvalues within rounding of 0 count as 0
    w, V = np.linalg.eigh(I_b)
    tol = 1e-9 / sigma_init_rad**2
    w = np.where(w > tol, w, 0.0)
    I_b = (V * w[..., None, :]) @ np.swapaxes(V, -1, -2)
    rhs = (I_f @ b_f[..., None] + I_b @ b_b[..., None])[..., 0]
    return np.linalg.solve(I_f + I_b, rhs[..., None])[..., 0]


@njit(cache=True, error_model="numpy")
def _integrate(gyr, bias, dt, gap_time, out):
    """Strapdown of ``gyr - bias`` (T, N, 3) into ``out (T, N, 4)`` (q_I_sensor, identity at the
    first sample); no rotation across a gap, the mean of both ends' rates across a hole."""
    T, N = gyr.shape[0], gyr.shape[1]
    for n in range(N):
        q0, q1, q2, q3 = 1.0, 0.0, 0.0, 0.0
        nom = 0.0
        for t in range(T):
            h = dt[t, n]
            if t > 0 and h <= gap_time:
                wx = gyr[t, n, 0] - bias[t, n, 0]
                wy = gyr[t, n, 1] - bias[t, n, 1]
                wz = gyr[t, n, 2] - bias[t, n, 2]
                if nom > 0.0 and h > 2.5 * nom:
                    wx = 0.5 * (wx + gyr[t - 1, n, 0] - bias[t - 1, n, 0])
                    wy = 0.5 * (wy + gyr[t - 1, n, 1] - bias[t - 1, n, 1])
                    wz = 0.5 * (wz + gyr[t - 1, n, 2] - bias[t - 1, n, 2])
                else:
                    nom = h if nom <= 0.0 else nom + 0.05 * (h - nom)
                q0, q1, q2, q3 = qexp_step(q0, q1, q2, q3, wx, wy, wz, h)
            elif nom <= 0.0:
                nom = h
            out[t, n, 0] = q0
            out[t, n, 1] = q1
            out[t, n, 2] = q2
            out[t, n, 3] = q3


@njit(cache=True, error_model="numpy")
def two_sided_mean(x, w, dt, tau, gap_time):
    """Weighted mean with the kernel ``exp(-|t - t_k| / tau)`` within each gap-free segment.

    ``x (T, N, D)`` values, ``w (T, N)`` weights >= 0, ``dt (T, N)`` s, ``tau`` s. Returns
    ``(mean (T, N, D), weight (T, N))``: the kernel-weighted mean and the sum of kernel
    weights (0 where a segment has no weight at all; the mean is then 0).
    """
    T, N, D = x.shape
    fx = np.zeros((T, N, D))
    fw = np.zeros((T, N))
    for n in range(N):
        for t in range(T):
            keep = t > 0 and dt[t, n] <= gap_time
            k = math.exp(-dt[t, n] / tau) if keep else 0.0
            fw[t, n] = w[t, n] + (k * fw[t - 1, n] if keep else 0.0)
            for i in range(D):
                fx[t, n, i] = w[t, n] * x[t, n, i] + (k * fx[t - 1, n, i] if keep else 0.0)
    mean = np.zeros((T, N, D))
    wsum = np.zeros((T, N))
    bx = np.zeros(D)
    for n in range(N):
        bw = 0.0
        for i in range(D):
            bx[i] = 0.0
        for t in range(T - 1, -1, -1):
            keep = t < T - 1 and dt[t + 1, n] <= gap_time
            k = math.exp(-dt[t + 1, n] / tau) if keep else 0.0
            bw = k * bw if keep else 0.0
            for i in range(D):
                bx[i] = k * bx[i] if keep else 0.0
            # forward sum (to t, inclusive) + backward sum (after t)
            ws = fw[t, n] + bw
            wsum[t, n] = ws
            for i in range(D):
                mean[t, n, i] = (fx[t, n, i] + bx[i]) / ws if ws > 0.0 else 0.0
            bw += w[t, n]
            for i in range(D):
                bx[i] += w[t, n] * x[t, n, i]
    return mean, wsum


@njit(cache=True, error_model="numpy")
def _compose(q_gyr, g_I, acc, mag, has_mag, w_mag, dt, tau_mag, gap_time, out):
    """Inclination from the smoothed gravity ``g_I (T, N, 3)`` in frame I, then the heading from
    the two-sided mean of the magnetometer's heading offset; ``out (T, N, 4)``."""
    T, N = q_gyr.shape[0], q_gyr.shape[1]
    q6 = np.empty((T, N, 4))
    for t in range(T):
        for n in range(N):
            gx, gy, gz = g_I[t, n, 0], g_I[t, n, 1], g_I[t, n, 2]
            gn = math.sqrt(gx * gx + gy * gy + gz * gz)
            c0, c1, c2 = 1.0, 0.0, 0.0
            if gn > 0.0:
                ex, ey, ez = gx / gn, gy / gn, gz / gn
                qw = math.sqrt(max(0.0, (ez + 1.0) * 0.5))
                if qw > 1e-6:
                    c0, c1, c2 = qw, 0.5 * ey / qw, -0.5 * ex / qw
                else:
                    c0, c1, c2 = 0.0, 1.0, 0.0
            r = qmul(c0, c1, c2, 0.0, q_gyr[t, n, 0], q_gyr[t, n, 1], q_gyr[t, n, 2], q_gyr[t, n, 3])
            rn = math.sqrt(r[0] * r[0] + r[1] * r[1] + r[2] * r[2] + r[3] * r[3])
            for i in range(4):
                q6[t, n, i] = r[i] / rn
    head = np.zeros((T, N, 2))
    w = np.zeros((T, N))
    if has_mag:
        for t in range(T):
            for n in range(N):
                m = qrot(
                    q6[t, n, 0],
                    q6[t, n, 1],
                    q6[t, n, 2],
                    q6[t, n, 3],
                    mag[t, n, 0],
                    mag[t, n, 1],
                    mag[t, n, 2],
                )
                h = math.sqrt(m[0] * m[0] + m[1] * m[1])
                if h > 0.0:
                    head[t, n, 0] = m[1] / h  # cos(delta): ENU north is +y
                    head[t, n, 1] = m[0] / h  # sin(delta)
                    w[t, n] = w_mag[t, n]
    mean, ws = two_sided_mean(head, w, dt, tau_mag, gap_time)
    if has_mag:
        # a segment without any undisturbed sample: all its samples count alike
        w_all = np.zeros((T, N))
        for t in range(T):
            for n in range(N):
                if head[t, n, 0] != 0.0 or head[t, n, 1] != 0.0:
                    w_all[t, n] = 1.0
        mean_all, _ = two_sided_mean(head, w_all, dt, tau_mag, gap_time)
    for t in range(T):
        for n in range(N):
            c, s_ = 1.0, 0.0
            if has_mag:
                if ws[t, n] > 1e-12:
                    c, s_ = mean[t, n, 0], mean[t, n, 1]
                else:
                    c, s_ = mean_all[t, n, 0], mean_all[t, n, 1]
                hn = math.sqrt(c * c + s_ * s_)
                if hn > 0.0:
                    c, s_ = c / hn, s_ / hn
                else:
                    c, s_ = 1.0, 0.0
            # Rz(delta) as a quaternion from cos/sin of delta (half-angle formulas)
            hw = math.sqrt(max(0.0, 0.5 * (1.0 + c)))
            hz = math.sqrt(max(0.0, 0.5 * (1.0 - c)))
            if s_ < 0.0:
                hz = -hz
            r = qmul(hw, 0.0, 0.0, hz, q6[t, n, 0], q6[t, n, 1], q6[t, n, 2], q6[t, n, 3])
            sign = 1.0 if r[0] >= 0.0 else -1.0
            for i in range(4):
                out[t, n, i] = sign * r[i]


def smooth_orientation(gyr, acc, mag, dt, params: Params = Params()) -> OfflineResult:
    """The offline ("HD") orientation estimate of whole recordings (module docstring).

    Parameters
    ----------
    gyr, acc : (T, N, 3) arrays
        Angular rate rad/s and specific force m/s^2, sensor frame, finite.
    mag : (T, N, 3) array or None
        Magnetic field, uT; None for 6D (heading from the gyro).
    dt : (T, N) array
        Time steps, s (as :func:`fusion.orientation.time_steps` gives them).
    params : imucap ``Params``
        The causal filter's parameters; its ``tau_acc``, ``tau_mag`` and ``gap_time`` also set
        the smoother's kernels.

    Returns
    -------
    :class:`OfflineResult`
    """
    jumps, ((q_f, b_f, P_f, dist_f), (b_b, P_b, dist_b)), causal = bias_jumps(gyr, acc, mag, dt, params)
    bias = smooth_bias(b_f, P_f, b_b, P_b, params.bias_sigma_init * DEG)
    g, a, m, has_mag, d = prepare(gyr, acc, mag, dt)
    q_gyr = np.empty(g.shape[:-1] + (4,))
    _integrate(g, np.ascontiguousarray(bias), d, params.gap_time, q_gyr)
    # the accelerometer in frame I
    w, v = q_gyr[..., :1], q_gyr[..., 1:]
    t_ = 2.0 * np.cross(v, a)
    a_I = a + w * t_ + np.cross(v, t_)
    w_acc = (np.linalg.norm(a, axis=-1) > 0.0).astype(float)
    g_I, _ = two_sided_mean(np.ascontiguousarray(a_I), w_acc, d, params.tau_acc, params.gap_time)
    undist = ~dist_f & ~dist_b & has_mag
    if not params.mag_dist_rejection:
        undist = np.full(undist.shape, has_mag)
    out = np.empty_like(q_gyr)
    _compose(q_gyr, g_I, a, m, has_mag, undist.astype(float), d, params.tau_mag, params.gap_time, out)
    if mag is not None:
        out = with_heading_of(out, q_f)
    return OfflineResult(out, bias, (q_f, b_f), b_b, undist, jumps, causal)


def with_heading_of(q_world_sensor: np.ndarray, q_heading_from: np.ndarray) -> np.ndarray:
    """``q_world_sensor (..., 4)`` turned about world z so that its heading is that of
    ``q_heading_from (..., 4)``; its inclination is unchanged. The turn is the twist about z of
    ``q_heading_from * conj(q_world_sensor)`` (swing-twist decomposition), wxyz."""
    d = qt.mul(q_heading_from, qt.conj(q_world_sensor))
    half = np.arctan2(d[..., 3], d[..., 0])
    z = np.zeros_like(half)
    turn = np.stack([np.cos(half), z, z, np.sin(half)], axis=-1)
    return qt.mul(turn, q_world_sensor)
