"""The compiled per-sample step of the imucap orientation filter and the loops that drive it.

The step (:func:`step`) runs the stages of :mod:`fusion.orientation.imucap_filter` in order:
time step and gaps, rest detection, strapdown integration (paper eq. 5-6), inclination from
the accelerometer low-passed in the quasi-inertial frame, the gyro-bias Kalman filter
(:mod:`fusion.orientation.imucap_bias`), and the magnetometer's heading with disturbance
rejection (:mod:`fusion.orientation.imucap_heading`; VQF, Laidig & Seel 2023). Every stage is
scalar code on one node's state row (:mod:`fusion.orientation.imucap_state`), inlined into
the step.

The step is a chain of dependent divisions, square roots and library calls (``sincos``,
``asin``, ``atan2``) more than a load of arithmetic: the batch loops step two nodes at a time
(:func:`step_pair`), their stages in turn, so that the CPU overlaps the two independent
chains; the field's measurement comes before the bias filter (which does not change the
attitude it needs), so that its library calls overlap the filter's arithmetic.
"""

from __future__ import annotations

import math

import numpy as np
from numba import get_num_threads, njit, prange

from fusion.math.lowpass import butter2_coeffs, first_order_gain
from fusion.math.qscalar import qexp_step, qmul, qrot
from fusion.orientation.imucap_bias import bias_update
from fusion.orientation.imucap_heading import mag_measure, mag_update
from fusion.orientation.imucap_params import (
    DEG,
    P_BIAS_CLIP,
    P_BIAS_SIGMA_INIT,
    P_GAP_TIME,
    P_MAG_CUR_TAU,
    P_MAG_REF_TAU,
    P_MAG_REJ,
    P_MOTION_BIAS,
    P_REST_BIAS,
    P_REST_MIN_T,
    P_REST_TAU,
    P_REST_TH_ACC,
    P_REST_TH_GYR,
    P_TAU_ACC,
    P_TAU_MAG,
)
from fusion.orientation.imucap_state import (
    S_ACC_LP,
    S_ACC_LP_N,
    S_ACC_LP_ST,
    S_ACC_LP_T,
    S_BIAS,
    S_BIASP,
    S_BLP,
    S_BLP_ST,
    S_C_ACC,
    S_C_REST,
    S_DT_NOM,
    S_FLAGS_MAGDIST,
    S_FLAGS_REST,
    S_K_ACC1,
    S_K_CUR,
    S_K_MAG,
    S_K_REF,
    S_KMAG_INIT,
    S_LAST_DT,
    S_LAST_GYR,
    S_MAG_CORR_LP,
    S_MAG_CORR_RATE,
    S_MAG_DIST,
    S_MAG_VALID,
    S_MLP_N,
    S_MLP_T,
    S_QACC,
    S_QGYR,
    S_RACC,
    S_RACC_N,
    S_RACC_ST,
    S_RACC_T,
    S_REST,
    S_REST_T,
    S_RGYR,
    S_RGYR_N,
    S_RGYR_ST,
    S_RGYR_T,
    S_RLP,
    S_RLP_ST,
    S_STARTED,
    WORK_SIZE,
    lp3,
    output,
    q_6d,
    reset_row,
    retime_lp,
)
from fusion.orientation.samples import node_sample

__all__ = ["step", "step_pair", "kernel", "kernel_parallel"]

_INLINE = dict(cache=True, error_model="numpy", inline="always")


@njit(**_INLINE)
def _start(s, p):
    """The first sample of a node: a fresh row, the bias covariance at its initial value."""
    reset_row(s)
    s[S_STARTED] = 1.0
    s[S_KMAG_INIT] = 1.0
    p0 = (p[P_BIAS_SIGMA_INIT] * DEG) ** 2
    s[S_BIASP] = p0
    s[S_BIASP + 4] = p0
    s[S_BIASP + 8] = p0
    s[S_LAST_DT] = -1.0


@njit(**_INLINE)
def _track_sample_time(s, p, dt):
    """Follow the usual sample time ``s[S_DT_NOM]``; returns whether ``dt`` spans a hole: two or
    more lost samples (over 2.5 usual sample times, not over ``gap_time``)."""
    nom = s[S_DT_NOM]
    hole = nom > 0.0 and dt > 2.5 * nom and dt <= p[P_GAP_TIME]
    if nom <= 0.0:
        s[S_DT_NOM] = dt
    elif not hole:
        s[S_DT_NOM] = nom + 0.05 * (dt - nom)
    return hole


@njit(**_INLINE)
def _finite_inputs(s, gx, gy, gz, ax, ay, az, mx, my, mz, has_mag):
    """A non-finite gyro sample is replaced by the last good one (kept in the row), a non-finite
    accelerometer sample reads zero (missing), a non-finite field sample counts as no
    magnetometer; returns ``gx, gy, gz, ax, ay, az, has_mag``."""
    if math.isfinite(gx) and math.isfinite(gy) and math.isfinite(gz):
        s[S_LAST_GYR] = gx
        s[S_LAST_GYR + 1] = gy
        s[S_LAST_GYR + 2] = gz
    else:
        gx, gy, gz = s[S_LAST_GYR], s[S_LAST_GYR + 1], s[S_LAST_GYR + 2]
    if not (math.isfinite(ax) and math.isfinite(ay) and math.isfinite(az)):
        ax = ay = az = 0.0
    if has_mag and not (math.isfinite(mx) and math.isfinite(my) and math.isfinite(mz)):
        has_mag = False
    return gx, gy, gz, ax, ay, az, has_mag


@njit(**_INLINE)
def _restart_filters(s):
    """After a gap: restart the low-pass filters and the fast heading start-up."""
    s[S_ACC_LP_N] = 0.0
    s[S_RGYR_N] = 0.0
    s[S_RACC_N] = 0.0
    s[S_MLP_N] = 0.0
    s[S_ACC_LP_T] = 0.0
    s[S_RGYR_T] = 0.0
    s[S_RACC_T] = 0.0
    s[S_MLP_T] = 0.0
    for i in range(3):
        s[S_ACC_LP + i] = 0.0
        s[S_RGYR + i] = 0.0
        s[S_RACC + i] = 0.0
        s[S_BLP + i] = 0.0
    for i in range(9):
        s[S_RLP + i] = 0.0
    s[S_MAG_CORR_LP] = 0.0
    s[S_REST_T] = 0.0
    s[S_REST] = 0.0
    s[S_KMAG_INIT] = 1.0


@njit(**_INLINE)
def _follow_time_step(s, p, dt):
    """Filter coefficients and gains for the time step ``dt``, and the running low-passes
    carried over to it (:func:`fusion.math.lowpass.butter2_retime`).

    Jitter below 0.01 % (timestamps differ in their last bits) keeps the previous coefficients,
    which then err by less than that in their time constants.
    """
    if abs(dt - s[S_LAST_DT]) > 1e-4 * dt:
        last_dt = s[S_LAST_DT]
        acc_old = (s[S_C_ACC], s[S_C_ACC + 3], s[S_C_ACC + 4])
        rest_old = (s[S_C_REST], s[S_C_REST + 3], s[S_C_REST + 4])
        butter2_coeffs(p[P_TAU_ACC], dt, s[S_C_ACC : S_C_ACC + 5])
        butter2_coeffs(p[P_REST_TAU], dt, s[S_C_REST : S_C_REST + 5])
        s[S_K_MAG] = first_order_gain(p[P_TAU_MAG], dt)
        s[S_K_CUR] = first_order_gain(p[P_MAG_CUR_TAU], dt)
        s[S_K_REF] = first_order_gain(p[P_MAG_REF_TAU], dt)
        s[S_K_ACC1] = first_order_gain(p[P_TAU_ACC], dt)
        if last_dt > 0.0:  # carry the running low-passes over to the new sample time
            r = dt / last_dt
            retime_lp(s, S_ACC_LP_ST, S_ACC_LP, 3, S_ACC_LP_T, p[P_TAU_ACC], acc_old, S_C_ACC, r)
            retime_lp(s, S_RLP_ST, S_RLP, 9, S_MLP_T, p[P_TAU_ACC], acc_old, S_C_ACC, r)
            retime_lp(s, S_BLP_ST, S_BLP, 3, S_MLP_T, p[P_TAU_ACC], acc_old, S_C_ACC, r)
            retime_lp(s, S_RGYR_ST, S_RGYR, 3, S_RGYR_T, p[P_REST_TAU], rest_old, S_C_REST, r)
            retime_lp(s, S_RACC_ST, S_RACC, 3, S_RACC_T, p[P_REST_TAU], rest_old, S_C_REST, r)
        s[S_LAST_DT] = dt


@njit(**_INLINE)
def _rest_gyro(s, p, gx, gy, gz, dt, bias_clip):
    """Rest detection, gyro part: the rate's deviation from its low-pass (and the low-pass
    itself against ``bias_clip``, rad/s) ends a rest."""
    lp3(s, gx, gy, gz, S_RGYR_ST, S_RGYR, S_RGYR_N, S_RGYR_T, S_C_REST, p[P_REST_TAU], dt)
    dev = (gx - s[S_RGYR]) ** 2 + (gy - s[S_RGYR + 1]) ** 2 + (gz - s[S_RGYR + 2]) ** 2
    if (
        dev >= (p[P_REST_TH_GYR] * DEG) ** 2
        or abs(s[S_RGYR]) > bias_clip
        or abs(s[S_RGYR + 1]) > bias_clip
        or abs(s[S_RGYR + 2]) > bias_clip
    ):
        s[S_REST_T] = 0.0
        s[S_REST] = 0.0


@njit(**_INLINE)
def _strapdown(s, gx, gy, gz, pgx, pgy, pgz, hole, dt_int):
    """Strapdown integration of the bias-corrected gyro into ``q_I_sensor``, paper eq. 5-6
    (exact exponential map); across a hole the mean of the rates at both ends (``pg*``, the
    last sample before it) is integrated."""
    wx, wy, wz = gx, gy, gz
    if hole:
        wx, wy, wz = 0.5 * (gx + pgx), 0.5 * (gy + pgy), 0.5 * (gz + pgz)
    q = qexp_step(
        s[S_QGYR],
        s[S_QGYR + 1],
        s[S_QGYR + 2],
        s[S_QGYR + 3],
        wx - s[S_BIAS],
        wy - s[S_BIAS + 1],
        wz - s[S_BIAS + 2],
        dt_int,
    )
    for i in range(4):
        s[S_QGYR + i] = q[i]


@njit(**_INLINE)
def _rest_acc(s, p, ax, ay, az, dt):
    """Rest detection, accelerometer part: a small deviation from its low-pass for
    ``rest_min_t`` (with the gyro part) is a rest."""
    lp3(s, ax, ay, az, S_RACC_ST, S_RACC, S_RACC_N, S_RACC_T, S_C_REST, p[P_REST_TAU], dt)
    dev = (ax - s[S_RACC]) ** 2 + (ay - s[S_RACC + 1]) ** 2 + (az - s[S_RACC + 2]) ** 2
    if dev >= p[P_REST_TH_ACC] ** 2:
        s[S_REST_T] = 0.0
        s[S_REST] = 0.0
    else:
        s[S_REST_T] += dt
        if s[S_REST_T] >= p[P_REST_MIN_T]:
            s[S_REST] = 1.0


@njit(**_INLINE)
def _inclination(s, p, ax, ay, az, dt):
    """The accelerometer rotated into frame I and low-passed there (``tau_acc``); the inclination
    correction ``q_acc`` turns the filtered vector onto world z (full correction).

    Returns ``ok, ex, ey``: whether a correction was made, and the horizontal part of the
    normalised filtered vector in the 6D frame before it.
    """
    aI = qrot(s[S_QGYR], s[S_QGYR + 1], s[S_QGYR + 2], s[S_QGYR + 3], ax, ay, az)
    lp3(s, aI[0], aI[1], aI[2], S_ACC_LP_ST, S_ACC_LP, S_ACC_LP_N, S_ACC_LP_T, S_C_ACC, p[P_TAU_ACC], dt)
    e = qrot(
        s[S_QACC],
        s[S_QACC + 1],
        s[S_QACC + 2],
        s[S_QACC + 3],
        s[S_ACC_LP],
        s[S_ACC_LP + 1],
        s[S_ACC_LP + 2],
    )
    en = math.sqrt(e[0] * e[0] + e[1] * e[1] + e[2] * e[2])
    if not en > 0.0:
        return False, 0.0, 0.0
    ex = e[0] / en
    ey = e[1] / en
    ez = e[2] / en
    # shortest rotation taking the filtered acc to world z (full correction)
    qw = math.sqrt(max(0.0, (ez + 1.0) * 0.5))
    if qw > 1e-6:
        c0, c1, c2 = qw, 0.5 * ey / qw, -0.5 * ex / qw
    else:
        c0, c1, c2 = 0.0, 1.0, 0.0
    q = qmul(c0, c1, c2, 0.0, s[S_QACC], s[S_QACC + 1], s[S_QACC + 2], s[S_QACC + 3])
    qn = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    for i in range(4):
        s[S_QACC + i] = q[i] / qn
    return True, ex, ey


@njit(**_INLINE)
def _gyro_stage(s, p, gx, gy, gz, ax, ay, az, mx, my, mz, has_mag, dt):
    """The first stages of a sample with a valid ``dt``: sample time and gaps, the inputs'
    checks, the gyro part of the rest detection, the strapdown integration. Returns the
    accelerometer and field as used, ``has_mag``, and whether ``dt`` is a gap."""
    # the last good rates, before this sample replaces them: one end of a hole
    pgx, pgy, pgz = s[S_LAST_GYR], s[S_LAST_GYR + 1], s[S_LAST_GYR + 2]
    hole = _track_sample_time(s, p, dt)
    gx, gy, gz, ax, ay, az, has_mag = _finite_inputs(s, gx, gy, gz, ax, ay, az, mx, my, mz, has_mag)
    gap = dt > p[P_GAP_TIME]
    if gap:
        _restart_filters(s)
        dt_int = 0.0  # the rotation during the gap is unknown; do not extrapolate it
    else:
        dt_int = dt
    _follow_time_step(s, p, dt)
    if p[P_REST_BIAS] > 0.5 or p[P_MAG_REJ] > 0.5:
        _rest_gyro(s, p, gx, gy, gz, dt, p[P_BIAS_CLIP] * DEG)
    if dt_int > 0.0:
        _strapdown(s, gx, gy, gz, pgx, pgy, pgz, hole, dt_int)
    return ax, ay, az, has_mag, gap


@njit(**_INLINE)
def _acc_stage(s, p, ax, ay, az, dt):
    """The accelerometer's stages: its part of the rest detection and the inclination
    (:func:`_inclination`); returns ``ok, ex, ey`` (no correction without an accelerometer)."""
    an = math.sqrt(ax * ax + ay * ay + az * az)
    if not an > 0.0:
        return False, 0.0, 0.0
    if p[P_REST_BIAS] > 0.5:
        _rest_acc(s, p, ax, ay, az, dt)
    return _inclination(s, p, ax, ay, az, dt)


@njit(**_INLINE)
def _bias_stage(s, p, q6, ok, ex, ey, dt, gap):
    """The gyro bias (:func:`fusion.orientation.imucap_bias.bias_update`), ``q6`` the attitude
    ``q_6D_sensor`` after the inclination."""
    # gyro bias: not across a gap, nor while the low-pass restarts: those corrections
    # re-align the inclination and say nothing about the bias
    if ok and (p[P_MOTION_BIAS] > 0.5 or p[P_REST_BIAS] > 0.5) and not gap:
        bias_update(s, p, q6, ex, ey, dt, p[P_BIAS_CLIP] * DEG, s[S_ACC_LP_T] >= p[P_TAU_ACC])


@njit(**_INLINE)
def _mag_stage(q6, mx, my, mz, has_mag):
    """The magnetometer's measurement (:func:`fusion.orientation.imucap_heading.mag_measure`) when there is a field sample;
    nothing is written. Returns ``use, ok, norm, dip, heading``: ``use`` says
    there was a field sample, the rest is :func:`fusion.orientation.imucap_heading.mag_measure`'s."""
    if has_mag and (mx != 0.0 or my != 0.0 or mz != 0.0):
        ok, norm, dip, heading = mag_measure(q6, mx, my, mz)
        return True, ok, norm, dip, heading
    return False, False, 0.0, 0.0, 0.0


@njit(**_INLINE)
def _heading_stage(s, p, q6, mag, dt, out):
    """The magnetometer's disturbance detection and heading (``mag``, :func:`_mag_stage`'s),
    the output, the flags."""
    use, ok, norm, dip, heading = mag
    s[S_MAG_VALID] = 0.0
    if use:
        if ok:
            mag_update(s, p, norm, dip, heading, dt)
    else:
        s[S_MAG_CORR_RATE] = 0.0
    output(s, q6, out)
    s[S_FLAGS_REST] = s[S_REST]
    s[S_FLAGS_MAGDIST] = s[S_MAG_DIST]


@njit(**_INLINE)
def _begin(s, p, dt, out):
    """A node's first sample starts its row; returns whether ``dt`` is valid (a bad one skips
    the sample: the output repeats the last attitude)."""
    if s[S_STARTED] == 0.0:
        _start(s, p)
    if not (math.isfinite(dt) and dt > 0.0):
        output(s, q_6d(s), out)
        return False
    return True


@njit(cache=True, error_model="numpy", _nrt=False)
def step(s, p, gx, gy, gz, ax, ay, az, mx, my, mz, has_mag, dt, out, work):
    """Advance one node by one sample; writes ``q_world_sensor`` (wxyz) into ``out[0:4]``.

    ``s (STATE_SIZE,)`` is the node's row, ``p`` the parameter array (``Params.as_array()``),
    ``g*`` rad/s, ``a*`` m/s^2, ``m*`` uT (sensor frame), ``dt`` s. ``work`` (``WORK_SIZE``
    floats) is unused: every intermediate is a local scalar, kept in registers.

    Compiled without numba's reference counting (``_nrt=False``: nothing here allocates) and
    with its helpers inlined: the atomic reference counts of array arguments and views were
    more than half of the time per sample.
    """
    if not _begin(s, p, dt, out):
        return
    ax, ay, az, has_mag, gap = _gyro_stage(s, p, gx, gy, gz, ax, ay, az, mx, my, mz, has_mag, dt)
    ok, ex, ey = _acc_stage(s, p, ax, ay, az, dt)
    q6 = q_6d(s)  # neither the bias filter nor the heading changes it
    mag = _mag_stage(q6, mx, my, mz, has_mag)
    _bias_stage(s, p, q6, ok, ex, ey, dt, gap)
    _heading_stage(s, p, q6, mag, dt, out)


@njit(cache=True, error_model="numpy", _nrt=False)
def step_pair(sa, sb, p, ga, aa, ma, gb, ab, mb, has_mag, dta, dtb, outa, outb):
    """:func:`step` for two nodes at once, stage by stage in turn: the two nodes' chains of
    dependent operations (divisions, square roots, the strapdown's and the heading's
    transcendentals) are independent, so the CPU runs one node's while the other waits.
    The same results as two calls of :func:`step`.

    ``sa, sb`` the two rows, ``ga, aa, ma`` / ``gb, ab, mb`` the nodes' samples (9 floats:
    :func:`fusion.orientation.samples.node_sample`), ``dta, dtb`` their time steps, s.
    """
    va = _begin(sa, p, dta, outa)
    vb = _begin(sb, p, dtb, outb)
    gax, gay, gaz = ga
    gbx, gby, gbz = gb
    max_, may, maz = ma
    mbx, mby, mbz = mb
    if va:
        axa, aya, aza, hma, gapa = _gyro_stage(
            sa, p, gax, gay, gaz, aa[0], aa[1], aa[2], max_, may, maz, has_mag, dta
        )
    if vb:
        axb, ayb, azb, hmb, gapb = _gyro_stage(
            sb, p, gbx, gby, gbz, ab[0], ab[1], ab[2], mbx, mby, mbz, has_mag, dtb
        )
    if va:
        oka, exa, eya = _acc_stage(sa, p, axa, aya, aza, dta)
    if vb:
        okb, exb, eyb = _acc_stage(sb, p, axb, ayb, azb, dtb)
    if va:
        q6a = q_6d(sa)
        maga = _mag_stage(q6a, max_, may, maz, hma)
    if vb:
        q6b = q_6d(sb)
        magb = _mag_stage(q6b, mbx, mby, mbz, hmb)
    if va:
        _bias_stage(sa, p, q6a, oka, exa, eya, dta, gapa)
    if vb:
        _bias_stage(sb, p, q6b, okb, exb, eyb, dtb, gapb)
    if va:
        _heading_stage(sa, p, q6a, maga, dta, outa)
    if vb:
        _heading_stage(sb, p, q6b, magb, dtb, outb)


@njit(cache=True, error_model="numpy", _nrt=False)
def _run_nodes(rows, p, gyr, acc, mag, has_mag, dt, out, work, n0, n1):
    """Nodes ``n0 .. n1-1`` of a batch ``gyr (T, N, 3)`` ... ``out (T, N, 4)``, time outermost:
    one sample of all of them lies in one cache line or a few, and their state rows stay in
    the L1 cache."""
    for t in range(gyr.shape[0]):
        n = n0
        while n + 1 < n1:  # two nodes at a time (:func:`step_pair`)
            a = node_sample(gyr, acc, mag, has_mag, t, n)
            b = node_sample(gyr, acc, mag, has_mag, t, n + 1)
            step_pair(
                rows[n],
                rows[n + 1],
                p,
                a[0:3],
                a[3:6],
                a[6:9],
                b[0:3],
                b[3:6],
                b[6:9],
                has_mag,
                dt[t, n],
                dt[t, n + 1],
                out[t, n],
                out[t, n + 1],
            )
            n += 2
        if n < n1:
            gx, gy, gz, ax, ay, az, mx, my, mz = node_sample(gyr, acc, mag, has_mag, t, n)
            step(rows[n], p, gx, gy, gz, ax, ay, az, mx, my, mz, has_mag, dt[t, n], out[t, n], work)


@njit(cache=True, error_model="numpy")
def kernel(rows, p, gyr, acc, mag, has_mag, dt, out):
    """The compiled loop on one thread (streaming steps and small batches): every sample
    ``(T, N)`` through :func:`step` (arguments:
    :class:`fusion.orientation.contract.OrientationKernel`)."""
    _run_nodes(rows, p, gyr, acc, mag, has_mag, dt, out, np.empty(WORK_SIZE), 0, gyr.shape[1])


@njit(cache=True, error_model="numpy", parallel=True)
def _run_blocks(rows, p, gyr, acc, mag, has_mag, dt, out, n_blocks):
    N = gyr.shape[1]
    work = np.empty((n_blocks, WORK_SIZE))
    for c in prange(n_blocks):
        _run_nodes(
            rows, p, gyr, acc, mag, has_mag, dt, out, work[c], c * N // n_blocks, (c + 1) * N // n_blocks
        )


def kernel_parallel(rows, p, gyr, acc, mag, has_mag, dt, out):
    """:func:`kernel` with the nodes in one block per CPU thread (numba ``prange``), for long
    batches of several nodes; the same results."""
    _run_blocks(rows, p, gyr, acc, mag, has_mag, dt, out, max(1, min(gyr.shape[1], get_num_threads())))
